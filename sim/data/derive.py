"""highD's derived columns, computed from raw per-frame vehicle states.

Input is one row per vehicle per frame in highD's image frame (x to the right, y
downwards, ``x, y`` the upper-left corner of the box, ``width`` = length along x,
``height`` = width), with the vehicle's ``drivingDirection`` (1: upper carriageway,
towards -x; 2: lower carriageway, towards +x).  :func:`derive_tracks` adds every other
column of ``NN_tracks.csv``; :func:`derive_tracks_meta` builds ``NN_tracksMeta.csv``.

Definitions used (the highD documentation names the columns, not every formula):

* ``laneId`` numbers lanes from 1 across both carriageways with the markings of both,
  upper then lower: with three lanes each way the upper lanes are 2, 3, 4, the median
  5, the lower lanes 6, 7, 8 (as in highD's three-lane locations).  A vehicle's lane is
  the one that holds its box centre.
* Neighbours: same frame, same lane (preceding/following) or the lane to the driver's
  left/right in the same carriageway.  "Alongside" means the boxes overlap along x; of
  several, the one whose centre is nearest.  Preceding/following in an adjacent lane
  are the nearest non-overlapping vehicles ahead/behind.  Left is towards the median:
  ``laneId - 1`` for direction 2, ``laneId + 1`` for direction 1.
* ``dhw`` [m]: net gap from the ego's front bumper to the preceding vehicle's rear
  bumper; ``thw = dhw / |v|`` [s]; ``ttc = dhw / (|v| - |v_preceding|)`` [s] only while
  closing in.  All three are 0 where not defined (no preceding vehicle, standstill, not
  closing in), as in highD.
* ``precedingXVelocity`` [m/s]: the preceding vehicle's signed ``xVelocity`` (0 if none).
* ``frontSightDistance`` / ``backSightDistance`` [m]: distance from the box centre to
  the end / start of the recorded section in the driving direction.

Everything is vectorised with numpy (sorting and ``searchsorted``), no row loops.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: Columns :func:`derive_tracks` needs.
RAW_COLUMNS: tuple[str, ...] = ("frame", "id", "x", "y", "width", "height", "xVelocity",
                                "drivingDirection")

# Combined sort key (group * _GROUP_SCALE + position): positions must stay within
# +-_POS_OFFSET metres, which any road section does by orders of magnitude.
_POS_OFFSET = 5.0e4
_GROUP_SCALE = 2.0 * _POS_OFFSET
# Adjacent-lane candidates inspected on each side; more than the number of vehicles
# one box can overlap in a lane (a 20 m truck overlaps at most three cars).
_CANDIDATES = 4


def lane_ids(y_centre_m: np.ndarray, upper_markings_m: np.ndarray,
             lower_markings_m: np.ndarray) -> np.ndarray:
    """highD ``laneId`` of box-centre y positions [m] (image frame); see the module doc."""
    upper = np.asarray(upper_markings_m, dtype=float)
    lower = np.asarray(lower_markings_m, dtype=float)
    markings = np.concatenate([upper, lower])
    if np.any(np.diff(markings) <= 0):
        raise ValueError("lane markings must increase strictly from the upper to the lower carriageway, "
                         f"got upper={upper.tolist()} lower={lower.tolist()}")
    return np.searchsorted(markings, np.asarray(y_centre_m, dtype=float), side="right") + 1


def driving_lane_ids(direction: int, upper_markings_m: np.ndarray, lower_markings_m: np.ndarray) -> np.ndarray:
    """The ``laneId`` values of the driving lanes of one direction (1 = upper, 2 = lower)."""
    n_upper, n_lower = len(upper_markings_m), len(lower_markings_m)
    if direction == 1:
        return np.arange(2, n_upper + 1)
    if direction == 2:
        return np.arange(n_upper + 2, n_upper + n_lower + 1)
    raise ValueError(f"drivingDirection must be 1 or 2, got {direction}")


def derive_tracks(raw: pd.DataFrame, upper_markings_m: np.ndarray, lower_markings_m: np.ndarray,
                  x_extent_m: float) -> pd.DataFrame:
    """Add ``laneId``, neighbour ids, dhw/thw/ttc, precedingXVelocity and sight distances.

    ``raw`` holds :data:`RAW_COLUMNS` (image frame, see the module doc); ``x_extent_m``
    is the length of the recorded section [m].  Returns a new frame sorted by (id,
    frame) with the added columns; the other columns are kept.
    """
    missing = [c for c in RAW_COLUMNS if c not in raw.columns]
    if missing:
        raise ValueError(f"raw tracks miss columns {missing}")
    if raw.duplicated(["id", "frame"]).any():
        raise ValueError("raw tracks: a vehicle appears twice in one frame")
    bad_dir = ~raw["drivingDirection"].isin((1, 2))
    if bad_dir.any():
        raise ValueError(f"raw tracks: drivingDirection must be 1 or 2, got "
                         f"{raw['drivingDirection'][bad_dir].iloc[0]!r}")
    out = raw.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    n = len(out)
    frame = out["frame"].to_numpy(dtype=np.int64)
    vid = out["id"].to_numpy(dtype=np.int64)
    direction = out["drivingDirection"].to_numpy(dtype=np.int64)
    length = out["width"].to_numpy(dtype=float)
    xc = out["x"].to_numpy(dtype=float) + length / 2.0
    yc = out["y"].to_numpy(dtype=float) + out["height"].to_numpy(dtype=float) / 2.0
    vx = out["xVelocity"].to_numpy(dtype=float)
    d1 = direction == 1
    # Forward coordinate: increases along each vehicle's driving direction.
    s = np.where(d1, -xc, xc)
    lane = lane_ids(yc, upper_markings_m, lower_markings_m)
    n_lane_ids = len(upper_markings_m) + len(lower_markings_m) + 2

    order = np.lexsort((s, lane, frame))
    group_sorted = (frame[order] * n_lane_ids + lane[order]).astype(float)
    key_sorted = group_sorted * _GROUP_SCALE + (s[order] + _POS_OFFSET)
    if np.any(np.abs(s) >= _POS_OFFSET):
        raise ValueError(f"positions must lie within +-{_POS_OFFSET:g} m")
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)

    def at(pos: np.ndarray, group: np.ndarray) -> np.ndarray:
        """Row index (original order) of sorted position ``pos`` if it lies in ``group``, else -1."""
        ok = (pos >= 0) & (pos < n)
        ok[ok] = group_sorted[pos[ok]] == group[ok]
        return np.where(ok, order[np.clip(pos, 0, n - 1)], -1)

    own_group = (frame * n_lane_ids + lane).astype(float)
    preceding = at(rank + 1, own_group)
    following = at(rank - 1, own_group)

    def side(offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Preceding, alongside, following rows in the lane ``lane + offset`` (-1 = none)."""
        target = lane + offset
        valid = np.zeros(n, dtype=bool)
        for d in (1, 2):
            sel = direction == d
            valid[sel] = np.isin(target[sel], driving_lane_ids(d, upper_markings_m, lower_markings_m))
        group = np.where(valid, frame * n_lane_ids + target, -1).astype(float)
        pos = np.searchsorted(key_sorted, group * _GROUP_SCALE + (s + _POS_OFFSET), side="right")
        pre = np.full(n, -1, dtype=np.int64)
        fol = np.full(n, -1, dtype=np.int64)
        along = np.full(n, -1, dtype=np.int64)
        along_gap = np.full(n, np.inf)
        # Ahead: first candidate that does not overlap is the preceding vehicle.
        for k in range(_CANDIDATES):
            for sign, result in ((1, pre), (-1, fol)):
                row = at(pos + k if sign > 0 else pos - 1 - k, group)
                has = (row >= 0) & valid
                ds = np.where(has, s[row] - s, 0.0)
                overlap = has & (np.abs(ds) < (length + length[row]) / 2.0)
                free = has & ~overlap & (result < 0)
                result[free] = row[free]
                closer = overlap & (np.abs(ds) < along_gap)
                along[closer] = row[closer]
                along_gap[closer] = np.abs(ds[closer])
        return pre, along, fol

    # Left is towards the median: smaller laneId on the lower carriageway (direction 2).
    left = np.where(d1, 1, -1)
    l_pre, l_along, l_fol = side(left)
    r_pre, r_along, r_fol = side(-left)

    def ids(rows: np.ndarray) -> np.ndarray:
        return np.where(rows >= 0, vid[np.clip(rows, 0, n - 1)], 0)

    has_pre = preceding >= 0
    p = np.clip(preceding, 0, n - 1)
    # A same-lane leader can overlap longitudinally while one of the two is still moving
    # laterally (sublane model): the gap is then 0, not negative (highD never has dhw < 0).
    dhw = np.where(has_pre, np.maximum((s[p] - length[p] / 2.0) - (s + length / 2.0), 0.0), 0.0)
    speed = np.abs(vx)
    closing = speed - np.abs(vx[p])
    with np.errstate(divide="ignore", invalid="ignore"):
        thw = np.where(has_pre & (speed > 0) & (dhw > 0), dhw / speed, 0.0)
        ttc = np.where(has_pre & (closing > 0) & (dhw > 0), dhw / closing, 0.0)
    out["frontSightDistance"] = np.where(d1, xc, x_extent_m - xc)
    out["backSightDistance"] = np.where(d1, x_extent_m - xc, xc)
    out["dhw"] = dhw
    out["thw"] = thw
    out["ttc"] = ttc
    out["precedingXVelocity"] = np.where(has_pre, vx[p], 0.0)
    out["precedingId"] = ids(preceding)
    out["followingId"] = ids(following)
    out["leftPrecedingId"] = ids(l_pre)
    out["leftAlongsideId"] = ids(l_along)
    out["leftFollowingId"] = ids(l_fol)
    out["rightPrecedingId"] = ids(r_pre)
    out["rightAlongsideId"] = ids(r_along)
    out["rightFollowingId"] = ids(r_fol)
    out["laneId"] = lane
    return out


