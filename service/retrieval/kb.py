"""The knowledge base: windows + normalisation + FAISS indexes, as versioned artefacts.

``build_from_windows(windows, config)`` fits the feature normalisation, vectorises the
windows (numeric features or text embeddings) and indexes them, one sub-index per
maneuver (``training.kb.build_knowledge_base`` cuts the windows from recordings first).
The writer and the reader of the artefact format live here together.  ``KnowledgeBase`` implements
``service.ports.Retriever``.

Artefact folder (default ``artifacts/kb`` relative to the working directory)::

    manifest.json        format version, KB version (config + data hash), config,
                         feature names, counts, index kinds, build time
    normalisation.npz    per-feature mean / std / weights and the feature names
    meta.npz             per window: maneuver, futures, source, a few raw state values
    index_all.faiss      all windows
    index_LLC.faiss ...  one per maneuver, with maneuver_ids.npz mapping to windows

``KnowledgeBase.load`` refuses a folder written in another format version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import faiss
import numpy as np

from client.models import ACTION_ORDER, Action, Observation
from service.ports import Neighbour
from service.retrieval.embed import TEXT_MODEL_NAME, TextEmbedConfig, TextEmbedder
from service.retrieval.features import FEATURE_NAMES, Normaliser, col, from_observation
from service.retrieval.index import IndexConfig, ManeuverIndexes
from service.retrieval.windows import WindowConfig, Windows

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Layout version of the artefact folder; bump when files or their meaning change."""

EMBEDDINGS: tuple[str, ...] = ("numeric", "text")
DEFAULT_KB_DIR = Path("artifacts/kb")

#: Raw state values kept per window (``Neighbour.state``), for prompts.
STATE_KEYS: tuple[str, ...] = ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "lane_offset_m",
                               "front_gap_m", "back_gap_m", "preceding_vx_mps")


class KnowledgeBaseFormatError(ValueError):
    """An artefact folder that this code cannot read (missing files, other format version)."""


@dataclass(frozen=True)
class KBConfig:
    """Everything that defines a knowledge base besides its recordings."""

    window: WindowConfig = field(default_factory=WindowConfig)
    index: IndexConfig = field(default_factory=IndexConfig)
    embedding: str = "numeric"  # numeric features or text embeddings (all-MiniLM-L6-v2)
    feature_weights: tuple[tuple[str, float], ...] = ()  # (feature name, weight) pairs, 1 otherwise
    text: TextEmbedConfig = field(default_factory=TextEmbedConfig)

    def __post_init__(self) -> None:
        if self.embedding not in EMBEDDINGS:
            raise ValueError(f"embedding {self.embedding!r}: choose one of {', '.join(EMBEDDINGS)}")
        for name, _ in self.feature_weights:
            try:
                col(name)
            except KeyError as exc:  # a user error: the CLI reports ValueErrors in one line
                raise ValueError(exc.args[0]) from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KBConfig:
        return cls(window=WindowConfig(**d["window"]), index=IndexConfig(**d["index"]),
                   embedding=d["embedding"],
                   feature_weights=tuple((str(n), float(w)) for n, w in d["feature_weights"]),
                   text=TextEmbedConfig(**d["text"]))


def _digest(config: KBConfig, windows: Windows) -> str:
    """KB version: hash of the format, config, feature definition and window data."""
    h = hashlib.sha256()
    h.update(json.dumps({"format": FORMAT_VERSION, "config": config.to_dict(), "features": FEATURE_NAMES,
                         "text_model": TEXT_MODEL_NAME if config.embedding == "text" else None},
                        sort_keys=True).encode())
    for arr in (windows.raw, windows.maneuver, windows.future_dx_m, windows.future_dy_m,
                windows.recording_id, windows.vehicle_id, windows.frame):
        h.update(np.ascontiguousarray(arr).tobytes())
    return f"kb{FORMAT_VERSION}-{h.hexdigest()[:12]}"


