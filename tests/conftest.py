"""Shared fixtures: paths of the hand-written recording and helpers to corrupt copies of it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

FIXTURES = Path(__file__).parent / "sim" / "fixtures"


@pytest.fixture
def highd_min_dir() -> Path:
    """A three-vehicle recording written by hand in the official highD layout."""
    return FIXTURES / "highd_min"


@pytest.fixture
def highd_copy(tmp_path: Path, highd_min_dir: Path) -> Path:
    """A writable copy of the hand-written recording, for corrupting."""
    dst = tmp_path / "rec"
    shutil.copytree(highd_min_dir, dst)
    return dst
