"""The generated highD-format sample shipped with the package (see ``sample/README.md``).

Six SUMO-generated recordings: ids 1-4 are for building knowledge bases and training,
5-6 are held out for evaluation.  Reading them needs no SUMO.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from sim.data.highd import RecordingFiles, find_recordings

SAMPLE_DIR: Path = Path(__file__).resolve().parent / "sample"
#: Recordings for knowledge bases and training.
TRAIN_IDS: tuple[int, ...] = (1, 2, 3, 4)
#: Recordings held out for evaluation (never in a knowledge base or a training set).
HELDOUT_IDS: tuple[int, ...] = (5, 6)

Split = Literal["train", "heldout", "all"]


def split_ids(split: Split) -> tuple[int, ...]:
    """Recording ids of one split of the sample; ValueError for an unknown split."""
    wanted = {"train": TRAIN_IDS, "heldout": HELDOUT_IDS, "all": TRAIN_IDS + HELDOUT_IDS}
    if split not in wanted:
        raise ValueError(f"split must be one of {sorted(wanted)}, got {split!r}")
    return wanted[split]


def sample_recordings(split: Split = "all", folder: Path | str | None = None) -> list[RecordingFiles]:
    """Files of the shipped sample's recordings of one split, sorted by id.

    ``folder`` overrides :data:`SAMPLE_DIR` (a copy, or recordings generated with the
    same ids).  Raises ``ValueError`` for an unknown split and ``FileNotFoundError``
    when a recording of the split is missing.
    """
    ids = split_ids(split)
    base = Path(folder) if folder is not None else SAMPLE_DIR
    found = {f.recording_id: f for f in find_recordings(base)}
    missing = [i for i in ids if i not in found]
    if missing:
        raise FileNotFoundError(f"sample recordings {missing} ({split}) not in {base}")
    return [found[i] for i in ids]


def pooled_statistics(files: list[RecordingFiles]) -> dict[str, float]:
    """:func:`sim.data.derive.recording_statistics` over several recordings pooled together."""
    import pandas as pd

    from sim.data.derive import recording_statistics
    from sim.data.highd import read_recording

    if not files:
        raise ValueError("no recordings given")
    tracks, metas, rate, length, densities = [], [], None, None, []
    for f in files:
        rec = read_recording(f)
        # Density [veh/km/lane]: vehicles per frame over both directions' lane-km.
        lane_km = sum(cw.n_lanes for cw in rec.carriageways.values()) * rec.carriageways[2].x_extent_m / 1000.0
        densities.append(float(rec.tracks.groupby("frame").size().mean()) / lane_km)
        if rate is not None and rec.frame_rate_hz != rate:
            raise ValueError(f"recording {rec.recording_id} has frame rate {rec.frame_rate_hz}, others {rate}")
        rate = rec.frame_rate_hz
        length = rec.carriageways[2].x_extent_m
        # Vehicle ids repeat across recordings: make them unique before pooling.
        offset = rec.recording_id * 1_000_000
        t = rec.tracks[["id", "frame", "thw", "laneId", "yVelocity"]].copy()
        t["id"] += offset
        m = rec.vehicles.reset_index(drop=True)[["id", "class", "meanXVelocity", "traveledDistance"]].copy()
        m["id"] += offset
        tracks.append(t)
        metas.append(m)
    assert rate is not None and length is not None  # files is not empty
    stats = recording_statistics(pd.concat(tracks, ignore_index=True), pd.concat(metas, ignore_index=True),
                                 float(rate), float(length))
    stats["recordings"] = float(len(files))
    stats["density_veh_per_km_lane"] = sum(densities) / len(densities)  # mean over the recordings
    return stats


if __name__ == "__main__":  # python -m sim.data.sample [FOLDER]: pooled statistics as JSON
    import json
    import sys

    from sim.data.highd import find_recordings

    target = Path(sys.argv[1]) if len(sys.argv) > 1 else SAMPLE_DIR
    print(json.dumps({k: round(v, 3) for k, v in pooled_statistics(find_recordings(target)).items()}, indent=1))
