"""The experiment's report.html in a real headless browser (Debian's chromium via Playwright),
opened from file:// with every network request refused: it loads, shows Table I, plays, and
the scrubber moves the scene. A screenshot goes to docs/figures/viewer.png when
HIGHWAYLLM_SCREENSHOTS is set."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from highwayllm.cli import main as cli_main

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[3]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("viewer")
    assert cli_main(["experiment", "--modes", "idm,mobil", "--episodes", "2", "--max-time-s", "20",
                     "--workers", "1", "--out", str(out)]) == 0
    return out / "report.html"


@pytest.fixture(scope="module")
def page(report: Path) -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "chromium not installed: bash scripts/setup.sh installs Debian's chromium"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        pg = browser.new_page(viewport={"width": 1200, "height": 1100})
        blocked: list[str] = []

        def route(r: object) -> None:
            url = r.request.url  # type: ignore[attr-defined]
            if url.startswith("file://") or url.startswith("data:"):
                r.continue_()  # type: ignore[attr-defined]
            else:
                blocked.append(url)
                r.abort()  # type: ignore[attr-defined]

        pg.route("**/*", route)
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(report.as_uri())
        yield pg
        assert not errors, errors
        assert not blocked, f"the page asked the network for {blocked}"
        browser.close()


def _canvas(page: object) -> str:
    return str(page.evaluate("document.getElementById('scene').toDataURL()"))  # type: ignore[attr-defined]


def test_the_page_shows_table_i_the_figures_and_every_recorded_episode(page: object, report: Path) -> None:
    text = page.inner_text("body")  # type: ignore[attr-defined]
    assert "Table I" in text and "IDM+MOBIL" in text and "IDM (keep lane)" in text
    assert page.locator("figure img").count() >= 1  # type: ignore[attr-defined]
    options = page.locator("#episode option")  # type: ignore[attr-defined]
    assert options.count() == 4  # 2 episodes x 2 modes
    embedded = json.loads(page.inner_text("#replays"))  # type: ignore[attr-defined]
    assert {e["mode"] for e in embedded} == {"idm", "mobil"} and all(len(e["t"]) > 10 for e in embedded)


def test_play_advances_and_the_scrubber_moves_the_scene(page: object) -> None:
    assert page.inner_text("#clock") == "t = 0.0 s"  # type: ignore[attr-defined]
    first = _canvas(page)
    page.click("#play")  # type: ignore[attr-defined]
    page.wait_for_function("Number(document.getElementById('scrub').value) >= 3")  # type: ignore[attr-defined]
    page.click("#play")  # pause  # type: ignore[attr-defined]
    assert page.inner_text("#play") == "Play"  # type: ignore[attr-defined]
    played = _canvas(page)
    assert played != first
    page.evaluate("""() => { const s = document.getElementById('scrub');
                            s.value = s.max; s.dispatchEvent(new Event('input')); }""")  # type: ignore[attr-defined]
    end = float(page.inner_text("#clock").split()[2])  # type: ignore[attr-defined]
    assert end > 5.0 and _canvas(page) not in (first, played)
    panel = page.inner_text("#decision")  # type: ignore[attr-defined]
    assert "proposed (DQN in the RL modes)" in panel and "executed" in panel
    if os.environ.get("HIGHWAYLLM_SCREENSHOTS"):
        page.evaluate("""() => { const s = document.getElementById('scrub');
                                s.value = Math.floor(s.max / 2); s.dispatchEvent(new Event('input')); }""")  # type: ignore[attr-defined]
        page.locator("h2:text('Episodes')").scroll_into_view_if_needed()  # type: ignore[attr-defined]
        page.screenshot(path=str(ROOT / "docs" / "figures" / "viewer.png"), clip={  # type: ignore[attr-defined]
            "x": 0, "y": page.locator("h2:text('Episodes')").bounding_box()["y"] - 10,  # type: ignore[attr-defined]
            "width": 1200, "height": 520})
