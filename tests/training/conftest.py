"""Crafted highD-format scenes for the training tests (three lanes, direction 2)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from sim.data.highd import Recording  # noqa: E402
from sim.scenes import TrackSpec, build_scene  # noqa: E402

#: Lane centres [m] of the crafted lower carriageway (markings 21, 24.75, 28.5, 32.25); lane 0 = left.
LANE_Y = (22.875, 26.625, 30.375)

SceneFactory = Callable[[Sequence[TrackSpec], int], Recording]


@pytest.fixture
def scene(tmp_path: Path) -> SceneFactory:
    """``scene(specs, n_frames)`` -> Recording written under tmp_path and read back."""
    counter = iter(range(1000))

    def make(specs: Sequence[TrackSpec], n_frames: int) -> Recording:
        return build_scene(tmp_path / f"scene{next(counter)}", specs, n_frames)

    return make
