"""``highwayllm data ...``: inspect recordings and generate new ones with SUMO."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.data.families import FAMILIES

DEFAULT_SAMPLE_DIR = Path(__file__).resolve().parent / "sample"
"""The generated sample shipped with the package (see its README)."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("data", help="highD-format recordings: inspect, generate")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    info = dsub.add_parser("info", help="validate recordings and print a summary of each")
    info.add_argument("folder", type=Path, nargs="?", default=DEFAULT_SAMPLE_DIR,
                      help="folder with NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv")
    info.set_defaults(handler=_info)

    gen = dsub.add_parser(
        "generate", help="generate highD-format recordings with Eclipse SUMO (needs highwayllm[sumo])",
        description="Simulate a straight motorway in both directions with SUMO (cars and trucks, "
                    "sublane lane changes, 25 Hz) and write highD-format recordings.")
    gen.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    gen.add_argument("--recordings", type=int, default=1, help="number of recordings (default 1)")
    gen.add_argument("--first-id", type=int, default=1, help="id of the first recording (default 1)")
    gen.add_argument("--seed", type=int, default=0,
                     help="seed of recording FIRST_ID; recording k uses SEED + (k - FIRST_ID) (default 0)")
    gen.add_argument("--family", choices=sorted(FAMILIES), default="free",
                     help="traffic family (sim.data.families): "
                          + "; ".join(f"{n}: {f.description}" for n, f in FAMILIES.items()).replace("%", "%%")
                          + " (default free); the options below override it")
    gen.add_argument("--lanes", type=int, default=None, help="lanes per direction (default 3)")
    gen.add_argument("--length-m", type=float, default=None, help="recorded section [m] (default 1000)")
    gen.add_argument("--duration-s", type=float, default=None, help="recorded time [s] (default 180)")
    gen.add_argument("--density-veh-per-km-lane", type=float, default=None,
                     help="target density [veh/km/lane]; sets the inflow (default 12)")
    gen.add_argument("--truck-share", type=float, default=None, help="fraction of trucks (default 0.15)")
    gen.add_argument("--no-compress", action="store_true", help="write .csv instead of .csv.gz")
    gen.set_defaults(handler=_generate)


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


def _generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sim.data.generate import GenerationReport, generate_recordings
    from sim.data.highd import read_recording
    from sim.data.sumo import ScenarioConfig, sumo_available

    given = {"n_lanes": args.lanes, "length_m": args.length_m, "duration_s": args.duration_s,
             "density_veh_per_km_lane": args.density_veh_per_km_lane, "truck_share": args.truck_share}
    cfg = ScenarioConfig(**{**FAMILIES[args.family].settings, **{k: v for k, v in given.items() if v is not None}})
    if args.recordings < 1:
        raise ValueError(f"--recordings must be >= 1, got {args.recordings}")
    if not sumo_available():
        raise ValueError("Eclipse SUMO is not installed: pip install 'highwayllm[sumo]' (eclipse-sumo)")
    with tqdm(total=args.recordings, unit="rec", desc="generating") as bar:

        def done(rep: GenerationReport) -> None:
            rec = read_recording(rep.files)  # validate what was written
            bar.set_postfix(vehicles=len(rec.vehicles), lane_changes=rep.n_lane_changes,
                            s_per_rec_min=f"{rep.total_s / (cfg.duration_s / 60):.1f}")
            bar.update()
            tqdm.write(f"recording {rep.files.recording_id:02d} (seed {rep.seed}): {rep.n_vehicles} vehicles, "
                       f"{rep.n_lane_changes} lane changes, SUMO {rep.sumo_s:.1f} s, total {rep.total_s:.1f} s "
                       f"-> {rep.files.tracks}")

        generate_recordings(cfg, args.recordings, args.seed, args.out, first_id=args.first_id,
                            compress=not args.no_compress, progress=done)
    return 0
