"""Which vehicles of a recording can be the ego, and seeded draws of episodes among them."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from sim.data.highd import Recording
from sim.episode import EpisodeConfig, start_rows

log = logging.getLogger(__name__)


def candidate_egos(recording: Recording, config: EpisodeConfig = EpisodeConfig()) -> np.ndarray:
    """Ids of vehicles usable as ego: at their episode's start (``start_rows``: their first frame,
    or the first with ``min_road_behind_m`` of road behind) on a lane, moving, with
    ``min_road_ahead_m`` of road ahead of their front and at least one decision
    period of recording left after it."""
    t = recording.tracks
    ids = t["id"].to_numpy()
    first = start_rows(t, config.min_road_behind_m)  # rows sorted by (id, frame)
    fid = ids[first]
    direction = t["direction"].to_numpy()[first]
    x_front = t["x_m"].to_numpy()[first] + t["length_m"].to_numpy()[first] / 2.0
    extent = np.array([recording.carriageways[int(d)].x_extent_m for d in direction], dtype=float)
    last_frame = int(t["frame"].max())
    frames_left = last_frame - t["frame"].to_numpy()[first]
    ok = (t["lane"].to_numpy()[first] >= 0) & (t["vx_mps"].to_numpy()[first] > 0.0) & \
         (extent - x_front >= config.min_road_ahead_m) & \
         (frames_left >= config.decision_period_s * recording.frame_rate_hz)
    return np.sort(fid[ok]).astype(np.int64)


def sample_episodes(recordings: Sequence[Recording], n: int, seed: int,
                    config: EpisodeConfig = EpisodeConfig()) -> list[tuple[int, int]]:
    """``n`` seeded ``(recording_id, ego_id)`` pairs drawn from every recording's candidates,
    without replacement (with replacement only when ``n`` exceeds the candidates)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    pool = [(int(r.recording_id), int(e)) for r in recordings for e in candidate_egos(r, config)]
    if not pool:
        raise ValueError(f"no ego candidates in recordings {[r.recording_id for r in recordings]} "
                         f"(need {config.min_road_ahead_m:g} m of road ahead and {config.min_road_behind_m:g} m "
                         "behind; lower min_road_ahead_m or min_road_behind_m)")
    rng = np.random.default_rng(seed)
    replace = n > len(pool)
    if replace:
        log.warning("sampling %d episodes from %d candidates: with replacement", n, len(pool))
    return [pool[i] for i in rng.choice(len(pool), size=n, replace=replace)]
