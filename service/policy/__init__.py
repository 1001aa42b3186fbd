"""The DQN decision policy (the paper's high-level planner: LLC / RLC / LK).

Serving: ``load_policy(DEFAULT_CHECKPOINT).decide(obs)``.  Training and evaluation are
offline tools (``highwayllm train dqn`` / ``highwayllm train evaluate``) that import the
simulator; nothing heavy is imported here.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from service.policy.policy import DQNPolicy

DEFAULT_CHECKPOINT: Path = Path(__file__).resolve().parent / "checkpoints" / "dqn.pt"
"""The shipped checkpoint (see ``checkpoints/README.md`` for how it was trained)."""


def load_policy(path: Path | str = DEFAULT_CHECKPOINT) -> DQNPolicy:
    """Load and validate a checkpoint; the returned policy is thread-safe.

    Raises ``FileNotFoundError`` when the file is missing and ``ValueError`` (naming the
    mismatch) when it was saved for another observation layout, size or action order.
    The policy's ``version`` is ``dqn-<obs version>-<sha256 of the file, 12 hex>``.
    """
    from service.policy.checkpoint import file_digest, load_checkpoint
    from service.policy.network import NumpyQNetwork
    from service.policy.policy import DQNPolicy

    cfg, net = load_checkpoint(path)
    version = f"dqn-{cfg.obs_version}-{file_digest(path)}"
    return DQNPolicy(NumpyQNetwork(net.state_dict()), version=version, config=cfg)


__all__ = ["DEFAULT_CHECKPOINT", "load_policy"]
