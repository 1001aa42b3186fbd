"""Crafted highD-format scenes for tests and benchmarks (written and read back by ``sim.data.highd``).

Scenes go through the real writer and reader, so they exercise the same road-frame
conversion as real recordings.  Vehicles move at constant velocity (plus an optional
constant acceleration) in highD's *image* frame: for direction 2 (lower carriageway,
towards +x) that is the road frame; direction-1 vehicles have negative
``x_velocity_mps`` and are rotated into the road frame by the reader.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sim.data.highd import TRACKS_COLUMNS, Recording, read_recording, write_recording

#: Lane markings [m] of a three-lane carriageway each way, highD-like (3.75 m lanes).
UPPER_MARKINGS_3: tuple[float, ...] = (6.0, 9.75, 13.5, 17.25)
LOWER_MARKINGS_3: tuple[float, ...] = (21.0, 24.75, 28.5, 32.25)


@dataclass(frozen=True)
class TrackSpec:
    """One vehicle of a crafted scene, in highD's image frame at its first frame."""

    id: int
    x_m: float  # box centre [m] (image frame)
    y_m: float  # box centre [m] (image frame, downwards)
    x_velocity_mps: float  # signed, image axes (negative for direction 1)
    y_velocity_mps: float = 0.0
    x_acceleration_mps2: float = 0.0
    length_m: float = 4.5  # along x (highD "width")
    width_m: float = 1.9  # along y (highD "height")
    direction: int = 2
    first_frame: int = 1
    n_frames: int | None = None  # None: until the scene's last frame
    vehicle_class: str = "Car"


def scene_tables(specs: Sequence[TrackSpec], n_frames: int, frame_rate_hz: float = 25.0
                 ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(tracksMeta, tracks) DataFrames in the official highD layout."""
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    dt = 1.0 / frame_rate_hz
    rows, meta = [], []
    for s in specs:
        count = s.n_frames if s.n_frames is not None else n_frames - s.first_frame + 1
        if count < 1:
            raise ValueError(f"vehicle {s.id}: no frames (first_frame {s.first_frame}, n_frames {n_frames})")
        t = np.arange(count) * dt
        xc = s.x_m + s.x_velocity_mps * t + 0.5 * s.x_acceleration_mps2 * t ** 2
        yc = s.y_m + s.y_velocity_mps * t
        vx = s.x_velocity_mps + s.x_acceleration_mps2 * t
        n = count
        df = pd.DataFrame({
            "frame": np.arange(s.first_frame, s.first_frame + n), "id": s.id,
            "x": xc - s.length_m / 2, "y": yc - s.width_m / 2, "width": s.length_m, "height": s.width_m,
            "xVelocity": vx, "yVelocity": s.y_velocity_mps, "xAcceleration": s.x_acceleration_mps2,
            "yAcceleration": 0.0})
        for c in TRACKS_COLUMNS:
            if c not in df.columns:
                df[c] = 0
        df["laneId"] = 2 if s.direction == 1 else 5
        rows.append(df[list(TRACKS_COLUMNS)])
        speed = np.abs(vx)
        meta.append({"id": s.id, "width": s.length_m, "height": s.width_m, "initialFrame": s.first_frame,
                     "finalFrame": s.first_frame + n - 1, "numFrames": n, "class": s.vehicle_class,
                     "drivingDirection": s.direction, "traveledDistance": float(abs(xc[-1] - xc[0])),
                     "minXVelocity": float(speed.min()), "maxXVelocity": float(speed.max()),
                     "meanXVelocity": float(speed.mean()), "minDHW": -1, "minTHW": -1, "minTTC": -1,
                     "numLaneChanges": 0})
    return pd.DataFrame(meta), pd.concat(rows, ignore_index=True)


def write_scene(folder: Path | str, specs: Sequence[TrackSpec], n_frames: int, recording_id: int = 1,
                frame_rate_hz: float = 25.0, upper_markings: Sequence[float] = UPPER_MARKINGS_3,
                lower_markings: Sequence[float] = LOWER_MARKINGS_3) -> Path:
    """Write a crafted scene as highD files into ``folder``; returns the folder."""
    tracks_meta, tracks = scene_tables(specs, n_frames, frame_rate_hz)
    meta = {"id": recording_id, "frameRate": frame_rate_hz, "locationId": 0, "speedLimit": -1,
            "month": "01.2026", "weekDay": "Mon", "startTime": "00:00", "duration": n_frames / frame_rate_hz,
            "totalDrivenDistance": float(tracks_meta["traveledDistance"].sum()),
            "totalDrivenTime": float(tracks_meta["numFrames"].sum() / frame_rate_hz),
            "numVehicles": len(specs), "numCars": int((tracks_meta["class"] == "Car").sum()),
            "numTrucks": int((tracks_meta["class"] == "Truck").sum()),
            "upperLaneMarkings": list(upper_markings), "lowerLaneMarkings": list(lower_markings)}
    write_recording(folder, meta, tracks_meta, tracks)
    return Path(folder)


def build_scene(folder: Path | str, specs: Sequence[TrackSpec], n_frames: int, recording_id: int = 1,
                frame_rate_hz: float = 25.0, upper_markings: Sequence[float] = UPPER_MARKINGS_3,
                lower_markings: Sequence[float] = LOWER_MARKINGS_3) -> Recording:
    """Write a crafted scene (the arguments of :func:`write_scene`) and read it back as a :class:`Recording`."""
    write_scene(folder, specs, n_frames, recording_id=recording_id, frame_rate_hz=frame_rate_hz,
                upper_markings=upper_markings, lower_markings=lower_markings)
    return read_recording(folder, recording_id=int(recording_id))


def dense_traffic_specs(n_vehicles: int, road_lanes: Sequence[float] = LOWER_MARKINGS_3,
                        spacing_m: float = 40.0, seed: int = 0) -> list[TrackSpec]:
    """``n_vehicles`` direction-2 vehicles spread over the lanes, each lane at its own speed
    (so replayed vehicles never overlap each other), for benchmarks.  Vehicle 1 is the ego
    candidate: in the middle lane, at the start of the road."""
    rng = np.random.default_rng(seed)
    centres = [(a + b) / 2 for a, b in zip(road_lanes, road_lanes[1:])]
    n_l = len(centres)
    lane_speed = [33.0 - 3.0 * i for i in range(n_l)]  # faster lanes to the left [m/s]
    mid = n_l // 2
    specs = [TrackSpec(1, 20.0, centres[mid], lane_speed[mid] - 2.0)]
    for k in range(n_vehicles):
        lane = k % n_l
        slot = k // n_l
        x = 60.0 + slot * spacing_m + float(rng.uniform(-3.0, 3.0))
        length = 12.0 if rng.random() < 0.15 else 4.5
        specs.append(TrackSpec(k + 2, x, centres[lane], lane_speed[lane], length_m=length,
                               width_m=2.5 if length > 10 else 1.9,
                               vehicle_class="Truck" if length > 10 else "Car"))
    return specs
