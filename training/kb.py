"""Building the knowledge base from highD-format recordings (``highwayllm kb build``)."""

from __future__ import annotations

import logging
from collections.abc import Iterable

from service.retrieval.kb import KBConfig, KnowledgeBase, build_from_windows
from sim.data.highd import Recording
from training.windows import build_windows_many

log = logging.getLogger(__name__)


def build_knowledge_base(recordings: Iterable[Recording], config: KBConfig = KBConfig(),
                         progress: bool = True) -> KnowledgeBase:
    """Cut windows from ``recordings`` and build the knowledge base (not yet saved)."""
    recordings = list(recordings)
    windows = build_windows_many(recordings, config.window, progress=progress)
    sources = [{"recording_id": r.recording_id, "folder": str(r.source) if r.source else None}
               for r in recordings]
    log.info("%d windows from %d recordings: %s", len(windows), len(recordings),
             {a.value: n for a, n in windows.counts().items()})
    return build_from_windows(windows, config, progress=progress, manifest={"recordings": sources})
