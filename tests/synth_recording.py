"""A small synthetic highD-format recording with real lane changes, for the retrieval tests.

Vehicles are laid out in the road frame (x along the driving direction, lane 0 at the
median), their neighbour ids are computed from the layout, and the result is converted
to highD's image frame (upper-left corners, direction 1 mirrored) and written with
``sim.data.highd.write_recording``.  Lane changes follow a smooth cosine profile.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sim.data.highd import TRACKS_COLUMNS, write_recording

FRAME_RATE_HZ = 25.0
LOWER_MARKINGS = (21.0, 24.9, 28.8, 32.7)  # direction 2: three lanes
UPPER_MARKINGS = (8.5, 12.6, 16.4)  # direction 1: two lanes (raw image y)
ROAD_LENGTH_M = 1200.0


@dataclass(frozen=True)
class Car:
    vid: int
    direction: int
    lane: int  # road-frame lane at the start (0 = median)
    x0_m: float  # road-frame x at frame 1
    vx_mps: float
    length_m: float = 4.5
    width_m: float = 1.9
    change_to: int | None = None  # target lane of one lane change
    change_start_s: float = 0.0
    change_duration_s: float = 4.0
    n_frames: int = 500


# Road-frame markings of each direction (direction 1 rotated as the reader does).
_ROAD_MARKINGS = {2: np.array(LOWER_MARKINGS),
                  1: np.sort(UPPER_MARKINGS[0] + UPPER_MARKINGS[-1] - np.array(UPPER_MARKINGS))}

CARS: tuple[Car, ...] = (
    Car(1, 2, 1, 50.0, 30.0, change_to=0, change_start_s=8.0),  # LLC, crossing at ~10 s
    Car(2, 2, 1, 110.0, 25.0),
    Car(3, 2, 0, 20.0, 32.0, change_to=1, change_start_s=4.0),  # RLC, crossing at ~6 s
    Car(4, 2, 2, 80.0, 27.0, length_m=12.0, width_m=2.5),  # a truck
    Car(5, 2, 0, 160.0, 33.0),
    Car(6, 2, 2, 0.0, 29.0, change_to=1, change_start_s=11.0),  # LLC from the right lane
    Car(7, 1, 0, 30.0, 31.0),
    Car(8, 1, 1, 60.0, 26.0, change_to=0, change_start_s=6.0),  # LLC on the other carriageway
)


def _road_tracks(cars: tuple[Car, ...]) -> pd.DataFrame:
    rows = []
    for c in cars:
        m = _ROAD_MARKINGS[c.direction]
        centres = (m[:-1] + m[1:]) / 2.0
        t = np.arange(c.n_frames) / FRAME_RATE_HZ
        y = np.full_like(t, centres[c.lane])
        vy = np.zeros_like(t)
        ay = np.zeros_like(t)
        if c.change_to is not None:
            u = np.clip((t - c.change_start_s) / c.change_duration_s, 0.0, 1.0)
            dy = centres[c.change_to] - centres[c.lane]
            y = centres[c.lane] + dy * (1 - np.cos(np.pi * u)) / 2.0
            inside = (u > 0) & (u < 1)
            w = np.pi / c.change_duration_s
            vy = np.where(inside, dy * w * np.sin(np.pi * u) / 2.0, 0.0)
            ay = np.where(inside, dy * w * w * np.cos(np.pi * u) / 2.0, 0.0)
        rows.append(pd.DataFrame({
            "frame": np.arange(1, c.n_frames + 1), "id": c.vid, "direction": c.direction,
            "xr": c.x0_m + c.vx_mps * t, "yr": y, "vxr": c.vx_mps, "vyr": vy, "axr": 0.0, "ayr": ay,
            "length": c.length_m, "widthv": c.width_m,
            "lane": np.searchsorted(m, y, side="right") - 1}))
    return pd.concat(rows, ignore_index=True)


def _neighbours(df: pd.DataFrame) -> pd.DataFrame:
    """highD's eight neighbour-id columns, from the road-frame layout (per frame)."""
    cols = ["precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
            "rightPrecedingId", "rightAlongsideId", "rightFollowingId"]
    out = pd.DataFrame(0, index=df.index, columns=cols)
    for (_, _), g in df.groupby(["frame", "direction"]):
        x, lane, ln, vid = (g[k].to_numpy() for k in ("xr", "lane", "length", "id"))
        for i, idx in enumerate(g.index):
            dx = x - x[i]
            overlap = np.abs(dx) < (ln + ln[i]) / 2.0
            for dl, pre, along, fol in ((0, "precedingId", None, "followingId"),
                                        (-1, "leftPrecedingId", "leftAlongsideId", "leftFollowingId"),
                                        (1, "rightPrecedingId", "rightAlongsideId", "rightFollowingId")):
                same = (lane == lane[i] + dl) & (vid != vid[i])
                ahead = same & (dx > 0) & (~overlap if dl else True)
                behind = same & (dx < 0) & (~overlap if dl else True)
                if ahead.any():
                    out.at[idx, pre] = vid[ahead][np.argmin(dx[ahead])]
                if behind.any():
                    out.at[idx, fol] = vid[behind][np.argmax(dx[behind])]
                if along and (same & overlap).any():
                    out.at[idx, along] = vid[same & overlap][np.argmin(np.abs(dx[same & overlap]))]
    return out


