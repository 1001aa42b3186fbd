"""The replay simulator as a Gymnasium environment, so that any RL library can drive it.

    import gymnasium as gym
    env = gym.make("training.gym_env:HighwayLLM/Replay-v0", render_mode="rgb_array")

(the ``module:`` prefix imports this module, which registers the id; after ``import
training.gym_env`` plain ``gym.make("HighwayLLM/Replay-v0")`` works too).

* **Observation**: the shipped DQN's encoding of ``client.models.Observation``
  (``service.policy.encoding.encode``): ``Box(-1, 1, (OBS_DIM,), float32)``, so an agent
  trained here sees what the service's policy sees;
* **Action**: ``Discrete(3)``, an index into ``client.models.ACTION_ORDER`` (the
  meta-actions); an invalid lane change is executed as lane keeping and penalised;
* **Reward, termination**: ``training.env`` (the DQN's own: speed, collisions, headway,
  TTC, lane-change cost; a collision terminates, the end of the road or the time limit
  truncates);
* **info**: ``action_mask`` (bool over ``ACTION_ORDER``; with ``shield="gap-rule"`` it also leaves out
  the lane changes the service's gap rule rejects, ``service.policy.shield``), ``collisions`` (the kinds of
  this step's collisions, ``sim.collisions.CollisionKind`` values), ``at_fault``,
  ``reward_terms``, ``observation`` (the ``Observation``, e.g. to ask the service), and at
  the end ``episode`` (return, length, mean speed, lane changes) and ``termination``;
* ``reset(seed=...)`` draws the (recording, ego) episode from the pool with the
  environment's seeded generator; ``options={"episode": (recording_id, ego_id)}`` picks
  one (to compare agents on the same episodes as ``highwayllm train evaluate``);
* ``render()`` with ``render_mode="rgb_array"``: the top-down frame of ``sim.render``
  (H x W x 3, uint8).

By default the episodes come from the shipped sample's training recordings.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from client.models import ACTION_ORDER
from service.policy.encoding import OBS_DIM
from sim.data.highd import Recording
from sim.data.sample import Split
from sim.episode import EpisodeConfig
from training.config import RewardConfig
from training.env import HighwayEnv

ENV_ID = "HighwayLLM/Replay-v0"


def _sample(split: Split) -> dict[int, Recording]:
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings

    recs = [read_recording(f) for f in sample_recordings(split)]
    return {r.recording_id: r for r in recs}


class ReplayHighwayEnv(gym.Env[np.ndarray, np.int64]):
    """Replayed highD-format traffic around one controlled ego; one step = one decision period."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, recordings: Mapping[int, Recording] | None = None, *, split: Split = "train",
                 episode_config: EpisodeConfig | None = None, reward: RewardConfig | None = None,
                 render_mode: str | None = None, shield: str = "none") -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.render_mode = render_mode
        cfg = episode_config or EpisodeConfig(record_trace=False)
        self._env = HighwayEnv(recordings if recordings is not None else _sample(split),
                               episode_config=cfg, reward=reward, shield=shield)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / cfg.decision_period_s)}
        self.observation_space = spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
        self.action_space = spaces.Discrete(len(ACTION_ORDER))
        self._renderer: Any = None

    @property
    def pool(self) -> list[tuple[int, int]]:
        """The (recording id, ego id) episodes ``reset`` draws from."""
        return list(self._env.pool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        pair = (options or {}).get("episode")
        if pair is None:
            pair = self._env.pool[int(self.np_random.integers(len(self._env.pool)))]
        elif tuple(pair) not in set(self._env.pool):
            raise ValueError(f"options['episode'] {pair!r} is not in the pool (see .pool)")
        obs, info = self._env.reset(pair=(int(pair[0]), int(pair[1])))
        return obs, {**info, "episode_id": tuple(pair), "collisions": [], "at_fault": False}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(int(action)):
            raise ValueError(f"action must be an integer in [0, {len(ACTION_ORDER)}), got {action!r}")
        obs, reward, terminated, truncated, info = self._env.step(int(action))
        kinds = [c.kind for c in info["outcome"].collisions]
        info["collisions"] = [k.value for k in kinds]
        info["at_fault"] = any(k.at_fault for k in kinds)
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # rgb_array only
        if self.render_mode is None:
            gym.logger.warn("render() without render_mode: make the env with render_mode='rgb_array'")
            return None
        if self._env.episode is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from sim.render import Renderer

            self._renderer = Renderer()
        return np.asarray(self._renderer.frame(self._env.episode))

    def close(self) -> None:
        self._renderer = None


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="training.gym_env:ReplayHighwayEnv")
