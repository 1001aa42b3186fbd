"""Load test: 32, then 64 simulated clients drive one service on loopback for 60 s each; zero failures expected.

A real ``highwayllm serve`` (uvicorn, one worker process, backend ``none``, the Redis
cache on 127.0.0.1:6379 with a key prefix of its own) runs in a subprocess, unless
``--url`` names a running one.  Each simulated client is one ``AsyncHighwayClient`` (its
own connection) replaying a held-out recorded vehicle tick by tick, as the simulator
does: ``/decide``, then ``/plan`` for the decided action, then ``/safety-check`` of it,
with no think time.  Every call is timed client-side (transport, HTTP parsing and the
client's response validation included); any exception, non-2xx answer or invalid
response is a failure.

Baseline in the same run: one client alone for a few seconds (the unloaded latency), so
the figures read as ratios to it.  The loaded phases run one after the other against the
same service (the later ones find the cache the earlier ones filled).

    .venv/bin/python bench/load.py                    # 32 then 64 clients, 60 s each
    .venv/bin/python bench/load.py --quick            # 32 then 64 clients, 10 s each
    .venv/bin/python bench/load.py --clients 32       # one loaded phase
    .venv/bin/python bench/load.py --json out.json    # also write the figures as JSON

Exit status 1 when any request failed.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import platform
import statistics
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from client.http import AsyncHighwayClient, HighwayError  # noqa: E402
from client.models import Observation  # noqa: E402

ENDPOINTS = ("/decide", "/plan", "/safety-check")


@dataclass(frozen=True)
class LoadConfig:
    """Sizes of one load run."""

    clients: tuple[int, ...] = (32, 64)  # concurrent simulated clients of each loaded phase (one connection each)
    duration_s: float = 60.0  # each loaded phase [s]
    baseline_s: float = 5.0  # single-client baseline phase [s]
    ticks_per_client: int = 40  # distinct observations each client replays (then loops)
    tick_frames: int = 10  # frames between ticks (0.4 s at 25 Hz)
    timeout_s: float = 10.0  # client timeout per request [s]
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.clients or min(self.clients) < 1:
            raise ValueError(f"clients must be counts >= 1, got {self.clients}")
        if not self.duration_s > 0 or self.baseline_s < 0:
            raise ValueError("duration_s must be > 0 and baseline_s >= 0")
        if self.ticks_per_client < 1 or self.tick_frames < 1:
            raise ValueError("ticks_per_client and tick_frames must be >= 1")


@dataclass
class PhaseResult:
    """Latencies [ms] per endpoint and the failures of one phase."""

    clients: int
    duration_s: float = 0.0
    connect_s: float = 0.0  # time until every client had connected (not in the figures) [s]
    latencies_ms: dict[str, list[float]] = field(default_factory=lambda: {e: [] for e in ENDPOINTS})
    failures: list[str] = field(default_factory=list)
    cache: dict[str, int] = field(default_factory=dict)
    sources: dict[str, int] = field(default_factory=dict)

    @property
    def requests(self) -> int:
        return sum(len(v) for v in self.latencies_ms.values()) + len(self.failures)

    def summary(self) -> dict[str, Any]:
        per: dict[str, Any] = {}
        for e, v in self.latencies_ms.items():
            if v:
                per[e] = {"n": len(v), "p50_ms": percentile(v, 50), "p99_ms": percentile(v, 99), "max_ms": max(v)}
        every = [x for v in self.latencies_ms.values() for x in v]
        return {"clients": self.clients, "duration_s": self.duration_s, "connect_s": self.connect_s,
                "requests": self.requests,
                "failed": len(self.failures), "req_per_s": self.requests / self.duration_s if self.duration_s else 0.0,
                "all": {"p50_ms": percentile(every, 50), "p99_ms": percentile(every, 99),
                        "max_ms": max(every) if every else float("nan")},
                "endpoints": per, "cache": dict(self.cache), "plan_sources": dict(self.sources),
                "failures_sample": self.failures[:10]}


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (linear interpolation, as numpy's default)."""
    if not values:
        return float("nan")
    if len(values) == 1:
        return values[0]
    return statistics.quantiles(values, n=1000, method="inclusive")[int(q * 10) - 1] if q < 100 else max(values)