def derive_tracks_meta(tracks: pd.DataFrame, vehicle_class: pd.Series) -> pd.DataFrame:
    """``NN_tracksMeta.csv`` rows from full tracks (as :func:`derive_tracks` returns them).

    ``vehicle_class`` maps vehicle id to ``"Car"`` or ``"Truck"``.  Velocities are
    magnitudes; ``minDHW/minTHW/minTTC`` are -1 where never defined; lane changes
    count the changes of ``laneId``.
    """
    t = tracks.sort_values(["id", "frame"], kind="stable")
    g = t.groupby("id", sort=True)
    speed = t["xVelocity"].abs()
    lane_change = (t["laneId"].diff().fillna(0).to_numpy() != 0) & \
                  (t["id"].diff().fillna(1).to_numpy() == 0)

    def positive_min(col: str) -> pd.Series:
        v = t[col].where(t[col] > 0)
        return v.groupby(t["id"]).min().fillna(-1.0)

    meta = pd.DataFrame({
        "id": g["id"].first(),
        "width": g["width"].median(),
        "height": g["height"].median(),
        "initialFrame": g["frame"].min(),
        "finalFrame": g["frame"].max(),
        "numFrames": g["frame"].size(),
        "drivingDirection": g["drivingDirection"].first(),
        "traveledDistance": (g["x"].last() - g["x"].first()).abs(),
        "minXVelocity": speed.groupby(t["id"]).min(),
        "maxXVelocity": speed.groupby(t["id"]).max(),
        "meanXVelocity": speed.groupby(t["id"]).mean(),
        "minDHW": positive_min("dhw"),
        "minTHW": positive_min("thw"),
        "minTTC": positive_min("ttc"),
        "numLaneChanges": pd.Series(lane_change, index=t.index).groupby(t["id"]).sum().astype(np.int64),
    })
    cls = vehicle_class.reindex(meta.index)
    if cls.isna().any():
        raise ValueError(f"no class for vehicle {int(meta.index[cls.isna()][0])}")
    bad = ~cls.isin(("Car", "Truck"))
    if bad.any():
        raise ValueError(f"vehicle class must be Car or Truck, got {cls[bad].iloc[0]!r}")
    meta.insert(6, "class", cls.to_numpy())
    return meta.reset_index(drop=True)


