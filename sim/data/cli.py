"""``highwayllm data ...``: inspect recordings (``generate`` lands with the SUMO generator)."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_SAMPLE_DIR = Path(__file__).resolve().parent / "sample"
"""The generated sample shipped with the package (see its README)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="highD-format recordings: inspect, generate")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    info = dsub.add_parser("info", help="validate recordings and print a summary of each")
    info.add_argument("folder", type=Path, nargs="?", default=DEFAULT_SAMPLE_DIR,
                      help="folder with NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv")
    info.set_defaults(handler=_info)


def _info(args: argparse.Namespace) -> int:
    from sim.data.highd import find_recordings, read_recording

    for files in find_recordings(args.folder):
        rec = read_recording(files)
        v = rec.vehicles
        lanes = {d: cw.n_lanes for d, cw in rec.carriageways.items()}
        print(f"recording {rec.recording_id:02d}: {len(v)} vehicles ({(v['class'] == 'Truck').sum()} trucks), "
              f"{rec.tracks['frame'].nunique()} frames at {rec.frame_rate_hz:g} Hz, lanes per direction {lanes}, "
              f"{int(v['numLaneChanges'].sum())} lane changes, mean speed "
              f"{rec.tracks['vx_mps'].mean() * 3.6:.1f} km/h")
    return 0
