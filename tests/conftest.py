"""Shared fixtures: paths of the hand-written recording and helpers to corrupt copies of it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
# One thread for torch / FAISS / BLAS: the machines are shared and small.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session", autouse=True)
def model_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Merged models (service.llm.merge) go to a folder of this test session, not the user's cache;
    the services the tests start inherit it, so the shipped adapter is merged once per session."""
    folder = tmp_path_factory.mktemp("model-cache")
    os.environ["HIGHWAYLLM_MODEL_CACHE"] = str(folder)
    return folder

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


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder with recording 1: eight vehicles, four lane changes (LLC, RLC, LLC, LLC on direction 1)."""
    from tests.synth_recording import write_synthetic_recording

    return write_synthetic_recording(tmp_path_factory.mktemp("synth"))


@pytest.fixture(scope="session")
def synth_rec(synth_dir: Path):  # -> sim.data.highd.Recording (imported lazily: client tests need no sim)
    from sim.data.highd import read_recording

    return read_recording(synth_dir, 1)
