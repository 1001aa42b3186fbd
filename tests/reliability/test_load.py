"""Load: 32 simulated clients for ~10 s against one real service (bench/load.py --quick sizes): zero failures.

The 60-second run is ``bench/load.py`` itself; this runs the same code for a shorter
time so that the suite stays within minutes, and prints its figures.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.reliability.conftest import ROOT
from tests.reliability.counts import count, note

pytestmark = [pytest.mark.slow, pytest.mark.redis]

CLIENTS = 32
DURATION_S = 10.0


@pytest.mark.parametrize("workers", [1, 2])
def test_32_clients_for_10_s_without_a_failure(workers: int, kb_dir: Path, tmp_path: Path) -> None:
    """One uvicorn worker, and `serve --workers 2`."""
    out = tmp_path / "load.json"
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "load.py"), "--clients", str(CLIENTS),
                        "--duration-s", str(DURATION_S), "--baseline-s", "2", "--kb-dir", str(kb_dir),
                        "--workers", str(workers), "--json", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    print(p.stdout)
    assert out.exists(), f"bench/load.py exited {p.returncode}: {p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    figures = json.loads(out.read_text())
    (loaded,) = figures["loaded"]  # one loaded phase per --clients count
    count("load requests sent", loaded["requests"] + figures["baseline"]["requests"])
    count("load requests failed", loaded["failed"] + figures["baseline"]["failed"])
    note(f"load, {CLIENTS} clients for {loaded['duration_s']:.0f} s, {workers} uvicorn worker(s)",
         f"{loaded['requests']} requests, {loaded['failed']} failed, {loaded['req_per_s']:.0f} req/s; " + "; ".join(
             f"{e} p50 {v['p50_ms']:.1f} ms p99 {v['p99_ms']:.1f} ms" for e, v in loaded["endpoints"].items())
         + f" (load average {figures['conditions']['machine'].rsplit('load average ', 1)[-1]})")
    assert loaded["failed"] == 0 and figures["baseline"]["failed"] == 0, loaded["failures_sample"]
    assert p.returncode == 0, p.stdout[-2000:]
    assert loaded["clients"] == CLIENTS and loaded["duration_s"] >= DURATION_S
    # Every simulated client completed ticks: each tick is one call of each endpoint.
    n = {e: v["n"] for e, v in loaded["endpoints"].items()}
    assert set(n) == {"/decide", "/plan", "/safety-check"} and len(set(n.values())) == 1, n
    assert n["/decide"] >= CLIENTS, n
    assert loaded["cache"].get("bypass", 0) == 0, loaded["cache"]  # Redis was on for the whole run
