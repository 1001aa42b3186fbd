"""Waypoint tracker for the LLM-trajectory mode: follow (t, x, y) waypoints on both axes.

The waypoints (absolute road-frame positions [m] at ``t_s`` seconds after the plan
was made) and the ego's position when the plan starts define a piecewise-linear
reference ``x_ref(t), y_ref(t)``; after the last waypoint it continues at the last
segment's speed along x and holds the last y.

* Longitudinal: the target speed is the waypoint spacing over the segment's
  duration, ``v_ref = (x_i - x_{i-1}) / (t_i - t_{i-1})``, tracked with a PD on
  position and speed: ``ax = kv (v_ref - vx) + kp (x_ref - x)``.  The defaults give a
  critically damped loop (kp = w^2, kv = 2w, w = 1 rad/s).
* Lateral: the lane-keeping PID (``sim.control.pid``) on ``e = y_ref - y`` with
  ``de/dt = vy_ref - vy``; a double-integrator plant tracks the ramp without a steady
  error.

The tracker only follows: it does not check the plan (the service validates plans),
so a plan that runs into a vehicle ends in a collision unless ``EpisodeConfig``
asks for the IDM guard.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from sim.control.pid import PID, PIDGains


class _Waypoint(Protocol):
    t_s: float
    x_m: float
    y_m: float


@dataclass(frozen=True)
class WaypointTrackerParams:
    kp_x: float = 1.0  # position gain along x [1/s2]
    kv_x: float = 2.0  # speed gain along x [1/s]
    ax_min_mps2: float = -5.0  # braking limit of the tracker (IDM's b_max) [m/s2]
    ax_max_mps2: float = 3.0  # acceleration limit (IDM's a_max) [m/s2]


def validate_waypoints(waypoints: Sequence[_Waypoint]) -> None:
    """Raise ValueError naming what is wrong with a plan."""
    if len(waypoints) == 0:
        raise ValueError("waypoints: need at least one waypoint")
    last_t = 0.0
    for i, w in enumerate(waypoints):
        for name in ("t_s", "x_m", "y_m"):
            v = getattr(w, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"waypoints[{i}].{name} must be a finite number, got {v!r}")
        if w.t_s <= last_t:
            raise ValueError(f"waypoints[{i}].t_s must be > {last_t} (times after now, increasing), got {w.t_s}")
        last_t = w.t_s


class WaypointTracker:
    """Follows one plan from the ego's position ``(x0_m, y0_m)`` at plan time 0."""

    def __init__(self, waypoints: Sequence[_Waypoint], x0_m: float, y0_m: float,
                 params: WaypointTrackerParams = WaypointTrackerParams(),
                 pid: PID | None = None, pid_gains: PIDGains = PIDGains()) -> None:
        validate_waypoints(waypoints)
        self.params = params
        self.t = [0.0] + [float(w.t_s) for w in waypoints]
        self.x = [float(x0_m)] + [float(w.x_m) for w in waypoints]
        self.y = [float(y0_m)] + [float(w.y_m) for w in waypoints]
        self.pid = pid if pid is not None else PID(pid_gains)

    def reference(self, tau_s: float) -> tuple[float, float, float, float]:
        """``(x_ref, y_ref, vx_ref, vy_ref)`` at ``tau_s`` seconds after plan time [m, m, m/s, m/s]."""
        t, x, y = self.t, self.x, self.y
        i = min(max(bisect.bisect_right(t, tau_s), 1), len(t) - 1)  # segment i-1 .. i
        dt = t[i] - t[i - 1]
        vx = (x[i] - x[i - 1]) / dt
        vy = (y[i] - y[i - 1]) / dt
        if tau_s >= t[-1]:  # beyond the plan: keep the last speed along x, hold y
            return x[-1] + vx * (tau_s - t[-1]), y[-1], vx, 0.0
        f = tau_s - t[i - 1]
        return x[i - 1] + vx * f, y[i - 1] + vy * f, vx, vy

    def command(self, tau_s: float, x_m: float, y_m: float, vx_mps: float, vy_mps: float,
                dt_s: float) -> tuple[float, float]:
        """Accelerations ``(ax, ay)`` [m/s2] that steer the ego towards the reference."""
        p = self.params
        x_ref, y_ref, vx_ref, vy_ref = self.reference(tau_s)
        ax = p.kv_x * (vx_ref - vx_mps) + p.kp_x * (x_ref - x_m)
        ax = min(p.ax_max_mps2, max(p.ax_min_mps2, ax))
        ay = self.pid.update(y_ref - y_m, vy_ref - vy_mps, dt_s)
        return ax, ay
