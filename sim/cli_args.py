"""Command-line options shared by every command that reads recordings or drives episodes.

One spelling everywhere (``tests/test_cli_conventions.py`` walks every sub-command):

* ``--recordings DIR``: a folder of highD-format recordings (default: the shipped sample);
* ``--ids 5,6``: comma-separated recording ids (default: the command's split of the
  sample, or every recording of another folder);
* ``--max-time-s S``, ``--decision-period-s S``: episode time limit and decision period [s];
* ``--min-road-ahead-m M``: road an ego candidate needs ahead of it at its start [m];
* ``--continue-after-collision``: episodes go on after a collision (for rates per distance);
* ``--reactive``: replayed vehicles switch to IDM once their replay is implausible (``sim.reactive``);
* ``--workers N``, ``--ray ADDRESS``, ``--no-resume``: where the episodes run (``sim.parallel``)
  and whether a re-run picks up the finished episodes of the same command (``sim.journal``).

``read_recordings`` turns bad input into one line that names the fix: a folder without
recordings, ids that are not in it, a recording with no ego candidate.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported by the handlers only: `highwayllm --help` reads no pandas
    from sim.data.highd import Recording
    from sim.data.sample import Split
    from sim.episode import EpisodeConfig
    from sim.parallel import Parallelism


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _finite(text: str, ok: Callable[[float], bool], what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(v) and ok(v)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _finite(text, lambda v: v > 0, "a positive number")


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return _finite(text, lambda v: v >= 0, "a number >= 0")


def recording_ids(text: str) -> list[int]:
    """argparse type: comma-separated recording ids, e.g. ``5,6``."""
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 5,6, got {text!r}") from None
    if not ids:
        raise argparse.ArgumentTypeError("expected at least one recording id, e.g. 5,6")
    return ids


_SPLIT_WORDS = {"train": "training", "heldout": "held-out", "all": "all"}


def add_recording_options(parser: argparse.ArgumentParser, split: Split) -> None:
    """``--recordings`` and ``--ids``; with the shipped sample, ``split`` picks the default ids."""
    parser.add_argument("--recordings", type=Path, default=None, metavar="DIR",
                        help="folder of highD-format recordings (default: the shipped sample)")
    parser.add_argument("--ids", type=recording_ids, default=None, metavar="5,6",
                        help=f"comma-separated recording ids (default: the sample's {_SPLIT_WORDS[split]} ids, "
                             "or every recording of another folder)")


def add_episode_options(parser: argparse.ArgumentParser, max_time_s: float | None = None,
                        decision_period: bool = True) -> None:
    """Episode options; ``max_time_s`` None = the simulator's default (``EpisodeConfig``)."""
    from sim.episode import EpisodeConfig

    default = EpisodeConfig()
    parser.add_argument("--max-time-s", type=positive_float, default=max_time_s,
                        help=f"episode time limit [s] (default: {max_time_s or default.max_time_s:g})")
    if decision_period:
        parser.add_argument("--decision-period-s", type=positive_float, default=None,
                            help=f"time between decisions [s] (default: {default.decision_period_s:g})")
    parser.add_argument("--min-road-ahead-m", type=non_negative_float, default=None,
                        help=f"road an ego candidate needs ahead at its start [m] "
                             f"(default: {default.min_road_ahead_m:g}; lower it for short recorded sections)")
    parser.add_argument("--min-road-behind-m", type=non_negative_float, default=None,
                        help=f"start each episode where the ego has this much recorded road behind it [m] "
                             f"(default: {default.min_road_behind_m:g}, its first frame at the section's entry, "
                             f"blind behind; {default.radar_range_m:g} = a full rear view from the start)")
    parser.add_argument("--continue-after-collision", action="store_true",
                        help="go on after a collision instead of ending the episode (rates per distance)")
    parser.add_argument("--reactive", action="store_true",
                        help="reactive traffic: a replayed vehicle that would drive into the ego (or into a "
                             "vehicle that already reacted) switches to IDM (sim.reactive)")


def add_service_options(parser: argparse.ArgumentParser, what: str = "base URL of a running planning service") -> None:
    """``--service-url`` and ``--api-key``, defaulting to ``$HIGHWAYLLM_SERVICE_URL`` / ``$HIGHWAYLLM_API_KEY``."""
    parser.add_argument("--service-url", default=os.environ.get("HIGHWAYLLM_SERVICE_URL", "http://127.0.0.1:8000"),
                        help=f"{what} (default %(default)s)")
    parser.add_argument("--api-key", default=os.environ.get("HIGHWAYLLM_API_KEY"),
                        help="X-API-Key for a service with auth on (default: $HIGHWAYLLM_API_KEY)")


