"""In-process decision latency of the DQN policy: encode + forward (+ mask), one thread.

Compares, in the same run, the serving path (``DQNPolicy.decide``: numpy forward) with
the same decision done with a torch forward, and times the parts separately; and the same network
behind the gap-rule shield (``service.policy.shield``: the rule's 5 s prediction for both lane
changes at every decision), what a checkpoint trained with ``--shield gap-rule`` costs.  Target
(issue 4): p50 <= 0.2 ms for a decision (the paper reports 2 ms).

    OMP_NUM_THREADS=1 .venv/bin/python bench/policy.py [--checkpoint PATH] [--n 20000]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy/torch load their BLAS
# Run as a script, bench/ comes first on sys.path, where bench/service.py would shadow the
# ``service`` package: import the project from the repository root instead.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np
import torch

from client.models import ACTION_ORDER, DecideRequest, Observation
from service.policy import DEFAULT_CHECKPOINT, load_policy
from service.policy.checkpoint import load_checkpoint
from service.policy.encoding import action_mask, encode
from service.policy.policy import DQNPolicy, greedy_index


def _time(fn: Callable[[], object], n: int, warmup: int = 500) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out.append((time.perf_counter_ns() - t0) / 1e6)
    return out


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    ap.add_argument("--n", type=int, default=20_000, help="timed calls per variant")
    args = ap.parse_args()
    torch.set_num_threads(1)

    example = DecideRequest.model_json_schema()["examples"][0]["observation"]
    obs = Observation.model_validate(example)
    policy = load_policy(args.checkpoint)
    _, tnet = load_checkpoint(args.checkpoint)
    x = encode(obs)
    xt = torch.from_numpy(x)[None]
    shielded = DQNPolicy(policy.net, policy.version, policy.config, shield="gap-rule")

    def torch_decide() -> object:
        with torch.inference_mode():
            q = tnet(torch.from_numpy(encode(obs))[None])[0].numpy()
        return ACTION_ORDER[greedy_index(q, action_mask(obs))]

    def torch_forward() -> object:
        with torch.inference_mode():
            return tnet(xt)

    variants: dict[str, Callable[[], object]] = {
        "encode only": lambda: encode(obs),
        "numpy forward only": lambda: policy.net(x),
        "torch forward only": torch_forward,
        "decide, torch forward (baseline)": torch_decide,
        "decide, numpy forward (serving)": lambda: policy.decide(obs),
        "decide behind the gap-rule shield": lambda: shielded.decide(obs),
    }
    res = {name: _time(fn, args.n) for name, fn in variants.items()}

    print(f"bench/policy.py  {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"python {platform.python_version()}, torch {torch.__version__} threads={torch.get_num_threads()}, "
          f"numpy {np.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    print(f"checkpoint: {args.checkpoint} ({policy.version}), hidden={policy.config.hidden if policy.config else '?'}, "
          f"obs_dim={x.shape[0]}, batch 1, {args.n} timed calls each after 500 warm-up calls")
    print(f"{'variant':36s} {'p50 ms':>8s} {'p90 ms':>8s} {'p99 ms':>8s} {'mean ms':>8s}")
    for name, xs in res.items():
        print(f"{name:36s} {_pct(xs, 50):8.4f} {_pct(xs, 90):8.4f} {_pct(xs, 99):8.4f} {statistics.fmean(xs):8.4f}")
    base = _pct(res["decide, torch forward (baseline)"], 50)
    serve = _pct(res["decide, numpy forward (serving)"], 50)
    print(f"serving decide p50 {serve:.4f} ms (target <= 0.2 ms: {'met' if serve <= 0.2 else 'NOT met'}); "
          f"torch-forward decide / numpy-forward decide p50 ratio = {base / serve:.2f}x; behind the shield / "
          f"serving decide p50 ratio = {_pct(res['decide behind the gap-rule shield'], 50) / serve:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
