"""Saving and loading Q-network weights together with the config they only make sense with.

A checkpoint is one ``torch.save`` file holding ``{"config": {...}, "state_dict": {...}}``
with only plain types and tensors (loaded with ``weights_only=True``).  Loading checks
the config against this code: observation version, sizes, normalisation scales and the
action order must all match, otherwise a ``ValueError`` names the mismatch; a network
trained on a different observation layout would otherwise silently give nonsense.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from client.models import ACTION_ORDER
from service.policy.encoding import OBS_DIM, OBS_VERSION, normalisation_config
from service.policy.network import QNetwork
from service.policy.shield import SHIELDS

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "highwayllm-dqn/1"


@dataclass(frozen=True)
class CheckpointConfig:
    """Everything needed to rebuild and trust a Q-network."""

    obs_version: str = OBS_VERSION
    obs_dim: int = OBS_DIM
    n_actions: int = len(ACTION_ORDER)
    hidden: tuple[int, ...] = (128, 128)
    action_order: tuple[str, ...] = tuple(a.value for a in ACTION_ORDER)
    normalisation: dict[str, float] = field(default_factory=normalisation_config)
    seed: int | None = None  # training seed
    hyperparameters: dict[str, Any] = field(default_factory=dict)  # the DQNConfig used
    training: dict[str, Any] = field(default_factory=dict)  # steps, wall time, recordings...
    shield: str = "none"  # service.policy.shield: the actions the network chooses among, trained and served
    format: str = CHECKPOINT_FORMAT

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["action_order"] = list(self.action_order)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CheckpointConfig:
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"checkpoint config has unknown fields {sorted(unknown)}")
        kw = dict(d)
        if "hidden" in kw:
            kw["hidden"] = tuple(int(h) for h in kw["hidden"])
        if "action_order" in kw:
            kw["action_order"] = tuple(kw["action_order"])
        return cls(**kw)


def _check_compatible(cfg: CheckpointConfig, path: Path) -> None:
    """Refuse a checkpoint this code cannot use, naming the first mismatch."""
    expected: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "obs_version": OBS_VERSION,
        "obs_dim": OBS_DIM,
        "n_actions": len(ACTION_ORDER),
        "action_order": tuple(a.value for a in ACTION_ORDER),
        "normalisation": normalisation_config(),
    }
    for name, want in expected.items():
        got = getattr(cfg, name)
        if got != want:
            raise ValueError(f"checkpoint {path}: {name} mismatch: checkpoint has {got!r}, "
                             f"this code expects {want!r}; retrain with `highwayllm train dqn`")
    if cfg.shield not in SHIELDS:
        raise ValueError(f"checkpoint {path}: unknown shield {cfg.shield!r}; this code knows {', '.join(SHIELDS)}")


def save_checkpoint(path: Path | str, net: QNetwork, config: CheckpointConfig) -> Path:
    """Write ``net``'s weights and ``config`` to ``path`` (parents created)."""
    path = Path(path)
    if (net.obs_dim, net.n_actions, net.hidden) != (config.obs_dim, config.n_actions, config.hidden):
        raise ValueError(f"network sizes {(net.obs_dim, net.n_actions, net.hidden)} disagree with config "
                         f"{(config.obs_dim, config.n_actions, config.hidden)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    try:  # plain JSON types only, so that weights_only loading (no pickled classes) works
        plain = json.loads(json.dumps(config.to_dict(), allow_nan=True))
    except TypeError as exc:
        raise ValueError(f"checkpoint config must hold plain JSON types: {exc}") from exc
    torch.save({"config": plain, "state_dict": state}, path)
    log.info("saved checkpoint %s", path)
    return path


def load_checkpoint(path: Path | str) -> tuple[CheckpointConfig, QNetwork]:
    """Load and validate a checkpoint; returns its config and the rebuilt network (eval mode).

    Raises ``FileNotFoundError`` when missing and ``ValueError`` when the file is not a
    checkpoint of this format or its config does not match this code.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a corrupt/foreign file
        raise ValueError(f"checkpoint {path}: not a readable torch checkpoint ({exc})") from exc
    if not isinstance(blob, dict) or "config" not in blob or "state_dict" not in blob:
        raise ValueError(f"checkpoint {path}: expected a dict with 'config' and 'state_dict'")
    cfg = CheckpointConfig.from_dict(blob["config"])
    _check_compatible(cfg, path)
    net = QNetwork(cfg.obs_dim, cfg.n_actions, cfg.hidden)
    try:
        net.load_state_dict(blob["state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"checkpoint {path}: weights do not fit the configured network ({exc})") from exc
    net.eval()
    return cfg, net


def file_digest(path: Path | str, n_hex: int = 12) -> str:
    """Short SHA-256 of a file, used in the model version string."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:n_hex]
