"""`highwayllm serve` as a separate process on a free loopback port, for the end-to-end tests."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from client.http import HighwayClient
from highwayllm.cli import main as cli_main


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def running_service(folder: Path, env: dict[str, str], ready_within_s: float = 120.0,
                    unset: tuple[str, ...] = ()) -> Iterator[str]:
    """A knowledge base built in ``folder`` from the shipped sample, then the service on it with
    ``env`` on top of this process's environment (``unset`` removed); yields its URL once
    /readyz answers 200, fails the test if it exits or is not ready in time."""
    assert cli_main(["kb", "build", "--out", str(folder)]) == 0
    port = free_port()
    full = {**os.environ, "HIGHWAYLLM_KB_DIR": str(folder), "OMP_NUM_THREADS": "1", **env}
    for name in unset:
        full.pop(name, None)
    log_path = folder / "service.log"
    log = log_path.open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "highwayllm.cli", "serve", "--port", str(port),
                             "--no-access-log"], env=full, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + ready_within_s
        with HighwayClient(url, timeout=2.0) as c:
            while True:
                if proc.poll() is not None:
                    pytest.fail(f"service exited {proc.returncode}: {log_path.read_text()[-2000:]}")
                try:
                    if c.readyz().ready:
                        break
                except Exception:  # noqa: BLE001 - not up yet
                    pass
                if time.monotonic() > deadline:
                    pytest.fail(f"service not ready within {ready_within_s:g} s")
                time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        log.close()
