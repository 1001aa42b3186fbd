"""FAISS L2 indexes of the knowledge base, chosen for the size, one per maneuver.

* ``flat``: ``IndexFlatL2``, exact; the default up to ``IndexConfig.flat_max``.
* ``ivf``: ``IndexIVFFlat`` (inverted lists over ``nlist`` k-means cells, ``nprobe``
  visited per query); the default above it.
* ``hnsw``: ``IndexHNSWFlat`` (graph, M links per node), searched with ``ef_search``
  candidates; on request.

Why IVF for large: on this project's windows (``bench/retrieval.py``, 2 shared cores,
one query thread) IVF with nprobe 8 / 16 reached recall@3 0.98 / 1.00 at 1M windows
with a p50 of 0.14 / 0.17 ms per query and builds in 25 s, while HNSW (M=32,
efConstruction=40) took 290 s to build and reached only 0.79 at efSearch=128
(0.30 ms); at 100k windows even efConstruction=200 stayed below IVF (0.97).
Consecutive windows of one vehicle are near-duplicates, which HNSW graphs handle poorly.

``ManeuverIndexes`` keeps the all-windows index plus one sub-index per maneuver, so
that a maneuver-restricted search is an ordinary search in a smaller index (no
filtering, no over-fetching).  All indexes return squared L2 distances.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import faiss
import numpy as np
from tqdm import tqdm

from client.models import ACTION_ORDER, Action

log = logging.getLogger(__name__)

INDEX_KINDS: tuple[str, ...] = ("auto", "flat", "ivf", "hnsw")


@dataclass(frozen=True)
class IndexConfig:
    """Which FAISS index to build and how to search it."""

    kind: str = "auto"  # auto | flat | ivf | hnsw
    flat_max: int = 50_000  # auto: exact search up to this many vectors, IVF above
    hnsw_m: int = 32  # HNSW links per node
    hnsw_ef_construction: int = 64  # HNSW candidates while building
    hnsw_ef_search: int = 64  # HNSW candidates per query (recall vs latency)
    ivf_nlist: int = 0  # IVF cells; 0 = about 4 * sqrt(n)
    ivf_nprobe: int = 16  # IVF cells visited per query
    ivf_train_max: int = 160_000  # k-means training sample size (39 points per cell at 1M windows)
    seed: int = 0  # k-means seed

    def __post_init__(self) -> None:
        if self.kind not in INDEX_KINDS:
            raise ValueError(f"index kind {self.kind!r}: choose one of {', '.join(INDEX_KINDS)}")
        for name in ("flat_max", "hnsw_m", "hnsw_ef_construction", "hnsw_ef_search", "ivf_nprobe",
                     "ivf_train_max"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.ivf_nlist < 0:
            raise ValueError(f"ivf_nlist must be >= 0 (0 = automatic), got {self.ivf_nlist}")

    def resolve(self, n: int) -> str:
        """The concrete index kind for ``n`` vectors (``auto`` picks by size)."""
        if self.kind != "auto":
            return self.kind
        return "flat" if n <= self.flat_max else "ivf"

    def nlist_for(self, n: int) -> int:
        nlist = self.ivf_nlist or int(round(4 * np.sqrt(n)))
        # k-means needs some training points per cell; FAISS warns below 39.
        return int(max(1, min(nlist, min(n, self.ivf_train_max) // 39)))


def build_index(vectors: np.ndarray, config: IndexConfig = IndexConfig()) -> faiss.Index:
    """An L2 index over ``vectors`` (n, d), of the kind ``config`` resolves to for n."""
    x = np.ascontiguousarray(vectors, dtype=np.float32)
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"vectors must be a finite (n, d) matrix, got shape {x.shape}")
    n, d = x.shape
    kind = config.resolve(n)
    if kind == "flat" or n == 0:
        index: faiss.Index = faiss.IndexFlatL2(d)
    elif kind == "hnsw":
        index = faiss.IndexHNSWFlat(d, config.hnsw_m, faiss.METRIC_L2)
        index.hnsw.efConstruction = config.hnsw_ef_construction
        index.hnsw.efSearch = config.hnsw_ef_search
    elif kind == "ivf":
        nlist = config.nlist_for(n)
        index = faiss.IndexIVFFlat(faiss.IndexFlatL2(d), d, nlist, faiss.METRIC_L2)
        index.cp.seed = config.seed
        rng = np.random.default_rng(config.seed)
        train = x if n <= config.ivf_train_max else x[rng.choice(n, config.ivf_train_max, replace=False)]
        index.train(train)
        index.nprobe = min(config.ivf_nprobe, nlist)
    else:  # pragma: no cover - IndexConfig validates kind
        raise ValueError(kind)
    if n:
        index.add(x)
    log.debug("built %s index over %d x %d", kind, n, d)
    return index


def index_kind(index: faiss.Index) -> str:
    """``flat`` / ``ivf`` / ``hnsw`` of a built index."""
    if isinstance(index, faiss.IndexHNSW):
        return "hnsw"
    if isinstance(index, faiss.IndexIVF):
        return "ivf"
    return "flat"


def set_search_params(index: faiss.Index, config: IndexConfig) -> None:
    """Apply the query-time parameters of ``config`` (efSearch / nprobe) to an index."""
    if isinstance(index, faiss.IndexHNSW):  # index_kind "hnsw"
        index.hnsw.efSearch = config.hnsw_ef_search
    elif index_kind(index) == "ivf":
        ivf = faiss.extract_index_ivf(index)
        ivf.nprobe = min(config.ivf_nprobe, ivf.nlist)


class ManeuverIndexes:
    """The all-windows index plus one sub-index per maneuver.

    ``ids[a]`` maps positions in maneuver ``a``'s sub-index to window rows.
    """

    def __init__(self, all_index: faiss.Index, sub: Mapping[Action, faiss.Index],
                 ids: Mapping[Action, np.ndarray]) -> None:
        self.all = all_index
        self.sub = dict(sub)
        self.ids = {a: np.asarray(v, dtype=np.int64) for a, v in ids.items()}
        self.dim = int(all_index.d)

    @classmethod
    def build(cls, vectors: np.ndarray, maneuver_codes: np.ndarray,
              config: IndexConfig = IndexConfig(), progress: bool = False) -> ManeuverIndexes:
        """Index ``vectors``; ``maneuver_codes`` are indexes into ``ACTION_ORDER``."""
        if len(vectors) != len(maneuver_codes):
            raise ValueError(f"{len(vectors)} vectors but {len(maneuver_codes)} maneuver codes")
        bar = tqdm(total=1 + len(ACTION_ORDER), desc="indexes", unit="index", disable=not progress)
        all_index = build_index(vectors, config)
        bar.update()
        sub, ids = {}, {}
        for code, action in enumerate(ACTION_ORDER):
            rows = np.flatnonzero(maneuver_codes == code)
            ids[action] = rows
            sub[action] = build_index(vectors[rows], config)
            bar.update()
        bar.close()
        return cls(all_index, sub, ids)

    def search(self, queries: np.ndarray, k: int,
               maneuver: Action | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(squared distances, window rows), each (m, k); rows are -1 where fewer than k exist."""
        q = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        if q.shape[1] != self.dim:
            raise ValueError(f"query has {q.shape[1]} dimensions, the index {self.dim}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if maneuver is None:
            return self.all.search(q, k)
        index = self.sub[Action(maneuver)]
        if index.ntotal == 0:
            return np.full((len(q), k), np.inf, dtype=np.float32), np.full((len(q), k), -1, dtype=np.int64)
        d, local = index.search(q, k)
        ids = self.ids[Action(maneuver)]
        return d, np.where(local >= 0, ids[np.clip(local, 0, None)], -1)

    def set_search_params(self, config: IndexConfig) -> None:
        for index in (self.all, *self.sub.values()):
            set_search_params(index, config)

    def kinds(self) -> dict[str, str]:
        return {"all": index_kind(self.all), **{a.value: index_kind(i) for a, i in self.sub.items()}}

    def save(self, folder: Path) -> None:
        faiss.write_index(self.all, str(folder / "index_all.faiss"))
        for a, index in self.sub.items():
            faiss.write_index(index, str(folder / f"index_{a.value}.faiss"))
        # allow_pickle named (np.load reads with it off anyway): numpy's stubs match a ** dict to it
        np.savez(folder / "maneuver_ids.npz", allow_pickle=False, **{a.value: v for a, v in self.ids.items()})

    @classmethod
    def load(cls, folder: Path) -> ManeuverIndexes:
        all_index = faiss.read_index(str(folder / "index_all.faiss"))
        sub = {a: faiss.read_index(str(folder / f"index_{a.value}.faiss")) for a in ACTION_ORDER}
        with np.load(folder / "maneuver_ids.npz") as z:
            ids = {a: z[a.value] for a in ACTION_ORDER}
        return cls(all_index, sub, ids)
