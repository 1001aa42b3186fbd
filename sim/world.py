"""Vectorised replay of recorded traffic around the ego.

The replayed vehicles follow their tracks exactly: they do not react to the ego.
All rows of one carriageway are sorted by frame once per recording
(:class:`TrafficIndex`), so the vehicles of frame ``f`` are one contiguous slice of
each column: looking them up per tick costs a few array views, whatever the number
of vehicles, and no Python loop runs over vehicles.

An episode's :class:`Replay` cuts the frames it needs out of the index and removes
the ego's own recorded vehicle.  The simulation normally runs at the recording's
rate, where tick ``k`` is exactly frame ``first_frame + k``; at another rate the
positions are interpolated linearly between the two recorded frames around the tick
(vehicles present in only one of them are shown at their recorded position).
"""

from __future__ import annotations

import logging
import math
import weakref
from typing import NamedTuple

import numpy as np

from sim.data.highd import Recording

log = logging.getLogger(__name__)

_COLUMNS = ("x_m", "y_m", "vx_mps", "vy_mps", "length_m", "width_m", "ax_mps2")


class Traffic(NamedTuple):
    """The replayed vehicles at one instant (road frame; equal-length arrays; read-only views)."""

    ids: np.ndarray  # int64 vehicle ids
    x_m: np.ndarray  # box centre [m]
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    lane: np.ndarray  # lane index by the box centre (0 = leftmost), -1 off the road
    ax_mps2: np.ndarray  # longitudinal acceleration [m/s2]; NaN where the source does not measure it

    def __len__(self) -> int:  # number of vehicles, not of fields
        return int(self.ids.shape[0])


class TrafficIndex:
    """All rows of one carriageway of a recording, sorted by frame (built once per recording)."""

    def __init__(self, recording: Recording, direction: int) -> None:
        if direction not in recording.carriageways:
            raise ValueError(f"direction must be one of {sorted(recording.carriageways)}, got {direction!r}")
        t = recording.tracks
        sel = t["direction"].to_numpy() == direction
        frames = t["frame"].to_numpy()[sel]
        order = np.argsort(frames, kind="stable")  # rows stay sorted by id within a frame
        self.direction = direction
        self.frames = frames[order]
        self.ids = t["id"].to_numpy()[sel][order].astype(np.int64)
        self.lane = t["lane"].to_numpy()[sel][order].astype(np.int64)
        self.columns = {c: np.ascontiguousarray(t[c].to_numpy(dtype=np.float64)[sel][order]) for c in _COLUMNS}
        self.first_frame = int(t["frame"].min())
        self.last_frame = int(t["frame"].max())

    def rows(self, first_frame: int, last_frame: int) -> slice:
        """The rows of frames first_frame..last_frame (inclusive)."""
        lo, hi = np.searchsorted(self.frames, [first_frame, last_frame + 1])
        return slice(int(lo), int(hi))


_INDEX_CACHE: dict[tuple[int, int], TrafficIndex] = {}


def traffic_index(recording: Recording, direction: int) -> TrafficIndex:
    """The (cached) :class:`TrafficIndex` of one carriageway; the cache entry dies with the recording."""
    key = (id(recording), direction)
    index = _INDEX_CACHE.get(key)
    if index is None:
        index = TrafficIndex(recording, direction)
        _INDEX_CACHE[key] = index
        weakref.finalize(recording, _INDEX_CACHE.pop, key, None)
    return index


class Replay:
    """The recorded traffic of one episode: frames ``first_frame..last_frame`` without ``exclude_id``."""

    def __init__(self, recording: Recording, direction: int, first_frame: int, last_frame: int,
                 exclude_id: int | None = None, sim_rate_hz: float | None = None) -> None:
        if last_frame < first_frame:
            raise ValueError(f"last_frame {last_frame} is before first_frame {first_frame}")
        index = traffic_index(recording, direction)
        rows = index.rows(first_frame, last_frame)
        keep = slice(None) if exclude_id is None else index.ids[rows] != exclude_id
        frames = index.frames[rows][keep]
        self._ids = index.ids[rows][keep]
        self._lane = index.lane[rows][keep]
        self._cols = [index.columns[c][rows][keep] for c in _COLUMNS]
        n_frames = last_frame - first_frame + 1
        # offsets[k]..offsets[k+1] are the rows of frame first_frame + k
        self._offsets = np.searchsorted(frames, np.arange(first_frame, last_frame + 2)).tolist()
        self.first_frame = first_frame
        self.last_frame = last_frame
        self.frame_rate_hz = recording.frame_rate_hz
        self.sim_rate_hz = float(sim_rate_hz or recording.frame_rate_hz)
        if not (math.isfinite(self.sim_rate_hz) and self.sim_rate_hz > 0):
            raise ValueError(f"sim_rate_hz must be positive, got {sim_rate_hz!r}")
        self.dt_s = 1.0 / self.sim_rate_hz
        self._aligned = abs(self.sim_rate_hz - self.frame_rate_hz) < 1e-9
        duration_s = (n_frames - 1) / self.frame_rate_hz
        #: the last tick that still has recorded traffic on both sides
        self.last_tick = int(math.floor(duration_s * self.sim_rate_hz + 1e-9))

    def column(self, name: str) -> np.ndarray:
        """All rows of one column (``x_m``, ..., ``width_m``) in replay order, for per-row precomputation."""
        return self._cols[_COLUMNS.index(name)]

    def rows_at(self, tick: int) -> tuple[int, int]:
        """The rows (``lo``, ``hi``) of :meth:`column` that :meth:`at` returns for ``tick``."""
        k = tick if self._aligned else int(math.floor(tick * self.dt_s * self.frame_rate_hz + 1e-9))
        return self._offsets[k], self._offsets[k + 1]

    def frame(self, k: int) -> Traffic:
        """The vehicles of recorded frame ``first_frame + k`` (views, no copy)."""
        lo, hi = self._offsets[k], self._offsets[k + 1]
        c = self._cols
        return Traffic(self._ids[lo:hi], c[0][lo:hi], c[1][lo:hi], c[2][lo:hi], c[3][lo:hi],
                       c[4][lo:hi], c[5][lo:hi], self._lane[lo:hi], c[6][lo:hi])

    def at(self, tick: int) -> Traffic:
        """The traffic at simulation tick ``tick`` (time ``tick / sim_rate_hz`` after the first frame)."""
        if not 0 <= tick <= self.last_tick:
            raise IndexError(f"tick {tick} outside 0..{self.last_tick}")
        if self._aligned:
            return self.frame(tick)
        pos = tick * self.dt_s * self.frame_rate_hz
        k = int(math.floor(pos + 1e-9))
        frac = pos - k
        a = self.frame(k)
        if frac < 1e-9 or k + 1 >= len(self._offsets) - 1:
            return a
        b = self.frame(k + 1)
        # ids are sorted within a frame: match a's vehicles in b
        j = np.searchsorted(b.ids, a.ids)
        j = np.minimum(j, max(len(b.ids) - 1, 0))
        matched = (b.ids[j] == a.ids) if len(b.ids) else np.zeros(len(a.ids), dtype=bool)
        w = np.where(matched, frac, 0.0)

        def mix(name: str) -> np.ndarray:
            ca = getattr(a, name)
            return ca + w * (getattr(b, name)[j] - ca) if len(b.ids) else ca

        return Traffic(ids=a.ids, lane=a.lane, **{name: mix(name) for name in _COLUMNS})
