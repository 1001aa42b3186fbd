"""``highwayllm train dqn`` and ``highwayllm train evaluate``: offline tools of the DQN policy."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from training.dataclass_cli import add_dataclass_arguments, dataclass_from_args

log = logging.getLogger(__name__)


def _sample_defaults() -> tuple[Path, tuple[int, ...], tuple[int, ...]]:
    from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR, TRAIN_IDS

    return Path(SAMPLE_DIR), tuple(TRAIN_IDS), tuple(HELDOUT_IDS)


def register(sub: argparse._SubParsersAction) -> None:
    from training.config import DQNConfig, RewardConfig

    p = sub.add_parser("train", help="DQN decision policy: train, evaluate")
    tsub = p.add_subparsers(dest="train_command", metavar="ACTION", required=True)

    dqn = tsub.add_parser("dqn", help="train the DQN on the training recordings")
    dqn.add_argument("--out", type=Path, default=Path("runs/dqn"),
                     help="folder for dqn.pt, training_curve.png and history.json (default: runs/dqn)")
    dqn.add_argument("--data", type=Path, default=None,
                     help="folder of highD-format recordings (default: the shipped sample)")
    dqn.add_argument("--train-ids", type=int, nargs="+", default=None, metavar="ID",
                     help="recording ids to train on (default: the sample's training ids)")
    dqn.add_argument("--max-time-s", type=float, default=None,
                     help="episode time limit [s] (default: the simulator's EpisodeConfig)")
    add_dataclass_arguments(dqn.add_argument_group("DQN hyper-parameters"), DQNConfig)
    add_dataclass_arguments(dqn.add_argument_group("reward"), RewardConfig)
    dqn.set_defaults(handler=_train)

    ev = tsub.add_parser("evaluate", help="DQN vs IDM keep-lane vs IDM + MOBIL on held-out recordings")
    ev.add_argument("--episodes", type=int, default=100, help="episodes per policy (default: 100)")
    ev.add_argument("--checkpoint", type=Path, default=None,
                    help="DQN checkpoint (default: the shipped one)")
    ev.add_argument("--seed", type=int, default=1234, help="seed of the episode list (default: 1234)")
    ev.add_argument("--data", type=Path, default=None,
                    help="folder of highD-format recordings (default: the shipped sample)")
    ev.add_argument("--ids", type=int, nargs="+", default=None, metavar="ID",
                    help="recording ids to evaluate on (default: the sample's held-out ids)")
    ev.add_argument("--max-time-s", type=float, default=None,
                    help="episode time limit [s] (default: the simulator's EpisodeConfig)")
    ev.add_argument("--json", type=Path, default=None, help="also write the aggregated figures here")
    ev.set_defaults(handler=_evaluate)


def _episode_config(max_time_s: float | None):  # -> EpisodeConfig
    import dataclasses

    from sim.episode import EpisodeConfig

    cfg = EpisodeConfig(record_trace=False)  # no per-tick trace: nothing here plots or renders it
    if max_time_s is not None:
        if max_time_s <= 0:
            raise ValueError(f"--max-time-s must be positive, got {max_time_s}")
        cfg = dataclasses.replace(cfg, max_time_s=max_time_s)
    return cfg


def _train(args: argparse.Namespace) -> int:
    import json
    import time

    from sim.data.highd import read_folder
    from training.config import DQNConfig, RewardConfig
    from training.dqn import train_dqn
    from training.env import HighwayEnv

    cfg = dataclass_from_args(DQNConfig, args)
    reward = dataclass_from_args(RewardConfig, args)
    sample_dir, train_ids, heldout_ids = _sample_defaults()
    folder = args.data or sample_dir
    ids = list(args.train_ids or train_ids)
    if args.data is None and set(ids) & set(heldout_ids):
        raise ValueError(f"--train-ids {sorted(set(ids) & set(heldout_ids))} are held-out recordings; "
                         "held-out recordings are never trained on")
    ep_cfg = _episode_config(args.max_time_s)
    t0 = time.perf_counter()
    recordings = {r.recording_id: r for r in read_folder(folder, ids)}
    env = HighwayEnv(recordings, seed=cfg.seed, episode_config=ep_cfg, reward=reward)
    log.info("training on recordings %s of %s: %d candidate egos", ids, folder, len(env.pool))
    extra = {"reward": dataclasses_asdict(reward), "episode": _jsonable(ep_cfg),
             "train_recordings": ids, "data": str(folder)}
    evaluator = None
    if cfg.eval_interval > 0:
        from training.evaluate import greedy_evaluator

        # Model selection on a fixed list of TRAINING episodes (held-out ones stay unseen).
        evaluator = greedy_evaluator(recordings, cfg.eval_episodes, cfg.seed + 1, ep_cfg)
    result = train_dqn(cfg, env, args.out, extra_config=extra, evaluator=evaluator)
    total_s = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "history.json").write_text(json.dumps(result.history, indent=0))
    last = result.history[-100:]
    n = max(len(last), 1)
    print(f"trained {cfg.total_steps} steps ({len(result.history)} episodes) in {result.wall_time_s:.0f} s "
          f"training, {total_s:.0f} s in all")
    print(f"last {len(last)} episodes: return {sum(h['return'] for h in last) / n:.2f}, mean speed "
          f"{sum(h['mean_speed_mps'] for h in last) / n * 3.6:.1f} km/h, collision rate "
          f"{sum(h['collision'] for h in last) / n:.3f}")
    if result.evaluations:
        best = next(e for e in result.evaluations if e["step"] == result.best_step)
        print(f"saved the network of step {result.best_step} (best of {len(result.evaluations)} greedy "
              f"evaluations on {cfg.eval_episodes} training episodes: {best['mean_speed_kmh']:.1f} km/h, "
              f"{best['at_fault_per_episode']:.3f} at-fault and {best['rear_ended_per_episode']:.3f} "
              f"rear-ended collisions per episode)")
    print(f"checkpoint: {result.checkpoint}\ntraining curve: {result.plot}")
    return 0


def dataclasses_asdict(obj: object) -> dict:
    import dataclasses

    return _jsonable(obj) if dataclasses.is_dataclass(obj) else {}


def _jsonable(obj: object) -> object:
    """A dataclass (nested) as plain JSON-able types, for checkpoint configs."""
    import dataclasses
    import enum

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, (int, float, str, bool)) or obj is None:
        return obj
    return str(obj)


def _evaluate(args: argparse.Namespace) -> int:
    from service.policy import DEFAULT_CHECKPOINT, load_policy
    from sim.data.highd import read_folder
    from training.evaluate import evaluate, print_table, write_json

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    sample_dir, train_ids, heldout_ids = _sample_defaults()
    folder = args.data or sample_dir
    ids = list(args.ids or heldout_ids)
    if args.data is None and set(ids) & set(train_ids):
        log.warning("evaluating on training recordings %s: the figures are not held-out figures",
                    sorted(set(ids) & set(train_ids)))
    policy = load_policy(args.checkpoint or DEFAULT_CHECKPOINT)
    recordings = {r.recording_id: r for r in read_folder(folder, ids)}
    report = evaluate(policy, recordings, n_episodes=args.episodes, seed=args.seed,
                      episode_config=_episode_config(args.max_time_s))
    print_table(report)
    if args.json is not None:
        write_json(report, args.json)
    return 0
