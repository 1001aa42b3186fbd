"""One CLI convention: every sub-command that reads recordings or drives episodes spells the shared
options the same way (sim.cli_args), and bad input gets one line that names an option that exists."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from highwayllm.cli import build_parser, main

#: Spellings the commands used before the convention; none may come back.
LEGACY = {"--recording", "--data", "--train-ids", "--max-time", "--min-road-ahead", "--decision-period",
          "--split", "--horizon"}
#: Commands that drive episodes: each has every episode option.
EPISODE_COMMANDS = {"sim run", "experiment", "train evaluate", "train dqn", "finetune labels"}
EPISODE_OPTIONS = {"--max-time-s", "--min-road-ahead-m", "--min-road-behind-m", "--continue-after-collision",
                   "--reactive"}


def _commands(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, argparse.ArgumentParser]:
    """Every leaf sub-command by its words, e.g. ``{"sim run": parser, ...}``."""
    out: dict[str, argparse.ArgumentParser] = {}
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return {prefix.strip(): parser}
    for name, sub in subs[0].choices.items():
        out |= _commands(sub, f"{prefix} {name}")
    return out


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings if o.startswith("--")}


COMMANDS = _commands(build_parser())


def test_the_walk_finds_the_commands() -> None:
    assert EPISODE_COMMANDS | {"kb build", "kb query", "train llm", "serve", "llm merge"} <= set(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_shared_options_have_one_spelling(name: str) -> None:
    COMMANDS[name].format_help()  # every help text renders (argparse %-formats it)
    opts = _options(COMMANDS[name])
    assert not opts & LEGACY, f"`{name}` uses a legacy spelling: {sorted(opts & LEGACY)}"
    if "--ids" in opts:
        assert "--recordings" in opts, f"`{name}` takes --ids without --recordings"
    # Durations carry their unit: an option about time, a period or a horizon ends in -s.
    timed = [o for o in opts if re.search(r"time|period|horizon", o) and not o.endswith("-steps")]
    assert all(o.endswith("-s") for o in timed), f"`{name}`: {timed}"
    if name in EPISODE_COMMANDS:
        assert EPISODE_OPTIONS <= opts, f"`{name}` lacks {sorted(EPISODE_OPTIONS - opts)}"
        assert {"--recordings", "--ids"} <= opts
        help_text = COMMANDS[name].format_help()
        assert "comma-separated recording ids" in help_text


@pytest.mark.parametrize("name", sorted(EPISODE_COMMANDS))
def test_every_episode_command_passes_its_episode_options_on(name: str) -> None:
    """What each episode option sets in the EpisodeConfig the command drives (sim.cli_args.episode_config)."""
    from sim.cli_args import episode_config

    argv = ["--max-time-s", "12", "--min-road-ahead-m", "150", "--min-road-behind-m", "200",
            "--continue-after-collision", "--reactive"]
    cfg = episode_config(COMMANDS[name].parse_args(argv))
    assert (cfg.max_time_s, cfg.min_road_ahead_m, cfg.min_road_behind_m, cfg.stop_on_collision, cfg.reactive) == \
        (12.0, 150.0, 200.0, False, True)
    assert episode_config(COMMANDS[name].parse_args([])).min_road_behind_m == 0.0


@pytest.mark.parametrize("argv", [
    ["experiment", "--modes", "idm", "--episodes", "1"],
    ["train", "evaluate", "--episodes", "1"],
    ["sim", "run", "--episodes", "1"],
    ["finetune", "labels", "--episodes", "1"],
])
def test_bad_recordings_get_one_line_naming_the_fix(argv: list[str], tmp_path: Path, highd_min_dir: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    out = ["--out", str(tmp_path / "out")] if argv[0] in ("experiment", "finetune") else []
    assert main([*argv, *out, "--recordings", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--recordings" in err and "no highD recordings" in err, err
    assert main([*argv, *out, "--recordings", str(highd_min_dir), "--ids", "99"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--ids" in err and "[99]" in err, err
    # The hand-written recording is a short section: no ego has 300 m of road ahead.
    assert main([*argv, *out, "--recordings", str(highd_min_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--min-road-ahead-m" in err, err
