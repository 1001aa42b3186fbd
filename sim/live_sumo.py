"""A live SUMO motorway in which the planning service drives one vehicle (TraCI).

Unlike the replay simulator, every other vehicle is SUMO's own driver model (IDM car
following, SL2015 lane changing), so the traffic reacts to the ego. The road is the SUMO
generator's (``sim.data.sumo.write_scenario``, any traffic family); SUMO steps at 25 Hz.

Per episode: SUMO fills the road (the generator's warm-up), the ego is inserted at the
start of the recorded section on a seeded lane, then every decision period (1 s) its
observation is built from SUMO's state with the project's own sensor
(``sim.sensors.observe``, the road frame of highD: x along the road, y to the right, lane 0
leftmost) and given to a driver of ``sim.experiment.modes`` (the service, or an
in-process baseline). A lane change is handed to SUMO (``changeLane``; the ego's own
lane-change model is off, so it changes only when told, and SUMO's sublane model moves it
laterally); longitudinally the ego follows SUMO's IDM (the paper's RL+IDM). Metrics are the
replay experiment's: ``sim.collisions.CollisionDetector`` and ``sim.metrics`` every tick,
``EpisodeResult`` per episode, so ``sim.experiment.table`` makes the same Table I.

The LLM-trajectory mode is not offered: SUMO has no waypoint tracker for a vehicle.
"""

from __future__ import annotations

import logging
import math
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from client.models import Action
from client.road import Road
from sim.collisions import CollisionDetector
from sim.data.sumo import STEP_LENGTH_S, ScenarioConfig, lane_centre_sumo_y, sumo_binary, write_scenario
from sim.experiment.modes import Driver, Mode
from sim.experiment.runner import EpisodeResult
from sim.metrics import EpisodeMetrics, MetricsAccumulator
from sim.sensors import leader_index, observe
from sim.vehicle import VehicleState
from sim.world import Traffic

log = logging.getLogger(__name__)

EGO = "ego"
#: Modes a live SUMO run can drive (no waypoint tracking in SUMO).
LIVE_MODES = (Mode.RL_IDM, Mode.RL_IDM_LLM_SAFETY, Mode.IDM, Mode.MOBIL)
#: How far around the ego SUMO reports vehicles [m] (the radar reaches less).
_CONTEXT_M = 220.0


@dataclass(frozen=True)
class LiveConfig:
    """One live run's settings."""

    scenario: ScenarioConfig = field(default_factory=lambda: ScenarioConfig(duration_s=120.0))
    max_time_s: float = 60.0  # ego driving time per episode [s]
    decision_period_s: float = 1.0
    stop_on_collision: bool = True

    def __post_init__(self) -> None:
        if self.max_time_s <= 0 or self.decision_period_s <= 0:
            raise ValueError("max_time_s and decision_period_s must be positive")
        if self.scenario.duration_s < self.max_time_s:
            raise ValueError(f"the scenario's duration_s ({self.scenario.duration_s:g} s) must cover "
                             f"max_time_s ({self.max_time_s:g} s)")


class _SumoRoad:
    """The SUMO road's d2 carriageway in the road frame (``lanes``; lane 0 = SUMO's leftmost lane)
    and the mapping from SUMO's coordinates and lane indices."""

    def __init__(self, net: Path, cfg: ScenarioConfig) -> None:
        centres = lane_centre_sumo_y(net)["d2"]  # by SUMO lane index, 0 = rightmost
        self.n = len(centres)
        self.top_y = float(centres[-1]) + cfg.lane_width_m / 2  # SUMO y of the leftmost marking
        self.lanes = Road.of(i * cfg.lane_width_m for i in range(self.n + 1))
        self.end_x = cfg.length_m

    def y(self, sumo_y: float) -> float:
        return self.top_y - sumo_y

    def sumo_lane(self, road_lane: int) -> int:
        return self.n - 1 - road_lane


