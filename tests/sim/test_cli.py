"""``highwayllm sim run`` end to end on a crafted recording folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from highwayllm.cli import main
from sim.scenes import TrackSpec, write_scene
from tests.sim.conftest import LANE_Y


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 30.0, LANE_Y[0], 32.0),
             TrackSpec(3, 80.0, LANE_Y[1], 22.0, length_m=16.0, width_m=2.5, vehicle_class="Truck"),
             TrackSpec(4, 5.0, LANE_Y[2], 26.0), TrackSpec(5, 50.0, LANE_Y[2], 25.0)]
    return write_scene(tmp_path / "rec", specs, n_frames=500, recording_id=7)


@pytest.mark.slow
def test_sim_run_prints_table_and_writes_render_and_json(folder: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = main(["sim", "run", "--recordings", str(folder), "--policy", "mobil", "--episodes", "3", "--seed", "1",
                 "--min-road-ahead-m", "100", "--render", str(out), "--render-every", "10",
                 "--json", str(tmp_path / "m.json")])
    assert code == 0
    text = capsys.readouterr().out
    assert "mean velocity [km/h]" in text and "ego_rear_end" in text and "policy mobil" in text
    assert (out / "episode.gif").read_bytes()[:3] == b"GIF"
    assert (out / "episode.png").exists() and (out / "trajectory.png").exists()
    assert len(list((out / "frames").glob("*.png"))) >= 2
    data = json.loads((tmp_path / "m.json").read_text())
    assert len(data["episodes"]) == 3 and data["aggregate"]["mean_speed_kmh"]["n"] == 3
    assert data["recordings"] == [7]


@pytest.mark.parametrize(("argv", "message"), [
    (["--ids", "5,x"], "comma-separated integers"),
    (["--episodes", "0"], "positive integer"),
    (["--policy", "dqn"], "invalid choice"),
])
def test_sim_run_rejects_bad_arguments(folder: Path, argv: list[str], message: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sim", "run", "--recordings", str(folder), *argv])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_sim_run_names_missing_recordings(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "run", "--recordings", str(folder), "--ids", "3"]) == 2
    assert "recordings [3] not in" in capsys.readouterr().err
    assert main(["sim", "run", "--recordings", str(folder / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_sim_run_render_episode_must_exist(folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sim", "run", "--recordings", str(folder), "--episodes", "2", "--min-road-ahead-m", "100",
            "--render", str(tmp_path / "r"), "--render-episode", "5"]
    assert main(argv) == 2
    assert "--render-episode must be in 0..1" in capsys.readouterr().err
