"""What the benchmarks share: the conditions they print (machine, load), free ports, the
knowledge base they serve and ``highwayllm serve`` in a subprocess.

bench/ is ``sys.path[0]`` when a benchmark runs as a script: ``from _common import ...``.
"""

from __future__ import annotations

import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    """The CPU's model name from /proc/cpuinfo (or what platform knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def load_average(sep: str = " ") -> str:
    """The 1/5/15-minute load averages, or 'n/a'."""
    try:
        return sep.join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def ensure_kb(kb_dir: Path | None) -> tuple[Path, str]:
    """The knowledge base to serve and where it came from: the one given, else artifacts/kb,
    else one built now from the sample's training recordings (default config)."""
    if kb_dir is not None:
        return kb_dir, "given"
    default = ROOT / "artifacts" / "kb"
    if (default / "manifest.json").is_file():
        return default, "artifacts/kb"
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings
    from training.kb import build_knowledge_base

    out = Path(tempfile.mkdtemp(prefix="bench-kb-")) / "kb"
    build_knowledge_base([read_recording(f) for f in sample_recordings("train")], progress=False).save(out)
    return out, "built from the sample's training recordings (default config)"


class Server:
    """``highwayllm serve`` in a subprocess on a free port: ``workers`` uvicorn workers, LLM
    ``backend``, the Redis cache at ``redis_url`` (None = the service's default) under ``prefix``;
    its output goes to a log file that an early exit quotes."""

    def __init__(self, kb_dir: Path, prefix: str, *, backend: str = "none", redis_url: str | None = None,
                 workers: int = 1, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        env = {**os.environ, "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": backend,
               "HIGHWAYLLM_CACHE_PREFIX": prefix, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT),
               **({"HIGHWAYLLM_REDIS_URL": redis_url} if redis_url else {}), **(env or {})}
        self.log = tempfile.NamedTemporaryFile(prefix="bench-serve-", suffix=".log", delete=False)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "highwayllm.cli", "serve", "--port", str(self.port), "--no-access-log",
             "--log-level", "warning", "--workers", str(workers)], cwd=ROOT, env=env, stdout=self.log,
            stderr=subprocess.STDOUT)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def wait_ready(self, timeout_s: float = 120.0) -> dict[str, Any]:
        """Wait for /readyz to answer 200; its body."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}: "
                                   f"{Path(self.log.name).read_text()[-2000:]}")
            try:
                r = httpx.get(f"{self.url}/readyz", timeout=1.0)
                if r.status_code == 200:
                    return dict(r.json())
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server not ready within {timeout_s:.0f} s (is Redis up at the configured URL?)")

    def cpu_s(self) -> float:
        """CPU time the server process (all its threads) has used so far [s], from /proc."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime

    def rss_mb(self) -> dict[int, float]:
        """Resident memory of the server's processes [MB] by pid: the supervisor and its workers
        (uvicorn's workers and spawn's resource tracker are its children)."""
        pids = [self.proc.pid]
        children = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children")
        if children.exists():
            pids += [int(p) for p in children.read_text().split()]
        out = {}
        for pid in pids:
            try:
                status = Path(f"/proc/{pid}/status").read_text()
            except FileNotFoundError:
                continue
            kb = next((int(ln.split()[1]) for ln in status.splitlines() if ln.startswith("VmRSS:")), 0)
            out[pid] = kb / 1024
        return out

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()
