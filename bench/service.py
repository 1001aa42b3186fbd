"""Service benchmark: per-endpoint latency over real HTTP and throughput with 8 connections.

A real ``highwayllm serve`` (uvicorn, one worker process, backend ``none``, the Redis
cache on 127.0.0.1:6379 with a key prefix of its own) runs in a subprocess; a
keep-alive httpx client on loopback sends one request at a time and times each
(client-side wall clock, so transport and HTTP parsing are included).  Then 8
connections send requests concurrently for a fixed time and the completed requests
per second are counted.

Baselines in the same run: ``GET /healthz`` (the floor of the framework, the
transport and the client: no body, no work) and the same work called in-process
(``policy.decide``, the /plan pipeline of a miss), so the figures split into HTTP
overhead and work.

Observations are real states of the held-out sample recordings (``observation_at``).
A /plan *miss* sends a state never sent before (its response must say ``miss``; the
count of those is printed); a *hit* repeats one state.

    .venv/bin/python bench/service.py --quick       # ~1 minute
    .venv/bin/python bench/service.py               # more requests, longer throughput runs

Targets (issue 5): /decide p50 <= 2 ms and >= 2,000 req/s; /plan (no LLM) p50 <= 5 ms on
a miss and <= 2 ms on a hit.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import platform
import random
import statistics
import sys
import time
import uuid
from importlib import metadata
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402

TARGETS_MS = {"/decide": 2.0, "/plan miss": 5.0, "/plan hit": 2.0}
TARGET_RPS = {"/decide": 2000.0}


from _common import Server, cpu_name, ensure_kb  # noqa: E402  (bench/ is sys.path[0] when run as a script)


def heldout_observations(n: int, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` distinct real observations (JSON) from the held-out sample recordings."""
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings
    from training.windows import observation_at

    rng = random.Random(seed)
    recs = [read_recording(f) for f in sample_recordings("heldout")]
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    attempts = 0
    while len(out) < n and attempts < 50 * n:
        attempts += 1
        rec = rng.choice(recs)
        t = rec.tracks
        i = rng.randrange(len(t))
        row = t.iloc[i]
        if int(row["lane"]) < 0:
            continue
        try:
            obs = observation_at(rec, int(row["id"]), int(row["frame"]))
        except ValueError:
            continue
        text = obs.model_dump_json()
        if text not in seen:
            seen.add(text)
            out.append(obs.model_dump(mode="json"))
    if len(out) < n:
        raise RuntimeError(f"only {len(out)} distinct observations found in the held-out recordings")
    return out


def latency(client: httpx.Client, method: str, path: str, bodies: list[Any] | None, n: int,
            expect_cache: str | None = None) -> dict[str, Any]:
    """Time ``n`` sequential requests [ms]; bodies cycle (or one per request for misses)."""
    times, server_ms = [], []
    stages: dict[str, list[float]] = {}
    wrong = 0
    for i in range(n):
        body = bodies[i % len(bodies)] if bodies else None
        t0 = time.perf_counter()
        r = client.request(method, path, json=body)
        dt_ms = (time.perf_counter() - t0) * 1000.0
        if r.status_code != 200:
            raise RuntimeError(f"{method} {path} -> {r.status_code}: {r.text[:300]}")
        if expect_cache is not None:
            data = r.json()
            if data["cache"] != expect_cache:
                wrong += 1
                continue
            server_ms.append(data["timing"]["total_ms"])
            for name, ms in data["timing"]["stages_ms"].items():
                stages.setdefault(name, []).append(ms)
        elif method == "POST":
            server_ms.append(r.json()["timing"]["total_ms"])
        times.append(dt_ms)
    a = np.array(times)
    return {"n": len(a), "excluded": wrong, "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "server_p50": float(np.median(server_ms)) if server_ms else float("nan"),
            "stages_p50": {k: float(np.median(v)) for k, v in stages.items()}}


