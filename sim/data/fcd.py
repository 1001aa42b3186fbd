"""SUMO's floating-car data (FCD) -> highD-format tracks and metadata.

SUMO gives each vehicle's front-bumper centre in its network coordinates; this turns them into
highD's image frame (x to the right, y downwards, box upper-left corners, the upper carriageway
(direction 1) above the lower one).  Only the frames in which a vehicle's whole box lies inside
the section are recorded (vehicles at the start or end of a recording appear partially, as in
highD); the derived columns come from :mod:`sim.data.derive`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sim.data.derive import derive_tracks, derive_tracks_meta
from sim.data.sumo import (
    FRAME_RATE_HZ,
    STEP_LENGTH_S,
    SYNTHETIC_LOCATION_ID,
    Scenario,
    ScenarioConfig,
    lane_centre_sumo_y,
)


def _per_vehicle_gradient(values: np.ndarray, vid: np.ndarray, dt: float) -> np.ndarray:
    """d(values)/dt along rows sorted by (id, time): central inside a track, one-sided at its ends."""
    n = len(values)
    grad = np.zeros(n)
    if n < 2:
        return grad
    same_next = np.r_[vid[1:] == vid[:-1], False]
    same_prev = np.r_[False, vid[1:] == vid[:-1]]
    nxt = np.r_[values[1:], values[-1:]]
    prv = np.r_[values[:1], values[:-1]]
    both = same_next & same_prev
    grad[both] = (nxt[both] - prv[both]) / (2 * dt)
    only_next = same_next & ~same_prev
    grad[only_next] = (nxt[only_next] - values[only_next]) / dt
    only_prev = same_prev & ~same_next
    grad[only_prev] = (values[only_prev] - prv[only_prev]) / dt
    return grad


def fcd_to_raw_tracks(fcd: pd.DataFrame, cfg: ScenarioConfig, scenario: Scenario) -> tuple[pd.DataFrame, pd.Series]:
    """Turn SUMO FCD into highD image-frame raw tracks inside the section.

    Returns (raw tracks with :data:`sim.data.derive.RAW_COLUMNS` plus velocities and
    accelerations, vehicle class by highD id).
    """
    types = {t.type_id: t for t in scenario.types}
    unknown = set(fcd["type"].unique()) - set(types)
    if unknown:
        raise RuntimeError(f"SUMO reported vehicle types not in the scenario: {sorted(unknown)}")
    length = fcd["type"].map({k: t.length_m for k, t in types.items()}).to_numpy(dtype=float)
    width = fcd["type"].map({k: t.width_m for k, t in types.items()}).to_numpy(dtype=float)
    # Lane ids are EDGE_INDEX, or :JUNCTION_LINK_INDEX inside a junction; every edge and junction id ends
    # in its direction's digit (sim.data.sumo).
    lane_id = fcd["lane"].astype(str)
    edge = lane_id.str.rsplit("_", n=1).str[0].where(~lane_id.str.startswith(":"),
                                                     lane_id.str.split("_").str[0])
    direction = np.where(edge.str.endswith("1").to_numpy(), 1, 2)

    # SUMO gives the front-bumper centre; the box centre lies half a length behind it.
    angle = np.deg2rad(fcd["angle"].to_numpy(dtype=float))  # navigational: 0 = +y, 90 = +x
    xc = fcd["x"].to_numpy(dtype=float) - np.sin(angle) * length / 2.0
    yc_sumo = fcd["y"].to_numpy(dtype=float) - np.cos(angle) * length / 2.0
    # Image y = offset - SUMO y (both carriageways), matching SUMO's lane 0 (rightmost)
    # to the outer lane: the bottom one of the lower carriageway, the top one of the upper.
    centres = lane_centre_sumo_y(scenario.net)
    w = cfg.lane_width_m
    offset = {
        2: cfg.lower_markings_m[-1] - w / 2.0 + centres["d2"][0],
        1: cfg.upper_markings_m[0] + w / 2.0 + centres["d1"][0],
    }
    yc = np.where(direction == 1, offset[1], offset[2]) - yc_sumo
    sign = np.where(direction == 1, -1.0, 1.0)
    frame = np.rint((fcd["time"].to_numpy(dtype=float) - cfg.warmup_time_s) * FRAME_RATE_HZ).astype(np.int64) + 1
    n_frames = int(round(cfg.duration_s * FRAME_RATE_HZ))
    raw = pd.DataFrame({
        "frame": frame, "sumo_id": fcd["id"].astype(str).to_numpy(), "xc": xc, "yc": yc,
        "width": length, "height": width, "xVelocity": sign * fcd["speed"].to_numpy(dtype=float),
        "xAcceleration": sign * fcd["acceleration"].to_numpy(dtype=float),
        "drivingDirection": direction, "type": fcd["type"].to_numpy(),
    })
    inside = (raw["frame"] >= 1) & (raw["frame"] <= n_frames) & \
             (raw["xc"] - raw["width"] / 2.0 >= 0.0) & (raw["xc"] + raw["width"] / 2.0 <= cfg.length_m)
    raw = raw.loc[inside.to_numpy()].copy()
    if raw.empty:
        raise RuntimeError("no vehicle entered the recorded section; raise the density or the duration")
    # highD ids from 1 in order of appearance.
    first = raw.groupby("sumo_id")["frame"].min().reset_index().sort_values(["frame", "sumo_id"])
    id_map = pd.Series(np.arange(1, len(first) + 1), index=first["sumo_id"].to_numpy())
    raw["id"] = id_map.reindex(raw["sumo_id"].to_numpy()).to_numpy()
    raw = raw.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    vid = raw["id"].to_numpy()
    # Lateral velocity/acceleration by differencing the continuous lateral position.
    yvel = _per_vehicle_gradient(raw["yc"].to_numpy(), vid, STEP_LENGTH_S)
    raw["yVelocity"] = yvel
    raw["yAcceleration"] = _per_vehicle_gradient(yvel, vid, STEP_LENGTH_S)
    raw["x"] = raw["xc"] - raw["width"] / 2.0
    raw["y"] = raw["yc"] - raw["height"] / 2.0
    cls = raw.groupby("id")["type"].first().map({k: t.vehicle_class for k, t in types.items()})
    return raw.drop(columns=["xc", "yc", "sumo_id", "type"]), cls


def build_recording(raw: pd.DataFrame, vehicle_class: pd.Series, cfg: ScenarioConfig,
                    recording_id: int) -> tuple[dict[str, object], pd.DataFrame, pd.DataFrame]:
    """(recordingMeta dict, tracksMeta, tracks) in highD's layout from raw image-frame tracks."""
    tracks = derive_tracks(raw, cfg.upper_markings_m, cfg.lower_markings_m, cfg.length_m)
    # Round like the writer will, so that meta values agree with the written tracks.
    tracks = tracks.round({c: 2 for c in tracks.columns if tracks[c].dtype.kind == "f"})
    meta = derive_tracks_meta(tracks, vehicle_class)
    n_trucks = int((meta["class"] == "Truck").sum())
    recording_meta: dict[str, object] = {
        "id": recording_id, "frameRate": int(FRAME_RATE_HZ), "locationId": SYNTHETIC_LOCATION_ID,
        "speedLimit": -1.0,  # no limit, like most highD sections; desired speeds come from SUMO types
        "month": "00.0000", "weekDay": "Sim", "startTime": "00:00",  # synthetic: no calendar time
        "duration": round(cfg.duration_s, 2),
        "totalDrivenDistance": round(float(meta["traveledDistance"].sum()), 2),
        "totalDrivenTime": round(float(meta["numFrames"].sum() / FRAME_RATE_HZ), 2),
        "numVehicles": len(meta), "numCars": len(meta) - n_trucks, "numTrucks": n_trucks,
        "upperLaneMarkings": cfg.upper_markings_m.tolist(),
        "lowerLaneMarkings": cfg.lower_markings_m.tolist(),
    }
    return recording_meta, meta, tracks
