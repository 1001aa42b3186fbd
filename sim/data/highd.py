"""Reader and writer for recordings in the highD format (Krajewski et al., ITSC 2018).

A recording ``NN`` is three CSV files (``NN_recordingMeta.csv``, ``NN_tracksMeta.csv``,
``NN_tracks.csv``; compressed ``.csv.gz``, ``.csv.xz`` and ``.csv.bz2`` are accepted too), with the columns
highD publishes with the dataset.

The reader validates every file and converts all vehicles into the project's road
frame (docs/architecture.md):

* positions at the box centre (highD gives the upper-left corner);
* x along the driving direction, y lateral and downwards as in highD's lower
  carriageway (direction 2), so that *left = towards the median = smaller y*;
* direction-1 vehicles (upper carriageway, moving towards -x) are rotated by 180°
  about the centre of their carriageway: ``x' = x_extent - x``, ``y' = m_first +
  m_last - y`` (with ``m`` their carriageway's lane markings), velocities and
  accelerations negated.  A rotation keeps handedness, so the driver's left stays
  left;
* lanes are indexed from 0 at the median (the leftmost lane) from the markings.

Everything is vectorised with numpy/pandas; no Python loops over rows.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from client.road import Road

log = logging.getLogger(__name__)

RECORDING_META_COLUMNS: tuple[str, ...] = (
    "id", "frameRate", "locationId", "speedLimit", "month", "weekDay", "startTime",
    "duration", "totalDrivenDistance", "totalDrivenTime", "numVehicles", "numCars",
    "numTrucks", "upperLaneMarkings", "lowerLaneMarkings",
)
TRACKS_META_COLUMNS: tuple[str, ...] = (
    "id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class",
    "drivingDirection", "traveledDistance", "minXVelocity", "maxXVelocity",
    "meanXVelocity", "minDHW", "minTHW", "minTTC", "numLaneChanges",
)
TRACKS_COLUMNS: tuple[str, ...] = (
    "frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity",
    "xAcceleration", "yAcceleration", "frontSightDistance", "backSightDistance",
    "dhw", "thw", "ttc", "precedingXVelocity", "precedingId", "followingId",
    "leftPrecedingId", "leftAlongsideId", "leftFollowingId", "rightPrecedingId",
    "rightAlongsideId", "rightFollowingId", "laneId",
)
#: Neighbour-id columns of the tracks file (0 = none).
NEIGHBOUR_ID_COLUMNS: tuple[str, ...] = TRACKS_COLUMNS[16:24]

_INT_TRACK_COLUMNS = ("frame", "id", *NEIGHBOUR_ID_COLUMNS, "laneId")
_INT_META_COLUMNS = ("id", "initialFrame", "finalFrame", "numFrames", "drivingDirection",
                     "numLaneChanges")
_VEHICLE_CLASSES = ("Car", "Truck")


class RecordingFormatError(ValueError):
    """A recording file is malformed; the message names the file, column and problem."""

    def __init__(self, file: Path | str, problem: str, column: str | None = None) -> None:
        self.file = Path(file)
        self.column = column
        self.problem = problem
        where = f"{self.file.name}" + (f", column '{column}'" if column else "")
        super().__init__(f"{where}: {problem}")


@dataclass(frozen=True)
class RecordingFiles:
    """Paths of the three files of one recording."""

    recording_id: int
    recording_meta: Path
    tracks_meta: Path
    tracks: Path


@dataclass(frozen=True)
class Carriageway:
    """One driving direction's road in the road frame: its lanes (:class:`client.road.Road`,
    lane 0 the leftmost, next to the median) and the recorded section's length."""

    direction: int  # highD drivingDirection: 1 (upper, towards -x) or 2 (lower, towards +x)
    road: Road
    x_extent_m: float  # [m] length of the recorded section along x

    @property
    def n_lanes(self) -> int:
        return self.road.n_lanes

    def lane_index(self, y_m: np.ndarray | float) -> np.ndarray:
        """Lane index (0 = leftmost) of lateral positions [m], vectorised; -1 outside the road
        (``Road.lane_of`` for arrays)."""
        idx = np.searchsorted(self.road.markings_y_m, np.asarray(y_m, dtype=float), side="right") - 1
        return np.where((idx >= 0) & (idx < self.n_lanes), idx, -1)


