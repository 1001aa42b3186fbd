"""The DQN's training environment: replayed highD-format traffic around a controlled ego.

Each ``step`` is one decision period of ``sim.episode.Episode``: the chosen meta-action
is carried out by the simulator (IDM longitudinal, PID lateral, at the recording's
25 Hz) while the recorded vehicles follow their tracks.  ``reset`` draws the next
(recording, ego) pair from the episode pool (by default every candidate ego of the
recordings given, which the CLI restricts to the TRAINING recordings).

Reward per decision (all weights in :class:`RewardConfig`):

* ``+ speed_weight * clip((mean_speed - min_speed) / (target_speed - min_speed), 0, 1)``:
  progress at high speed (the offset makes the few m/s between lanes a clear signal);
* ``- collision_penalty`` when the ego causes a collision (rear-ends someone, side-swipes,
  leaves the road), ``- rear_ended_penalty`` when a replayed car runs into it (replayed
  cars do not react, so this is only partly the ego's doing: cutting in closely);
* ``- lane_change_cost`` per lane change started;
* ``- headway_penalty * (1 - THW / thw_safe)`` when the minimum time headway of the
  period is below ``thw_safe_s``, and ``- ttc_penalty * (1 - TTC / ttc_safe)`` when the
  minimum time-to-collision is below ``ttc_safe_s``;
* ``- rule_veto_penalty`` when a lane change starts that the service's gap rule rejects
  (``service.safety.gap_acceptance``, the default ``PlannerConfig``: gaps, a car alongside and the
  5 s prediction): the change still runs, so the policy alone learns the safety layer's veto
  from a signal at every such request instead of only from the rare collision that follows;
* ``- invalid_action_penalty`` for an invalid action (a lane change towards a lane that
  does not exist, or one the simulator refuses), which the simulator executes as LK.
  The DQN never picks one (invalid actions are masked at decision time, in exploration
  and in the bootstrap target), so this only matters to other callers.

Built with ``shield="gap-rule"`` (``service.policy.shield``), the lane changes the gap rule rejects
are not valid actions either: the mask leaves them out of exploration, the greedy choice and the
bootstrap target, so ``rule_veto_penalty`` never applies (no vetoed change starts).

Termination: a collision *terminates* the episode (a true end: no bootstrap); reaching
the end of the recorded road or the time limit *truncates* it (the MDP goes on, DQN
bootstraps).  ``info`` always holds ``action_mask`` (bool over ``ACTION_ORDER``) and,
at the end of an episode, ``episode`` (return, length, mean speed, collision, lane
changes, termination code). Built with a ``teacher`` (``Observation -> Action | None``, e.g.
``sim.policies.MobilPolicy``, or :func:`teacher_by_name`), ``info`` also holds ``teacher_action``:
the index of the teacher's action in the state just observed (LK where the teacher's action is not
valid there, -1 where the teacher has no opinion), for DQfD's imitation term (``training.dqn``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from client.models import ACTION_ORDER, Action, Observation
from service.policy.encoding import OBS_DIM, action_mask, encode
from service.policy.shield import check_shield, rule_vetoes, shield_mask
from sim.collisions import CollisionKind
from sim.data.highd import Recording
from sim.episode import DecisionOutcome, Episode, EpisodeConfig
from sim.sampling import candidate_egos, sample_episodes
from training.config import RewardConfig

log = logging.getLogger(__name__)

def reward_terms(outcome: DecisionOutcome, cfg: RewardConfig, rule_vetoed: bool = False) -> dict[str, float]:
    """The reward of one decision period, term by term (their sum is the reward); ``rule_vetoed``:
    the gap rule rejected the lane change this period started (:func:`rule_vetoes`)."""
    kinds = [c.kind for c in outcome.collisions]
    # A replayed car's cut-in costs the collision penalty, as it did when every side contact
    # counted at fault (the checkpoints were trained so): the policy can keep out of a merging
    # car's way, the replayed car cannot keep out of the ego's.
    hit = any(k is not CollisionKind.REAR_ENDED for k in kinds)
    rear_ended = (not hit) and CollisionKind.REAR_ENDED in kinds
    thw = outcome.min_thw_s
    ttc = outcome.min_ttc_s
    return {
        "speed": cfg.speed_weight * float(np.clip((outcome.mean_speed_mps - cfg.min_speed_mps)
                                                  / (cfg.target_speed_mps - cfg.min_speed_mps), 0.0, 1.0)),
        "collision": -cfg.collision_penalty * hit - cfg.rear_ended_penalty * rear_ended,
        "lane_change": -cfg.lane_change_cost * bool(outcome.lane_change_started),
        "headway": (-cfg.headway_penalty * (1.0 - max(thw, 0.0) / cfg.thw_safe_s)
                    if thw is not None and np.isfinite(thw) and thw < cfg.thw_safe_s else 0.0),
        "ttc": (-cfg.ttc_penalty * (1.0 - max(ttc, 0.0) / cfg.ttc_safe_s)
                if ttc is not None and np.isfinite(ttc) and ttc < cfg.ttc_safe_s else 0.0),
        "invalid": -cfg.invalid_action_penalty * bool(outcome.invalid_action),
        "rule_veto": -cfg.rule_veto_penalty * bool(rule_vetoed and outcome.lane_change_started),
    }


def valid_mask(episode: Episode, obs: Observation, shield: str = "none") -> np.ndarray:
    """Valid actions over ``ACTION_ORDER``: the target lane exists (the serving mask), the
    simulator accepts the action now and ``shield`` allows it (``service.policy.shield``)."""
    allowed = set(episode.valid_actions())
    sim_mask = np.array([a in allowed for a in ACTION_ORDER], bool)
    mask = action_mask(obs) & sim_mask & shield_mask(obs, shield)
    mask[ACTION_ORDER.index(Action.LK)] = True
    return mask


#: Teachers for DQfD's imitation term by name (``DQNConfig.imitation_teacher``).
TEACHERS = ("mobil", "mobil-lane-changes")


def teacher_by_name(name: str) -> Callable[[Observation], Action | None]:
    """A teacher by name: ``mobil``, IDM + MOBIL's action in every state; ``mobil-lane-changes``,
    only the lane changes MOBIL starts that the service's gap rule accepts (no opinion elsewhere:
    the agent's own values decide when to keep its lane)."""
    from sim.policies import MobilPolicy

    mobil = MobilPolicy()
    if name == "mobil":
        return mobil
    if name != "mobil-lane-changes":
        raise ValueError(f"unknown teacher {name!r}; choose from {', '.join(TEACHERS)}")

    def lane_changes(obs: Observation) -> Action | None:
        a = mobil(obs)
        return a if a is not Action.LK and not rule_vetoes(obs, a) else None

    return lane_changes


