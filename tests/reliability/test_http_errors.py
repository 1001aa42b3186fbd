"""HTTP-level answers in the ``{detail, code}`` shape on a real stack (uvicorn subprocess, Redis on 6379).

* ``HEAD`` works wherever ``GET`` does (``/healthz``, ``/readyz``, ``/metrics``): same status
  and headers, no body (before: 405);
* a rejected CORS preflight is JSON with a code (before: text/plain "Disallowed CORS origin"),
  an allowed one still passes.

(415 for bodies that are not uncompressed JSON is in the bad-input catalogue.)
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess
from tests.reliability.counts import count

pytestmark = [pytest.mark.slow, pytest.mark.redis]

ALLOWED_ORIGIN = "http://planner-ui.example"


@pytest.fixture(scope="module")
def http(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    proc = ServiceProcess(tmp_path_factory.mktemp("http-errors"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"http-errors-{uuid.uuid4().hex[:8]}", "HIGHWAYLLM_CORS_ORIGINS": ALLOWED_ORIGIN},
        access_log=False)
    proc.start()
    try:
        with httpx.Client(base_url=proc.url, timeout=10.0) as client:
            yield client
    finally:
        proc.stop()


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics"])
def test_head_is_allowed_where_get_is(http: httpx.Client, path: str) -> None:
    get, head = http.get(path), http.head(path)
    count("http error requests sent", 2)
    assert head.status_code == get.status_code == 200, (head.status_code, head.text)
    assert head.content == b""
    assert head.headers["content-type"] == get.headers["content-type"]


def test_head_on_a_post_endpoint_is_a_json_405(http: httpx.Client) -> None:
    r = http.head("/plan")
    count("http error requests sent")
    assert r.status_code == 405 and r.headers["content-type"] == "application/json", r.headers


def _preflight(http: httpx.Client, origin: str) -> httpx.Response:
    count("http error requests sent")
    return http.options("/plan", headers={"Origin": origin, "Access-Control-Request-Method": "POST",
                                          "Access-Control-Request-Headers": "content-type"})


def test_a_rejected_cors_preflight_is_json(http: httpx.Client) -> None:
    r = _preflight(http, "http://evil.example")
    assert r.status_code == 400 and r.headers["content-type"] == "application/json", (r.headers, r.text)
    assert r.json() == {"detail": "Disallowed CORS origin", "code": "cors_rejected"}
    assert "access-control-allow-origin" not in r.headers


def test_an_allowed_cors_preflight_passes(http: httpx.Client) -> None:
    r = _preflight(http, ALLOWED_ORIGIN)
    assert r.status_code == 200, r.text
    assert r.headers["access-control-allow-origin"] == ALLOWED_ORIGIN