@dataclass(frozen=True)
class Recording:
    """A validated highD recording with every track in the road frame.

    ``tracks`` keeps the original columns; the road-frame columns added are
    ``x_m, y_m`` (box centre), ``vx_mps, vy_mps, ax_mps2, ay_mps2``, ``length_m,
    width_m``, ``direction`` and ``lane`` (0 = leftmost lane of its carriageway,
    -1 off the road).  Rows are sorted by (id, frame).
    """

    recording_id: int
    frame_rate_hz: float
    speed_limit_mps: float | None
    meta: dict[str, object]
    vehicles: pd.DataFrame  # tracksMeta, indexed by id
    tracks: pd.DataFrame
    carriageways: dict[int, Carriageway] = field(repr=False)
    source: Path | None = None

    @property
    def dt_s(self) -> float:
        return 1.0 / self.frame_rate_hz

    def track(self, vehicle_id: int) -> pd.DataFrame:
        """All rows of one vehicle, ordered by frame."""
        return self.tracks.loc[self.tracks["id"].to_numpy() == vehicle_id]


# ---------------------------------------------------------------------------------
# Discovery
# ---------------------------------------------------------------------------------

_NAME = re.compile(r"^(\d+)_(recordingMeta|tracksMeta|tracks)\.csv(\.gz|\.xz|\.bz2)?$")


