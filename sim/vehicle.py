"""Point-mass ego dynamics: the paper's motion equations, explicit Euler, physical limits.

The paper's Eq. (motion_equations), at the time step dt = 1 / frame rate::

    y_{t+1}  = y  + dt * vy        vy_{t+1} = vy + dt * ay
    x_{t+1}  = x  + dt * vx        vx_{t+1} = vx + dt * ax

Positions advance with the velocities of the start of the step (explicit Euler, as
written).  This module integrates only: the accelerations come from controllers,
clipped here to what a car can do (:class:`VehicleLimits`); a vehicle never reverses
(vx >= 0: the acceleration that would make it negative is reduced to stop it exactly).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleLimits:
    """Physical limits of the ego (a passenger car)."""

    ax_min_mps2: float = -9.0  # strongest braking a car manages on dry asphalt [m/s2]
    ax_max_mps2: float = 3.0  # strongest acceleration (IDM's a_max) [m/s2]
    ay_max_mps2: float = 4.0  # |ay| limit, well inside the friction circle at highway speed [m/s2]
    vy_max_mps: float = 3.0  # |vy| limit: a fast lane change takes about 1.5 s [m/s]
    vx_max_mps: float = 70.0  # top speed [m/s]

    def __post_init__(self) -> None:
        if not (self.ax_min_mps2 < 0 < self.ax_max_mps2):
            raise ValueError("VehicleLimits: need ax_min_mps2 < 0 < ax_max_mps2, got "
                             f"{self.ax_min_mps2} and {self.ax_max_mps2}")
        for name in ("ay_max_mps2", "vy_max_mps", "vx_max_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VehicleLimits.{name} must be positive, got {getattr(self, name)!r}")


@dataclass
class VehicleState:
    """Kinematic state of a box in the road frame (centre position)."""

    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    ax_mps2: float = 0.0  # acceleration applied over the last step [m/s2]
    ay_mps2: float = 0.0
    length_m: float = 4.5
    width_m: float = 1.9


def step(state: VehicleState, ax_mps2: float, ay_mps2: float, dt_s: float,
         limits: VehicleLimits = VehicleLimits()) -> None:
    """Integrate one explicit-Euler step in place, applying the limits.

    The accelerations actually applied are stored in ``state.ax_mps2`` / ``ay_mps2``.
    """
    ax = min(limits.ax_max_mps2, max(limits.ax_min_mps2, ax_mps2))
    ay = min(limits.ay_max_mps2, max(-limits.ay_max_mps2, ay_mps2))
    vx = state.vx_mps + dt_s * ax
    if vx < 0.0:  # stop exactly instead of reversing
        ax = -state.vx_mps / dt_s
        vx = 0.0
    elif vx > limits.vx_max_mps:
        ax = (limits.vx_max_mps - state.vx_mps) / dt_s
        vx = limits.vx_max_mps
    vy = state.vy_mps + dt_s * ay
    if abs(vy) > limits.vy_max_mps:
        vy_c = limits.vy_max_mps if vy > 0 else -limits.vy_max_mps
        ay = (vy_c - state.vy_mps) / dt_s
        vy = vy_c
    state.x_m += dt_s * state.vx_mps
    state.y_m += dt_s * state.vy_mps
    state.vx_mps = vx
    state.vy_mps = vy
    state.ax_mps2 = ax
    state.ay_mps2 = ay
