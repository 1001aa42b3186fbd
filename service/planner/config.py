"""Tunables of the planner, its validation and the safety check (one frozen dataclass), and the
prompts both send to an LLM."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal, get_args

from service.llm.prompt_styles import PromptSpec
from service.prediction import PredictionConfig

#: What the safety layer does to an abort's return whose lane fails the gap rule (PlannerConfig).
AbortReturn = Literal["always", "way-back", "never"]
ABORT_RETURN: tuple[str, ...] = get_args(AbortReturn)
#: The shipped judge's operating point: its "safe" counts from this probability of safe up (PlannerConfig).
JUDGE_MIN_P_SAFE = 0.58


@dataclass(frozen=True)
class PlannerConfig:
    """Limits and tolerances; every field is in SI units as its name says."""

    plan_step_s: float = 1.0  # spacing of the three waypoints [s]
    # Kinematic limits checked on the implied accelerations (second differences).
    max_accel_mps2: float = 3.5  # longitudinal acceleration [m/s2]
    max_decel_mps2: float = 8.0  # longitudinal braking [m/s2] (emergency braking of a car ~9)
    max_lat_accel_mps2: float = 3.0  # lateral acceleration [m/s2] (lane changes use 0.5-2)
    # Forward progress: |x_k - x_0 - vx * t_k| <= rel * vx * t_k + abs.
    progress_rel_tol: float = 0.25
    progress_abs_tol_m: float = 2.0
    # Road: the box must stay within the outer markings, with this tolerance [m].
    road_tol_m: float = 0.3
    # Maneuver consistency: a lane change must move at least this far laterally by t3 [m],
    # and y may step back against the maneuver by at most this much [m].
    min_lane_change_dy_m: float = 0.5
    lateral_backtrack_tol_m: float = 0.2
    # Lane keeping: the box centre stays within the ego lane's markings widened by this [m].
    lane_keep_tol_m: float = 0.2
    # Neighbour overlap: boxes at the waypoint times, grown by these margins [m].
    overlap_margin_x_m: float = 0.5
    overlap_margin_y_m: float = 0.1
    # Fallback planner.
    lane_change_duration_s: float = 4.0  # min-jerk lateral profile to the target lane centre [s]
    lane_keep_duration_s: float = 3.0  # return to the lane centre when keeping the lane [s]
    neighbour_lateral_weight: float = 0.5  # share of the neighbours' dy in the lateral blend
    limit_margin: float = 0.9  # the fallback uses this share of the limits, leaving headroom
    # The fallback keeps at least min_front_gap_m + front_headway_s * vx to a leader predicted
    # at constant velocity (the IDM's s0 + v T).
    min_front_gap_m: float = 2.0  # [m]
    front_headway_s: float = 0.5  # [s] (half the IDM time gap: replanning every tick tightens it)
    # Safety check: deterministic gap acceptance in the target lane (see service.safety).
    min_gap_m: float = 2.0  # bumper gap to the new leader and follower [m]
    # The instantaneous thresholds, used when the prediction is off (safety_prediction=False).
    min_lead_headway_s: float = 1.0  # gap / ego speed to the new leader [s]
    min_follow_headway_s: float = 0.5  # gap / follower speed to the new follower [s]
    min_ttc_s: float = 4.0  # time to collision with the new leader or follower when closing [s]
    # Whether a failed gap acceptance vetoes a lane change the LLM agreed with (True), or the
    # LLM's agreement alone decides (False; the paper's rule).  Without an LLM it always decides.
    safety_gap_rule: bool = True
    # Whether a lane change under way (the client's LaneGeometry.changing_to) is aborted when its
    # target lane fails the gap rule again (service.safety).
    safety_abort: bool = True
    # Whether that abort also needs the way back into the ego's lane to pass the gap rule
    # (service.safety.return_acceptance); when it fails too the change goes on.  An abort into a lane
    # that has filled in behind the ego is no safer than the change it calls off.
    safety_abort_way_back: bool = False
    # What that abort does to an abort's return (LaneGeometry.returning) whose lane fails the rule:
    # "always" aborts it again, "way-back" only when the lane it called off passes the rule now,
    # "never" lets the return run to its end.  Aborting a return turns the ego back into a lane the
    # layer has just called off; the three measure alike (scripts/abort_ablation.py): by then both
    # lanes hold a vehicle beside the ego.
    safety_abort_return: AbortReturn = "always"
    # Whether the RL's own abort of a change under way (the opposite action) is checked too: it runs
    # when the way back into the ego's lane passes the gap rule (service.prediction.predict_return) or
    # the target lane fails it as well, else the change goes on.  False: the abort always runs.
    safety_check_return: bool = True
    # Whether the gap rule predicts the change (service.prediction: the new follower must not have to
    # brake harder than b_safe, no TTC under the critical one, over the next 5 s) instead of the
    # instantaneous headway / TTC thresholds above.
    safety_prediction: bool = True
    # A judge's "safe" counts only when its probability of safe at the verdict (the backend's
    # LLMReply.first_choice) is at least this; below it the lane change is vetoed.  0: the greedy
    # verdict.  The default is the shipped judge's operating point, chosen on the training recordings'
    # windows as the lowest threshold reaching 0.95 unsafe recall there (scripts/judge_operating_point.py):
    # greedy, the judge misses 7 % of the held-out unsafe windows, mostly at the section's entry.
    judge_min_p_safe: float = JUDGE_MIN_P_SAFE
    prediction: PredictionConfig = PredictionConfig()
    #: What the planner and the safety check ask an LLM (style, position frame); the service sets it
    #: from its configuration and the adapter's card (``service.llm.resolve_prompt``).
    prompt: PromptSpec = PromptSpec()

    def __post_init__(self) -> None:
        if not isinstance(self.prompt, PromptSpec):
            raise ValueError(f"PlannerConfig.prompt must be a PromptSpec, got {self.prompt!r}")
        if not isinstance(self.prediction, PredictionConfig):
            raise ValueError(f"PlannerConfig.prediction must be a PredictionConfig, got {self.prediction!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("prompt", "prediction"):
                continue
            if f.name == "judge_min_p_safe":
                if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v < 1:
                    raise ValueError(f"PlannerConfig.judge_min_p_safe must be a number in [0, 1), got {v!r}")
                continue
            if f.name == "safety_abort_return":
                if v not in ABORT_RETURN:
                    raise ValueError(f"PlannerConfig.safety_abort_return must be one of {', '.join(ABORT_RETURN)}, "
                                     f"got {v!r}")
                continue
            if f.name in ("safety_gap_rule", "safety_abort", "safety_abort_way_back", "safety_check_return",
                          "safety_prediction"):
                if not isinstance(v, bool):
                    raise ValueError(f"PlannerConfig.{f.name} must be a bool, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"PlannerConfig.{f.name} must be a finite number >= 0, got {v!r}")
        for name in ("plan_step_s", "max_accel_mps2", "max_decel_mps2", "max_lat_accel_mps2",
                     "lane_change_duration_s", "lane_keep_duration_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PlannerConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.limit_margin <= 1:
            raise ValueError(f"PlannerConfig.limit_margin must be in (0, 1], got {self.limit_margin!r}")
        if not 0 <= self.neighbour_lateral_weight <= 1:
            raise ValueError("PlannerConfig.neighbour_lateral_weight must be in [0, 1], "
                             f"got {self.neighbour_lateral_weight!r}")