def find_recordings(folder: Path | str) -> list[RecordingFiles]:
    """All complete recordings in ``folder``, sorted by id.

    Raises ``FileNotFoundError`` when the folder does not exist or holds none, and
    ``RecordingFormatError`` when a recording misses one of its three files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"recording folder {folder} does not exist")
    parts: dict[int, dict[str, Path]] = {}
    for path in folder.iterdir():
        m = _NAME.match(path.name)
        if m:
            parts.setdefault(int(m.group(1)), {})[m.group(2)] = path
    if not parts:
        raise FileNotFoundError(
            f"no highD recordings (NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv) in {folder}")
    out = []
    for rid in sorted(parts):
        p = parts[rid]
        for kind in ("recordingMeta", "tracksMeta", "tracks"):
            if kind not in p:
                raise RecordingFormatError(folder / f"{rid:02d}_{kind}.csv", "file is missing")
        out.append(RecordingFiles(rid, p["recordingMeta"], p["tracksMeta"], p["tracks"]))
    return out


# ---------------------------------------------------------------------------------
# Reading and validation
# ---------------------------------------------------------------------------------

def _read_csv(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    if not path.exists():
        raise RecordingFormatError(path, "file is missing")
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise RecordingFormatError(path, "file is empty") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise RecordingFormatError(path, f"not a valid CSV file ({exc})") from None
    df.columns = [str(c).strip() for c in df.columns]
    for col in columns:
        if col not in df.columns:
            raise RecordingFormatError(path, "column is missing", col)
    if df.empty:
        raise RecordingFormatError(path, "file has a header but no rows")
    return df


def _numeric(df: pd.DataFrame, path: Path, columns: tuple[str, ...],
             integer: tuple[str, ...] = ()) -> None:
    """Coerce columns to numbers in place; name the first offending row."""
    for col in columns:
        values = pd.to_numeric(df[col], errors="coerce")
        bad = values.isna() & df[col].notna() | df[col].isna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise RecordingFormatError(
                path, f"expected a number, got {df[col].iloc[row]!r} in data row {row + 1}", col)
        if col in integer:
            if not np.all(np.mod(values.to_numpy(dtype=float), 1.0) == 0.0):
                row = int(np.flatnonzero(np.mod(values.to_numpy(dtype=float), 1.0) != 0.0)[0])
                raise RecordingFormatError(
                    path, f"expected an integer, got {df[col].iloc[row]!r} in data row {row + 1}", col)
            df[col] = values.astype(np.int64)
        else:
            df[col] = values.astype(np.float64)


def parse_lane_markings(text: object, path: Path, column: str) -> np.ndarray:
    """Parse ``"8.51;12.59;16.43"`` into an ascending float array (at least 2 markings)."""
    parts = [p.strip() for p in str(text).split(";") if p.strip()]
    try:
        values = np.array([float(p) for p in parts], dtype=float)
    except ValueError:
        raise RecordingFormatError(
            path, f"lane markings must be numbers separated by ';', got {text!r}", column) from None
    if len(values) < 2:
        raise RecordingFormatError(path, f"need at least two lane markings, got {text!r}", column)
    if not np.all(np.isfinite(values)) or np.any(np.diff(values) <= 0):
        raise RecordingFormatError(path, f"lane markings must increase strictly, got {text!r}", column)
    return values


def read_recording(files: RecordingFiles | Path | str, recording_id: int | None = None) -> Recording:
    """Read and validate one recording.

    ``files`` is a ``RecordingFiles``, or a folder together with ``recording_id``.
    """
    if not isinstance(files, RecordingFiles):
        folder = Path(files)
        found = {f.recording_id: f for f in find_recordings(folder)}
        if recording_id is None:
            raise ValueError("recording_id is required when a folder is given")
        if recording_id not in found:
            raise FileNotFoundError(f"recording {recording_id} not in {folder} (have {sorted(found)})")
        files = found[recording_id]

    rmeta = _read_csv(files.recording_meta, RECORDING_META_COLUMNS)
    _numeric(rmeta, files.recording_meta, ("id", "frameRate", "speedLimit"), integer=("id",))
    row = rmeta.iloc[0]
    frame_rate = float(row["frameRate"])
    if frame_rate <= 0:
        raise RecordingFormatError(files.recording_meta, f"must be positive, got {frame_rate}", "frameRate")
    upper = parse_lane_markings(row["upperLaneMarkings"], files.recording_meta, "upperLaneMarkings")
    lower = parse_lane_markings(row["lowerLaneMarkings"], files.recording_meta, "lowerLaneMarkings")

    vehicles = _read_csv(files.tracks_meta, TRACKS_META_COLUMNS)
    _numeric(vehicles, files.tracks_meta,
             tuple(c for c in TRACKS_META_COLUMNS if c != "class"), integer=_INT_META_COLUMNS)
    bad_class = ~vehicles["class"].astype(str).str.strip().isin(_VEHICLE_CLASSES)
    if bad_class.any():
        r = int(np.flatnonzero(bad_class.to_numpy())[0])
        raise RecordingFormatError(files.tracks_meta,
                                   f"expected Car or Truck, got {vehicles['class'].iloc[r]!r}", "class")
    vehicles["class"] = vehicles["class"].astype(str).str.strip()
    bad_dir = ~vehicles["drivingDirection"].isin((1, 2))
    if bad_dir.any():
        r = int(np.flatnonzero(bad_dir.to_numpy())[0])
        raise RecordingFormatError(files.tracks_meta, f"expected 1 or 2, got "
                                   f"{vehicles['drivingDirection'].iloc[r]!r}", "drivingDirection")
    if vehicles["id"].duplicated().any():
        dup = int(vehicles.loc[vehicles["id"].duplicated(), "id"].iloc[0])
        raise RecordingFormatError(files.tracks_meta, f"vehicle id {dup} appears twice", "id")
    vehicles = vehicles.set_index("id", drop=False).sort_index()

    tracks = _read_csv(files.tracks, TRACKS_COLUMNS)
    _numeric(tracks, files.tracks, TRACKS_COLUMNS, integer=_INT_TRACK_COLUMNS)
    _check_ids(tracks, vehicles, files)
    tracks = tracks.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)

    x_extent = float(np.max(tracks["x"].to_numpy() + tracks["width"].to_numpy()))
    carriageways = {
        1: Carriageway(1, Road.of(np.sort(upper[0] + upper[-1] - upper)), x_extent),
        2: Carriageway(2, Road.of(lower), x_extent),
    }
    _add_road_frame(tracks, vehicles, carriageways, upper)
    speed_limit = float(row["speedLimit"])
    return Recording(
        recording_id=int(row["id"]), frame_rate_hz=frame_rate,
        speed_limit_mps=None if speed_limit < 0 else speed_limit,
        meta={k: row[k] for k in RECORDING_META_COLUMNS}, vehicles=vehicles, tracks=tracks,
        carriageways=carriageways, source=files.tracks.parent)


def _check_ids(tracks: pd.DataFrame, vehicles: pd.DataFrame, files: RecordingFiles) -> None:
    known = vehicles["id"].to_numpy()
    ids = tracks["id"].to_numpy()
    unknown = ~np.isin(ids, known)
    if unknown.any():
        raise RecordingFormatError(
            files.tracks, f"vehicle id {int(ids[unknown][0])} is not in {files.tracks_meta.name}", "id")
    for col in NEIGHBOUR_ID_COLUMNS:
        v = tracks[col].to_numpy()
        bad = (v != 0) & ~np.isin(v, known)
        if bad.any():
            raise RecordingFormatError(files.tracks, f"names vehicle {int(v[bad][0])}, which is not in "
                                       f"{files.tracks_meta.name}", col)
    counts = tracks.groupby("id")["frame"].agg(["size", "min", "max"])
    meta = vehicles.loc[counts.index]
    mismatch = (counts["size"].to_numpy() != meta["numFrames"].to_numpy()) | \
               (counts["min"].to_numpy() != meta["initialFrame"].to_numpy()) | \
               (counts["max"].to_numpy() != meta["finalFrame"].to_numpy())
    if mismatch.any():
        vid = int(counts.index[np.flatnonzero(mismatch)[0]])
        c, mrow = counts.loc[vid], vehicles.loc[vid]
        raise RecordingFormatError(
            files.tracks, f"vehicle {vid} has {c['size']} rows in frames {c['min']}..{c['max']}, but "
            f"{files.tracks_meta.name} says {mrow['numFrames']} in {mrow['initialFrame']}.."
            f"{mrow['finalFrame']}", "frame")
    if tracks.duplicated(["id", "frame"]).any():
        raise RecordingFormatError(files.tracks, "a vehicle appears twice in one frame", "frame")


def _add_road_frame(tracks: pd.DataFrame, vehicles: pd.DataFrame,
                    carriageways: dict[int, Carriageway], upper_raw: np.ndarray) -> None:
    """Add the road-frame columns in place (see the module docstring)."""
    direction = vehicles["drivingDirection"].reindex(tracks["id"]).to_numpy()
    d1 = direction == 1
    xc = tracks["x"].to_numpy() + tracks["width"].to_numpy() / 2.0
    yc = tracks["y"].to_numpy() + tracks["height"].to_numpy() / 2.0
    sign = np.where(d1, -1.0, 1.0)
    x_extent = carriageways[2].x_extent_m
    tracks["direction"] = direction.astype(np.int8)
    tracks["x_m"] = np.where(d1, x_extent - xc, xc)
    tracks["y_m"] = np.where(d1, upper_raw[0] + upper_raw[-1] - yc, yc)
    tracks["vx_mps"] = sign * tracks["xVelocity"].to_numpy()
    tracks["vy_mps"] = sign * tracks["yVelocity"].to_numpy()
    tracks["ax_mps2"] = sign * tracks["xAcceleration"].to_numpy()
    tracks["ay_mps2"] = sign * tracks["yAcceleration"].to_numpy()
    tracks["length_m"] = tracks["width"].to_numpy()
    tracks["width_m"] = tracks["height"].to_numpy()
    lane = np.full(len(tracks), -1, dtype=np.int64)
    for d, cw in carriageways.items():
        sel = direction == d
        lane[sel] = cw.lane_index(tracks["y_m"].to_numpy()[sel])
    tracks["lane"] = lane


def read_folder(folder: Path | str, ids: list[int] | None = None) -> list[Recording]:
    """Read every recording of a folder (or the given ids)."""
    files = find_recordings(folder)
    if ids is not None:
        missing = sorted(set(ids) - {f.recording_id for f in files})
        if missing:
            raise FileNotFoundError(f"recordings {missing} not in {folder}")
        files = [f for f in files if f.recording_id in set(ids)]
    return [read_recording(f) for f in files]


# ---------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------

def write_recording(folder: Path | str, recording_meta: Mapping[str, Any], tracks_meta: pd.DataFrame,
                    tracks: pd.DataFrame, compress: bool = False) -> RecordingFiles:
    """Write a recording in the official highD layout (column order as published).

    ``recording_meta`` must hold every recordingMeta column; lane markings may be
    given as sequences of floats.  With ``compress`` the files end in ``.csv.gz``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rid = int(recording_meta["id"])
    meta = dict(recording_meta)
    for key in ("upperLaneMarkings", "lowerLaneMarkings"):
        v = meta[key]
        if not isinstance(v, str):
            meta[key] = ";".join(f"{float(m):.2f}" for m in v)
    for name, cols in (("tracks", TRACKS_COLUMNS), ("tracksMeta", TRACKS_META_COLUMNS)):
        df = tracks if name == "tracks" else tracks_meta
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise ValueError(f"{name}: missing columns {missing}")
    ext = ".csv.gz" if compress else ".csv"
    paths = RecordingFiles(rid, folder / f"{rid:02d}_recordingMeta{ext}",
                           folder / f"{rid:02d}_tracksMeta{ext}", folder / f"{rid:02d}_tracks{ext}")
    pd.DataFrame([{c: meta[c] for c in RECORDING_META_COLUMNS}]).to_csv(paths.recording_meta, index=False)
    tracks_meta.loc[:, list(TRACKS_META_COLUMNS)].to_csv(paths.tracks_meta, index=False, float_format="%.2f")
    tracks.loc[:, list(TRACKS_COLUMNS)].to_csv(paths.tracks, index=False, float_format="%.2f")
    return paths
