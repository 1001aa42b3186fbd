"""highway-env's ``highway-v0`` with its ego driven by the planning service, beside
highway-env's own IDM + MOBIL and stable-baselines3's DQN trained on highway-env.

    .venv/bin/highwayllm serve --port 8000 &            # the service (any LLM backend)
    .venv/bin/python examples/highway_env_service.py --episodes 50 --sb3-minutes 6

Every policy drives the same seeds (``reset(seed=i)``, i = 0..episodes-1). The service
modes go through ``sim.highway_env_adapter`` (highway-env's vehicles -> ``Observation``,
answers -> ``DiscreteMetaAction``): ``rl-idm`` asks ``/decide``, ``rl-idm-llm-safety``
also ``/safety-check`` (the LLM judges each lane change). The SB3 DQN trains on
highway-v0's own observation and reward for ``--sb3-minutes`` of wall time (the shipped
DQN's training took 5.9 min on this machine: its card), then drives greedily. Episodes
run in ``--workers`` processes (``sim.parallel``).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401 - registers highway-v0

from sim.experiment.modes import Mode, baseline_driver, service_driver
from sim.highway_env_adapter import HighwayEpisode, run_highway_episode
from sim.metrics import Rate, Stat
from sim.parallel import Parallelism, run_tasks

ENV_ID = "highway-v0"


@dataclass(frozen=True)
class Worker:
    """Picklable: one policy on highway-v0 episodes (task = seed)."""

    policy: str  # a service mode, "idm-mobil" (highway-env's own) or "sb3" (the model at sb3_path)
    service_url: str = ""
    sb3_path: str = ""

    def __call__(self, index: int) -> Any:
        env = gym.make(ENV_ID)
        if self.policy == "sb3":
            from stable_baselines3 import DQN

            model = DQN.load(self.sb3_path)

            def run_sb3(seed: int) -> HighwayEpisode:
                return run_highway_episode(env, seed, None, lambda obs: int(model.predict(obs, deterministic=True)[0]))

            return run_sb3
        driver = None
        if self.policy != "idm-mobil":
            from client.http import HighwayClient

            mode = Mode(self.policy)
            driver = service_driver(mode, HighwayClient(self.service_url, timeout=30.0)) if mode.uses_service \
                else baseline_driver(mode)
        return lambda seed: run_highway_episode(env, seed, driver)


def train_sb3(minutes: float, path: Path, seed: int = 0) -> tuple[int, float]:
    """SB3 DQN on highway-v0 for ``minutes`` of wall time (the hyper-parameters of highway-env's
    own DQN example); returns (steps, seconds)."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.stop_at = time.monotonic() + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self.stop_at

    env = gym.make(ENV_ID)
    model = DQN("MlpPolicy", env, policy_kwargs={"net_arch": [256, 256]}, learning_rate=5e-4, buffer_size=15_000,
                learning_starts=200, batch_size=32, gamma=0.8, train_freq=1, gradient_steps=1,
                target_update_interval=50, exploration_fraction=0.7, seed=seed, verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=10**9, callback=Budget(minutes * 60.0))
    model.save(path)
    return model.num_timesteps, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50, help="episodes per policy (default %(default)s)")
    ap.add_argument("--service-url", default="http://127.0.0.1:8000", help="the planning service")
    ap.add_argument("--modes", default="rl-idm,rl-idm-llm-safety",
                    help="service modes to drive with, comma-separated (default %(default)s)")
    ap.add_argument("--sb3-minutes", type=float, default=6.0, help="SB3 DQN training wall time; 0 skips it")
    ap.add_argument("--workers", type=int, default=2, help="episode worker processes (default %(default)s)")
    ap.add_argument("--out", type=Path, default=Path("out/highway_env"), help="folder for the SB3 model")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.workers < 1:
        ap.error("--episodes and --workers must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    policies: dict[str, Worker] = {m: Worker(m, args.service_url) for m in args.modes.split(",") if m}
    policies["highway-env IDM+MOBIL"] = Worker("idm-mobil")
    sb3_note = ""
    if args.sb3_minutes > 0:
        steps, secs = train_sb3(args.sb3_minutes, args.out / "sb3_dqn.zip")
        policies[f"SB3 DQN ({steps} steps, {secs / 60:.1f} min)"] = Worker("sb3", sb3_path=str(args.out / "sb3_dqn"))
        sb3_note = f"SB3 DQN trained {steps} steps in {secs:.0f} s"
    seeds = list(range(args.episodes))
    print(f"{ENV_ID}, seeds 0..{args.episodes - 1}, {args.workers} workers. {sb3_note}")
    print("| policy | episodes | crashed episodes [95% CI] | crashes / 100 km [95% CI] | mean speed [km/h] | "
          "lane changes / episode | km | decision time [ms] |")
    print("|---|---|---|---|---|---|---|---|")
    for name, worker in policies.items():
        eps = run_tasks(worker, seeds, Parallelism(workers=args.workers))
        crashed = sum(e.crashed for e in eps)
        km = sum(e.distance_m for e in eps) / 1000.0
        share_lo, share_hi = _wilson(crashed, len(eps))
        rate = Rate(crashed, km / 100.0, "100 km")
        speed, lc = Stat.of([e.mean_speed_kmh for e in eps]), Stat.of([float(e.lane_changes) for e in eps])
        print(f"| {name} | {len(eps)} | {crashed / len(eps):.0%} [{share_lo:.0%}, {share_hi:.0%}] | {rate} | "
              f"{speed.mean:.1f} ± {speed.std:.1f} | {lc.mean:.2f} | {km:.1f} | "
              f"{Stat.of([e.decision_ms for e in eps]).median:.2f} |")
    return 0


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson's 95 % interval of a proportion k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


if __name__ == "__main__":
    raise SystemExit(main())
