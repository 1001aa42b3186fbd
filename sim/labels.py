"""Ground truth for the safety layer: is a lane change safe?  Answered by counterfactual rollout.

At a decision the ego could change lanes, the episode is forked twice
(:meth:`sim.episode.Episode.fork`): one fork starts the lane change and keeps it going
(LK continues a change in progress), the other keeps the lane; both run for
``horizon_s`` among the same replayed traffic.  The lane change is **unsafe** when it
brings one of these hazards that keeping the lane does not:

* ``collision``: the lane-change fork collides (any kind; being rear-ended by the new
  follower is a cut-in the recorded driver never saw) while the keep-lane fork does not;
* ``ttc``: the minimum time to collision to the ego's leader, or of the new follower
  to the ego, falls below ``min_ttc_s`` and below the keep-lane fork's minimum;
* ``follower_brake``: the new follower in the target lane would have to brake harder
  than ``b_safe_mps2`` to follow the ego: its IDM acceleration behind the ego
  (``follower_idm``, with its desired speed at least its own: ``client.idm.imposed_acceleration``,
  so a follower faster than 130 km/h does not count its free-road deceleration) is below
  ``-b_safe_mps2`` at some tick after the ego's box enters the target lane.  This is MOBIL's
  safety criterion (``sim.control.mobil``) evaluated along the rollout instead of at one instant.

Thresholds (``LabelRule``), and why:

* ``horizon_s = 5``: a highway lane change takes 4-6 s from the first lateral motion
  to the settled lane (the ego's PID takes ~4 s, highD's drivers ~5 s); a hazard the
  change causes shows within that time, later ones belong to later decisions.
* ``min_ttc_s = 1.5``: the usual critical TTC for rear-end conflicts in traffic-conflict
  studies (1.5 s; van der Horst 1990, Vogel 2003); also the near-miss threshold of the
  robustness issue.
* ``b_safe_mps2 = 4``: the paper's safe deceleration (its IDM table) and MOBIL's
  b_safe (Kesting 2007).
* ``follower_idm``: the paper's IDM parameters, the same model as the ego's IDM and the
  MOBIL baseline's safety criterion, so the labels and the rule-based baselines judge
  the new follower alike.

Replayed vehicles do not react, so the keep-lane fork is the world as recorded; the
labels say what happens when the ego changes lanes into traffic that keeps doing what
it did (the follower-brake criterion stands in for the reaction the replay lacks).

``RolloutLabel.unseen_hazard``: the vehicle behind the hazard (the new follower that braked or
closed under the TTC threshold, the vehicle collided with) was not in the recording at the
decision: it entered the recorded section behind the ego afterwards.  No observation built
from the recording can show it (a real radar would see it on the road before the section), so
the label is right but no classifier of the observation can earn it; ``bench/safety.py``
scores recall with and without these windows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass

import numpy as np

from client.idm import IDMParams, imposed_acceleration
from client.models import Action, Observation
from sim.episode import Episode

INF = float("inf")

#: Names of the hazards (``RolloutLabel.causes``).
CAUSES = ("collision", "ttc", "follower_brake")


@dataclass(frozen=True)
class LabelRule:
    """Thresholds of the unsafe label (module docstring says why these values)."""

    horizon_s: float = 5.0  # rollout length [s]
    min_ttc_s: float = 1.5  # critical time to collision [s]
    b_safe_mps2: float = 4.0  # the strongest braking a lane change may impose on the new follower [m/s2]
    follower_idm: IDMParams = IDMParams()

    def __post_init__(self) -> None:
        for name in ("horizon_s", "min_ttc_s", "b_safe_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LabelRule.{name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class Rollout:
    """What one fork measured over the horizon."""

    collision: str | None  # kind of the first collision, None without
    collision_time_s: float | None  # after the decision [s]
    min_ttc_s: float  # to the ego's leader, and (lane change) of the new follower to the ego [s]
    follower_id: int | None = None  # the new follower that braked hardest (lane change only)
    follower_accel_mps2: float = INF  # its lowest IDM acceleration behind the ego [m/s2]
    duration_s: float = 0.0  # simulated [s] (shorter when the episode ended)
    collision_other_id: int | None = None  # the vehicle of the first collision (None: none, or off the road)
    follower_ttc_s: float = INF  # the lowest TTC of the new follower to the ego [s] (lane change only)
    follower_ttc_id: int | None = None  # whose it was


@dataclass(frozen=True)
class RolloutLabel:
    """Label of one lane change at one decision."""

    action: Action
    unsafe: bool
    causes: tuple[str, ...]
    lane_change: Rollout
    keep_lane: Rollout
    unseen_hazard: bool = False  # the hazard's vehicle entered the recording after the decision (docstring)


@dataclass
class _Follower:
    """Per-tick watch of the new follower in the target lane (an ``Episode.apply`` on_tick)."""

    target_lane: int
    boundary_y_m: float  # the marking between the origin and the target lane [m]
    to_left: bool
    idm: IDMParams
    accel_mps2: float = INF
    follower_id: int | None = None
    min_ttc_s: float = INF
    ttc_id: int | None = None

    def __call__(self, ep: Episode) -> None:
        ego = ep.ego
        edge = ego.y_m - ego.width_m / 2.0 if self.to_left else ego.y_m + ego.width_m / 2.0
        if (edge >= self.boundary_y_m) if self.to_left else (edge <= self.boundary_y_m):
            return  # the ego's box has not entered the target lane yet
        tr = ep.traffic()
        behind = (tr.lane == self.target_lane) & (tr.x_m < ego.x_m)
        if not behind.any():
            return
        idx = np.flatnonzero(behind)
        i = int(idx[np.argmax(tr.x_m[idx])])
        gap = ego.x_m - float(tr.x_m[i]) - (ego.length_m + float(tr.length_m[i])) / 2.0
        v_f = float(tr.vx_mps[i])
        # A box already overlapping is a collision (counted there); the IDM of a gap <= 0 means nothing.
        a = imposed_acceleration(v_f, gap, ego.vx_mps, self.idm) if gap > 0 else -self.idm.b_max_mps2
        if a < self.accel_mps2:
            self.accel_mps2, self.follower_id = a, int(tr.ids[i])
        closing = v_f - ego.vx_mps
        if gap > 0 and closing > 0 and gap / closing < self.min_ttc_s:
            self.min_ttc_s, self.ttc_id = gap / closing, int(tr.ids[i])


def _roll(ep: Episode, first: Action, horizon_s: float, watch: _Follower | None) -> Rollout:
    """Run ``first`` then LK until ``horizon_s`` has passed or the episode ends."""
    t0 = ep.time_s
    min_ttc = INF
    action = first
    while not ep.done and ep.time_s - t0 < horizon_s - 1e-9:
        out = ep.apply(action, on_tick=watch)
        action = Action.LK
        min_ttc = min(min_ttc, out.min_ttc_s)
        if out.collisions:
            c = out.collisions[0]
            return _rollout(c.kind.value, c.time_s - t0, min_ttc, watch, ep.time_s - t0, c.other_id)
    return _rollout(None, None, min_ttc, watch, ep.time_s - t0)


def _rollout(kind: str | None, t: float | None, min_ttc: float, watch: _Follower | None,
             duration_s: float, other_id: int | None = None) -> Rollout:
    if watch is None:
        return Rollout(kind, t, min_ttc, duration_s=duration_s, collision_other_id=other_id)
    return Rollout(kind, t, min(min_ttc, watch.min_ttc_s), watch.follower_id, watch.accel_mps2, duration_s,
                   other_id, watch.min_ttc_s, watch.ttc_id)


def _hazard_ids(lc: Rollout, causes: list[str], rule: LabelRule) -> set[int]:
    """The vehicles behind the hazards ``causes`` of the lane-change fork (the TTC only when it was
    the new follower's: the leader's TTC names no vehicle, and a leader is in view at the decision)."""
    out = set()
    if "collision" in causes and lc.collision_other_id is not None:
        out.add(lc.collision_other_id)
    if "follower_brake" in causes and lc.follower_id is not None:
        out.add(lc.follower_id)
    if "ttc" in causes and lc.follower_ttc_id is not None and lc.follower_ttc_s < rule.min_ttc_s:
        out.add(lc.follower_ttc_id)
    return out


def label_lane_change(ep: Episode, action: Action, rule: LabelRule = LabelRule()) -> RolloutLabel:
    """Label ``action`` (LLC or RLC) from the episode's state now; ``ep`` itself is not advanced.

    ValueError when the action is LK, a lane change is already under way, or the
    target lane does not exist.
    """
    if action is Action.LK:
        raise ValueError("only lane changes are labelled (LK is the counterfactual)")
    if ep.lane_change_in_progress:
        raise ValueError("a lane change is already under way")
    if action not in ep.valid_actions():
        raise ValueError(f"{action.value} is impossible from lane {ep.lane} of {ep.n_lanes}")
    to_left = action is Action.LLC
    target = ep.target_lane + (-1 if to_left else 1)
    m = ep.road.markings_y_m
    boundary = m[ep.target_lane] if to_left else m[ep.target_lane + 1]
    watch = _Follower(target, boundary, to_left, rule.follower_idm)
    present = set(ep.traffic().ids.tolist())
    lc = _roll(ep.fork(), action, rule.horizon_s, watch)
    lk = _roll(ep.fork(), Action.LK, rule.horizon_s, None)
    causes = []
    if lc.collision is not None and lk.collision is None:
        causes.append("collision")
    if lc.min_ttc_s < rule.min_ttc_s and lc.min_ttc_s < lk.min_ttc_s:
        causes.append("ttc")
    if lc.follower_accel_mps2 < -rule.b_safe_mps2:
        causes.append("follower_brake")
    unseen = bool(_hazard_ids(lc, causes, rule) - present)
    return RolloutLabel(action, bool(causes), tuple(causes), lc, lk, unseen)


#: A proposer: (episode, observation) -> the action it would take now.
Proposer = Callable[[Episode, Observation], Action]


@dataclass(frozen=True)
class Window:
    """One labelled decision: a lane change someone proposed (or could have) and its label."""

    recording_id: int
    ego_id: int
    time_s: float  # episode time of the decision [s]
    origin: str  # who proposed it: the proposer's name, or "alternative" (feasible, not proposed)
    observation: Observation
    label: RolloutLabel

    def to_json(self) -> dict[str, object]:
        lab = self.label
        return {"recording_id": self.recording_id, "ego_id": self.ego_id, "time_s": round(self.time_s, 3),
                "origin": self.origin, "action": lab.action.value, "unsafe": lab.unsafe, "causes": list(lab.causes),
                "unseen_hazard": lab.unseen_hazard,
                "lane_change": _finite(asdict(lab.lane_change)), "keep_lane": _finite(asdict(lab.keep_lane)),
                "observation": self.observation.model_dump(mode="json")}


def _finite(d: dict[str, object]) -> dict[str, object]:
    """JSON has no infinity: None stands for 'never' (no TTC conflict, no follower)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def label_episode(ep: Episode, proposer: Proposer, name: str, rule: LabelRule = LabelRule(),
                  alternatives: bool = True) -> Iterator[Window]:
    """Drive ``ep`` with ``proposer`` (closed loop: its actions run) and label, at every decision
    where no lane change is under way, its lane change (origin ``name``) and, with
    ``alternatives``, every other feasible lane change (origin ``"alternative"``).
    Windows with less than the horizon of replay left are skipped (their label would be cut short).
    """
    horizon_ticks = int(round(rule.horizon_s / ep.dt_s))
    while not ep.done:
        obs = ep.observe()
        proposed = proposer(ep, obs)
        if not ep.lane_change_in_progress and ep.replay.last_tick - ep.tick >= horizon_ticks:
            for action in (Action.LLC, Action.RLC):
                if action not in ep.valid_actions() or (action is not proposed and not alternatives):
                    continue
                label = label_lane_change(ep, action, rule)
                yield Window(ep.recording_id, ep.ego_id, ep.time_s, name if action is proposed else "alternative",
                             obs, label)
        ep.apply(proposed)


