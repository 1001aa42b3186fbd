"""Cutting knowledge-base windows (``service.retrieval.windows.Windows``) from highD-format recordings.

One window per vehicle every ``stride_frames`` frames (frames with ``frame %
stride_frames == 0``) at which the vehicle still has ``horizon_steps`` plan steps of
track ahead of it.  A window holds

* the raw state features (``service.retrieval.features``), with the neighbours looked
  up through highD's neighbour-id columns by a vectorised join on (id, frame);
* the **maneuver** actually taken over the horizon.  Rule: compare the lane index at
  the window's frame with the lane index at the end of the horizon
  (t + horizon_steps * plan_step_s).  Lower (towards the median) -> ``Action.LLC``,
  higher -> ``Action.RLC``, equal -> ``Action.LK`` (so a change and return within
  the horizon counts as LK).  Windows where the vehicle is off the marked lanes at
  any of the sampled times are dropped;
* the future positions relative to the current one, ``dx_k = x(t + k*step) - x(t)``
  and ``dy_k = y(t + k*step) - y(t)`` [m] for k = 1..horizon_steps, in the road frame;
* the source: recording id, vehicle id and frame.

No Python loops over rows: tracks are sorted by (id, frame) and contiguous per vehicle
(the reader checks this), so the row ``n`` frames later is the row ``n`` positions later.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
from tqdm import tqdm

from client.models import RADAR_RANGE_M, Action, EgoState, LaneGeometry, Observation, Slot, SurroundingVehicle
from service.retrieval.features import FEATURE_DIM, FeatureInputs, SlotArrays, compute_features
from service.retrieval.windows import MANEUVER_CODES, WindowConfig, Windows
from sim.data.highd import Recording

log = logging.getLogger(__name__)

#: highD neighbour-id column of each slot.
SLOT_COLUMNS: dict[Slot, str] = {
    Slot.PRECEDING: "precedingId", Slot.FOLLOWING: "followingId",
    Slot.LEFT_PRECEDING: "leftPrecedingId", Slot.LEFT_ALONGSIDE: "leftAlongsideId",
    Slot.LEFT_FOLLOWING: "leftFollowingId", Slot.RIGHT_PRECEDING: "rightPrecedingId",
    Slot.RIGHT_ALONGSIDE: "rightAlongsideId", Slot.RIGHT_FOLLOWING: "rightFollowingId",
}


def _row_keys(rec_tracks_id: np.ndarray, frames: np.ndarray, n_frames: int) -> np.ndarray:
    return rec_tracks_id.astype(np.int64) * n_frames + frames.astype(np.int64)


def feature_inputs_at_rows(rec: Recording, rows: np.ndarray) -> FeatureInputs:
    """``FeatureInputs`` for the given row positions of ``rec.tracks``.

    Neighbours come from highD's neighbour-id columns, joined on (id, frame).
    """
    t = rec.tracks
    ids = t["id"].to_numpy()
    frames = t["frame"].to_numpy()
    n_frames = int(frames.max()) + 1
    keys = _row_keys(ids, frames, n_frames)
    if len(keys) > 1 and not np.all(keys[1:] > keys[:-1]):
        raise ValueError("recording tracks must be sorted by (id, frame) without duplicates, as "
                         "sim.data.highd.read_recording returns them")
    x = t["x_m"].to_numpy()
    vx = t["vx_mps"].to_numpy()
    length = t["length_m"].to_numpy()
    slots = {}
    for slot, column in SLOT_COLUMNS.items():
        nid = t[column].to_numpy()[rows]
        nkey = _row_keys(nid, frames[rows], n_frames)
        pos = np.clip(np.searchsorted(keys, nkey), 0, len(keys) - 1)
        found = (nid != 0) & (keys[pos] == nkey)
        slots[slot] = SlotArrays(x_m=np.where(found, x[pos], 0.0), vx_mps=np.where(found, vx[pos], 0.0),
                                 length_m=np.where(found, length[pos], 0.0), present=found)
    lane = t["lane"].to_numpy()[rows]
    direction = t["direction"].to_numpy()[rows]
    n_lanes = np.zeros(len(rows), dtype=np.int64)
    centre = np.zeros(len(rows), dtype=np.float64)
    for d, cw in rec.carriageways.items():  # two directions, not rows
        sel = direction == d
        n_lanes[sel] = cw.n_lanes
        centre[sel] = np.asarray(cw.road.centres_y_m)[np.clip(lane[sel], 0, cw.n_lanes - 1)]
    return FeatureInputs(
        x_m=x[rows], y_m=t["y_m"].to_numpy()[rows], vx_mps=vx[rows], vy_mps=t["vy_mps"].to_numpy()[rows],
        ax_mps2=t["ax_mps2"].to_numpy()[rows], ay_mps2=t["ay_mps2"].to_numpy()[rows],
        length_m=length[rows], lane=lane, n_lanes=n_lanes, lane_centre_y_m=centre, slots=slots)


def build_windows(rec: Recording, config: WindowConfig = WindowConfig()) -> Windows:
    """All windows of one recording."""
    t = rec.tracks
    step = config.step_frames(rec.frame_rate_hz)
    h = config.horizon_steps
    ids = t["id"].to_numpy()
    frames = t["frame"].to_numpy()
    lane = t["lane"].to_numpy()
    n = len(t)
    rows = np.flatnonzero(frames % config.stride_frames == 0)
    end = rows + h * step
    ok = end < n
    rows, end = rows[ok], end[ok]
    # Same vehicle, exactly h*step frames later: contiguous tracks make every
    # intermediate row valid too.
    ok = (ids[end] == ids[rows]) & (frames[end] == frames[rows] + h * step)
    future = rows[:, None] + step * np.arange(1, h + 1)[None, :]  # (m, h) row positions
    rows, future = rows[ok], future[ok]
    on_road = (lane[rows] >= 0) & np.all(lane[future] >= 0, axis=1)
    rows, future = rows[on_road], future[on_road]

    x = t["x_m"].to_numpy()
    y = t["y_m"].to_numpy()
    dlane = lane[future[:, -1]] - lane[rows]
    maneuver = np.full(len(rows), MANEUVER_CODES[Action.LK], dtype=np.int8)
    maneuver[dlane < 0] = MANEUVER_CODES[Action.LLC]
    maneuver[dlane > 0] = MANEUVER_CODES[Action.RLC]
    raw = compute_features(feature_inputs_at_rows(rec, rows)) if len(rows) else \
        np.zeros((0, FEATURE_DIM), dtype=np.float32)
    return Windows(
        raw=raw, maneuver=maneuver,
        future_dx_m=(x[future] - x[rows, None]).astype(np.float32),
        future_dy_m=(y[future] - y[rows, None]).astype(np.float32),
        recording_id=np.full(len(rows), rec.recording_id, dtype=np.int32),
        vehicle_id=ids[rows].astype(np.int32), frame=frames[rows].astype(np.int32))


def build_windows_many(recordings: Iterable[Recording], config: WindowConfig = WindowConfig(),
                       progress: bool = True) -> Windows:
    """Windows of several recordings, with a progress bar over recordings."""
    parts = []
    recordings = list(recordings)
    for rec in tqdm(recordings, desc="windows", unit="rec", disable=not progress):
        w = build_windows(rec, config)
        log.debug("recording %s: %d windows %s", rec.recording_id, len(w), w.counts())
        parts.append(w)
    out = Windows.concat(parts)
    if len(out) == 0:
        raise ValueError(f"the recordings gave no windows: every track is shorter than the horizon "
                         f"({config.horizon_steps} x {config.plan_step_s} s) or off the lanes")
    return out


def row_of(rec: Recording, vehicle_id: int, frame: int) -> int:
    """Row position of (vehicle, frame) in ``rec.tracks``; ValueError naming what is wrong."""
    t = rec.tracks
    hit = np.flatnonzero((t["id"].to_numpy() == vehicle_id) & (t["frame"].to_numpy() == frame))
    if len(hit) == 0:
        if not np.any(t["id"].to_numpy() == vehicle_id):
            raise ValueError(f"vehicle {vehicle_id} is not in recording {rec.recording_id}")
        tr = rec.track(vehicle_id)
        raise ValueError(f"vehicle {vehicle_id} is not in frame {frame}; its frames are "
                         f"{int(tr['frame'].min())}..{int(tr['frame'].max())}")
    return int(hit[0])


def observation_at(rec: Recording, vehicle_id: int, frame: int) -> Observation:
    """The ``Observation`` a radar would report for a recorded vehicle at one frame.

    Neighbours come from the recording's neighbour-id columns; those whose centre is
    more than ``RADAR_RANGE_M`` away are left out.
    """
    t = rec.tracks
    r = row_of(rec, vehicle_id, frame)
    row = t.iloc[r]
    lane = int(row["lane"])
    if lane < 0:
        raise ValueError(f"vehicle {vehicle_id} is off the marked lanes in frame {frame}")
    cw = rec.carriageways[int(row["direction"])]
    ego = EgoState(x_m=float(row["x_m"]), y_m=float(row["y_m"]), vx_mps=float(row["vx_mps"]),
                   vy_mps=float(row["vy_mps"]), ax_mps2=float(row["ax_mps2"]), ay_mps2=float(row["ay_mps2"]),
                   length_m=float(row["length_m"]), width_m=float(row["width_m"]))
    surrounding = []
    for slot, column in SLOT_COLUMNS.items():
        nid = int(row[column])
        if nid == 0:
            continue
        hit = np.flatnonzero((t["id"].to_numpy() == nid) & (t["frame"].to_numpy() == frame))
        if len(hit) == 0:
            continue
        nb = t.iloc[int(hit[0])]
        if abs(float(nb["x_m"]) - ego.x_m) > RADAR_RANGE_M:
            continue
        surrounding.append(SurroundingVehicle(
            slot=slot, x_m=float(nb["x_m"]), y_m=float(nb["y_m"]), vx_mps=float(nb["vx_mps"]),
            vy_mps=float(nb["vy_mps"]), length_m=float(nb["length_m"]), width_m=float(nb["width_m"])))
    lanes = LaneGeometry.of(cw.road, lane)
    return Observation(ego=ego, surrounding=surrounding, lanes=lanes,
                       time_s=float(frame) / float(rec.frame_rate_hz))
