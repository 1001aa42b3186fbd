"""PID lateral controller (the paper's Eq. PID): lateral acceleration from a lateral position error.

    u(t) = kp * e(t) + ki * integral(e) + kd * de/dt

``e`` is the target lateral position minus the actual one [m] and ``u`` the lateral
acceleration command [m/s2].  Three details make it behave on a point mass:

* derivative on the measurement: the caller passes ``de/dt`` as the reference's
  lateral velocity minus the vehicle's (``-vy`` for a fixed lane centre), so a new
  target lane gives no derivative kick;
* anti-windup by conditional integration: the integral only accumulates within
  ``integral_zone_m`` of the target and while the output is not saturated, and it is
  clamped to ``integral_limit_ms``;
* the output is limited to ``output_limit_mps2`` and its rate to ``rate_limit_mps3``
  (a comfortable lateral acceleration and jerk: the plant is a double integrator,
  so an unlimited P term would ask for a step in acceleration).

Tuned gains (``PIDGains()``): with the limits inactive the closed loop
``s^2 + kd s + kp`` has natural frequency sqrt(kp) = 1.0 rad/s and damping ratio
kd / (2 sqrt(kp)) = 0.9 (no oscillation: the error changes sign at most once).  A
3.75 m lane change at 25 Hz with the default limits peaks at 1.5 m/s2 lateral
acceleration, stays within 0.1 m of the new lane centre after 4.6 s (a human lane
change takes 4-6 s) and overshoots by 0.02 m (0.5 % of the lane width); for lanes of
3.0-4.1 m the figures are 4.5-4.7 s and < 0.02 m (tests/sim/test_control.py checks them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PIDGains:
    """Gains and limits of the lateral PID (tuned as described in the module docstring)."""

    kp: float = 1.0  # proportional gain [1/s2]: (m/s2) per m of error
    ki: float = 0.02  # integral gain [1/s3]
    kd: float = 1.8  # derivative gain [1/s]: (m/s2) per m/s of error rate
    output_limit_mps2: float = 1.5  # |u| limit: comfortable lateral acceleration [m/s2]
    rate_limit_mps3: float = 2.0  # |du/dt| limit: comfortable lateral jerk [m/s3]
    integral_zone_m: float = 0.5  # integrate only when |e| is below this [m]
    integral_limit_ms: float = 1.0  # clamp of the integral of e [m*s]

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"PIDGains.{name} must be a non-negative finite number, got {v!r}")
        for name in ("output_limit_mps2", "rate_limit_mps3", "integral_zone_m", "integral_limit_ms"):
            v = getattr(self, name)
            if not (v > 0):  # inf is allowed: no limit
                raise ValueError(f"PIDGains.{name} must be positive, got {v!r}")


class PID:
    """A PID with the anti-windup and limits of :class:`PIDGains`; state: integral and last output."""

    def __init__(self, gains: PIDGains = PIDGains()) -> None:
        self.gains = gains
        self.integral_ms = 0.0  # integral of the error [m*s]
        self.output = 0.0  # last command [m/s2]

    def reset(self, output: float = 0.0) -> None:
        """Forget the integral; start the rate limiter from ``output`` [m/s2]."""
        self.integral_ms = 0.0
        self.output = output

    def update(self, error_m: float, error_rate_mps: float, dt_s: float) -> float:
        """One control step: the command [m/s2] for error ``e`` [m] and its rate ``de/dt`` [m/s]."""
        g = self.gains
        u_pd = g.kp * error_m + g.kd * error_rate_mps
        u = u_pd + g.ki * self.integral_ms
        saturated = abs(u) >= g.output_limit_mps2
        # Conditional integration: near the target, and not while saturated in the
        # direction the error pushes (that is what winds an integrator up).
        if abs(error_m) < g.integral_zone_m and not (saturated and u * error_m > 0):
            self.integral_ms = max(-g.integral_limit_ms,
                                   min(g.integral_limit_ms, self.integral_ms + error_m * dt_s))
            u = u_pd + g.ki * self.integral_ms
        u = max(-g.output_limit_mps2, min(g.output_limit_mps2, u))
        step = g.rate_limit_mps3 * dt_s
        u = max(self.output - step, min(self.output + step, u))
        self.output = u
        return u
