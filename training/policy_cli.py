"""``highwayllm train dqn`` and ``highwayllm train evaluate``: offline tools of the DQN policy."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from sim.cli_args import (
    add_episode_options,
    add_parallel_options,
    add_recording_options,
    check_candidates,
    parallelism,
    positive_int,
    read_recordings,
    resolve_recordings,
)
from training.dataclass_cli import add_dataclass_arguments, dataclass_from_args

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from training.config import DQNConfig, RewardConfig

    p = sub.add_parser("train", help="DQN decision policy: train, evaluate")
    tsub = p.add_subparsers(dest="train_command", metavar="ACTION", required=True)

    dqn = tsub.add_parser("dqn", help="train the DQN on the training recordings")
    dqn.add_argument("--out", type=Path, default=Path("runs/dqn"),
                     help="folder for dqn.pt, training_curve.png and history.json (default: runs/dqn)")
    dqn.add_argument("--init-checkpoint", type=Path, default=None,
                     help="start from this checkpoint's weights (a warm start; its hidden widths must be --hidden's); "
                          "its own figures are the first evaluation")
    add_recording_options(dqn, "train")
    add_episode_options(dqn, decision_period=False)
    add_dataclass_arguments(dqn.add_argument_group("DQN hyper-parameters"), DQNConfig)
    add_dataclass_arguments(dqn.add_argument_group("reward"), RewardConfig)
    dqn.set_defaults(handler=_train)

    ev = tsub.add_parser("evaluate", help="DQN vs IDM keep-lane vs IDM + MOBIL on held-out recordings")
    ev.add_argument("--episodes", type=positive_int, default=100, help="episodes per policy (default: 100)")
    ev.add_argument("--checkpoint", type=Path, default=None,
                    help="DQN checkpoint (default: the shipped one)")
    ev.add_argument("--seed", type=int, default=1234, help="seed of the episode list (default: 1234)")
    add_recording_options(ev, "heldout")
    add_episode_options(ev, decision_period=False)
    ev.add_argument("--json", type=Path, default=None, help="also write the aggregated figures here")
    ev.add_argument("--no-baselines", action="store_true",
                    help="drive the DQN only, not DQN + gap rule, IDM and IDM + MOBIL (a quick look at a candidate)")
    add_parallel_options(ev, resume=False)
    ev.set_defaults(handler=_evaluate)


def _episode_config(args: argparse.Namespace):  # -> EpisodeConfig
    from sim.cli_args import episode_config
    from sim.episode import EpisodeConfig

    # No per-tick trace: nothing here plots or renders it.
    return episode_config(args, EpisodeConfig(record_trace=False))


def _train(args: argparse.Namespace) -> int:
    import json
    import time

    from training.config import DQNConfig, RewardConfig
    from training.dqn import train_dqn
    from training.env import HighwayEnv

    cfg = dataclass_from_args(DQNConfig, args)
    reward = dataclass_from_args(RewardConfig, args)
    from sim.data.sample import HELDOUT_IDS

    folder, ids = resolve_recordings(args.recordings, args.ids, "train")
    if args.recordings is None and set(ids or ()) & set(HELDOUT_IDS):
        raise ValueError(f"--ids {sorted(set(ids or ()) & set(HELDOUT_IDS))} are held-out recordings of the "
                         "sample; held-out recordings are never trained on")
    ep_cfg = _episode_config(args)
    init = None
    if args.init_checkpoint is not None:
        from service.policy.checkpoint import file_digest, load_checkpoint

        if not args.init_checkpoint.is_file():
            raise ValueError(f"--init-checkpoint: no file {args.init_checkpoint}")
        init_cfg, init = load_checkpoint(args.init_checkpoint)
        if tuple(init_cfg.hidden) != tuple(cfg.hidden):
            widths = " ".join(map(str, init_cfg.hidden))
            raise ValueError(f"--init-checkpoint {args.init_checkpoint} has hidden widths {tuple(init_cfg.hidden)}, "
                             f"--hidden asks for {tuple(cfg.hidden)}: pass --hidden {widths}")
    t0 = time.perf_counter()
    listed = read_recordings(args, "train")
    check_candidates(listed, ep_cfg)
    recordings = {r.recording_id: r for r in listed}
    from training.env import teacher_by_name

    # DQfD's demonstrator: the IDM + MOBIL baseline of `train evaluate` (training.env.teacher_by_name).
    demo = teacher_by_name(cfg.imitation_teacher) if cfg.imitation_weight > 0 else None
    env = HighwayEnv(recordings, seed=cfg.seed, episode_config=ep_cfg, reward=reward, teacher=demo,
                     shield=cfg.shield)
    log.info("training on recordings %s of %s: %d candidate egos", sorted(recordings), folder, len(env.pool))
    extra = {"reward": dataclasses_asdict(reward), "episode": _jsonable(ep_cfg),
             "train_recordings": sorted(recordings), "data": str(folder)}
    if args.init_checkpoint is not None:
        extra["init_checkpoint"] = {"path": str(args.init_checkpoint), "sha256_12": file_digest(args.init_checkpoint)}
    evaluator = None
    if cfg.eval_interval > 0:
        from training.evaluate import greedy_evaluator

        # Model selection on a fixed list of TRAINING episodes (held-out ones stay unseen).
        evaluator = greedy_evaluator(recordings, cfg.eval_episodes, cfg.seed + 1, ep_cfg, shield=cfg.shield)
    result = train_dqn(cfg, env, args.out, extra_config=extra, evaluator=evaluator, init=init)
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


def dataclasses_asdict(obj: object) -> dict[str, object]:
    """A dataclass instance as a JSON-able dict ({} for anything else)."""
    import dataclasses

    out = _jsonable(obj) if dataclasses.is_dataclass(obj) else {}
    return out if isinstance(out, dict) else {}  # a dataclass class (not an instance) is a str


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
    from sim.data.sample import TRAIN_IDS
    from training.evaluate import evaluate, print_table, write_json

    _, ids = resolve_recordings(args.recordings, args.ids, "heldout")
    if args.recordings is None and set(ids or ()) & set(TRAIN_IDS):
        log.warning("evaluating on training recordings %s: the figures are not held-out figures",
                    sorted(set(ids or ()) & set(TRAIN_IDS)))
    policy = load_policy(args.checkpoint or DEFAULT_CHECKPOINT)
    listed = read_recordings(args, "heldout")
    ep_cfg = _episode_config(args)
    check_candidates(listed, ep_cfg)
    recordings = {r.recording_id: r for r in listed}
    report = evaluate(policy, recordings, n_episodes=args.episodes, seed=args.seed, episode_config=ep_cfg,
                      include_baselines=not args.no_baselines, parallel=parallelism(args))
    print_table(report)
    if args.json is not None:
        write_json(report, args.json)
    return 0
