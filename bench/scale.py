"""Scale-out: episodes per second against workers, service throughput against uvicorn workers.

Part 1, episodes (``sim.parallel``): ``run_experiment`` on the same seeded held-out
episodes with 1 and 2 local worker processes, for the rule-based mode (IDM+MOBIL, in
process), the RL mode (the DQN through ``/decide``) and the LLM mode (the fine-tuned LLM
through ``/plan``), against one ``highwayllm serve`` on this machine. Wall time from the
call to the last result, the pool's start (spawn, imports, loading the recordings) included
and also timed alone; whether the per-episode results equal the sequential run's.

Part 2, service: ``bench/load.py``'s simulated clients (``/decide`` -> ``/plan`` ->
``/safety-check`` per tick, LLM backend off, Redis cache) against ``serve --workers 1`` and
``--workers 2``: requests per second, p50 / p99, and the resident memory of each process.

Part 3, DQN training: where ``train_dqn`` spends its time (environment steps against the
learner, timed around the environment's calls) and what one greedy evaluation costs: the
ceiling of what parallel rollouts could save.

Part 4: a projection for N nodes from the measured per-episode cost and service capacity,
with its assumptions.

    .venv/bin/python bench/scale.py            # full: more episodes, 20 s load phases
    .venv/bin/python bench/scale.py --quick    # fewer episodes, 8 s load phases
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import os
import platform
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _common import Server, cpu_name, ensure_kb, load_average  # noqa: E402
from load import LoadConfig, client_tracks, run_phase  # noqa: E402

from sim.data.highd import read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR  # noqa: E402
from sim.episode import EpisodeConfig  # noqa: E402
from sim.experiment.modes import Mode  # noqa: E402
from sim.experiment.runner import ExperimentConfig, ServiceTarget, run_experiment  # noqa: E402
from sim.parallel import Parallelism, run_tasks  # noqa: E402
from training.config import DQNConfig  # noqa: E402

WORKERS = (1, 2)


def pool_start_s(recordings: list[Any], workers: int) -> float:
    """Seconds to start ``workers`` spawn workers holding the recordings and run one empty task each."""
    from sim.experiment.runner import ExperimentWorker

    t0 = time.perf_counter()
    factory = ExperimentWorker(tuple(recordings), ExperimentConfig(modes=(Mode.MOBIL,), figures=False), None)
    run_tasks(_Wrapped(factory), list(range(workers)), Parallelism(workers=workers))
    return time.perf_counter() - t0


@dataclass(frozen=True)
class _Wrapped:
    """Builds the experiment worker (as a real run does), then runs empty tasks."""

    factory: Any

    def __call__(self, index: int):  # noqa: ANN204
        self.factory(index)
        return lambda task: task


def episodes_section(url: str, episodes: dict[Mode, int], max_time_s: float) -> dict[str, Any]:
    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    service = ServiceTarget((url,), timeout_s=60.0)
    out: dict[str, Any] = {"pool_start_s": {w: round(pool_start_s(recordings, w), 2) for w in WORKERS if w > 1},
                           "modes": {}}
    for mode, n in episodes.items():
        cfg = ExperimentConfig(modes=(mode,), episodes=n, seed=11, episode=EpisodeConfig(max_time_s=max_time_s),
                               figures=False)
        runs: dict[int, Any] = {}
        for w in WORKERS:
            t0 = time.perf_counter()
            res = run_experiment(recordings, cfg, service if mode.uses_service else None, Parallelism(workers=w))
            wall = time.perf_counter() - t0
            runs[w] = {"wall_s": wall, "episodes_per_s": n / wall,
                       "sim_s": sum(r.metrics.duration_s for r in res),
                       # as text: NaN (no leader, no TTC) equals itself there
                       "metrics": [json.dumps(r.metrics.as_dict(), default=str) for r in res]}
        same = runs[1]["metrics"] == runs[2]["metrics"]
        # The pool's start is paid once per command; what the workers do after it:
        runs[2]["after_start_episodes_per_s"] = n / max(runs[2]["wall_s"] - out["pool_start_s"][2], 1e-9)
        out["modes"][mode.value] = {
            "episodes": n, "identical_to_sequential": same,
            **{f"workers_{w}": {k: round(v, 3) for k, v in r.items() if k != "metrics"} for w, r in runs.items()},
            "speedup": round(runs[2]["episodes_per_s"] / runs[1]["episodes_per_s"], 2),
        }
    return out


def service_section(kb_dir: Path, duration_s: float, clients: int) -> dict[str, Any]:
    cfg = LoadConfig(clients=(clients,), duration_s=duration_s)
    tracks = client_tracks(cfg)
    out: dict[str, Any] = {}
    for w in WORKERS:
        server = Server(kb_dir, f"bench-scale-{uuid.uuid4().hex[:8]}", redis_url="redis://127.0.0.1:6379/0", workers=w)
        try:
            server.wait_ready()
            asyncio.run(run_phase(server.url, tracks, clients, 2.0, cfg.timeout_s))  # warm-up (fills the cache)
            rss = server.rss_mb()
            phase = asyncio.run(run_phase(server.url, tracks, clients, duration_s, cfg.timeout_s)).summary()
        finally:
            server.stop()
        out[f"workers_{w}"] = {"req_per_s": phase["req_per_s"], "failed": phase["failed"],
                               "endpoints": {e: {k: phase["endpoints"][e][k] for k in ("p50_ms", "p99_ms")}
                                             for e in phase["endpoints"]},
                               "rss_mb": sorted(round(v) for v in rss.values())}
    out["speedup"] = round(out["workers_2"]["req_per_s"] / out["workers_1"]["req_per_s"], 2)
    return out


class _TimedEnv:
    """Delegates to a training env, summing the wall time of its reset() and step() [s]."""

    def __init__(self, env: Any) -> None:
        self.env, self.obs_dim, self.n_actions, self.env_s, self.steps = env, env.obs_dim, env.n_actions, 0.0, 0

    def reset(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.env.reset(*args, **kwargs)
        finally:
            self.env_s += time.perf_counter() - t0

    def step(self, action: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.env.step(action)
        finally:
            self.env_s += time.perf_counter() - t0
            self.steps += 1


def training_section(steps: int, eval_episodes: int) -> dict[str, Any]:
    """Where DQN training spends its time: environment steps, the learner, one greedy evaluation."""
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings
    from training.config import DQNConfig
    from training.dqn import train_dqn
    from training.env import HighwayEnv
    from training.evaluate import greedy_evaluator

    recs = {r.recording_id: r for r in (read_recording(f) for f in sample_recordings("train"))}
    cfg_ep = EpisodeConfig(record_trace=False)
    env = _TimedEnv(HighwayEnv(recs, episode_config=cfg_ep))
    cfg = DQNConfig(total_steps=steps, eval_interval=0, learning_starts=min(1000, steps // 4))
    t0 = time.perf_counter()
    result = train_dqn(cfg, env, progress=False)  # type: ignore[arg-type]  # a timing proxy of the env
    total = time.perf_counter() - t0
    evaluator = greedy_evaluator(recs, eval_episodes, 0, cfg_ep)
    t1 = time.perf_counter()
    evaluator(result.net)
    eval_s = time.perf_counter() - t1
    full = DQNConfig()
    evals = full.total_steps // full.eval_interval + 1
    per_step_env, per_step_learn = env.env_s / steps, (total - env.env_s) / steps
    return {"steps": steps, "total_s": round(total, 1), "env_s": round(env.env_s, 1),
            "learner_s": round(total - env.env_s, 1), "env_share": round(env.env_s / total, 3),
            "eval_episodes": eval_episodes, "eval_s": round(eval_s, 1),
            "full_run_estimate_s": {"env": round(per_step_env * full.total_steps),
                                    "learner": round(per_step_learn * full.total_steps),
                                    "evaluations": round(eval_s * full.eval_episodes / eval_episodes * evals)}}


def projection(ep: dict[str, Any], svc: dict[str, Any], nodes: tuple[int, ...] = (1, 4, 16, 64)) -> list[str]:
    """Markdown rows: episodes per hour for N nodes like this one, per mode."""
    lines = ["| mode | measured here (2 workers, after the start) [episodes/s] | per-episode cost [core-s] | "
             + " | ".join(f"{n} nodes [episodes/h]" for n in nodes) + " |",
             "|---|---|---|" + "---|" * len(nodes)]
    cores = os.cpu_count() or 1
    for mode, m in ep["modes"].items():
        rate = m["workers_2"]["after_start_episodes_per_s"]  # a long run: the pool's start amortised
        cost = cores / rate  # every core busy (client and service share them)
        lines.append(f"| {mode} | {rate:.2f} | {cost:.2f} | "
                     + " | ".join(f"{n * rate * 3600:,.0f}" for n in nodes) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes, shorter load phases")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    load_before = load_average()
    episodes = ({Mode.MOBIL: 200, Mode.RL_IDM: 60, Mode.RL_LLM_TRAJECTORY: 4} if args.quick else
                {Mode.MOBIL: 300, Mode.RL_IDM: 120, Mode.RL_LLM_TRAJECTORY: 10})
    max_time_s = 30.0
    kb_dir, kb_note = ensure_kb(None)
    # One service for the episode runs: the default local LLM (the fine-tuned model), Redis cache.
    server = Server(kb_dir, f"bench-scale-{uuid.uuid4().hex[:8]}", redis_url="redis://127.0.0.1:6379/0",
                    backend="local")
    try:
        ready = server.wait_ready(timeout_s=300.0)
        ep = episodes_section(server.url, episodes, max_time_s)
    finally:
        server.stop()
    svc = service_section(kb_dir, 8.0 if args.quick else 20.0, clients=16)
    train = training_section(2000 if args.quick else 6000, 20 if args.quick else 100)
    v = ready.get("versions", {})
    conditions = {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": "python bench/scale.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": f"{cpu_name()}, {os.cpu_count()} cores shared by the workers and the service, "
                   f"{platform.system()} {platform.release()}, Python {platform.python_version()}; "
                   f"load average before {load_before}, after {load_average()}",
        "episodes": f"held-out sample recordings {list(HELDOUT_IDS)}, seed 11, {max_time_s:g} s episodes, lockstep; "
                    f"service: one uvicorn worker, LLM {v.get('llm_backend', '?')} {v.get('llm_model', '?')} "
                    f"adapter {v.get('llm_adapter', 'none')}, kb {kb_note}",
        "service": "bench/load.py clients (16, one connection each, no think time), LLM backend off, Redis cache "
                   "warmed for 2 s first; RSS read from /proc after the warm-up",
    }
    lines = ["Scale-out (bench/scale.py)"] + [f"  {k}: {val}" for k, val in conditions.items()]
    lines.append("pool start (spawn + imports + recordings): "
                 + ", ".join(f"{w} workers {s:.2f} s" for w, s in ep["pool_start_s"].items()))
    lines.append("| mode | episodes | 1 worker [ep/s] | 2 workers [ep/s] | speed-up | 2 workers after the pool's "
                 "start [ep/s] | speed-up after the start | same results as sequential |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for mode, m in ep["modes"].items():
        after = m["workers_2"]["after_start_episodes_per_s"]
        lines.append(f"| {mode} | {m['episodes']} | {m['workers_1']['episodes_per_s']:.2f} | "
                     f"{m['workers_2']['episodes_per_s']:.2f} | {m['speedup']:.2f}x | {after:.2f} | "
                     f"{after / m['workers_1']['episodes_per_s']:.2f}x | "
                     f"{'yes' if m['identical_to_sequential'] else 'no'} |")
    lines.append("| uvicorn workers | req/s | /decide p50 / p99 [ms] | /plan p50 / p99 [ms] | failed | "
                 "RSS per process [MB] |")
    lines.append("|---|---|---|---|---|---|")
    for w in WORKERS:
        s = svc[f"workers_{w}"]
        d, p = s["endpoints"]["/decide"], s["endpoints"]["/plan"]
        lines.append(f"| {w} | {s['req_per_s']:.0f} | {d['p50_ms']:.1f} / {d['p99_ms']:.1f} | "
                     f"{p['p50_ms']:.1f} / {p['p99_ms']:.1f} | {s['failed']} | {s['rss_mb']} |")
    lines.append(f"service throughput 2 workers / 1 worker: {svc['speedup']:.2f}x")
    est = train["full_run_estimate_s"]
    lines.append(f"DQN training, {train['steps']} steps: {train['total_s']} s, of which environment steps "
                 f"{train['env_s']} s ({train['env_share']:.0%}), learner {train['learner_s']} s; one greedy "
                 f"evaluation of {train['eval_episodes']} episodes {train['eval_s']} s. A default run "
                 f"({DQNConfig().total_steps} steps) by these rates: env {est['env']} s, learner {est['learner']} s, "
                 f"evaluations {est['evaluations']} s")
    lines.append("Projection for N nodes like this one (episodes in parallel, one service per node; assumes the "
                 "per-node rate measured with 2 workers after the pool's start holds on each node (long runs), "
                 "nodes share nothing but Redis and the Ray driver is not the bottleneck; the LLM mode scales "
                 "with the number of LLMs, one per node here):")
    lines += projection(ep, svc)
    lines.append(f"(total wall time {time.perf_counter() - t_start:.0f} s)")
    print("\n".join(lines))
    if args.json is not None:
        args.json.write_text(json.dumps({"conditions": conditions, "episodes": ep, "service": svc,
                                         "training": train}, indent=2))
    same = all(m["identical_to_sequential"] for mode, m in ep["modes"].items() if mode != Mode.RL_LLM_TRAJECTORY.value)
    failed = sum(svc[f"workers_{w}"]["failed"] for w in WORKERS)
    return 0 if same and failed == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
