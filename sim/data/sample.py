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


def sample_recordings(split: Split = "all", folder: Path | str | None = None) -> list[RecordingFiles]:
    """Files of the shipped sample's recordings of one split, sorted by id.

    ``folder`` overrides :data:`SAMPLE_DIR` (a copy, or recordings generated with the
    same ids).  Raises ``ValueError`` for an unknown split and ``FileNotFoundError``
    when a recording of the split is missing.
    """
    wanted = {"train": TRAIN_IDS, "heldout": HELDOUT_IDS, "all": TRAIN_IDS + HELDOUT_IDS}
    if split not in wanted:
        raise ValueError(f"split must be one of {sorted(wanted)}, got {split!r}")
    base = Path(folder) if folder is not None else SAMPLE_DIR
    found = {f.recording_id: f for f in find_recordings(base)}
    missing = [i for i in wanted[split] if i not in found]
    if missing:
        raise FileNotFoundError(f"sample recordings {missing} ({split}) not in {base}")
    return [found[i] for i in wanted[split]]
