"""Named checks of a planned trajectory (three waypoints after the current state).

Each check returns True when it passes; ``validate_waypoints`` returns the names of
the failed checks in the order of ``CHECKS``.  Accelerations are implied by second
differences that include the current state: with ``v̄_k = (x_k - x_{k-1}) / dt`` the
mean velocity over step k (x_0, v_0 the current position and velocity),
``a_1 = (v̄_1 - v_0) / (dt / 2)`` (constant acceleration over the first step) and
``a_k = (v̄_k - v̄_{k-1}) / dt`` for k = 2, 3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from client.models import Action, Observation
from service.planner.config import PlannerConfig
from service.scene import target_lane

CHECKS: tuple[str, ...] = (
    "finite", "forward_progress", "longitudinal_accel", "lateral_accel", "inside_road", "maneuver",
    "no_overlap",
)


def implied_accels(p0: float, v0: float, ps: Sequence[float], dt: float) -> list[float]:
    """Accelerations [m/s2] implied by positions ``ps`` at k * dt after (p0, v0) (module docstring)."""
    pts = [p0, *ps]
    vbar = [(b - a) / dt for a, b in zip(pts, pts[1:])]
    acc = [(vbar[0] - v0) / (dt / 2.0)]
    acc += [(b - a) / dt for a, b in zip(vbar, vbar[1:])]
    return acc


def check_forward_progress(obs: Observation, xs: Sequence[float], cfg: PlannerConfig) -> bool:
    """x increases every step, and x_k - x_0 ≈ vx * t_k within the tolerance."""
    x0, vx = obs.ego.x_m, obs.ego.vx_mps
    prev = x0
    for k, x in enumerate(xs, start=1):
        t = k * cfg.plan_step_s
        if vx > 0.5 and x <= prev:
            return False
        if abs(x - x0 - vx * t) > cfg.progress_rel_tol * vx * t + cfg.progress_abs_tol_m:
            return False
        prev = x
    return True


def check_longitudinal_accel(obs: Observation, xs: Sequence[float], cfg: PlannerConfig) -> bool:
    acc = implied_accels(obs.ego.x_m, obs.ego.vx_mps, xs, cfg.plan_step_s)
    return all(-cfg.max_decel_mps2 - 1e-9 <= a <= cfg.max_accel_mps2 + 1e-9 for a in acc)


def check_lateral_accel(obs: Observation, ys: Sequence[float], cfg: PlannerConfig) -> bool:
    acc = implied_accels(obs.ego.y_m, obs.ego.vy_mps, ys, cfg.plan_step_s)
    return all(abs(a) <= cfg.max_lat_accel_mps2 + 1e-9 for a in acc)


def check_inside_road(obs: Observation, ys: Sequence[float], cfg: PlannerConfig) -> bool:
    """The ego's box stays between the outer lane markings (within ``road_tol_m``)."""
    lo = obs.lanes.markings_y_m[0] + obs.ego.width_m / 2.0 - cfg.road_tol_m
    hi = obs.lanes.markings_y_m[-1] - obs.ego.width_m / 2.0 + cfg.road_tol_m
    return all(lo <= y <= hi for y in ys)


def check_maneuver(obs: Observation, action: Action, ys: Sequence[float], cfg: PlannerConfig) -> bool:
    """LLC: y decreases toward the left lane; RLC: y increases; LK: y stays within the lane."""
    m = obs.lanes.markings_y_m
    lane = obs.lanes.ego_lane
    if action is Action.LK:
        return all(m[lane] - cfg.lane_keep_tol_m <= y <= m[lane + 1] + cfg.lane_keep_tol_m for y in ys)
    target = target_lane(obs, action)
    if target is None:
        return False
    sign = -1.0 if action is Action.LLC else 1.0  # direction of the lane change in y
    prev = obs.ego.y_m
    for y in ys:
        if sign * (y - prev) < -cfg.lateral_backtrack_tol_m:
            return False  # steps back against the maneuver
        prev = y
    if sign * (ys[-1] - obs.ego.y_m) < cfg.min_lane_change_dy_m:
        return False  # hardly moves toward the target lane
    # Never beyond the target lane's far marking.
    far = m[target] - cfg.lane_keep_tol_m if action is Action.LLC else m[target + 1] + cfg.lane_keep_tol_m
    return all(sign * (y - far) <= 0 for y in ys)


def check_no_overlap(obs: Observation, xs: Sequence[float], ys: Sequence[float], cfg: PlannerConfig) -> bool:
    """No box overlap with any surrounding vehicle's constant-velocity prediction."""
    ego = obs.ego
    for k, (x, y) in enumerate(zip(xs, ys), start=1):
        t = k * cfg.plan_step_s
        for v in obs.surrounding:
            vx, vy = v.x_m + v.vx_mps * t, v.y_m + v.vy_mps * t
            if (abs(x - vx) < (ego.length_m + v.length_m) / 2.0 + cfg.overlap_margin_x_m
                    and abs(y - vy) < (ego.width_m + v.width_m) / 2.0 + cfg.overlap_margin_y_m):
                return False
    return True


def validate_waypoints(obs: Observation, action: Action, xs: Sequence[float], ys: Sequence[float],
                       cfg: PlannerConfig) -> list[str]:
    """Names of the failed checks (empty when the trajectory is acceptable).

    Raises ValueError when ``xs`` and ``ys`` do not hold three positions each (a
    programming error: parsing guarantees three).
    """
    if len(xs) != 3 or len(ys) != 3:
        raise ValueError(f"validate_waypoints needs 3 x and 3 y positions, got {len(xs)} and {len(ys)}")
    if not all(math.isfinite(v) for v in (*xs, *ys)):
        return ["finite"]  # every other check would be meaningless
    results = {
        "forward_progress": check_forward_progress(obs, xs, cfg),
        "longitudinal_accel": check_longitudinal_accel(obs, xs, cfg),
        "lateral_accel": check_lateral_accel(obs, ys, cfg),
        "inside_road": check_inside_road(obs, ys, cfg),
        "maneuver": check_maneuver(obs, action, ys, cfg),
        "no_overlap": check_no_overlap(obs, xs, ys, cfg),
    }
    return [name for name in CHECKS if name in results and not results[name]]