# ---------------------------------------------------------------------------------
# Statistics for comparing recordings with highD's published figures
# ---------------------------------------------------------------------------------

def lane_change_events(tracks: pd.DataFrame, frame_rate_hz: float,
                       lateral_speed_threshold_mps: float = 0.05) -> pd.DataFrame:
    """One row per ``laneId`` change: vehicle id, frame, and duration of its lateral motion.

    The duration [s] is the length of the run of frames, around the change, in which
    the lateral speed ``|yVelocity|`` exceeds ``lateral_speed_threshold_mps``; it is NaN
    when the run touches the start or end of the track (the manoeuvre was cut off).
    """
    t = tracks.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    vid = t["id"].to_numpy()
    lane = t["laneId"].to_numpy()
    n = len(t)
    change = np.r_[False, (lane[1:] != lane[:-1]) & (vid[1:] == vid[:-1])]
    moving = np.abs(t["yVelocity"].to_numpy(dtype=float)) > lateral_speed_threshold_mps
    # Runs of consecutive moving frames of one vehicle: a run id per row.
    start = moving & ~np.r_[False, moving[:-1] & (vid[1:] == vid[:-1])]
    run = np.cumsum(start)
    run_len = np.bincount(run[moving], minlength=run.max() + 1) if moving.any() else np.zeros(1, int)
    first_row = np.full(run.max() + 1, -1)
    first_row[run[start]] = np.flatnonzero(start)
    idx = np.flatnonzero(change)
    # The crossing frame is moving, or the frame before it is (centre crossed at a step).
    k = np.where(moving[idx], idx, idx - 1)
    ok = moving[k]
    dur = np.full(len(idx), np.nan)
    r = run[k[ok]]
    lo = first_row[r]
    hi = lo + run_len[r] - 1
    whole = (lo > 0) & (hi < n - 1)
    whole &= (vid[np.clip(lo - 1, 0, n - 1)] == vid[lo]) & (vid[np.clip(hi + 1, 0, n - 1)] == vid[hi])
    d = run_len[r] / frame_rate_hz
    dur[np.flatnonzero(ok)] = np.where(whole, d, np.nan)
    return pd.DataFrame({"id": vid[idx], "frame": t["frame"].to_numpy()[idx],
                         "fromLane": lane[idx - 1], "toLane": lane[idx], "duration_s": dur})


