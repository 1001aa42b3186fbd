"""Generate highD-format recordings with SUMO: write the scenario, run SUMO, convert, write."""

from __future__ import annotations

import logging
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sim.data.fcd import build_recording, fcd_to_raw_tracks
from sim.data.highd import RecordingFiles, write_recording
from sim.data.sumo import ScenarioConfig, run_sumo, write_scenario

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GenerationReport:
    """What one generated recording took and holds."""

    files: RecordingFiles
    seed: int
    n_vehicles: int
    n_lane_changes: int
    sumo_s: float  # wall time of SUMO itself
    total_s: float  # wall time including conversion and writing


def generate_recording(cfg: ScenarioConfig, recording_id: int, seed: int, out: Path | str,
                       compress: bool = True, workdir: Path | None = None) -> GenerationReport:
    """Generate one recording with SUMO and write it to ``out`` in highD format."""
    if recording_id < 1:
        raise ValueError(f"recording ids start at 1, got {recording_id}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="highwayllm-sumo-", dir=workdir) as tmp:
        scenario = write_scenario(cfg, seed, Path(tmp))
        t0 = time.perf_counter()
        fcd = run_sumo(cfg, scenario, seed, Path(tmp) / "fcd.csv")
        sumo_s = time.perf_counter() - t0
        raw, cls = fcd_to_raw_tracks(fcd, cfg, scenario)
    rmeta, meta, tracks = build_recording(raw, cls, cfg, recording_id)
    files = write_recording(out, rmeta, meta, tracks, compress=compress)
    total = time.perf_counter() - start
    log.info("recording %02d (seed %d): %d vehicles, %d lane changes, SUMO %.1f s, total %.1f s",
             recording_id, seed, len(meta), int(meta["numLaneChanges"].sum()), sumo_s, total)
    return GenerationReport(files, seed, len(meta), int(meta["numLaneChanges"].sum()), sumo_s, total)


def generate_recordings(cfg: ScenarioConfig, n_recordings: int, seed: int, out: Path | str,
                        first_id: int = 1, compress: bool = True,
                        progress: Callable[[GenerationReport], None] | None = None) -> list[GenerationReport]:
    """Generate ``n_recordings`` recordings ``first_id, first_id+1, ...``.

    Recording ``k`` uses the seed ``seed + (k - first_id)``.  ``progress`` is called
    after each recording (the CLI hooks tqdm and a read-back check here).
    """
    if n_recordings < 1:
        raise ValueError(f"--recordings must be >= 1, got {n_recordings}")
    if first_id < 1:
        raise ValueError(f"--first-id must be >= 1, got {first_id}")
    reports = []
    for k in range(n_recordings):
        rep = generate_recording(cfg, first_id + k, seed + k, out, compress=compress)
        reports.append(rep)
        if progress is not None:
            progress(rep)
    return reports
