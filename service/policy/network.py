"""The Q-network: a small MLP from the encoded observation to one Q-value per action.

``QNetwork`` (torch) is what training optimises; ``NumpyQNetwork`` evaluates the same
weights with numpy for serving, where a single 37-float input makes torch's per-call
overhead dominate (see ``bench/policy.py`` for the measured figures).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

DEFAULT_HIDDEN: tuple[int, ...] = (128, 128)
"""Hidden layer widths of the shipped network."""


class QNetwork(nn.Module):
    """MLP ``obs_dim -> hidden... -> n_actions`` with ReLU; needs no environment to build."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = DEFAULT_HIDDEN) -> None:
        super().__init__()
        if obs_dim < 1 or n_actions < 1 or any(h < 1 for h in hidden):
            raise ValueError(f"QNetwork sizes must be positive: obs_dim={obs_dim}, "
                             f"n_actions={n_actions}, hidden={tuple(hidden)}")
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.hidden = tuple(int(h) for h in hidden)
        layers: list[nn.Module] = []
        width = obs_dim
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values of shape ``(batch, n_actions)`` for observations ``(batch, obs_dim)``."""
        q: torch.Tensor = self.net(x)
        return q


class NumpyQNetwork:
    """The same MLP evaluated with numpy (float32), from a ``QNetwork`` state dict.

    Pure and read-only after construction, so one instance may serve many threads.
    """

    def __init__(self, state_dict: Mapping[str, torch.Tensor | np.ndarray]) -> None:
        weights = sorted((k for k in state_dict if k.endswith(".weight")),
                         key=lambda k: int(k.split(".")[1]))
        if not weights:
            raise ValueError("state dict holds no linear layers")
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        for wk in weights:
            bk = wk[: -len("weight")] + "bias"
            w = np.ascontiguousarray(np.asarray(state_dict[wk], dtype=np.float32).T)  # (in, out)
            b = np.asarray(state_dict[bk], dtype=np.float32)
            self.layers.append((w, b))
        self.obs_dim = self.layers[0][0].shape[0]
        self.n_actions = self.layers[-1][0].shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Q-values for one observation ``(obs_dim,)`` or a batch ``(batch, obs_dim)``."""
        h = x
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h