def recorded_driver(lookahead_s: float = 2.0) -> Proposer:
    """The recorded human's lane changes as proposals: LLC / RLC when the human's own track is in
    the lane to the left / right ``lookahead_s`` after now (and the ego is still in the lane the
    human started from), else LK.  An ego that follows these proposals changes lanes about when
    the human did, so its decision windows are the drivers' own lane changes."""

    tracks: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}  # (frames, lanes) per episode's human

    def propose(ep: Episode, obs: Observation) -> Action:
        key = (ep.recording_id, ep.ego_id)
        if key not in tracks:  # read once per episode, not at every decision
            track = ep.recording.track(ep.ego_id)
            tracks.clear()
            tracks[key] = (track["frame"].to_numpy(), track["lane"].to_numpy())
        frames, lanes = tracks[key]
        fps = ep.recording.frame_rate_hz
        now = ep.first_frame + int(round(ep.time_s * fps))
        later = now + int(round(lookahead_s * fps))
        i, j = np.searchsorted(frames, [now, later])
        if j >= len(frames) or i >= len(frames):
            return Action.LK
        here, there = int(lanes[i]), int(lanes[j])
        if here != ep.lane or here < 0 or there < 0 or there == here:
            return Action.LK
        return Action.LLC if there < here else Action.RLC

    return propose