def recording_statistics(tracks: pd.DataFrame, tracks_meta: pd.DataFrame, frame_rate_hz: float,
                         section_length_m: float) -> dict[str, float]:
    """Figures comparable with highD's paper: speeds by class, THW, lane changes, LC duration.

    Speeds [km/h] are per-vehicle means (``meanXVelocity``) averaged over vehicles;
    THW quantiles [s] over all frames with a preceding vehicle; lane changes per
    vehicle and per vehicle-km (driven distance inside the section).
    """
    meta = tracks_meta
    cars, trucks = meta[meta["class"] == "Car"], meta[meta["class"] == "Truck"]
    thw = tracks["thw"].to_numpy(dtype=float)
    thw = thw[thw > 0]
    events = lane_change_events(tracks, frame_rate_hz)
    n_lc = len(events)
    km = float(meta["traveledDistance"].sum()) / 1000.0
    dur = events["duration_s"].dropna().to_numpy()
    def q(a: np.ndarray, p: float) -> float:
        return float(np.quantile(a, p)) if len(a) else float("nan")

    return {
        "vehicles": float(len(meta)), "cars": float(len(cars)), "trucks": float(len(trucks)),
        "section_length_m": section_length_m,
        "mean_speed_car_kmh": float(cars["meanXVelocity"].mean() * 3.6) if len(cars) else float("nan"),
        "mean_speed_truck_kmh": float(trucks["meanXVelocity"].mean() * 3.6) if len(trucks) else float("nan"),
        "thw_p10_s": q(thw, 0.10), "thw_median_s": q(thw, 0.5), "thw_p90_s": q(thw, 0.9),
        "share_thw_below_1s": float(np.mean(thw < 1.0)) if len(thw) else float("nan"),
        "lane_changes": float(n_lc),
        "lane_changes_per_vehicle": n_lc / len(meta) if len(meta) else float("nan"),
        "lane_changes_per_vehicle_km": n_lc / km if km > 0 else float("nan"),
        "lc_duration_median_s": q(dur, 0.5), "lc_duration_p10_s": q(dur, 0.1), "lc_duration_p90_s": q(dur, 0.9),
        "vehicle_km": km,
    }