def client_tracks(cfg: LoadConfig) -> list[list[Observation]]:
    """One replayed vehicle per client of the largest phase: ``ticks_per_client`` observations
    ``tick_frames`` apart."""
    import random

    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings
    from training.windows import observation_at

    rng = random.Random(cfg.seed)
    recs = [read_recording(f) for f in sample_recordings("heldout")]
    candidates = []
    for ri, rec in enumerate(recs):
        t = rec.tracks
        for vid, frames in t.groupby("id")["frame"]:
            if len(frames) >= cfg.ticks_per_client * cfg.tick_frames:
                candidates.append((ri, int(vid), int(frames.min())))
    rng.shuffle(candidates)
    tracks: list[list[Observation]] = []
    for ri, vid, first in candidates:
        obs = []
        for k in range(cfg.ticks_per_client):
            try:
                obs.append(observation_at(recs[ri], vid, first + k * cfg.tick_frames))
            except ValueError:  # off the marked lanes at that frame: skip the tick
                continue
        if len(obs) >= cfg.ticks_per_client // 2:
            tracks.append(obs)
        if len(tracks) == max(cfg.clients):
            break
    if not tracks:
        raise RuntimeError("no usable vehicle in the held-out sample recordings")
    while len(tracks) < max(cfg.clients):  # more clients than vehicles: share tracks, shifted
        src = tracks[len(tracks) % len(tracks)]
        shift = len(tracks) % len(src)
        tracks.append(src[shift:] + src[:shift])
    return tracks


async def _simulated_client(url: str, api_key: str | None, track: list[Observation], clock: _Start,
                            result: PhaseResult, timeout_s: float) -> None:
    async with AsyncHighwayClient(url, api_key=api_key, timeout=timeout_s,
                                  limits=httpx.Limits(max_connections=1, max_keepalive_connections=1)) as c:
        try:
            await c.healthz()  # connect before the clock starts: the phase measures requests, not connects
        except HighwayError as exc:
            result.failures.append(f"connect: {type(exc).__name__}: {str(exc)[:200]}")
        stop_at = await clock.wait()
        i = 0
        while time.perf_counter() < stop_at:
            obs = track[i % len(track)]
            i += 1
            t0 = time.perf_counter()
            try:
                decision = await c.decide(obs)
                t1 = time.perf_counter()
                plan = await c.plan(obs, decision.action)
                t2 = time.perf_counter()
                await c.safety_check(obs, decision.action)
                t3 = time.perf_counter()
            except HighwayError as exc:  # the client's documented errors: transport, non-2xx, invalid body
                result.failures.append(f"{type(exc).__name__}: {str(exc)[:200]}")
                continue
            result.latencies_ms["/decide"].append((t1 - t0) * 1e3)
            result.latencies_ms["/plan"].append((t2 - t1) * 1e3)
            result.latencies_ms["/safety-check"].append((t3 - t2) * 1e3)
            result.cache[plan.cache.value] = result.cache.get(plan.cache.value, 0) + 1
            result.sources[plan.source.value] = result.sources.get(plan.source.value, 0) + 1


async def run_phase(url: str, tracks: list[list[Observation]], clients: int, duration_s: float,
                    timeout_s: float, api_key: str | None = None) -> PhaseResult:
    """``clients`` simulated clients for ``duration_s`` seconds."""
    result = PhaseResult(clients=clients)
    clock = _Start(clients, duration_s)
    await asyncio.gather(*(_simulated_client(url, api_key, tracks[i % len(tracks)], clock, result, timeout_s)
                           for i in range(clients)))
    result.duration_s = time.perf_counter() - clock.t0
    result.connect_s = clock.t0 - clock.created
    return result


class _Start:
    """Starts the clock once every client is connected; ``wait`` returns the phase's end [perf_counter s]."""

    def __init__(self, clients: int, duration_s: float) -> None:
        self.created = time.perf_counter()
        self.t0 = self.created
        self._pending = clients
        self._duration_s = duration_s
        self._go = asyncio.Event()

    async def wait(self) -> float:
        self._pending -= 1
        if self._pending == 0:
            self.t0 = time.perf_counter()
            self._go.set()
        await self._go.wait()
        return self.t0 + self._duration_s


from _common import Server, cpu_name, ensure_kb  # noqa: E402  (bench/ is sys.path[0] when run as a script)


