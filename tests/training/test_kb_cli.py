"""``highwayllm kb build`` / ``kb query`` through ``main(argv)`` and one real subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from highwayllm.cli import main
from service.retrieval.kb import KnowledgeBase


@pytest.fixture(scope="module")
def built(synth_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "kb"
    assert main(["kb", "build", "--recordings", str(synth_dir), "--ids", "1", "--out", str(out),
                 "--stride", "5", "--index", "flat"]) == 0
    return out


def test_build_saves_a_loadable_knowledge_base(built: Path, capsys) -> None:
    kb = KnowledgeBase.load(built)
    assert len(kb) > 500 and kb.indexes.kinds()["all"] == "flat"
    assert kb.config.window.stride_frames == 5


def test_query_prints_the_neighbours(built: Path, synth_dir: Path, capsys) -> None:
    assert main(["kb", "query", "--kb", str(built), "--recordings", str(synth_dir), "--id", "1",
                 "--vehicle", "3", "--frame", "100", "--maneuver", "RLC"]) == 0
    out = capsys.readouterr().out
    assert "query 1/3/100" in out and "maneuver filter RLC" in out
    rows = [line for line in out.splitlines() if line.startswith("│") and "RLC" in line]
    assert len(rows) == 3 and "1/3/100" in rows[0]  # the window itself is nearest


def test_query_random_window(built: Path, synth_dir: Path, capsys) -> None:
    assert main(["kb", "query", "--kb", str(built), "--recordings", str(synth_dir), "--id", "1",
                 "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert "what the driver did:" in out and out.count("│ 1/") >= 3


def test_user_errors_get_one_line_and_exit_2(built: Path, synth_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["kb", "query", "--kb", str(built), "--recordings", str(synth_dir), "--id", "1",
                 "--vehicle", "3"]) == 2
    assert "--vehicle and --frame together" in capsys.readouterr().err
    assert main(["kb", "query", "--kb", str(built), "--recordings", str(synth_dir), "--id", "1",
                 "--vehicle", "3", "--frame", "9999"]) == 2
    assert "not in frame 9999" in capsys.readouterr().err
    assert main(["kb", "query", "--kb", str(tmp_path / "none")]) == 2
    assert "no knowledge base" in capsys.readouterr().err
    assert main(["kb", "build", "--ids", "5", "--out", str(tmp_path / "x")]) == 2
    assert "held out" in capsys.readouterr().err
    assert main(["kb", "build", "--recordings", str(synth_dir), "--ids", "1", "--out", str(tmp_path / "y"),
                 "--plan-step-s", "0.33"]) == 2
    assert "whole number of frames" in capsys.readouterr().err
    assert main(["kb", "build", "--recordings", str(synth_dir), "--ids", "1", "--out", str(tmp_path / "z"),
                 "--weight", "speed=2"]) == 2
    assert "unknown feature 'speed'" in capsys.readouterr().err


def test_feature_weights_reach_the_normalisation(synth_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "kbw"
    assert main(["kb", "build", "--recordings", str(synth_dir), "--ids", "1", "--out", str(out),
                 "--weight", "vy_mps=3", "--weight", "length_m=0"]) == 0
    kb = KnowledgeBase.load(out)
    from service.retrieval.features import col

    assert kb.normaliser.weights[col("vy_mps")] == 3.0 and kb.normaliser.weights[col("length_m")] == 0.0
    assert dict(kb.config.feature_weights) == {"vy_mps": 3.0, "length_m": 0.0}


def test_real_subprocess(built: Path, synth_dir: Path) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "highwayllm.cli", "kb", "query", "--kb", str(built),
                        "--recordings", str(synth_dir), "--id", "1", "--vehicle", "1", "--frame", "200"],
                       capture_output=True, text=True, env=env, timeout=120,
                       cwd=Path(__file__).resolve().parents[3])
    assert r.returncode == 0, r.stderr
    assert "1/1/200" in r.stdout and "LLC" in r.stdout
