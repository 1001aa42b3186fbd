"""The deterministic planner: retrieved human futures, aligned to the ego and blended.

Longitudinal: each retrieved neighbour's future x offsets are aligned to the ego's
speed: the ego's constant-speed progress plus the neighbour's deviation from its own
constant speed (``vx_ego t + dx_nb - vx_nb t``: x progress matches the ego's speed,
the human's acceleration profile is kept); they are blended with weights inversely
proportional to their retrieval distance.  Without neighbours the ego keeps its
current acceleration.  The plan keeps ``min_front_gap_m + front_headway_s * vx``
to a leader predicted at constant velocity in the lane it occupies.

Lateral: a minimum-jerk (quintic) profile from the current y and lateral speed to
the target lane's centre (``lane_change_duration_s``; ``lane_keep_duration_s`` back
to the ego lane's centre for LK), blended with the neighbours' lateral offsets when
they did the same maneuver, kept monotone between the start and the target.

Finally both axes are projected onto the kinematic limits (``limit_margin`` of the
validation limits), so the plan passes validation in normal traffic.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from client.models import Action, Observation, Slot
from service.planner.config import PlannerConfig
from service.ports import Neighbour
from service.scene import speed_aligned_dx_m, target_lane

_DISTANCE_EPS = 1e-2  # added to squared distances before inverting (an exact match would dominate)


@dataclass(frozen=True)
class FallbackPlan:
    xs_m: tuple[float, float, float]  # absolute x at t_k = k * plan_step_s [m]
    ys_m: tuple[float, float, float]  # absolute y [m]
    action: Action  # the maneuver actually planned (LK when the target lane does not exist)
    reason: str


def neighbour_weights(neighbours: Sequence[Neighbour]) -> np.ndarray:
    """Inverse-distance weights summing to 1."""
    w = 1.0 / (np.array([max(0.0, nb.distance) for nb in neighbours], dtype=float) + _DISTANCE_EPS)
    weights: np.ndarray = w / w.sum()
    return weights


def min_jerk_offsets(distance_m: float, v0_mps: float, duration_s: float, ts: np.ndarray) -> np.ndarray:
    """Quintic offsets from (0, v0, a=0) to (distance, 0, 0) over ``duration_s``, held after it."""
    T = duration_s
    a = np.array([[T**3, T**4, T**5], [3 * T**2, 4 * T**3, 5 * T**4], [6 * T, 12 * T**2, 20 * T**3]])
    c3, c4, c5 = np.linalg.solve(a, np.array([distance_m - v0_mps * T, -v0_mps, 0.0]))
    tc = np.minimum(ts, T)
    out = v0_mps * tc + c3 * tc**3 + c4 * tc**4 + c5 * tc**5
    return np.where(ts >= T, distance_m, out)


def project_to_limits(p0: float, v0: float, ps: np.ndarray, dt: float, lo_mps2: float, hi_mps2: float,
                      min_speed_mps: float | None = None) -> np.ndarray:
    """Closest positions (step by step) whose implied accelerations lie in [lo, hi] (see validation)."""
    out = np.empty_like(ps)
    prev_p, prev_v, half = p0, v0, True
    for k, p in enumerate(ps):
        vbar = (p - prev_p) / dt
        span = dt / 2.0 if half else dt
        vbar = float(np.clip(vbar, prev_v + lo_mps2 * span, prev_v + hi_mps2 * span))
        if min_speed_mps is not None:
            vbar = max(vbar, min_speed_mps)
        out[k] = prev_p + vbar * dt
        prev_p, prev_v, half = out[k], vbar, False
    return out


def _longitudinal(obs: Observation, neighbours: Sequence[Neighbour], ts: np.ndarray,
                  cfg: PlannerConfig) -> tuple[np.ndarray, str]:
    ego = obs.ego
    dt = cfg.plan_step_s
    if neighbours:
        rows = [np.asarray(speed_aligned_dx_m(ego, nb, dt)[:3], dtype=float) for nb in neighbours]
        dx = neighbour_weights(neighbours) @ np.vstack(rows)
        how = (f"blended the speed profiles of {len(neighbours)} retrieved trajectories on top of the "
               f"ego's {ego.vx_mps:.1f} m/s")
    else:
        ax = float(np.clip(ego.ax_mps2, -cfg.max_decel_mps2, cfg.max_accel_mps2)) * cfg.limit_margin
        dx = np.maximum(ego.vx_mps * ts + 0.5 * ax * ts**2, 0.0)
        how = f"no retrieved trajectories: kept {ego.vx_mps:.1f} m/s and {ax:.1f} m/s2"
    return ego.x_m + dx, how


def _lateral(obs: Observation, action: Action, neighbours: Sequence[Neighbour], ts: np.ndarray,
             cfg: PlannerConfig) -> tuple[np.ndarray, float]:
    ego, lanes = obs.ego, obs.lanes
    lane = target_lane(obs, action)
    if lane is None:  # fallback_plan replaces impossible lane changes by LK first
        raise ValueError(f"no target lane for {action.value} from lane {lanes.ego_lane}")
    y_t = lanes.centre_y_m(lane)
    duration = cfg.lane_keep_duration_s if action is Action.LK else cfg.lane_change_duration_s
    ys = ego.y_m + min_jerk_offsets(y_t - ego.y_m, ego.vy_mps, duration, ts)
    same = [nb for nb in neighbours if nb.maneuver is action]
    if same and cfg.neighbour_lateral_weight > 0:
        dy = neighbour_weights(same) @ np.vstack([np.asarray(nb.future_dy_m[:3], dtype=float) for nb in same])
        ys = (1 - cfg.neighbour_lateral_weight) * ys + cfg.neighbour_lateral_weight * (ego.y_m + dy)
    # Monotone between the start and the target lane centre: no overshoot, no step back.
    lo, hi = min(ego.y_m, y_t), max(ego.y_m, y_t)
    ys = np.clip(ys, lo, hi)
    ys = np.minimum.accumulate(ys) if y_t < ego.y_m else np.maximum.accumulate(ys)
    return ys, y_t


def _leader_limit(obs: Observation, xs: np.ndarray, ys: np.ndarray, ts: np.ndarray,
                  cfg: PlannerConfig) -> tuple[np.ndarray, bool]:
    """Cap x so that every leader predicted at constant velocity stays min_front_gap_m + front_headway_s * vx ahead."""
    ego = obs.ego
    limited = False
    leaders = (Slot.PRECEDING, Slot.LEFT_PRECEDING, Slot.RIGHT_PRECEDING, Slot.LEFT_ALONGSIDE,
               Slot.RIGHT_ALONGSIDE)
    out = xs.copy()
    for v in obs.surrounding:
        if v.slot not in leaders or v.x_m < ego.x_m:
            continue
        for k, t in enumerate(ts):
            vy = v.y_m + v.vy_mps * t
            if abs(ys[k] - vy) < (ego.width_m + v.width_m) / 2.0 + cfg.overlap_margin_y_m:
                gap = cfg.min_front_gap_m + cfg.front_headway_s * ego.vx_mps
                cap = v.x_m + v.vx_mps * t - (ego.length_m + v.length_m) / 2.0 - gap
                if out[k] > cap:
                    out[k], limited = cap, True
    return out, limited


def _three(values: np.ndarray) -> tuple[float, float, float]:
    """The plan's values at its three steps, as floats."""
    a, b, c = (float(v) for v in values)
    return a, b, c