def _loadavg() -> str:
    try:
        return "/".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def _fmt_phase(name: str, s: dict[str, Any]) -> list[str]:
    lines = [f"{name}: {s['clients']} client(s) (all connected in {s['connect_s']:.2f} s), {s['duration_s']:.1f} s, "
             f"{s['requests']} requests, "
             f"{s['failed']} failed, {s['req_per_s']:.0f} req/s; all calls p50 {s['all']['p50_ms']:.2f} ms, "
             f"p99 {s['all']['p99_ms']:.2f} ms, max {s['all']['max_ms']:.1f} ms"]
    lines.append(f"  {'endpoint':<14} {'n':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for e, v in s["endpoints"].items():
        lines.append(f"  {e:<14} {v['n']:>7} {v['p50_ms']:>8.2f} {v['p99_ms']:>8.2f} {v['max_ms']:>8.1f}")
    lines.append(f"  /plan cache: {s['cache']}; plan sources: {s['plan_sources']}")
    for f in s["failures_sample"]:
        lines.append(f"  FAILURE: {f}")
    return lines


def _counts(text: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected client counts like 32,64, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"expected client counts >= 1 like 32,64, got {text!r}")
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=_counts, default=LoadConfig.clients,
                    help="concurrent simulated clients of each loaded phase, comma-separated (default 32,64)")
    ap.add_argument("--duration-s", type=float, default=None, help="each loaded phase [s] (default 60; --quick 10)")
    ap.add_argument("--baseline-s", type=float, default=None, help="single-client phase [s] (default 5; --quick 3)")
    ap.add_argument("--quick", action="store_true", help="10 s loaded, 3 s baseline")
    ap.add_argument("--url", default=None, help="load a running service instead of starting one")
    ap.add_argument("--api-key", default=os.environ.get("HIGHWAYLLM_API_KEY"),
                    help="X-API-Key for --url (default: HIGHWAYLLM_API_KEY)")
    ap.add_argument("--kb-dir", type=Path, default=None,
                    help="knowledge base to serve (default: artifacts/kb, else built from the sample)")
    ap.add_argument("--redis-url", default="redis://127.0.0.1:6379/0", help="Redis of the started service")
    ap.add_argument("--workers", type=int, default=1, help="uvicorn workers of the started service (default 1)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    cfg = LoadConfig(clients=args.clients,
                     duration_s=args.duration_s if args.duration_s is not None else (10.0 if args.quick else 60.0),
                     baseline_s=args.baseline_s if args.baseline_s is not None else (3.0 if args.quick else 5.0))
    t_start = time.perf_counter()
    load_before = _loadavg()  # other work on the machine skews every figure: say how much there was
    tracks = client_tracks(cfg)
    server: Server | None = None
    kb_note = "(external service)"
    if args.url is None:
        kb_dir, kb_note = ensure_kb(args.kb_dir)
        server = Server(kb_dir, f"bench-load-{uuid.uuid4().hex[:8]}", redis_url=args.redis_url,
                        workers=args.workers)
        url = server.url
    else:
        url = args.url.rstrip("/")
    try:
        ready = server.wait_ready() if server is not None else httpx.get(f"{url}/readyz", timeout=5.0).json()
        # Warm-up (first requests load lazily built parts), not counted.
        asyncio.run(run_phase(url, tracks, 1, 1.0, cfg.timeout_s, args.api_key))
        baseline = (asyncio.run(run_phase(url, tracks, 1, cfg.baseline_s, cfg.timeout_s, args.api_key))
                    if cfg.baseline_s > 0 else None)
        loaded = [asyncio.run(run_phase(url, tracks, n, cfg.duration_s, cfg.timeout_s, args.api_key))
                  for n in cfg.clients]
    finally:
        if server is not None:
            server.stop()
    s_loads = [phase.summary() for phase in loaded]
    s_base = baseline.summary() if baseline is not None else None
    conditions = {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": "python bench/load.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{cpu_name()}, {os.cpu_count()} cores (shared by the clients and the service), "
                   f"{platform.system()} {platform.release()}, Python {platform.python_version()}; "
                   f"load average before {load_before}, after {_loadavg()} (1/5/15 min)",
        "service": f"{url}: {args.workers if server is not None else '?'} uvicorn worker(s), "
                   f"backend {ready.get('versions', {}).get('llm_backend', '?')}, "
                   f"Redis {ready.get('parts', {}).get('redis', '?')}, kb {ready.get('versions', {}).get('kb', '?')} "
                   f"{kb_note}, OMP_NUM_THREADS=1",
        "clients": f"{' then '.join(map(str, cfg.clients))} AsyncHighwayClient in one asyncio loop, one "
                   "connection each, a held-out "
                   f"vehicle replayed every {cfg.tick_frames} frames ({cfg.ticks_per_client} ticks, looped): "
                   "/decide -> /plan -> /safety-check per tick, no think time; client-side wall clock",
    }
    lines = ["Load test (bench/load.py)"] + [f"  {k}: {v}" for k, v in conditions.items()]
    if s_base is not None:
        lines += _fmt_phase("baseline", s_base)
    for s_load in s_loads:
        lines += _fmt_phase("loaded", s_load)
        if s_base is not None:
            ratios = {e: s_load["endpoints"][e]["p50_ms"] / s_base["endpoints"][e]["p50_ms"]
                      for e in s_load["endpoints"] if e in s_base["endpoints"]}
            lines.append(f"p50 loaded ({s_load['clients']} clients) / baseline: "
                         + ", ".join(f"{e} {r:.1f}x" for e, r in ratios.items())
                         + f"; throughput {s_load['req_per_s'] / max(s_base['req_per_s'], 1e-9):.1f}x")
    failed = sum(s["failed"] for s in s_loads)
    verdict = "PASS" if failed == 0 and (s_base is None or s_base["failed"] == 0) else "FAIL"
    lines.append(f"{verdict}: {failed} failed of {sum(s['requests'] for s in s_loads)} requests under load "
                 f"(total wall time {time.perf_counter() - t_start:.0f} s)")
    print("\n".join(lines))
    if args.json is not None:
        args.json.write_text(json.dumps({"conditions": conditions, "baseline": s_base, "loaded": s_loads}, indent=2))
    return 0 if verdict == "PASS" else 1


if __name__ == "__main__":
    raise SystemExit(main())