def _traffic(results: dict[str, dict[int, Any]], road: _SumoRoad, tc: Any) -> Traffic:
    rows = [(vid, v) for vid, v in results.items() if vid != EGO and v[tc.VAR_ROAD_ID] == "d2"]
    n = len(rows)
    ids, x, y, vx, vy, ln, wd, lane, ax = (np.zeros(n, np.int64), *(np.zeros(n) for _ in range(6)),
                                           np.zeros(n, np.int64), np.zeros(n))
    for k, (vid, v) in enumerate(rows):
        length = float(v[tc.VAR_LENGTH])
        fx, fy = v[tc.VAR_POSITION]
        ids[k] = zlib.crc32(vid.encode())  # SUMO ids are strings ("d2_car1.7"); the sensors want ints
        x[k], y[k] = fx - length / 2, road.y(fy)  # SUMO reports the front bumper's centre
        vx[k], vy[k] = float(v[tc.VAR_SPEED]), -float(v[tc.VAR_SPEED_LAT])  # SUMO's lateral: + to the left
        ln[k], wd[k] = length, float(v[tc.VAR_WIDTH])
        lane[k] = road.lanes.lane_of(y[k])
        ax[k] = float(v[tc.VAR_ACCELERATION])
    return Traffic(ids, x, y, vx, vy, ln, wd, lane, ax)


def _ttc_thw(ego: VehicleState, traffic: Traffic, lanes: tuple[int, ...]) -> tuple[float, float]:
    i, gap = leader_index(ego, traffic, lanes)
    if i < 0:
        return math.inf, math.inf
    closing = ego.vx_mps - float(traffic.vx_mps[i])
    ttc = gap / closing if closing > 0 else math.inf
    thw = gap / ego.vx_mps if ego.vx_mps > 0 else math.inf
    return max(ttc, 0.0), max(thw, 0.0)


def run_live_episode(driver: Driver, mode: Mode, config: LiveConfig, seed: int, index: int = 0,
                     workdir: Path | None = None) -> EpisodeResult:
    """One episode: SUMO from scratch with ``seed``, the ego driven by ``driver``."""
    if mode not in LIVE_MODES:
        raise ValueError(f"mode {mode.value} cannot drive in live SUMO; choose from "
                         f"{', '.join(m.value for m in LIVE_MODES)}")
    import traci
    import traci.constants as tc

    cfg = config.scenario
    with tempfile.TemporaryDirectory(prefix="highwayllm-live-", dir=workdir) as tmp:
        scenario = write_scenario(cfg, seed, Path(tmp))
        road = _SumoRoad(scenario.net, cfg)
        label = f"live-{seed}-{index}-{mode.value}"
        traci.start([str(sumo_binary("sumo")), "--net-file", str(scenario.net), "--route-files",
                     str(scenario.routes), "--step-length", f"{STEP_LENGTH_S:g}", "--lateral-resolution",
                     f"{cfg.lateral_resolution_m:g}", "--seed", str(seed), "--no-step-log", "true",
                     "--no-warnings", "true", "--collision.action", "warn", "--time-to-teleport", "-1",
                     # the ego does not queue behind the flows still waiting at the road's entry
                     "--eager-insert", "true"],
                    label=label)
        try:
            return _drive(traci, tc, driver, mode, config, road, scenario, seed, index)
        finally:
            traci.switch(label)
            traci.close()