def write_synthetic_recording(folder: Path, recording_id: int = 1,
                              cars: tuple[Car, ...] = CARS) -> Path:
    """Write the recording into ``folder`` and return the folder."""
    df = _road_tracks(cars)
    df = pd.concat([df, _neighbours(df)], axis=1)
    d1 = (df["direction"] == 1).to_numpy()
    sign = np.where(d1, -1.0, 1.0)
    xc = np.where(d1, ROAD_LENGTH_M - df["xr"], df["xr"])
    yc = np.where(d1, UPPER_MARKINGS[0] + UPPER_MARKINGS[-1] - df["yr"], df["yr"])
    tracks = pd.DataFrame({
        "frame": df["frame"], "id": df["id"], "x": xc - df["length"] / 2, "y": yc - df["widthv"] / 2,
        "width": df["length"], "height": df["widthv"], "xVelocity": sign * df["vxr"],
        "yVelocity": sign * df["vyr"], "xAcceleration": sign * df["axr"], "yAcceleration": sign * df["ayr"],
        "frontSightDistance": 100.0, "backSightDistance": 100.0, "dhw": 0.0, "thw": 0.0, "ttc": 0.0,
        "precedingXVelocity": 0.0, "laneId": df["lane"] + np.where(d1, 2, 5)})
    tracks = pd.concat([tracks, df[[c for c in df.columns if c.endswith("Id")]]], axis=1)
    tracks = tracks[list(TRACKS_COLUMNS)]
    g = df.groupby("id")
    meta = pd.DataFrame({
        "id": g["id"].first(), "width": g["length"].first(), "height": g["widthv"].first(),
        "initialFrame": g["frame"].min(), "finalFrame": g["frame"].max(), "numFrames": g.size(),
        "class": np.where(g["length"].first() > 8, "Truck", "Car"), "drivingDirection": g["direction"].first(),
        "traveledDistance": g["xr"].max() - g["xr"].min(), "minXVelocity": g["vxr"].min(),
        "maxXVelocity": g["vxr"].max(), "meanXVelocity": g["vxr"].mean(), "minDHW": -1.0, "minTHW": -1.0,
        "minTTC": -1.0, "numLaneChanges": (g["lane"].nunique() - 1)}).reset_index(drop=True)
    rmeta = {"id": recording_id, "frameRate": FRAME_RATE_HZ, "locationId": 1, "speedLimit": -1,
             "month": "01.2026", "weekDay": "Mon", "startTime": "12:00", "duration": 20.0,
             "totalDrivenDistance": 0.0, "totalDrivenTime": 0.0, "numVehicles": len(meta),
             "numCars": int((meta["class"] == "Car").sum()), "numTrucks": int((meta["class"] == "Truck").sum()),
             "upperLaneMarkings": UPPER_MARKINGS, "lowerLaneMarkings": LOWER_MARKINGS}
    write_recording(folder, rmeta, meta, tracks)
    return folder
