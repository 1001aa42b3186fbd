"""Train stable-baselines3's DQN on the replay simulator, then compare it with the shipped DQN
and IDM + MOBIL on the same held-out episodes.

    .venv/bin/python examples/sb3_dqn.py                    # 5,000 steps, 50 evaluation episodes
    .venv/bin/python examples/sb3_dqn.py --steps 20000 --out runs/sb3_dqn.zip

The environment is ``training.gym_env`` (``HighwayLLM/Replay-v0``) on the sample's training
recordings; the evaluation drives the held-out recordings with ``training.evaluate``
(episodes seeded, the same list for every policy). A few thousand steps is a smoke run,
not a trained policy: the shipped DQN was trained for far longer (its card,
``service/policy/checkpoints/README.md``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym

from client.models import ACTION_ORDER, Action, Observation
from service.policy import load_policy
from service.policy.encoding import encode
from sim.data.highd import read_folder
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
from sim.episode import EpisodeConfig
from sim.sampling import sample_episodes
from training.evaluate import EvaluationReport, print_table, run_policy
from training.gym_env import ENV_ID


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="environment steps of training (default %(default)s)")
    ap.add_argument("--eval-episodes", type=int, default=50, help="held-out episodes per policy (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of training and of the episode list")
    ap.add_argument("--out", type=Path, default=None, help="save the SB3 model here (.zip)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.eval_episodes < 1:
        ap.error("--steps and --eval-episodes must be at least 1")

    from stable_baselines3 import DQN

    env = gym.make(ENV_ID)
    model = DQN("MlpPolicy", env, learning_starts=min(1000, args.steps // 2), buffer_size=50_000,
                exploration_fraction=0.3, target_update_interval=500, seed=args.seed, verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps, progress_bar=False)
    train_s = time.perf_counter() - t0
    if args.out is not None:
        model.save(args.out)
    print(f"trained SB3 DQN for {args.steps} steps in {train_s:.0f} s ({args.steps / train_s:.0f} steps/s)")

    def sb3(obs: Observation) -> Action:
        a, _ = model.predict(encode(obs), deterministic=True)
        return ACTION_ORDER[int(a)]

    shipped = load_policy()
    recordings = {r.recording_id: r for r in read_folder(SAMPLE_DIR, list(HELDOUT_IDS))}
    config = EpisodeConfig(record_trace=False)
    pairs = tuple(sample_episodes(list(recordings.values()), args.eval_episodes, args.seed, config))
    from sim.policies import MobilPolicy

    report = EvaluationReport(pairs=pairs, seed=args.seed, recordings=tuple(sorted(recordings)),
                              model_version=f"SB3 DQN {args.steps} steps vs {shipped.version}", episode_config=config)
    for name, act in {f"SB3 DQN ({args.steps} steps)": sb3,
                      "shipped DQN": lambda obs: shipped.decide(obs).action,
                      "IDM + MOBIL": MobilPolicy()}.items():
        report.policies[name] = run_policy(name, act, recordings, pairs, config, progress=False)
    print_table(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