async def throughput(url: str, method: str, path: str, body: Any, connections: int,
                     duration_s: float) -> dict[str, Any]:
    """Requests/s with ``connections`` keep-alive connections, each sending one request at a time."""
    limits = httpx.Limits(max_connections=connections, max_keepalive_connections=connections)
    done = 0
    errors = 0
    lat: list[float] = []
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=10.0) as client:
        # Open the connections first, so that connecting is not counted.
        await asyncio.gather(*(client.get("/healthz") for _ in range(connections)))
        stop_at = time.perf_counter() + duration_s

        async def worker() -> None:
            nonlocal done, errors
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                r = await client.request(method, path, json=body)
                lat.append((time.perf_counter() - t0) * 1000.0)
                if r.status_code == 200:
                    done += 1
                else:
                    errors += 1

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(connections)))
        elapsed = time.perf_counter() - t0
    return {"rps": done / elapsed, "done": done, "errors": errors, "elapsed_s": elapsed,
            "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}


async def raw_throughput(port: int, method: str, path: str, body: Any, connections: int,
                         duration_s: float) -> dict[str, Any]:
    """Like :func:`throughput` with a minimal HTTP/1.1 keep-alive client on raw asyncio streams (wrk-like).

    The request bytes are built once and the client only reads the status line, the
    Content-Length and the body, so on a shared 2-core machine the server, not the
    client, is what is measured.
    """
    payload = json.dumps(body).encode() if body is not None else b""
    head = (f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(payload)}\r\n\r\n").encode()
    request = head + payload
    done = 0
    errors = 0
    lat: list[float] = []
    conns = [await asyncio.open_connection("127.0.0.1", port) for _ in range(connections)]
    stop_at = time.perf_counter() + duration_s

    async def worker(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal done, errors
        while time.perf_counter() < stop_at:
            t0 = time.perf_counter()
            writer.write(request)
            header = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in header.split(b"\r\n"):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            await reader.readexactly(length)
            lat.append((time.perf_counter() - t0) * 1000.0)
            if header[9:12] == b"200":
                done += 1
            else:
                errors += 1

    t0 = time.perf_counter()
    await asyncio.gather(*(worker(r, w) for r, w in conns))
    elapsed = time.perf_counter() - t0
    for _, w in conns:
        w.close()
    return {"rps": done / elapsed, "done": done, "errors": errors, "elapsed_s": elapsed,
            "p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}


async def _asgi_call(app: Any, path: str, body: bytes) -> None:
    """One POST straight into the ASGI app (no socket, no HTTP parsing)."""
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST", "scheme": "http",
             "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "",
             "headers": [(b"host", b"bench"), (b"content-type", b"application/json"),
                         (b"content-length", str(len(body)).encode())],
             "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80), "state": {}}
    sent = False

    async def receive() -> dict[str, Any]:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        await asyncio.sleep(3600)
        return {"type": "http.disconnect"}

    async def send(message: dict[str, Any]) -> None:
        return None

    await app(scope, receive, send)


def inline_vs_pool(kb_dir: Path, observation: dict[str, Any], rounds: int, per_round: int) -> dict[bool, list[float]]:
    """/decide in-process with the DQN on the event loop vs in the worker pool, rounds interleaved [ms]."""
    import uvloop

    from service.app import create_app
    from service.settings import Settings

    body = json.dumps({"observation": observation}).encode()
    times: dict[bool, list[float]] = {True: [], False: []}

    async def run() -> None:
        apps = {inline: create_app(Settings(kb_dir=kb_dir, llm_backend="none", policy_inline=inline,
                                            cache_prefix=f"bench-inline-{uuid.uuid4().hex[:8]}"))
                for inline in (True, False)}
        contexts = [app.router.lifespan_context(app) for app in apps.values()]
        for cm in contexts:
            await cm.__aenter__()
        try:
            for _ in range(rounds):
                for inline, app in apps.items():
                    for _ in range(per_round):
                        t0 = time.perf_counter()
                        await _asgi_call(app, "/decide", body)
                        times[inline].append((time.perf_counter() - t0) * 1000.0)
        finally:
            for cm in contexts:
                await cm.__aexit__(None, None, None)

    uvloop.run(run())
    return times


def llm_section(kb_dir: Path, observations: list[dict[str, Any]], n: int) -> dict[str, Any]:
    """/plan and /safety-check with the local LLM (SmolLM2-135M): latency and who answered."""
    server = Server(kb_dir, f"bench-llm-{uuid.uuid4().hex[:10]}", backend="local")
    out: dict[str, Any] = {}
    try:
        ready = server.wait_ready(timeout_s=180.0)
        out["model"] = ready["versions"]["llm_model"]
        with httpx.Client(base_url=server.url, timeout=60.0) as client:
            client.post("/plan", json={"observation": observations[0], "action": "LK"})  # warm-up
            for name, path, make in (
                    ("/plan (policy's action)", "/plan", lambda o: {"observation": o}),
                    ("/safety-check LLC/RLC", "/safety-check",
                     lambda o: {"observation": o, "proposed_action": "LLC" if o["lanes"]["ego_lane"] > 0 else "RLC"})):
                times, sources = [], {}
                for o in observations[1:n + 1]:
                    t0 = time.perf_counter()
                    r = client.post(path, json=make(o))
                    times.append((time.perf_counter() - t0) * 1000.0)
                    if r.status_code != 200:
                        raise RuntimeError(f"{path} -> {r.status_code}: {r.text[:300]}")
                    src = r.json()["source"]
                    sources[src] = sources.get(src, 0) + 1
                out[name] = {"n": len(times), "p50": float(np.percentile(times, 50)),
                             "p90": float(np.percentile(times, 90)), "max": float(max(times)), "sources": sources}
    finally:
        server.stop()
    return out


def in_process_baselines(kb_dir: Path, obs_json: list[dict[str, Any]], n: int) -> dict[str, float]:
    """Median time [ms] of the same work called directly (no HTTP): policy.decide, and a /plan miss."""
    from client.models import Observation
    from service.llm import LLMConfig, create_backend
    from service.planner import PlannerConfig, plan_trajectory
    from service.policy import DEFAULT_CHECKPOINT, load_policy
    from service.retrieval.kb import KnowledgeBase

    policy = load_policy(DEFAULT_CHECKPOINT)
    kb = KnowledgeBase.load(kb_dir)
    backend = create_backend(LLMConfig(backend="none"))
    cfg = PlannerConfig(plan_step_s=kb.plan_step_s)
    obs = [Observation.model_validate(o) for o in obs_json[:n]]

    def med(fn: Any) -> float:
        ts = []
        for o in obs:
            t0 = time.perf_counter()
            fn(o)
            ts.append((time.perf_counter() - t0) * 1000.0)
        return statistics.median(ts)

    def plan_miss(o: Observation) -> None:
        action = policy.decide(o).action
        plan_trajectory(o, action, kb.search(kb.features(o), 3, action), backend, cfg)

    def validate(o: Observation) -> None:
        Observation.model_validate_json(o.model_dump_json())

    return {"validate request": med(validate), "policy.decide": med(lambda o: policy.decide(o)),
            "plan pipeline (miss)": med(plan_miss), "kb windows": float(len(kb))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer requests and shorter throughput runs")
    ap.add_argument("--kb-dir", type=Path, default=None, help="knowledge base to serve (default: artifacts/kb or "
                                                            "one built from the sample)")
    ap.add_argument("--requests", type=int, default=None, help="sequential requests per endpoint")
    ap.add_argument("--duration-s", type=float, default=None, help="length of each throughput run [s]")
    ap.add_argument("--connections", type=int, default=8, help="concurrent connections of the throughput runs")
    ap.add_argument("--llm-requests", type=int, default=None,
                    help="requests per endpoint with the local LLM (default: 0 with --quick, else 20)")
    args = ap.parse_args(argv)
    n = args.requests or (400 if args.quick else 2000)
    duration = args.duration_s or (3.0 if args.quick else 10.0)
    if n < 10 or duration <= 0 or args.connections < 1:
        ap.error("--requests must be >= 10, --duration-s > 0 and --connections >= 1")

    load_start = os.getloadavg()[0]
    kb_dir, kb_how = ensure_kb(args.kb_dir)
    observations = heldout_observations(n + 50)
    prefix = f"bench-{uuid.uuid4().hex[:10]}"
    server = Server(kb_dir, prefix)
    try:
        ready = server.wait_ready()
        with httpx.Client(base_url=server.url, timeout=10.0) as client:  # one keep-alive connection
            one = {"observation": observations[0]}
            for _ in range(50):  # warm-up
                client.post("/decide", json=one)
                client.post("/plan", json=one)
            client.post("/plan", json={"observation": observations[1]})  # the hit state is cached
            results = {
                "GET /healthz (baseline)": latency(client, "GET", "/healthz", None, n),
                "/decide": latency(client, "POST", "/decide", [{"observation": o} for o in observations], n),
                "/plan miss": latency(client, "POST", "/plan", [{"observation": o} for o in observations[2:]], n,
                                      expect_cache="miss"),
                "/plan hit": latency(client, "POST", "/plan", [{"observation": observations[1]}], n,
                                     expect_cache="hit"),
                "GET /readyz (pings Redis)": latency(client, "GET", "/readyz", None, max(n // 4, 10)),
                "GET /metrics": latency(client, "GET", "/metrics", None, max(n // 4, 10)),
                "/safety-check LK (fast path)": latency(
                    client, "POST", "/safety-check", [{"observation": o, "proposed_action": "LK"}
                                                      for o in observations], n),
                "/safety-check LLC/RLC (gap acceptance)": latency(
                    client, "POST", "/safety-check",
                    [{"observation": o, "proposed_action": "LLC" if o["lanes"]["ego_lane"] > 0 else "RLC"}
                     for o in observations], n),
            }
        runs = [("GET /healthz (baseline)", "GET", "/healthz", None),
                ("/decide", "POST", "/decide", {"observation": observations[0]}),
                ("/plan hit", "POST", "/plan", {"observation": observations[1]})]
        tput = {"raw": {}, "httpx": {}}
        for name, method, path, body in runs:
            for kind in ("raw", "httpx"):
                cpu0 = server.cpu_s()
                if kind == "raw":
                    r = asyncio.run(raw_throughput(server.port, method, path, body, args.connections, duration))
                else:
                    r = asyncio.run(throughput(server.url, method, path, body, args.connections, duration))
                r["server_cpu_us"] = (server.cpu_s() - cpu0) / max(r["done"] + r["errors"], 1) * 1e6
                tput[kind][name] = r
    finally:
        server.stop()
    base = in_process_baselines(kb_dir, observations, min(n, 500))
    inline = inline_vs_pool(kb_dir, observations[0], rounds=10, per_round=max(n // 20, 20))
    n_llm = args.llm_requests if args.llm_requests is not None else (0 if args.quick else 20)
    llm = llm_section(kb_dir, observations, n_llm) if n_llm > 0 else None

    versions = {p: metadata.version(p) for p in ("fastapi", "uvicorn", "httpx", "pydantic", "uvloop", "httptools")}
    print(f"# Service benchmark ({dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC)")
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; load average (1 min) at the start {load_start:.2f}, "
          f"at the end {os.getloadavg()[0]:.2f} (other work on the machine inflates every figure); "
          f"Python {platform.python_version()}")
    print(f"server: highwayllm serve, uvicorn 1 worker, {', '.join(f'{k} {v}' for k, v in versions.items())}; "
          f"backend none, worker_threads 2, OMP/torch/FAISS 1 thread, Redis cache on 127.0.0.1:6379")
    print(f"knowledge base: {kb_dir} ({kb_how}), {int(base['kb windows'])} windows, version {ready['versions']['kb']}")
    print(f"client: httpx {versions['httpx']} on loopback, same machine (it shares the cores with the server); "
          f"{n} sequential requests per endpoint on one keep-alive connection after 50 warm-ups; "
          f"bodies = real held-out observations")
    print()
    print("## Latency, one request at a time [ms] (client wall clock; 'service' = timing.total_ms inside the app)")
    floor = results["GET /healthz (baseline)"]["p50"]
    print(f"{'endpoint':42s} {'n':>5s} {'p50':>7s} {'p90':>7s} {'p99':>7s} {'service p50':>12s} "
          f"{'p50/healthz':>12s} {'target p50':>11s}")
    for name, r in results.items():
        target = TARGETS_MS.get(name)
        verdict = "" if target is None else f"<= {target:g} {'ok' if r['p50'] <= target else 'MISSED'}"
        print(f"{name:42s} {r['n']:5d} {r['p50']:7.3f} {r['p90']:7.3f} {r['p99']:7.3f} {r['server_p50']:12.3f} "
              f"{r['p50'] / floor:12.2f} {verdict:>11s}")
    miss = results["/plan miss"]
    print(f"(/plan miss: {miss['n']} responses said miss; {miss['excluded']} landed in an already cached cell "
          f"and were left out)")
    for name in ("/plan miss", "/plan hit"):
        stages = ", ".join(f"{k} {v:.3f}" for k, v in results[name]["stages_p50"].items()
                           if not k.startswith("planner."))
        print(f"{name} stages inside the service, p50 [ms]: {stages}")
    print()
    print(f"## Throughput, {args.connections} concurrent keep-alive connections, {duration:g} s each, one worker")
    print("client 'raw' = minimal asyncio HTTP/1.1 client (wrk-like, ~no client CPU); 'httpx' = httpx.AsyncClient "
          "(its own CPU cost is part of the figure: client and server share the 2 cores)")
    print("'server CPU/req' = CPU time of the server process (all threads, /proc) per request; "
          "'1-core req/s' = 1 / that: what the one worker sustains when it has a core to itself")
    print(f"{'endpoint':42s} {'client':>6s} {'req/s':>8s} {'requests':>9s} {'errors':>7s} {'p50 ms':>7s} "
          f"{'p99 ms':>7s} {'vs healthz':>10s} {'CPU/req us':>10s} {'1-core req/s':>12s} {'target':>10s}")
    for kind, table in tput.items():
        hz = table["GET /healthz (baseline)"]["rps"]
        for name, r in table.items():
            target = TARGET_RPS.get(name)
            verdict = "" if target is None else f">= {target:g} {'ok' if r['rps'] >= target else 'MISSED'}"
            print(f"{name:42s} {kind:>6s} {r['rps']:8.0f} {r['done']:9d} {r['errors']:7d} {r['p50']:7.2f} "
                  f"{r['p99']:7.2f} {r['rps'] / hz:10.2f} {r['server_cpu_us']:10.0f} "
                  f"{1e6 / max(r['server_cpu_us'], 1e-9):12.0f} {verdict:>10s}")
    print()
    print("## In-process baselines (same work, no HTTP), median [ms]")
    for name in ("validate request", "policy.decide", "plan pipeline (miss)"):
        print(f"{name:42s} {base[name]:7.3f}")
    print(f"HTTP + framework share of /decide p50: {results['/decide']['p50'] - base['policy.decide']:.3f} ms of "
          f"{results['/decide']['p50']:.3f} ms")
    print()
    print("## /decide in-process (ASGI call, no socket): DQN on the event loop vs in the worker pool, "
          "10 interleaved rounds [ms]")
    for flag, label in ((True, "policy_inline=true (default)"), (False, "policy_inline=false (worker pool)")):
        a = np.array(inline[flag])
        print(f"{label:42s} n={len(a):5d} p50 {np.percentile(a, 50):7.3f} p90 {np.percentile(a, 90):7.3f} "
              f"p99 {np.percentile(a, 99):7.3f}")
    print(f"ratio of p50 (pool / inline): {np.percentile(inline[False], 50) / np.percentile(inline[True], 50):.2f}")
    if llm is not None:
        print()
        print(f"## With the local LLM ({llm['model']}, llama.cpp, 1 thread, deadline 2.5 s per call) [ms], "
              f"{n_llm} held-out observations each")
        print(f"{'endpoint':42s} {'n':>4s} {'p50':>8s} {'p90':>8s} {'max':>8s}  who answered")
        for name in ("/plan (policy's action)", "/safety-check LLC/RLC"):
            r = llm[name]
            print(f"{name:42s} {r['n']:4d} {r['p50']:8.1f} {r['p90']:8.1f} {r['max']:8.1f}  {r['sources']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
