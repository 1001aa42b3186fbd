"""Dataclass fields become CLI options whose help is the field docstring."""

from __future__ import annotations

import argparse

import pytest

from training.config import DQNConfig
from training.dataclass_cli import add_dataclass_arguments, dataclass_from_args, field_docs


def test_every_dqn_field_has_a_docstring() -> None:
    docs = field_docs(DQNConfig)
    assert set(docs) == set(DQNConfig.__dataclass_fields__)
    assert docs["learning_rate"] == "Adam learning rate."


def test_round_trip_through_argparse() -> None:
    p = argparse.ArgumentParser()
    add_dataclass_arguments(p, DQNConfig)
    help_text = " ".join(p.format_help().split())
    assert "Adam learning rate. (default: 0.0005)" in help_text
    args = p.parse_args(["--total-steps", "123", "--no-double-dqn", "--hidden", "32", "16"])
    cfg = dataclass_from_args(DQNConfig, args)
    assert (cfg.total_steps, cfg.double_dqn, cfg.hidden) == (123, False, (32, 16))
    assert dataclass_from_args(DQNConfig, p.parse_args([])) == DQNConfig()


def test_bad_values_are_refused() -> None:
    with pytest.raises(ValueError, match="gamma"):
        DQNConfig(gamma=1.5)
    with pytest.raises(ValueError, match="total_steps"):
        DQNConfig(total_steps=0)


def test_a_refused_option_is_named_as_the_user_typed_it() -> None:
    p = argparse.ArgumentParser()
    add_dataclass_arguments(p, DQNConfig)
    with pytest.raises(ValueError, match=r"^--shield must be none or gap-rule, got 'rules'$"):
        dataclass_from_args(DQNConfig, p.parse_args(["--shield", "rules"]))
    with pytest.raises(ValueError, match=r"^--gamma must be in \[0, 1\], got 1.5$"):
        dataclass_from_args(DQNConfig, p.parse_args(["--gamma", "1.5"]))
