"""``highwayllm kb build`` and ``highwayllm kb query``: build and inspect the knowledge base."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from sim.cli_args import add_recording_options, read_recordings, resolve_recordings

log = logging.getLogger(__name__)

# Same as service.retrieval.index.INDEX_KINDS, spelled out so `--help` does not import faiss.
_INDEX_KINDS = ("auto", "flat", "ivf", "hnsw")


def _weight(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--weight must look like FEATURE=NUMBER, got {text!r}") from None


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("kb", help="retrieval knowledge base: build, query")
    ksub = p.add_subparsers(dest="kb_command", metavar="ACTION", required=True)

    b = ksub.add_parser("build", help="cut windows from recordings, index them, save the artefacts")
    add_recording_options(b, "train")
    b.add_argument("--out", type=Path, default=Path("artifacts/kb"), help="artefact folder")
    b.add_argument("--stride", type=int, default=10, help="one window per vehicle every N frames")
    b.add_argument("--plan-step-s", type=float, default=1.0, help="spacing of the future positions [s]")
    b.add_argument("--horizon-steps", type=int, default=3, help="number of future positions")
    b.add_argument("--index", choices=_INDEX_KINDS, default="auto",
                   help="FAISS index: exact flat, IVF, HNSW, or auto (flat up to 50k windows, IVF above)")
    b.add_argument("--embedding", choices=("numeric", "text"), default="numeric",
                   help="numeric features, or all-MiniLM-L6-v2 embeddings of a text description")
    b.add_argument("--weight", action="append", type=_weight, default=[], metavar="FEATURE=W",
                   help="multiply a normalised feature by W (repeatable), e.g. --weight vy_mps=2")
    b.set_defaults(handler=_build)

    q = ksub.add_parser("query", help="print the nearest windows of a recorded state")
    q.add_argument("--kb", type=Path, default=Path("artifacts/kb"), help="artefact folder")
    q.add_argument("--recordings", type=Path, default=None, metavar="DIR",
                   help="folder of recordings (default: the shipped sample)")
    q.add_argument("--id", type=int, default=None, help="recording id (default: a held-out one)")
    q.add_argument("--vehicle", type=int, default=None, help="vehicle id (with --frame)")
    q.add_argument("--frame", type=int, default=None, help="frame (with --vehicle)")
    q.add_argument("--maneuver", choices=("LLC", "RLC", "LK"), default=None,
                   help="only windows where the driver took this maneuver")
    q.add_argument("-k", type=int, default=3, help="number of neighbours")
    q.add_argument("--seed", type=int, default=0, help="seed of the random held-out window")
    q.set_defaults(handler=_query)


def _quiet_faiss() -> None:
    # faiss logs every SIMD variant it tries at INFO; the CLI logs at INFO by default.
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)


def _build(args: argparse.Namespace) -> int:
    _quiet_faiss()
    from service.retrieval.index import IndexConfig
    from service.retrieval.kb import KBConfig
    from service.retrieval.windows import WindowConfig
    from sim.data.sample import HELDOUT_IDS, TRAIN_IDS
    from training.kb import build_knowledge_base

    _, ids = resolve_recordings(args.recordings, args.ids, "train")
    if args.recordings is None and set(ids or ()) & set(HELDOUT_IDS):
        raise ValueError(f"--ids: recordings {sorted(set(ids or ()) & set(HELDOUT_IDS))} of the sample are held "
                         f"out for evaluation; build from {list(TRAIN_IDS)}")
    config = KBConfig(window=WindowConfig(plan_step_s=args.plan_step_s, horizon_steps=args.horizon_steps,
                                          stride_frames=args.stride),
                      index=IndexConfig(kind=args.index), embedding=args.embedding,
                      feature_weights=tuple(args.weight))
    recordings = read_recordings(args, "train")
    kb = build_knowledge_base(recordings, config, progress=True)
    kb.save(args.out)
    counts = kb.manifest.get("counts", {})
    print(f"knowledge base {kb.version}: {len(kb)} windows ({', '.join(f'{k} {v}' for k, v in counts.items())}) "
          f"from recordings {[r.recording_id for r in recordings]}, dim {kb.dim}, "
          f"indexes {kb.indexes.kinds()}, saved to {args.out}")
    return 0


def _query(args: argparse.Namespace) -> int:
    _quiet_faiss()
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from client.models import ACTION_ORDER, Action
    from service.retrieval.kb import KnowledgeBase
    from sim.data.highd import read_recording
    from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
    from training.windows import build_windows, observation_at, row_of

    if (args.vehicle is None) != (args.frame is None):
        raise ValueError("give --vehicle and --frame together (or neither, for a random held-out window)")
    if args.k < 1:
        raise ValueError(f"-k must be >= 1, got {args.k}")
    kb = KnowledgeBase.load(args.kb)
    folder = args.recordings or SAMPLE_DIR
    rid = args.id if args.id is not None else HELDOUT_IDS[0]
    rec = read_recording(folder, rid)
    truth = None
    if args.vehicle is None:
        w = build_windows(rec, kb.config.window)
        if len(w) == 0:
            raise ValueError(f"recording {rid} has no window with {kb.config.window.horizon_steps} plan steps "
                           f"of future")
        i = int(np.random.default_rng(args.seed).integers(len(w)))
        vehicle, frame = int(w.vehicle_id[i]), int(w.frame[i])
        truth = (ACTION_ORDER[int(w.maneuver[i])], w.future_dx_m[i], w.future_dy_m[i])
    else:
        vehicle, frame = args.vehicle, args.frame
        row_of(rec, vehicle, frame)
    obs = observation_at(rec, vehicle, frame)
    maneuver = Action(args.maneuver) if args.maneuver else None
    neighbours = kb.search(kb.features(obs), k=args.k, maneuver=maneuver)

    con = Console()
    e = obs.ego
    con.print(f"knowledge base {kb.version} ({len(kb)} windows, {kb.config.embedding}); query "
              f"{rid}/{vehicle}/{frame}: lane {obs.lanes.ego_lane}, vx {e.vx_mps:.1f} m/s, vy {e.vy_mps:.2f} m/s"
              + (f"; maneuver filter {maneuver.value}" if maneuver else ""))
    if truth is not None:
        con.print(f"what the driver did: {truth[0].value}, dx {np.round(truth[1], 1).tolist()} m, "
                  f"dy {np.round(truth[2], 2).tolist()} m")
    steps = ", ".join(f"{(k + 1) * kb.plan_step_s:g}" for k in range(kb.config.window.horizon_steps))
    table = Table(title=f"nearest windows (futures at t = {steps} s)")
    for name in ("#", "distance", "maneuver", "future dx [m]", "future dy [m]", "source rec/veh/frame"):
        table.add_column(name)
    for i, n in enumerate(neighbours, 1):
        table.add_row(str(i), f"{n.distance:.3f}", n.maneuver.value,
                      " ".join(f"{v:.1f}" for v in n.future_dx_m), " ".join(f"{v:.2f}" for v in n.future_dy_m),
                      n.source)
    con.print(table)
    if not neighbours:
        con.print("no windows of that maneuver in the knowledge base")
    return 0
