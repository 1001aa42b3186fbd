"""The highD reader: official layout, road frame, round trip, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sim.data.highd import RecordingFormatError, find_recordings, read_recording, write_recording


def test_reads_hand_written_recording(highd_min_dir: Path) -> None:
    rec = read_recording(find_recordings(highd_min_dir)[0])
    assert rec.recording_id == 1 and rec.frame_rate_hz == 25 and rec.speed_limit_mps is None
    assert len(rec.vehicles) == 3 and len(rec.tracks) == 9
    assert rec.vehicles.loc[2, "class"] == "Truck"
    car = rec.track(1)
    # Box centre: x + width/2, y + height/2.
    assert car["x_m"].iloc[0] == pytest.approx(100.0 + 4.85 / 2)
    assert car["y_m"].iloc[0] == pytest.approx(25.0 + 2.12 / 2)
    assert car["vx_mps"].iloc[0] == pytest.approx(30.0)
    # Lower carriageway 21.00;24.96;28.80: y = 26.06 is the right lane (index 1).
    assert list(car["lane"]) == [1, 1, 1]


def test_direction_one_is_rotated_into_the_road_frame(highd_min_dir: Path) -> None:
    rec = read_recording(highd_min_dir, recording_id=1)
    truck = rec.track(2)
    x_extent = 300.0 + 16.02  # furthest box edge of the recording
    assert rec.carriageways[1].x_extent_m == pytest.approx(x_extent)
    assert truck["x_m"].iloc[0] == pytest.approx(x_extent - (300.0 + 16.02 / 2))
    # Moving towards -x in the image becomes forward motion; lateral signs flip too.
    assert truck["vx_mps"].iloc[0] == pytest.approx(22.0)
    assert truck["vy_mps"].iloc[0] == pytest.approx(0.2)
    assert truck["ax_mps2"].iloc[0] == pytest.approx(0.1)
    assert np.all(np.diff(truck["x_m"].to_numpy()) > 0), "forward motion increases x"
    # Upper markings 8.51;12.59;16.43 reflected: the median (16.43) becomes the smallest y.
    np.testing.assert_allclose(rec.carriageways[1].road.markings_y_m, [8.51, 12.35, 16.43])
    # The truck drives next to the outer edge (y = 8.51 in the image): the right lane.
    assert truck["y_m"].iloc[0] == pytest.approx(8.51 + 16.43 - 11.25)
    assert list(truck["lane"]) == [1, 1, 1]


def test_round_trip_through_writer(tmp_path: Path, highd_min_dir: Path) -> None:
    rec = read_recording(highd_min_dir, recording_id=1)
    write_recording(tmp_path, rec.meta, rec.vehicles.reset_index(drop=True), rec.tracks, compress=True)
    again = read_recording(find_recordings(tmp_path)[0])
    cols = ["x_m", "y_m", "vx_mps", "vy_mps", "lane", "precedingId"]
    pd.testing.assert_frame_equal(again.tracks[cols], rec.tracks[cols], check_dtype=False)
    np.testing.assert_allclose(again.carriageways[2].road.markings_y_m, rec.carriageways[2].road.markings_y_m)


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("file", "old", "new", "column", "problem"),
    [
        ("01_tracks.csv", ",laneId", ",lane", "laneId", "column is missing"),
        ("01_tracks.csv", "1,1,100.00,", "1,1,abc,", "x", "expected a number"),
        ("01_tracks.csv", "1,1,100.00,25.00,4.85,2.12,30.00,0.10,0.20,0.00,300.00,100.00,40.00,1.33,13.33,27.00,3,",
         "1,1,100.00,25.00,4.85,2.12,30.00,0.10,0.20,0.00,300.00,100.00,40.00,1.33,13.33,27.00,9,",
         "precedingId", "not in 01_tracksMeta.csv"),
        ("01_tracks.csv", "3,3,147.01", "4,3,147.01", "frame", "says 3 in 1..3"),
        ("01_tracksMeta.csv", ",Truck,", ",Bus,", "class", "expected Car or Truck"),
        ("01_tracksMeta.csv", "1,3,3,Car,2,", "1,3,3,Car,3,", "drivingDirection", "expected 1 or 2"),
        ("01_recordingMeta.csv", "21.00;24.96;28.80", "21.00;x;28.80", "lowerLaneMarkings", "must be numbers"),
        ("01_recordingMeta.csv", "8.51;12.59;16.43", "8.51;16.43;12.59", "upperLaneMarkings", "increase strictly"),
    ],
)
def test_malformed_input_names_file_column_and_problem(
        highd_copy: Path, file: str, old: str, new: str, column: str, problem: str) -> None:
    _edit(highd_copy / file, old, new)
    with pytest.raises(RecordingFormatError) as err:
        read_recording(highd_copy, recording_id=1)
    assert err.value.file.name == file
    assert err.value.column == column
    assert problem in str(err.value)


def test_empty_and_headerless_files(highd_copy: Path) -> None:
    (highd_copy / "01_tracks.csv").write_text("")
    with pytest.raises(RecordingFormatError, match="01_tracks.csv: file is empty"):
        read_recording(highd_copy, recording_id=1)
    (highd_copy / "01_tracks.csv").write_text(",".join(["frame", "id"]) + "\n")
    with pytest.raises(RecordingFormatError, match="column 'x': column is missing"):
        read_recording(highd_copy, recording_id=1)


def test_missing_file_and_empty_folder(highd_copy: Path, tmp_path: Path) -> None:
    (highd_copy / "01_tracksMeta.csv").unlink()
    with pytest.raises(RecordingFormatError, match="01_tracksMeta.csv: file is missing"):
        find_recordings(highd_copy)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="no highD recordings"):
        find_recordings(empty)


@pytest.mark.parametrize("suffix", [".gz", ".xz", ".bz2"])
def test_compressed_recordings_are_found_and_read(tmp_path: Path, highd_min_dir: Path, suffix: str) -> None:
    rec = read_recording(highd_min_dir, recording_id=1)
    for src in highd_min_dir.iterdir():
        df = pd.read_csv(src)
        df.to_csv(tmp_path / (src.name + suffix), index=False)  # pandas infers the codec from the suffix
    again = read_recording(find_recordings(tmp_path)[0])
    np.testing.assert_allclose(again.tracks["x_m"], rec.tracks["x_m"])
