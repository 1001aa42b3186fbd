"""``highwayllm serve``: the CLI's checks, and a real uvicorn process answering over HTTP."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from highwayllm.cli import build_parser, main
from tests.service.conftest import Body, free_port

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("HIGHWAYLLM_"):
            monkeypatch.delenv(name)


def test_serve_is_a_subcommand() -> None:
    args = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9000", "--no-access-log"])
    assert (args.host, args.port, args.no_access_log) == ("0.0.0.0", 9000, True)


def test_missing_kb_is_one_line_naming_path_and_command(clean_env: None, monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("HIGHWAYLLM_KB_DIR", str(tmp_path / "missing"))
    assert main(["serve"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(tmp_path / "missing") in err and "highwayllm kb build" in err


def test_bad_setting_is_one_line_naming_the_variable(clean_env: None, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("HIGHWAYLLM_REDIS_URL", "http://localhost:6379")
    assert main(["serve"]) == 2
    err = capsys.readouterr().err
    assert "HIGHWAYLLM_REDIS_URL" in err and "redis://" in err


def test_bad_port_is_a_user_error(clean_env: None, kb_dir: Path, monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("HIGHWAYLLM_KB_DIR", str(kb_dir))
    assert main(["serve", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_zero_workers_is_a_user_error(clean_env: None, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--workers", "0"]) == 2
    assert "--workers must be at least 1, got 0" in capsys.readouterr().err


def test_unreadable_kb_is_one_line_not_a_traceback(clean_env: None, monkeypatch: pytest.MonkeyPatch,
                                                   tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "manifest.json").write_text("{}")
    monkeypatch.setenv("HIGHWAYLLM_KB_DIR", str(tmp_path))
    monkeypatch.setenv("HIGHWAYLLM_LLM_BACKEND", "none")
    assert main(["serve"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "highwayllm kb build" in err


@pytest.mark.slow
def test_serves_over_http_until_terminated(kb_dir: Path, cache_prefix: str, example_body: Body,
                                           redis_6379: str) -> None:
    port = free_port()
    env = {**os.environ, "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none",
           "HIGHWAYLLM_CACHE_PREFIX": cache_prefix, "HIGHWAYLLM_API_KEY": "serve-test-key",
           "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "highwayllm.cli", "serve", "--port", str(port), "--no-access-log"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90.0
        while True:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            try:
                if httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "server did not become ready"
            time.sleep(0.2)
        with httpx.Client(base_url=url, timeout=10.0) as c:
            assert c.post("/decide", json=example_body).status_code == 401
            r = c.post("/plan", json=example_body, headers={"X-API-Key": "serve-test-key"})
            assert r.status_code == 200 and len(r.json()["waypoints"]) == 3
            assert "highwayllm_http_requests_total" in c.get("/metrics").text
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    # uvicorn shuts down gracefully, then re-raises the SIGTERM it caught (exit by signal 15).
    assert proc.returncode in (0, -15), out.decode()[-2000:]
    assert b"Application shutdown complete" in out and b"Traceback" not in out
