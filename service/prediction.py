"""A short prediction of a proposed lane change: will the new follower have to brake hard?

The gap rule's thresholds (``service.safety``) look at one instant; most unsafe lane changes
of the rollout labels (``sim.labels``) are ones where the *new follower* would have to brake
harder than b_safe a second or three later, often because the ego itself slows behind a slower
new leader.  This predicts the next ``prediction_horizon_s`` from the observation alone:

* the others keep the acceleration the observation reports (``ax_mps2``; constant speed where
  it is not measured) until they stop: an accelerating new follower closes faster than its speed
  says, a braking leader slows the ego (on the held-out rollout labels constant acceleration caught
  16 more unsafe lane changes than constant speed for 2 more vetoes of safe ones: ``bench/safety.py``);
* the ego follows IDM (``client.idm``, the paper's parameters, as the simulator's ego does)
  behind the slower of its own leader and the target lane's leader until its centre crosses the
  marking (``lane_cross_s`` after the decision), behind the target lane's leader after;
* from ``lane_entry_s`` on (the ego's box enters the target lane) the new follower is behind the
  ego: its IDM acceleration there (``client.idm.imposed_acceleration``: its desired speed at least
  its own, as the labels have it) is what it would have to brake; the TTC of the new follower to
  the ego and of the ego to the new leader is watched too.
* when the sensors see less far back than the radar's range (``Observation.visible_behind_m``: a
  simulator at the start of a recorded section, where vehicles enter behind the ego unseen) and no
  new follower is in view, a *phantom* new follower is assumed at the edge of the view at the speed
  that lane is seen to flow at (``service.occlusion``).  At the ego's speed it lets the change
  run into the vehicles arriving (``scripts/phantom_speed.py``); a fixed fast one (130 km/h) vetoes
  changes into a lane that is queueing too (on the held-out labels 5 more unsafe lane changes caught
  for 88 more vetoes of safe ones, ``bench/safety.py``).

The lane change fails when the new follower would have to brake harder than ``b_safe_mps2``
(MOBIL's safety criterion, Kesting 2007, evaluated along the prediction as the labels evaluate it
along the rollout) or a TTC falls below ``critical_ttc_s``.  Timing: the simulator's PID lane
change moves the box's outer edge across the marking ~1.5 s after the decision and the centre
~2.1 s after (3.75 m lanes of the shipped sample, an ego starting on its lane centre); the
labels' horizon is 5 s, b_safe 4 m/s² (the paper's value), the critical TTC 1.5 s
(traffic-conflict studies).  None of these was fitted;
``bench/safety.py`` scores other entry / crossing times beside them.
What it cannot see: a vehicle that is not in the target lane's slots now (one cutting in from two
lanes over), a change of the others' acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from client.idm import IDMParams, idm_acceleration, imposed_acceleration
from client.models import Action, Observation, Slot, SurroundingVehicle
from service.occlusion import PHANTOM_LENGTH_M, phantom_follower
from service.scene import TARGET_LANE_SLOTS

INF = math.inf


@dataclass(frozen=True)
class PredictionConfig:
    """Horizon and thresholds of the prediction (module docstring says why these values)."""

    horizon_s: float = 5.0  # how far ahead [s]
    step_s: float = 0.1  # integration step [s] (the simulator's tick)
    lane_entry_s: float = 1.5  # the ego's box enters the target lane [s after the decision]
    lane_cross_s: float = 2.0  # the ego's centre crosses the marking: its old leader no longer counts [s]
    b_safe_mps2: float = 4.0  # the hardest braking a lane change may impose on the new follower [m/s2]
    critical_ttc_s: float = 1.5  # [s]
    constant_accel: bool = True  # the others at their measured acceleration; False: at constant speed
    phantom_follower: bool = True  # assume a new follower just out of view when the sensors see less far back
    phantom_length_m: float = PHANTOM_LENGTH_M  # its length [m] (a car; the wire model's range)
    phantom_speed_mps: float | None = None  # its speed [m/s]; None: the lane's (phantom_at_lane_speed)
    phantom_at_lane_speed: bool = True  # the faster of the ego's and the lane leader's speed; False: the ego's
    idm: IDMParams = IDMParams()

    def __post_init__(self) -> None:
        for name in ("horizon_s", "step_s", "b_safe_mps2", "critical_ttc_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PredictionConfig.{name} must be a positive finite number, got {v!r}")
        if not 0.5 < self.phantom_length_m <= 30.0:
            raise ValueError(f"PredictionConfig.phantom_length_m must be in (0.5, 30] m, got {self.phantom_length_m!r}")
        if self.phantom_speed_mps is not None and not 0.0 <= self.phantom_speed_mps <= 80.0:
            raise ValueError(f"PredictionConfig.phantom_speed_mps must be None or 0-80 m/s, "
                             f"got {self.phantom_speed_mps!r}")
        for name in ("lane_entry_s", "lane_cross_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PredictionConfig.{name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class ChangePrediction:
    """What the prediction of one lane change found."""

    follower_accel_mps2: float  # the lowest IDM acceleration of the new follower behind the ego [m/s2]; inf: none
    follower_accel_at_s: float | None  # when [s after the decision]
    min_ttc_s: float  # the lowest TTC of the new follower to the ego or of the ego to the new leader [s]; inf: none
    ttc_at_s: float | None
    ttc_with: str | None  # "new leader" or "new follower" ("leader" / "follower" for a return)
    phantom: bool = False  # the new follower was assumed (out of view), not observed
    follower: str = "new follower"  # what the reasons call it ("follower": the ego's own, for a return)

    def failed_check(self, cfg: PredictionConfig) -> str | None:
        """Which threshold the lane change fails: ``brake`` (the new follower's braking over b_safe)
        or ``ttc`` (under the critical TTC), the braking first; None when it passes."""
        if self.follower_accel_mps2 < -cfg.b_safe_mps2:
            return "brake"
        if self.min_ttc_s < cfg.critical_ttc_s:
            return "ttc"
        return None

    def failure(self, cfg: PredictionConfig) -> str | None:
        """Why the lane change fails the prediction, in words; None when it passes."""
        who = self.follower if not self.phantom else f"{self.follower} (assumed just out of view behind)"
        if self.failed_check(cfg) == "brake":
            return (f"the {who} would have to brake at {-self.follower_accel_mps2:.1f} m/s² "
                    f"{self.follower_accel_at_s:.1f} s from now (> b_safe {cfg.b_safe_mps2:g} m/s²)")
        if self.failed_check(cfg) == "ttc":
            with_ = who if self.ttc_with == self.follower else self.ttc_with
            return (f"TTC with the {with_} would fall to {self.min_ttc_s:.1f} s "
                    f"{self.ttc_at_s:.1f} s from now (< {cfg.critical_ttc_s:g} s)")
        return None


def _gap_m(rear_x_m: float, rear_len_m: float, front_x_m: float, front_len_m: float) -> float:
    return front_x_m - rear_x_m - (front_len_m + rear_len_m) / 2.0


def _at(o: SurroundingVehicle, t: float, constant_accel: bool) -> tuple[float, float]:
    """(x [m], speed [m/s]) of ``o`` ``t`` s from now at its measured acceleration (0 when not measured,
    or without ``constant_accel``); a braking vehicle stays where it stops."""
    a = o.ax_mps2 if constant_accel and o.ax_mps2 is not None else 0.0
    if a < 0.0 and o.vx_mps + a * t < 0.0:
        t_stop = -o.vx_mps / a
        return o.x_m + o.vx_mps * t_stop / 2.0, 0.0
    return o.x_m + (o.vx_mps + a * t / 2.0) * t, o.vx_mps + a * t


def predict_change(obs: Observation, action: Action, cfg: PredictionConfig = PredictionConfig(),
                   under_way: bool = False) -> ChangePrediction:
    """Predict ``action`` (LLC or RLC) from ``obs`` (module docstring).  ``under_way``: the change
    has started already, so the ego counts as entering the target lane now."""
    lead_slot, _, follow_slot = TARGET_LANE_SLOTS[action]
    return _predict(obs, obs.neighbour(lead_slot), obs.neighbour(follow_slot), follow_slot,
                    obs.neighbour(Slot.PRECEDING), 0.0 if under_way else cfg.lane_entry_s,
                    0.0 if under_way else cfg.lane_cross_s, cfg, "new")


def predict_return(obs: Observation, cfg: PredictionConfig = PredictionConfig()) -> ChangePrediction:
    """Predict an abort of the lane change under way: the ego heads back to the middle of its own lane
    (it has not crossed the marking yet), so its own leader and follower are the "new" ones, from now."""
    return _predict(obs, obs.neighbour(Slot.PRECEDING), obs.neighbour(Slot.FOLLOWING), Slot.FOLLOWING, None,
                    0.0, 0.0, cfg, "")


def _predict(obs: Observation, lead: SurroundingVehicle | None, follow: SurroundingVehicle | None,
             follow_slot: Slot, front: SurroundingVehicle | None, entry_s: float, cross_s: float,
             cfg: PredictionConfig, which: str) -> ChangePrediction:
    """The prediction of the ego entering the lane of ``lead`` / ``follow`` ``entry_s`` after now, behind
    the slower of ``lead`` and its own leader ``front`` until ``cross_s`` (module docstring); ``which``
    ("new" or "") prefixes the names of the leader and follower in the reasons."""
    ego = obs.ego
    leader_name, follower_name = f"{which} leader".strip(), f"{which} follower".strip()
    phantom = False
    if follow is None and cfg.phantom_follower:
        follow = phantom_follower(obs, follow_slot, lead, cfg.phantom_length_m, cfg.phantom_speed_mps,
                                  cfg.phantom_at_lane_speed)
        phantom = follow is not None
    x, v = ego.x_m, ego.vx_mps
    a_f, a_f_at, ttc, ttc_at, ttc_with = INF, None, INF, None, None
    for k in range(int(round(cfg.horizon_s / cfg.step_s))):
        t = k * cfg.step_s
        leaders: list[SurroundingVehicle] = [o for o in (lead, front if t < cross_s else None) if o is not None]
        accel = idm_acceleration(v, None, None, cfg.idm) if not leaders else INF
        for o in leaders:
            o_x, o_v = _at(o, t, cfg.constant_accel)
            gap = _gap_m(x, ego.length_m, o_x, o.length_m)
            accel = min(accel, idm_acceleration(v, gap, o_v, cfg.idm))
            if o is lead and gap > 0 and v > o_v and gap / (v - o_v) < ttc:
                ttc, ttc_at, ttc_with = gap / (v - o_v), t, leader_name
        if follow is not None and t >= entry_s - 1e-9:
            f_x, f_v = _at(follow, t, cfg.constant_accel)
            gap = _gap_m(f_x, follow.length_m, x, ego.length_m)
            a = imposed_acceleration(f_v, gap, v, cfg.idm)  # full braking when the boxes overlap
            if a < a_f:
                a_f, a_f_at = a, t
            if gap > 0 and f_v > v and gap / (f_v - v) < ttc:
                ttc, ttc_at, ttc_with = gap / (f_v - v), t, follower_name
        v = max(0.0, v + accel * cfg.step_s)
        x += v * cfg.step_s
    return ChangePrediction(a_f, a_f_at, ttc, ttc_at, ttc_with, phantom, follower_name)
