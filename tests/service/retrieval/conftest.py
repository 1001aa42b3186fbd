"""Fixtures of the retrieval tests: a synthetic recording with lane changes, and its windows."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One thread for torch / FAISS / BLAS: the machines are shared and small.
os.environ.setdefault("OMP_NUM_THREADS", "1")

from sim.data.highd import Recording, read_recording  # noqa: E402
from tests.service.retrieval.synth import write_synthetic_recording  # noqa: E402


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder with recording 1: eight vehicles, four lane changes (LLC, RLC, LLC, LLC on direction 1)."""
    return write_synthetic_recording(tmp_path_factory.mktemp("synth"))


@pytest.fixture(scope="session")
def synth_rec(synth_dir: Path) -> Recording:
    return read_recording(synth_dir, 1)
