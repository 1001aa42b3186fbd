"""An answer is checked against its own model before it leaves (real uvicorn subprocess, Redis on 6379).

pydantic writes a non-finite float as ``null``: a cached NaN once made ``/plan`` answer 200
with every waypoint ``null`` and ``validation.passed: true``. Inputs, cache entries and LLM
answers are all checked before they reach the planner now, so a planner bug is injected
here (the fallback planner's x positions NaN): the answer must be a logged 500
``invalid_response`` in ``{detail, code}``, never a 200 with ``null``, and the connection
must stay usable (the catch-all for unexpected errors closes it).
"""

from __future__ import annotations

import http.client
import json
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess, assert_no_leak
from tests.reliability.counts import count

pytestmark = [pytest.mark.slow, pytest.mark.redis]

#: ``highwayllm serve`` (the argv after ``-c``) with a fallback planner whose x positions are NaN.
NAN_PLANNER = """
import dataclasses, math, sys
import service.planner as planner
real = planner.fallback_plan
planner.fallback_plan = lambda *a, **kw: dataclasses.replace(real(*a, **kw), xs_m=(math.nan,) * 3)
from highwayllm.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


@pytest.fixture(scope="module")
def service(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("answers"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"answers-{uuid.uuid4().hex[:8]}"}, access_log=False)
    assert proc.args[1:3] == ["-m", "highwayllm.cli"], proc.args
    proc.args = [sys.executable, "-c", NAN_PLANNER, *proc.args[3:]]
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


def test_a_non_finite_number_is_a_logged_500_never_null_in_a_200(service: ServiceProcess,
                                                                example_body: dict[str, Any]) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", service.port, timeout=10.0)
    try:
        conn.request("POST", "/plan", body=json.dumps({**example_body, "action": "LK"}),
                     headers={"Content-Type": "application/json"})
        r = conn.getresponse()
        text = r.read().decode()
        count("non-finite answers injected")
        assert r.status == 500, text
        assert "null" not in text and "NaN" not in text
        assert json.loads(text) == {"detail": "internal error: the service built an invalid answer",
                                    "code": "invalid_response"}
        assert_no_leak(text)
        sock = conn.sock
        conn.request("GET", "/healthz")  # the same keep-alive connection still answers
        assert conn.getresponse().status == 200 and conn.sock is sock
    finally:
        conn.close()
    log = service.log_text()
    assert "POST /plan: the answer fails its own model" in log and "x_m" in log, log[-2000:]
    assert "Traceback" not in log, log[-3000:]
