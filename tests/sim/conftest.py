"""Helpers for simulator tests: crafted scenes written in highD format and read back."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from sim.data.highd import Recording  # noqa: E402
from sim.scenes import TrackSpec, build_scene  # noqa: E402

#: Lane centres [m] of the crafted three-lane lower carriageway (markings 21, 24.75, 28.5, 32.25).
LANE_Y = (22.875, 26.625, 30.375)

SceneFactory = Callable[..., Recording]


@pytest.fixture
def scene(tmp_path: Path) -> SceneFactory:
    """``scene(specs, n_frames, **kw)`` -> Recording, written under tmp_path."""
    counter = iter(range(1000))

    def make(specs: Sequence[TrackSpec], n_frames: int, **kwargs: object) -> Recording:
        return build_scene(tmp_path / f"scene{next(counter)}", specs, n_frames, **kwargs)

    return make