def _drive(traci: Any, tc: Any, driver: Driver, mode: Mode, config: LiveConfig, road: _SumoRoad, scenario: Any,
           seed: int, index: int) -> EpisodeResult:
    cfg = config.scenario
    rng = np.random.default_rng(seed + 1000 * index)
    traci.simulationStep(cfg.warmup_time_s)  # fill the road, as the generator does before recording
    car = next(t for t in scenario.types if t.vehicle_class == "Car")
    traci.vehicletype.copy(car.type_id, "ego_type")
    start_lane = int(rng.integers(road.n))
    traci.vehicle.add(EGO, "r_d2", typeID="ego_type", depart="now", departLane=str(road.sumo_lane(start_lane)),
                      departPos=f"{cfg.upstream_m:.1f}", departSpeed="max")  # the highest safe speed
    traci.vehicle.setLaneChangeMode(EGO, 0)  # lane changes only when the driver says so
    traci.vehicle.setColor(EGO, (0, 0, 0, 255))
    for _ in range(round(10.0 / STEP_LENGTH_S)):  # SUMO inserts it once its lane has a gap
        traci.simulationStep()
        if EGO in traci.vehicle.getIDList():
            break
    else:
        raise RuntimeError("SUMO could not insert the ego within 10 s (traffic too dense at the section start)")
    traci.vehicle.subscribeContext(EGO, tc.CMD_GET_VEHICLE_VARIABLE, _CONTEXT_M,
                                   [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_SPEED_LAT, tc.VAR_LENGTH,
                                    tc.VAR_WIDTH, tc.VAR_ROAD_ID, tc.VAR_ACCELERATION])
    ego_len, ego_wid = traci.vehicle.getLength(EGO), traci.vehicle.getWidth(EGO)
    t0 = traci.simulation.getTime()
    acc = MetricsAccumulator()
    detector = CollisionDetector(road.lanes.markings_y_m[0], road.lanes.markings_y_m[-1])
    collisions: list[Any] = []
    result = EpisodeResult(mode, seed, index, _metrics(seed, index, None, 0.0, 0.0, acc, [], 0, 0, 0))
    ticks_per_decision = max(1, round(config.decision_period_s / STEP_LENGTH_S))
    x_start = last_x = None
    lane = target = start_lane
    lane_changes = decisions = ticks = invalid = 0
    termination = None
    prev_ax = 0.0
    while termination is None:
        ego, traffic = _state(traci, tc, road, ego_len, ego_wid)
        if x_start is None:
            x_start = last_x = ego.x_m
        obs = observe(ego, traffic, road.lanes, time_s=traci.simulation.getTime() - t0)
        changing = None if target == lane else (Action.LLC if target < lane else Action.RLC)
        decision = driver(obs, changing)
        result.calls.extend(decision.calls)
        result.decision_latency_ms.append(decision.latency_ms)
        decisions += 1
        if decision.action is not Action.LK and target == lane:
            new = obs.lanes.target_lane(decision.action)
            if new is None:
                invalid += 1
            else:
                target = new
                traci.vehicle.changeLane(EGO, road.sumo_lane(target), 10.0)
        for _ in range(ticks_per_decision):
            traci.simulationStep()
            ticks += 1
            if EGO not in traci.vehicle.getIDList():
                termination = "end_of_road"
                break
            ego, traffic = _state(traci, tc, road, ego_len, ego_wid)
            last_x = ego.x_m
            now = traci.simulation.getTime() - t0
            lanes = (lane,) if target == lane else (lane, target)
            ttc, thw = _ttc_thw(ego, traffic, lanes)
            acc.tick(ego.vx_mps, ego.ax_mps2, 0.0, ttc, thw, abs(ego.ax_mps2 - prev_ax) / STEP_LENGTH_S
                     if ticks > 1 else None)
            prev_ax = ego.ax_mps2
            new_lane = road.lanes.nearest_lane(ego.y_m)
            if new_lane != lane:
                lane_changes += 1
                lane = new_lane
            found = detector.check(ego, traffic, now)
            collisions += found
            if found and config.stop_on_collision:
                termination = "collision"
            elif ego.x_m + ego.length_m / 2 >= road.end_x:
                termination = "end_of_road"
            elif now >= config.max_time_s - 1e-9:
                termination = "time_limit"
            if termination:
                break
        if target != lane and traci.vehicle.getLaneIndex(EGO) == road.sumo_lane(target):
            lane = target  # SUMO counts the change done when the centre crossed
    distance = max(0.0, (last_x or 0.0) - (x_start or 0.0))
    result.metrics = _metrics(seed, index, termination, ticks * STEP_LENGTH_S, distance, acc, collisions,
                              lane_changes, decisions, ticks, invalid)
    return result


def _state(traci: Any, tc: Any, road: _SumoRoad, length: float, width: float) -> tuple[VehicleState, Traffic]:
    results = traci.vehicle.getContextSubscriptionResults(EGO) or {}
    fx, fy = traci.vehicle.getPosition(EGO)
    ego = VehicleState(x_m=fx - length / 2, y_m=road.y(fy), vx_mps=traci.vehicle.getSpeed(EGO),
                       vy_mps=-traci.vehicle.getLateralSpeed(EGO), ax_mps2=traci.vehicle.getAcceleration(EGO),
                       length_m=length, width_m=width)
    return ego, _traffic(results, road, tc)


def _metrics(seed: int, index: int, termination: str | None, duration_s: float, distance_m: float,
             acc: MetricsAccumulator, collisions: list[Any], lane_changes: int, decisions: int, ticks: int,
             invalid: int = 0) -> EpisodeMetrics:
    return EpisodeMetrics(
        recording_id=seed, ego_id=index, termination=termination, duration_s=duration_s, distance_m=distance_m,
        mean_speed_kmh=acc.sum_vx / ticks * 3.6 if ticks else 0.0, collisions=tuple(collisions),
        lane_changes=lane_changes, min_ttc_s=acc.min_ttc_s, min_thw_s=acc.min_thw_s,
        peak_abs_ay_mps2=acc.peak_ay, peak_abs_ax_mps2=acc.peak_ax, peak_jerk_mps3=acc.peak_jerk,
        decisions=decisions, invalid_actions=invalid, ticks=ticks, near_misses=acc.near_misses,
        hard_brakes=acc.hard_brakes)
