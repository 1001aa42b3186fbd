"""Finished episodes on disk as they arrive, so that a re-run of the same command resumes.

A journal is a folder named by a fingerprint of everything that decides the results (the
command, seed, episode list, episode settings, checkpoint ...): the same command with the
same settings finds its folder and skips the tasks already there; any change of settings
gets a fresh folder.  One file per finished task, written to a temporary name and renamed
(atomic on POSIX), so a process killed mid-write leaves no half file.

The files are pickles: the journal is a private cache of this user's own runs (like
``out/``), never input from elsewhere; do not load a journal you did not write.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

if TYPE_CHECKING:
    from sim.data.highd import Recording

log = logging.getLogger(__name__)
R = TypeVar("R")


def fingerprint(key: Mapping[str, Any]) -> str:
    """A short stable hash of ``key`` (JSON-serialisable; values that are not become ``str``)."""
    text = json.dumps(key, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def recordings_key(recordings: Sequence[Recording]) -> list[tuple[int, int, str]]:
    """(id, rows, content hash) per recording: the same id in another folder is another key."""
    import pandas as pd

    return [(int(r.recording_id), len(r.tracks),
             f"{int(pd.util.hash_pandas_object(r.tracks, index=False).sum()) & (2**64 - 1):016x}")
            for r in recordings]


class Journal(Generic[R]):
    """Results of finished tasks by index under ``root/<fingerprint(key)>``; ``fresh``: forget
    what a previous run with this key finished."""

    def __init__(self, root: Path, key: Mapping[str, Any], fresh: bool = False) -> None:
        self.dir = Path(root) / fingerprint(key)
        if fresh and self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "key.json").write_text(json.dumps(key, sort_keys=True, indent=1, default=str))

    def _path(self, index: int) -> Path:
        return self.dir / f"{index:06d}.pkl"

    def load(self) -> dict[int, R]:
        """The finished tasks' results; a file that does not unpickle is dropped (and logged)."""
        out: dict[int, R] = {}
        for p in sorted(self.dir.glob("*.pkl")):
            try:
                out[int(p.stem)] = pickle.loads(p.read_bytes())
            except Exception as exc:  # a truncated or stale file: redo that task
                log.warning("journal %s: dropping %s (%s)", self.dir, p.name, exc)
                p.unlink(missing_ok=True)
        return out

    def save(self, index: int, result: R) -> None:
        tmp = self._path(index).with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(tmp, self._path(index))