class HighwayEnv:
    """Gym-style environment over ``sim.episode.Episode`` (actions are indices into ACTION_ORDER)."""

    obs_dim = OBS_DIM
    n_actions = len(ACTION_ORDER)

    def __init__(self, recordings: Mapping[int, Recording], *, n_episodes: int | None = None, seed: int = 0,
                 episode_config: EpisodeConfig | None = None, reward: RewardConfig | None = None,
                 pool: Sequence[tuple[int, int]] | None = None,
                 teacher: Callable[[Observation], Action | None] | None = None, shield: str = "none") -> None:
        if not recordings:
            raise ValueError("HighwayEnv needs at least one recording")
        self.recordings = dict(recordings)
        self.episode_config = episode_config or EpisodeConfig()
        self.reward_config = reward or RewardConfig()
        if pool is None and n_episodes is None:  # every candidate ego
            pool = [(rid, int(e)) for rid, rec in sorted(self.recordings.items())
                    for e in candidate_egos(rec, self.episode_config)]
        elif pool is None:
            assert n_episodes is not None  # the branch above
            pool = sample_episodes(list(self.recordings.values()), n_episodes, seed, self.episode_config)
        self.pool = [(int(r), int(e)) for r, e in pool]
        if not self.pool:
            raise ValueError("no candidate ego vehicles in the given recordings")
        missing = {r for r, _ in self.pool} - set(self.recordings)
        if missing:
            raise ValueError(f"episode pool names recordings not given: {sorted(missing)}")
        self.rng = np.random.default_rng(seed)
        self.teacher = teacher
        self.shield = check_shield(shield)
        self.episode: Episode | None = None
        self._obs: Observation | None = None  # what the policy saw at the current decision
        self.current: tuple[int, int] | None = None
        self._ret = 0.0
        self._len = 0
        self._speed_sum = 0.0
        self._lane_changes = 0

    def _info(self, obs: Observation) -> dict[str, Any]:
        assert self.episode is not None
        mask = valid_mask(self.episode, obs, self.shield)
        info: dict[str, Any] = {"action_mask": mask, "observation": obs}
        if self.teacher is not None:
            said = self.teacher(obs)
            a = -1 if said is None else ACTION_ORDER.index(said)
            info["teacher_action"] = a if a < 0 or mask[a] else ACTION_ORDER.index(Action.LK)
        return info

    def reset(self, seed: int | None = None, pair: tuple[int, int] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start the next episode: ``pair`` if given, else a random pool entry (re-seeded by ``seed``)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if pair is None:
            pair = self.pool[int(self.rng.integers(len(self.pool)))]
        rec_id, ego_id = pair
        self.episode = Episode(self.recordings[rec_id], ego_id, self.episode_config)
        self.current = (rec_id, ego_id)
        self._ret, self._len, self._speed_sum, self._lane_changes = 0.0, 0, 0.0, 0
        obs = self._obs = self.episode.observe()
        return encode(obs), self._info(obs)

    def step(self, action: int | Action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One decision period; returns (obs, reward, terminated, truncated, info)."""
        if self.episode is None or self.episode.done:
            raise RuntimeError("call reset() before step() and after an episode ends")
        act = action if isinstance(action, Action) else ACTION_ORDER[int(action)]
        assert self._obs is not None  # reset() observed it
        vetoed = self.reward_config.rule_veto_penalty > 0 and rule_vetoes(self._obs, act)
        outcome = self.episode.apply(act)
        terms = reward_terms(outcome, self.reward_config, vetoed)
        reward = float(sum(terms.values()))
        terminated = outcome.termination == "collision" or (
            bool(outcome.collisions) and outcome.done)
        truncated = outcome.done and not terminated
        self._ret += reward
        self._len += 1
        self._speed_sum += outcome.mean_speed_mps
        self._lane_changes += int(bool(outcome.lane_change_started))
        obs = self._obs = self.episode.observe()
        info = self._info(obs)
        info["reward_terms"] = terms
        info["outcome"] = outcome
        if outcome.done:
            kinds = [c.kind for c in outcome.collisions]
            info["episode"] = {
                "return": self._ret, "length": float(self._len),
                "mean_speed_mps": self._speed_sum / max(self._len, 1),
                "collision": float(bool(kinds)),
                "at_fault": float(any(k.at_fault for k in kinds)),
                "lane_changes": float(self._lane_changes),
            }
            info["termination"] = outcome.termination
        return encode(obs), reward, terminated, truncated, info
