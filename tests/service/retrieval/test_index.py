"""Index selection by size, each index kind, maneuver sub-indexes."""

from __future__ import annotations

import faiss
import numpy as np
import pytest

from client.models import ACTION_ORDER, Action
from service.retrieval.index import IndexConfig, ManeuverIndexes, build_index, index_kind


def test_auto_picks_exact_when_small_and_ivf_when_large() -> None:
    cfg = IndexConfig(flat_max=1000)
    assert cfg.resolve(1000) == "flat"
    assert cfg.resolve(1001) == "ivf"
    assert IndexConfig(kind="hnsw").resolve(10) == "hnsw"
    x = np.random.default_rng(0).normal(size=(1500, 8)).astype(np.float32)
    assert index_kind(build_index(x[:500], cfg)) == "flat"
    assert index_kind(build_index(x, cfg)) == "ivf"
    assert index_kind(build_index(x, IndexConfig(kind="hnsw"))) == "hnsw"


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="choose one of"):
        IndexConfig(kind="annoy")
    with pytest.raises(ValueError, match="hnsw_m"):
        IndexConfig(hnsw_m=0)
    with pytest.raises(ValueError, match="finite"):
        build_index(np.array([[np.nan, 1.0]], dtype=np.float32))


@pytest.mark.parametrize("kind", ["flat", "ivf", "hnsw"])
def test_each_kind_finds_the_true_neighbours(kind: str) -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5000, 16)).astype(np.float32)
    q = x[:50] + rng.normal(scale=0.01, size=(50, 16)).astype(np.float32)
    index = build_index(x, IndexConfig(kind=kind, ivf_nprobe=32, hnsw_ef_search=128))
    assert index_kind(index) == kind
    d, i = index.search(q, 3)
    assert np.mean(i[:, 0] == np.arange(50)) >= 0.95  # the perturbed point itself
    exact = faiss.IndexFlatL2(16)
    exact.add(x)
    d_true, _ = exact.search(q, 3)
    assert np.all(d[:, 0] >= d_true[:, 0] - 1e-4)  # squared L2, never better than exact


def test_maneuver_search_returns_only_that_maneuver() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(3000, 6)).astype(np.float32)
    codes = rng.integers(0, 3, size=3000).astype(np.int8)
    idx = ManeuverIndexes.build(x, codes, IndexConfig(kind="flat"))
    q = rng.normal(size=(20, 6)).astype(np.float32)
    for code, action in enumerate(ACTION_ORDER):
        d, rows = idx.search(q, 5, action)
        assert np.all(codes[rows] == code)
        # Same as brute force over that maneuver's rows.
        sel = np.flatnonzero(codes == code)
        brute = sel[np.argsort(((x[sel][None] - q[:, None]) ** 2).sum(-1), axis=1)[:, :5]]
        np.testing.assert_array_equal(rows, brute)
    d_all, rows_all = idx.search(q, 5)
    assert set(codes[rows_all.ravel()]) == {0, 1, 2}


def test_empty_maneuver_gives_no_rows(tmp_path) -> None:
    x = np.random.default_rng(3).normal(size=(100, 4)).astype(np.float32)
    idx = ManeuverIndexes.build(x, np.full(100, 2, dtype=np.int8))  # LK only
    d, rows = idx.search(x[:2], 3, Action.LLC)
    assert np.all(rows == -1)
    idx.save(tmp_path)
    back = ManeuverIndexes.load(tmp_path)
    np.testing.assert_array_equal(back.search(x[:5], 3)[1], idx.search(x[:5], 3)[1])
    with pytest.raises(ValueError, match="dimensions"):
        idx.search(np.zeros((1, 5), dtype=np.float32), 3)