def add_parallel_options(parser: argparse.ArgumentParser, resume: bool = True) -> None:
    """``--workers``, ``--ray`` and (with ``resume``) ``--no-resume``."""
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="episodes in parallel: N worker processes here, or N Ray actors with --ray "
                             "(default: one per CPU; 1 = in this process)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help="run the episodes on Ray: auto (the running cluster), local (start one here) "
                             "or HOST:PORT of a cluster's head (pip install -e '.[scale]')")
    if resume:
        parser.add_argument("--no-resume", action="store_true",
                            help="run every episode again instead of reusing those a previous run of the same "
                                 "command with the same settings finished")


def parallelism(args: argparse.Namespace) -> Parallelism:
    """The ``Parallelism`` of the parsed ``--workers`` / ``--ray``."""
    from sim.parallel import Parallelism, check_ray_address, default_workers

    if args.ray is not None:
        check_ray_address(args.ray)  # a dead address is one line now, not a minute of ray.init retries
        return Parallelism(workers=args.workers or 0, ray=args.ray)
    return Parallelism(workers=args.workers or default_workers())


def episode_config(args: argparse.Namespace, base: EpisodeConfig | None = None) -> EpisodeConfig:
    """``base`` (default ``EpisodeConfig()``) with the episode options that were given."""
    from sim.episode import EpisodeConfig

    cfg = base if base is not None else EpisodeConfig()
    changes: dict[str, Any] = {}  # EpisodeConfig fields: the parsed options
    if getattr(args, "max_time_s", None) is not None:
        changes["max_time_s"] = args.max_time_s
    if getattr(args, "decision_period_s", None) is not None:
        changes["decision_period_s"] = args.decision_period_s
    if getattr(args, "min_road_ahead_m", None) is not None:
        changes["min_road_ahead_m"] = args.min_road_ahead_m
    if getattr(args, "min_road_behind_m", None) is not None:
        changes["min_road_behind_m"] = args.min_road_behind_m
    if getattr(args, "continue_after_collision", False):
        changes["stop_on_collision"] = False
    if getattr(args, "reactive", False):
        changes["reactive"] = True
    return dataclasses.replace(cfg, **changes) if changes else cfg


def resolve_recordings(folder: Path | None, ids: list[int] | None, split: Split) -> tuple[Path, list[int] | None]:
    """The folder and ids to read: the sample's ``split`` by default; None ids = every recording."""
    from sim.data import sample

    if folder is None:
        folder = Path(sample.SAMPLE_DIR)
    if ids is None and folder.resolve() == Path(sample.SAMPLE_DIR).resolve():
        ids = list(sample.split_ids(split))
    return folder, ids


def read_recordings(args: argparse.Namespace, split: Split) -> list[Recording]:
    """The recordings ``--recordings`` / ``--ids`` name; ValueError naming the fix."""
    from sim.data.highd import find_recordings, read_folder

    folder, ids = resolve_recordings(args.recordings, args.ids, split)
    try:
        present = [f.recording_id for f in find_recordings(folder)]
    except FileNotFoundError as exc:  # no folder, or no recordings in it
        raise ValueError(f"--recordings: {exc}") from None
    if ids is not None:
        missing = sorted(set(ids) - set(present))
        if missing:
            raise ValueError(f"--ids: recordings {missing} not in {folder}, which has {present}")
    return read_folder(folder, ids)


def check_candidates(recordings: list[Recording], config: EpisodeConfig) -> None:
    """ValueError when no recording has an ego candidate under ``config``, naming the flag to lower."""
    from sim.sampling import candidate_egos

    if not any(len(candidate_egos(r, config)) for r in recordings):
        behind = f" and {config.min_road_behind_m:g} m behind" if config.min_road_behind_m else ""
        lower = "--min-road-ahead-m or --min-road-behind-m" if config.min_road_behind_m else "--min-road-ahead-m"
        raise ValueError(f"no ego candidates in recordings {[r.recording_id for r in recordings]} with "
                         f"{config.min_road_ahead_m:g} m of road ahead{behind}: the sections are too short; "
                         f"lower {lower}")