class KnowledgeBase:
    """Retriever over a built knowledge base (``service.ports.Retriever``).

    ``search`` is safe to call from several threads: FAISS searches only read the
    index, and each call pins FAISS to one OpenMP thread (latency paths on shared
    cores are faster and steadier that way).
    """

    def __init__(self, config: KBConfig, normaliser: Normaliser, indexes: ManeuverIndexes,
                 meta: dict[str, np.ndarray], version: str, manifest: dict[str, Any] | None = None,
                 embedder: TextEmbedder | None = None) -> None:
        self.config = config
        self.normaliser = normaliser
        self.indexes = indexes
        self.meta = meta
        self.version = version
        self.plan_step_s = config.window.plan_step_s
        self.horizon_steps = config.window.horizon_steps
        self.manifest = manifest or {}
        self._embedder = None
        if config.embedding == "text":
            self._embedder = embedder or TextEmbedder(config.text)

    def __len__(self) -> int:
        return len(self.meta["maneuver"])

    @property
    def dim(self) -> int:
        return self.indexes.dim

    # -- vectorising ------------------------------------------------------------------
    def vectorise(self, raw: np.ndarray, progress: bool = False) -> np.ndarray:
        """Index-space vectors of raw feature rows ((n, FEATURE_DIM) or (FEATURE_DIM,))."""
        raw = np.asarray(raw, dtype=np.float32)
        if self._embedder is not None:
            out = self._embedder.embed_raw(raw, progress=progress)
            return out[0] if raw.ndim == 1 else out
        return self.normaliser(raw)

    def features(self, obs: Observation) -> np.ndarray:
        """Float32 vector of shape (dim,): normalised features, or the text embedding."""
        return self.vectorise(from_observation(obs))

    # -- searching --------------------------------------------------------------------
    def search_batch(self, vectors: np.ndarray, k: int = 3,
                     maneuver: Action | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(squared distances, window rows) of shape (m, k); rows -1 where fewer exist."""
        faiss.omp_set_num_threads(1)
        return self.indexes.search(vectors, k, maneuver)

    def search(self, features: np.ndarray, k: int = 3, maneuver: Action | None = None) -> list[Neighbour]:
        """The k nearest windows (of ``maneuver`` only, when given), nearest first."""
        f = np.asarray(features, dtype=np.float32)
        if f.shape != (self.dim,):
            raise ValueError(f"features must have shape ({self.dim},), got {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError("features must be finite")
        d, rows = self.search_batch(f[None, :], k, maneuver)
        return [self.neighbour(int(r), float(dist)) for r, dist in zip(rows[0], d[0]) if r >= 0]

    def neighbour(self, row: int, distance: float) -> Neighbour:
        """The ``Neighbour`` of window ``row``."""
        m = self.meta
        state = {key: float(m["state"][row, i]) for i, key in enumerate(STATE_KEYS)}
        return Neighbour(
            distance=distance, maneuver=ACTION_ORDER[int(m["maneuver"][row])],
            future_dx_m=tuple(float(v) for v in m["future_dx_m"][row]),
            future_dy_m=tuple(float(v) for v in m["future_dy_m"][row]),
            source=f"{int(m['recording_id'][row])}/{int(m['vehicle_id'][row])}/{int(m['frame'][row])}",
            state=state)

    # -- artefacts --------------------------------------------------------------------
    def save(self, path: Path | str = DEFAULT_KB_DIR) -> Path:
        """Write the artefact folder (replacing an older knowledge base there) and return it."""
        path = Path(path)
        if path.exists() and (not path.is_dir() or (any(path.iterdir()) and
                                                    not (path / "manifest.json").exists())):
            raise ValueError(f"refusing to write the knowledge base to {path}: it exists and is not "
                             f"a knowledge-base folder (no manifest.json); choose another --out")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        self.indexes.save(tmp)
        # allow_pickle named (np.load reads with it off anyway): numpy's stubs match a ** dict to it
        np.savez(tmp / "normalisation.npz", allow_pickle=False, **self.normaliser.to_arrays())
        np.savez(tmp / "meta.npz", allow_pickle=False, **self.meta, state_keys=np.array(STATE_KEYS))
        manifest = dict(self.manifest, format_version=FORMAT_VERSION, version=self.version,
                        config=self.config.to_dict(), feature_names=list(FEATURE_NAMES), dim=self.dim,
                        n_windows=len(self), index_kinds=self.indexes.kinds())
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
        # Swap in the new folder in one rename, so a reader never sees half a KB.
        if path.exists():
            old = path.parent / f".{path.name}.old-{os.getpid()}"
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old)
        else:
            tmp.rename(path)
        log.info("saved knowledge base %s (%d windows) to %s", self.version, len(self), path)
        return path

    @classmethod
    def load(cls, path: Path | str = DEFAULT_KB_DIR) -> KnowledgeBase:
        """Load an artefact folder written by ``save``; refuses other format versions."""
        path = Path(path)
        mf = path / "manifest.json"
        if not mf.exists():
            raise FileNotFoundError(f"no knowledge base at {path} (no manifest.json); build one with "
                                    f"`highwayllm kb build --out {path}`")
        try:
            manifest = json.loads(mf.read_text())
        except json.JSONDecodeError as exc:
            raise KnowledgeBaseFormatError(f"{mf}: not valid JSON ({exc})") from None
        found = manifest.get("format_version")
        if found != FORMAT_VERSION:
            raise KnowledgeBaseFormatError(
                f"knowledge base at {path} has format version {found!r}, this code reads version "
                f"{FORMAT_VERSION}: rebuild it with `highwayllm kb build --out {path}`")
        if tuple(manifest.get("feature_names", ())) != FEATURE_NAMES:
            raise KnowledgeBaseFormatError(
                f"knowledge base at {path} was built with other features; rebuild it with "
                f"`highwayllm kb build --out {path}`")
        for name in ("normalisation.npz", "meta.npz", "maneuver_ids.npz", "index_all.faiss"):
            if not (path / name).exists():
                raise KnowledgeBaseFormatError(f"knowledge base at {path} is incomplete: {name} is missing")
        config = KBConfig.from_dict(manifest["config"])
        with np.load(path / "normalisation.npz") as z:
            normaliser = Normaliser.from_arrays(dict(z))
        with np.load(path / "meta.npz") as z:
            meta = {k: z[k] for k in z.files if k != "state_keys"}
        indexes = ManeuverIndexes.load(path)
        if indexes.dim != manifest["dim"] or indexes.all.ntotal != len(meta["maneuver"]):
            raise KnowledgeBaseFormatError(f"knowledge base at {path} is inconsistent: the index holds "
                                           f"{indexes.all.ntotal} x {indexes.dim}, the metadata "
                                           f"{len(meta['maneuver'])} windows of dim {manifest['dim']}")
        indexes.set_search_params(config.index)
        return cls(config, normaliser, indexes, meta, manifest["version"], manifest)


def build_from_windows(windows: Windows, config: KBConfig = KBConfig(), progress: bool = True,
                       manifest: dict[str, Any] | None = None) -> KnowledgeBase:
    """Normalise, vectorise and index already-cut windows."""
    if len(windows) == 0:
        raise ValueError("no windows to build a knowledge base from")
    normaliser = Normaliser.fit(windows.raw, dict(config.feature_weights))
    embedder = None
    if config.embedding == "text":
        embedder = TextEmbedder(config.text)
        vectors = embedder.embed_raw(windows.raw, progress=progress)
    else:
        vectors = normaliser(windows.raw)
    indexes = ManeuverIndexes.build(vectors, windows.maneuver, config.index, progress=progress)
    meta = {
        "maneuver": windows.maneuver, "future_dx_m": windows.future_dx_m, "future_dy_m": windows.future_dy_m,
        "recording_id": windows.recording_id, "vehicle_id": windows.vehicle_id, "frame": windows.frame,
        "state": windows.raw[:, [col(k) for k in STATE_KEYS]].astype(np.float32)}
    info = dict(manifest or {}, built_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                counts={a.value: n for a, n in windows.counts().items()})
    return KnowledgeBase(config, normaliser, indexes, meta, _digest(config, windows), info, embedder)
