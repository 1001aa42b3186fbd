"""Farama highway-env's ``highway-v0`` driven by the planning service (or any ``Driver``).

highway-env's road is already in the project's road frame: straight lanes along +x, lane 0
the leftmost, y to the right, positions at the vehicles' centres. So an ``Observation`` is
the project's own sensor (``sim.sensors.observe``) on highway-env's vehicles, and an answer
maps back to highway-env's ``DiscreteMetaAction``: LLC -> LANE_LEFT, RLC -> LANE_RIGHT,
and LK -> FASTER / IDLE / SLOWER by the sign of the IDM acceleration behind the leader
(the paper's RL+IDM: the meta-action from the policy, the speed from IDM; highway-env's
MDP vehicle tracks a target speed, so IDM picks the target's direction).

``idm_mobil_ego`` swaps the ego for highway-env's own ``IDMVehicle`` (IDM + MOBIL), the
environment's reference behaviour, for comparisons on the same seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from client.idm import IDMParams, idm_acceleration
from client.models import Action, Observation, Slot
from client.road import Road
from sim.experiment.modes import Driver
from sim.sensors import observe
from sim.vehicle import VehicleState
from sim.world import Traffic

#: highway-env's DiscreteMetaAction indices.
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = 0, 1, 2, 3, 4
#: IDM acceleration beyond which LK asks for the next target speed up / down [m/s2].
SPEED_STEP_MPS2 = 0.3
_RANGE_M = 200.0


def observation(env: Any) -> Observation:
    """The ego's observation in a highway-env environment (straight multi-lane road)."""
    u = env.unwrapped
    lanes = u.road.network.lanes_list()
    centres = sorted(float(lane.start[1]) for lane in lanes)
    width = float(lanes[0].width)
    road = Road.of([centres[0] - width / 2] + [c + width / 2 for c in centres])
    ego = u.vehicle
    ex, ey = (float(v) for v in ego.position)
    state = VehicleState(x_m=ex, y_m=ey, vx_mps=float(ego.speed * math.cos(ego.heading)),
                         vy_mps=float(ego.speed * math.sin(ego.heading)), length_m=float(ego.LENGTH),
                         width_m=float(ego.WIDTH))
    others = [(k, v) for k, v in enumerate(u.road.vehicles) if v is not ego and abs(v.position[0] - ex) < _RANGE_M]
    n = len(others)
    traffic = Traffic(
        ids=np.array([k for k, _ in others], np.int64),  # the road's vehicle list keeps its order
        x_m=np.array([float(v.position[0]) for _, v in others]),
        y_m=np.array([float(v.position[1]) for _, v in others]),
        vx_mps=np.array([float(v.speed * math.cos(v.heading)) for _, v in others]),
        vy_mps=np.array([float(v.speed * math.sin(v.heading)) for _, v in others]),
        length_m=np.array([float(v.LENGTH) for _, v in others]), width_m=np.array([float(v.WIDTH) for _, v in others]),
        lane=np.array([road.lane_of(float(v.position[1])) for _, v in others], np.int64).reshape(n),
        # highway-env's vehicles keep the acceleration they were last commanded (action["acceleration"]).
        ax_mps2=np.array([float(getattr(v, "action", {}).get("acceleration", np.nan)) for _, v in others]))
    return observe(state, traffic, road, time_s=float(u.time))


def to_action(action: Action, obs: Observation, idm: IDMParams = IDMParams()) -> int:
    """highway-env's meta-action for the project's ``action`` in ``obs``."""
    if action is Action.LLC:
        return LANE_LEFT
    if action is Action.RLC:
        return LANE_RIGHT
    ego = obs.ego
    lead = next((s for s in obs.surrounding if s.slot is Slot.PRECEDING), None)
    gap = None if lead is None else lead.x_m - ego.x_m - (lead.length_m + ego.length_m) / 2
    a = idm_acceleration(ego.vx_mps, gap, None if lead is None else lead.vx_mps, idm)
    return FASTER if a > SPEED_STEP_MPS2 else SLOWER if a < -SPEED_STEP_MPS2 else IDLE


def idm_mobil_ego(env: Any) -> None:
    """Replace the controlled vehicle by highway-env's IDMVehicle (IDM + MOBIL), in place."""
    from highway_env.vehicle.behavior import IDMVehicle

    u = env.unwrapped
    old = u.vehicle
    new = IDMVehicle.create_from(old)
    u.road.vehicles[u.road.vehicles.index(old)] = new
    u.controlled_vehicles[0] = new


@dataclass
class HighwayEpisode:
    """One highway-env episode's figures."""

    seed: int
    crashed: bool
    steps: int
    distance_m: float
    mean_speed_kmh: float
    lane_changes: int
    decision_ms: float  # mean driver time per decision [ms] (service calls included)


def run_highway_episode(env: Any, seed: int, driver: Driver | None,
                        choose: Callable[[Any], int] | None = None) -> HighwayEpisode:
    """One episode of ``env`` from ``reset(seed)``, driven by ``driver`` (through an ``Observation``),
    else by ``choose`` (highway-env's own observation -> its action, e.g. an SB3 model), else by
    highway-env's own IDM + MOBIL."""
    import time

    raw, _ = env.reset(seed=seed)
    if driver is None and choose is None:
        idm_mobil_ego(env)
    u = env.unwrapped
    x0 = float(u.vehicle.position[0])
    speeds, lane_changes, spent = [], 0, 0.0
    lane = u.vehicle.lane_index[2]
    done, steps, info = False, 0, {}
    while not done:
        t0 = time.perf_counter()
        if driver is not None:
            obs = observation(env)
            a = to_action(driver(obs, None).action, obs)
        elif choose is not None:
            a = choose(raw)
        else:
            a = IDLE  # ignored by IDMVehicle, which drives itself
        spent += time.perf_counter() - t0
        raw, _, terminated, truncated, info = env.step(a)
        steps += 1
        done = terminated or truncated
        speeds.append(float(u.vehicle.speed))
        if u.vehicle.lane_index[2] != lane:
            lane_changes += 1
            lane = u.vehicle.lane_index[2]
    return HighwayEpisode(seed, bool(info.get("crashed", u.vehicle.crashed)), steps,
                          float(u.vehicle.position[0]) - x0, float(np.mean(speeds)) * 3.6, lane_changes,
                          spent / steps * 1e3)
