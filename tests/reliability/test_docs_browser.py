"""/docs and /redoc in a real headless browser (Debian's chromium driven by Playwright), offline.

The service runs in real uvicorn; the browser may reach nothing but the service
(every other request is aborted and recorded), so a page that needs a CDN fails here.
On /docs it sees the three planning endpoints, runs "Try it out" on /decide with the
contract's example and reads the 200; a screenshot goes to docs/figures/docs_try_it_out.png
when HIGHWAYLLM_SCREENSHOTS is set.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
REDOC_FOOTER_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"


@pytest.fixture(scope="module")
def service(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("docs"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"docs-{uuid.uuid4().hex[:8]}"}, access_log=False).start()
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "chromium not installed: bash scripts/setup.sh installs Debian's chromium"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


def _offline_page(browser: object, service: ServiceProcess) -> tuple[object, list[str]]:
    """A page that can reach only the service; the URLs it tried elsewhere are collected."""
    page = browser.new_page(viewport={"width": 1280, "height": 1600})  # type: ignore[attr-defined]
    blocked: list[str] = []

    def route(r: object) -> None:
        url = r.request.url  # type: ignore[attr-defined]
        if url.startswith(service.url):
            r.continue_()  # type: ignore[attr-defined]
        else:
            blocked.append(url)
            r.abort()  # type: ignore[attr-defined]

    page.route("**/*", route)  # type: ignore[attr-defined]
    return page, blocked


def test_docs_load_offline_and_try_it_out_on_decide_answers_200(browser: object, service: ServiceProcess) -> None:
    page, blocked = _offline_page(browser, service)
    page.goto(f"{service.url}/docs", wait_until="networkidle")
    for path in ("/decide", "/plan", "/safety-check"):
        page.locator(f".opblock-summary-path[data-path='{path}']").wait_for(timeout=15_000)
    assert blocked == [], f"the page reached outside the service: {blocked}"

    page.locator("#operations-planning-decide_decide_post .opblock-summary").click()  # open /decide
    page.get_by_role("button", name="Try it out").click()
    page.get_by_role("button", name="Execute").click()
    op = "#operations-planning-decide_decide_post"
    status = page.locator(f"{op} .live-responses-table tr.response .response-col_status")
    status.first.wait_for(timeout=15_000)
    assert status.first.inner_text().strip().startswith("200")
    body = page.locator(f"{op} .live-responses-table .microlight").first
    assert '"action"' in body.inner_text()
    if os.environ.get("HIGHWAYLLM_SCREENSHOTS"):
        status.first.scroll_into_view_if_needed()
        page.mouse.wheel(0, 300)  # the status line and the answer's first lines in view
        page.screenshot(path=str(ROOT / "docs" / "figures" / "docs_try_it_out.png"), full_page=False)
    page.close()


def test_redoc_loads_offline(browser: object, service: ServiceProcess) -> None:
    page, blocked = _offline_page(browser, service)
    page.goto(f"{service.url}/redoc", wait_until="networkidle")
    # ReDoc rendered the spec: the operation is in its side menu (collapsed, so attached but hidden).
    page.get_by_text("Plan the next three waypoints for a meta-action").first.wait_for(state="attached", timeout=15_000)
    page.get_by_role("heading", name="HighwayLLM planning service").first.wait_for(timeout=15_000)
    # ReDoc's bundle links its "API docs by Redocly" footer logo to its CDN: a missing 1 kB image,
    # the page works without it. Nothing else may leave.
    assert [u for u in blocked if u != REDOC_FOOTER_LOGO] == [], f"the page reached outside the service: {blocked}"
    page.close()