def fallback_plan(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                  cfg: PlannerConfig) -> FallbackPlan:
    """The deterministic plan for ``action`` (module docstring)."""
    dt = cfg.plan_step_s
    ts = dt * np.arange(1, 4, dtype=float)
    notes = []
    planned = action
    if target_lane(obs, action) is None:
        planned = Action.LK
        notes.append(f"the lane for {action.value} does not exist, so the plan keeps the lane")
    xs, how = _longitudinal(obs, neighbours, ts, cfg)
    ys, y_t = _lateral(obs, planned, neighbours, ts, cfg)
    xs, limited = _leader_limit(obs, xs, ys, ts, cfg)
    if limited:
        notes.append("slowed to keep a gap to the vehicle ahead")
    m = cfg.limit_margin
    xs = project_to_limits(obs.ego.x_m, obs.ego.vx_mps, xs, dt, -m * cfg.max_decel_mps2,
                           m * cfg.max_accel_mps2, min_speed_mps=0.0)
    ys = project_to_limits(obs.ego.y_m, obs.ego.vy_mps, ys, dt, -m * cfg.max_lat_accel_mps2,
                           m * cfg.max_lat_accel_mps2)
    lateral = ("toward the lane centre" if planned is Action.LK
               else f"to the {'left' if planned is Action.LLC else 'right'} lane centre")
    reason = (f"Deterministic plan ({planned.value}): {how}; lateral minimum-jerk profile {lateral} "
              f"at y {y_t:.1f} m.")
    if notes:
        reason += " Note: " + "; ".join(notes) + "."
    return FallbackPlan(xs_m=_three(xs), ys_m=_three(ys), action=planned, reason=reason)
