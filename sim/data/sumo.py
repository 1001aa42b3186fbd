"""Synthetic highD-format recordings from Eclipse SUMO (the ``eclipse-sumo`` PyPI package).

The scenario is a straight motorway with ``n_lanes`` lanes in each direction, written
by this module as plain XML (nodes, edges) and compiled with SUMO's ``netconvert``;
routes and vehicle types are drawn from a seeded numpy generator, and SUMO itself
runs with the same seed, so a (config, seed) pair always gives the same recording.

Layout (SUMO network coordinates, metres; the recorded section is x in [0, L]):

* direction 2 (highD's lower carriageway, towards +x) drives from x = -upstream to
  L + downstream; direction 1 (upper carriageway, towards -x) from L + upstream to
  -downstream.  Vehicles are inserted upstream and the warm-up time fills the road
  before recording starts, so they enter the section at speed, as in highD.
* With an on-ramp (``ramp_flow_veh_per_s`` > 0) a one-lane ramp joins each direction
  ``ramp_join_m`` before the section as an acceleration lane, the section's rightmost lane,
  which ends ``downstream_m`` after the section: ramp traffic must merge left inside the
  recorded section.  The section then has ``n_lanes + 1`` lanes along its whole length (highD's
  layout holds one set of markings per direction), and the explicit connections (``road.con.xml``)
  shift the main lanes one to the left across the join and drop the acceleration lane at its end.
* Lane changes use SUMO's sublane model (``--lateral-resolution``): the lateral
  position moves continuously at most ``maxSpeedLat`` [m/s]; nobody jumps lanes.
* SUMO steps at 0.04 s (25 Hz, highD's frame rate) and writes its floating-car data
  (FCD) as CSV, which is turned into highD's image frame: x to the right, y downwards,
  box upper-left corners, upper carriageway (direction 1) above the lower one, lanes
  ``lane_width_m`` wide with a ``median_m`` gap between the carriageways.

SUMO runs as its own executable with FCD output rather than stepped through
TraCI/libsumo: the C++ side writes every vehicle-step itself, so no Python runs per
step (the eclipse-sumo wheel ships the binaries and TraCI, but no libsumo Python
module).

This module writes and runs the scenario; :mod:`sim.data.fcd` turns SUMO's output into
highD's layout and :mod:`sim.data.generate` does both for a seeded series of recordings.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

FRAME_RATE_HZ = 25.0
STEP_LENGTH_S = 1.0 / FRAME_RATE_HZ
#: recordingMeta ``locationId`` of generated recordings (highD uses 1-6).
SYNTHETIC_LOCATION_ID = 0


@dataclass(frozen=True)
class ScenarioConfig:
    """A synthetic motorway recording: road, traffic and SUMO settings.

    Speeds in m/s, lengths in m, times in s.  Everything not in the CLI has a
    highD-inspired default.
    """

    n_lanes: int = 3  # lanes per direction
    length_m: float = 1000.0  # recorded section
    duration_s: float = 180.0  # recorded time
    density_veh_per_km_lane: float = 12.0  # target traffic density; sets the inflow
    truck_share: float = 0.15  # fraction of trucks in the inflow
    lane_width_m: float = 3.75
    median_m: float = 4.0  # gap between the carriageways' inner markings
    first_marking_y_m: float = 8.0  # image y of the upper carriageway's outer marking
    upstream_m: float = 1000.0  # insertion zone before the section (lets vehicles settle)
    downstream_m: float = 200.0  # road after the section (no end effects inside it)
    warmup_s: float | None = None  # simulated before recording; None: fill the road once
    lane_speed_mps: float = 36.11  # SUMO lane speed that speed factors multiply (130 km/h)
    car_speed_factor_mean: float = 0.95  # cars' desired speed / lane speed
    car_speed_factor_std: float = 0.12
    car_max_speed_mps: float = 55.0  # [m/s] cars' vehicle maximum (198 km/h)
    truck_speed_factor_mean: float = 0.68  # trucks' desired speed / lane speed (88 km/h)
    truck_speed_factor_std: float = 0.03
    truck_max_speed_mps: float = 25.0  # [m/s] trucks' limiter (90 km/h; EU trucks: 89 km/h)
    car_tau_range_s: tuple[float, float] = (0.6, 1.4)  # IDM time headway, uniform per car type
    truck_tau_range_s: tuple[float, float] = (1.0, 1.6)
    car_lc_speed_gain: float = 0.3  # SUMO lcSpeedGain (default 1): eagerness to overtake
    truck_lc_speed_gain: float = 0.05
    lc_keep_right: float = 1.0  # SUMO lcKeepRight (default 1): eagerness to return right
    # Peak lateral speed of a lane change, uniform per type: a 3.75 m change then takes
    # ~3.5-7 s, the spread highD shows, instead of one fixed duration.
    car_max_speed_lat_range_mps: tuple[float, float] = (0.6, 1.3)
    truck_max_speed_lat_range_mps: tuple[float, float] = (0.45, 0.8)
    lateral_resolution_m: float = 0.8  # sublane width of SUMO's SL2015 model
    expected_speed_mps: float = 31.0  # used only to turn density into an inflow
    n_car_types: int = 8  # car sizes are drawn per type (SUMO draws types per vehicle)
    n_truck_types: int = 4
    # A bottleneck after the section: the road narrows to this many lanes ``downstream_m`` after
    # the section's end for ``bottleneck_m``.  Demand above its capacity queues back into the
    # recorded section as stop-and-go waves (the congested family).  None = no bottleneck.
    bottleneck_lanes: int | None = None
    bottleneck_m: float = 500.0
    # SUMO departSpeed of the flows: "max" (the shipped sample's) inserts each vehicle at its
    # maximum speed; with it free-flow traffic was measured at about 9.5 veh/km/lane whatever
    # density was asked (README, Traffic families); "avg" (the lane's mean speed) let the dense
    # family reach 23.9.
    depart_speed: str = "max"
    # An on-ramp (module docstring): ramp inflow per direction [veh/s] (0 = no ramp), where the ramp
    # joins [m before the section] and its speed limit [m/s] (80 km/h: vehicles enter the acceleration
    # lane slower than the main lanes, as merging traffic does).
    ramp_flow_veh_per_s: float = 0.0
    ramp_join_m: float = 30.0
    ramp_speed_mps: float = 22.22

    def __post_init__(self) -> None:
        checks = {
            "n_lanes": self.n_lanes >= 1,
            "length_m": self.length_m >= 50.0,
            "duration_s": self.duration_s >= 1.0,
            "density_veh_per_km_lane": self.density_veh_per_km_lane > 0.0,
            "truck_share": 0.0 <= self.truck_share <= 1.0,
            "lane_width_m": 2.5 <= self.lane_width_m <= 5.0,
            "median_m": self.median_m >= 0.0,
            "upstream_m": self.upstream_m >= 100.0,
            "downstream_m": self.downstream_m >= 30.0,
            "lane_speed_mps": self.lane_speed_mps > 0.0,
            "expected_speed_mps": self.expected_speed_mps > 0.0,
            "lateral_resolution_m": 0.1 <= self.lateral_resolution_m <= self.lane_width_m,
            "n_car_types": self.n_car_types >= 1,
            "n_truck_types": self.n_truck_types >= 1,
            "bottleneck_lanes": self.bottleneck_lanes is None or 1 <= self.bottleneck_lanes < self.n_lanes,
            "bottleneck_m": self.bottleneck_m >= 50.0,
            "depart_speed": self.depart_speed in ("max", "avg", "desired"),
            # SUMO's flow probability is per second: at most one ramp vehicle per second and flow.
            "ramp_flow_veh_per_s": 0.0 <= self.ramp_flow_veh_per_s <= 1.0,
            "ramp_join_m": 10.0 <= self.ramp_join_m <= self.upstream_m - 50.0,
            "ramp_speed_mps": self.ramp_speed_mps > 0.0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid scenario settings: {', '.join(f'{b}={getattr(self, b)!r}' for b in bad)}")
        if self.has_ramp and self.bottleneck_lanes is not None:
            raise ValueError("invalid scenario settings: an on-ramp (ramp_flow_veh_per_s > 0) and a bottleneck "
                             "(bottleneck_lanes) cannot be combined")
        if self.warmup_s is not None and self.warmup_s < 0:
            raise ValueError(f"warmup_s must be >= 0, got {self.warmup_s}")
        # SUMO's flows take a per-second insertion probability: at most 1 per car flow (one per lane)
        # and per truck flow (one per direction). Above that SUMO stops with an error.
        car_flow = self.inflow_veh_per_s_lane * (1.0 - self.truck_share)
        truck_flow = self.inflow_veh_per_s_lane * self.n_lanes * self.truck_share
        if max(car_flow, truck_flow) > 1.0:
            most = 1000.0 / self.expected_speed_mps / max(1.0 - self.truck_share, self.n_lanes * self.truck_share)
            raise ValueError(f"density_veh_per_km_lane={self.density_veh_per_km_lane:g} asks SUMO for more than one "
                             f"vehicle per second and flow; with these lanes and trucks it can insert at most "
                             f"{most:.0f} veh/km/lane")

    @property
    def has_ramp(self) -> bool:
        return self.ramp_flow_veh_per_s > 0.0

    @property
    def section_lanes(self) -> int:
        """Lanes per direction inside the recorded section: the acceleration lane as well, with a ramp."""
        return self.n_lanes + int(self.has_ramp)

    @property
    def inflow_veh_per_s_lane(self) -> float:
        """Poisson inflow per lane [veh/s] = density [veh/m] * expected speed [m/s]."""
        return self.density_veh_per_km_lane / 1000.0 * self.expected_speed_mps

    @property
    def warmup_time_s(self) -> float:
        """Time simulated before the first frame: long enough for a slow truck to cross, rounded up
        to whole SUMO steps.  (Half a step off, two steps round to the same frame and a vehicle
        appears twice in one frame: with a 450 m section the old unrounded 72.5 s did that.)"""
        t = self.warmup_s if self.warmup_s is not None else \
            (self.upstream_m + self.length_m) / (0.8 * self.truck_max_speed_mps)
        return math.ceil(t / STEP_LENGTH_S - 1e-6) * STEP_LENGTH_S

    @property
    def upper_markings_m(self) -> np.ndarray:
        """Image-frame y [m] of the upper carriageway's markings (direction 1), ascending."""
        return self.first_marking_y_m + self.lane_width_m * np.arange(self.section_lanes + 1)

    @property
    def lower_markings_m(self) -> np.ndarray:
        """Image-frame y [m] of the lower carriageway's markings (direction 2), ascending."""
        return self.upper_markings_m[-1] + self.median_m + self.lane_width_m * np.arange(self.section_lanes + 1)


# ---------------------------------------------------------------------------------
# SUMO binaries and scenario files
# ---------------------------------------------------------------------------------

def sumo_home() -> Path:
    """``SUMO_HOME`` of the ``eclipse-sumo`` package (raises a clear error when absent)."""
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        raise RuntimeError("Eclipse SUMO is not installed: pip install 'highwayllm[sumo]' "
                           "(the eclipse-sumo package) to generate recordings") from None
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str) -> Path:
    """Path of a SUMO executable (``sumo``, ``netconvert``, ...) shipped by eclipse-sumo."""
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise RuntimeError(f"SUMO executable {name} not found in {path.parent}")
    return path


def sumo_available() -> bool:
    """Whether recordings can be generated here (eclipse-sumo importable, binaries present)."""
    try:
        sumo_binary("sumo")
        sumo_binary("netconvert")
    except RuntimeError:
        return False
    return True


def _run(cmd: list[str], what: str) -> None:
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed (exit {proc.returncode}): {(proc.stderr or proc.stdout).strip()[-2000:]}")


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vType: class, size [m], desired-speed distribution."""

    type_id: str
    vehicle_class: str  # "Car" or "Truck" (highD's names)
    length_m: float
    width_m: float
    probability: float
    tau_s: float  # IDM desired time headway [s]
    max_speed_lat_mps: float  # peak lateral speed of a lane change [m/s]


def draw_vehicle_types(cfg: ScenarioConfig, rng: np.random.Generator) -> list[VehicleType]:
    """Car and truck types with highD-like sizes (cars ~4-5 m, trucks ~10-19 m)."""
    types = []
    car_len = np.clip(rng.normal(4.6, 0.4, cfg.n_car_types), 3.6, 5.6)
    car_w = np.clip(rng.normal(1.85, 0.08, cfg.n_car_types), 1.6, 2.1)
    # Drivers differ in how closely they follow: one IDM time headway per type.
    car_tau = rng.uniform(*cfg.car_tau_range_s, cfg.n_car_types)
    car_lat = rng.uniform(*cfg.car_max_speed_lat_range_mps, cfg.n_car_types)
    for i, (ln, w, tau, lat) in enumerate(zip(car_len, car_w, car_tau, car_lat)):
        types.append(VehicleType(f"car{i}", "Car", round(float(ln), 2), round(float(w), 2),
                                 (1.0 - cfg.truck_share) / cfg.n_car_types, round(float(tau), 2),
                                 round(float(lat), 2)))
    truck_len = rng.uniform(10.0, 18.75, cfg.n_truck_types)
    truck_tau = rng.uniform(*cfg.truck_tau_range_s, cfg.n_truck_types)
    truck_lat = rng.uniform(*cfg.truck_max_speed_lat_range_mps, cfg.n_truck_types)
    for i, (ln, tau, lat) in enumerate(zip(truck_len, truck_tau, truck_lat)):
        types.append(VehicleType(f"truck{i}", "Truck", round(float(ln), 2), 2.55,
                                 cfg.truck_share / cfg.n_truck_types, round(float(tau), 2),
                                 round(float(lat), 2)))
    return [t for t in types if t.probability > 0]


@dataclass(frozen=True)
class Scenario:
    """Files of one generated scenario and the types it uses."""

    net: Path
    routes: Path
    types: tuple[VehicleType, ...]
    end_s: float  # last simulated time


def write_scenario(cfg: ScenarioConfig, seed: int, folder: Path) -> Scenario:
    """Write the network (via netconvert) and the routes for one seeded recording."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    net, routes_of = _write_network(cfg, folder)

    types = draw_vehicle_types(cfg, rng)
    end_s = cfg.warmup_time_s + cfg.duration_s
    routes = ET.Element("routes")
    for t in types:
        truck = t.vehicle_class == "Truck"
        mean = cfg.truck_speed_factor_mean if truck else cfg.car_speed_factor_mean
        std = cfg.truck_speed_factor_std if truck else cfg.car_speed_factor_std
        ET.SubElement(routes, "vType", id=t.type_id, vClass="truck" if truck else "passenger",
                      length=f"{t.length_m:.2f}", width=f"{t.width_m:.2f}",
                      minGap="2.5" if truck else "2.0",
                      maxSpeed=f"{cfg.truck_max_speed_mps if truck else cfg.car_max_speed_mps:.2f}",
                      speedFactor=f"norm({mean:.3f},{std:.3f},{max(mean - 3 * std, 0.2):.3f},{mean + 3 * std:.3f})",
                      # IDM (Treiber et al. 2000): smooth accelerations like highD's filtered
                      # tracks, and the same law the project's simulator uses.
                      carFollowModel="IDM", accel="0.8" if truck else "1.6", decel="2.0" if truck else "2.5",
                      tau=f"{t.tau_s:.2f}", delta="4",
                      latAlignment="center",
                      maxSpeedLat=f"{t.max_speed_lat_mps:.2f}",
                      # Less eager overtaking than SUMO's default: highD has ~0.12 lane
                      # changes per vehicle-km.
                      lcKeepRight=f"{cfg.lc_keep_right:.2f}",
                      lcSpeedGain=f"{cfg.truck_lc_speed_gain if truck else cfg.car_lc_speed_gain:.2f}")
    for cls, dist in (("Car", "cars"), ("Truck", "trucks")):
        members = [t for t in types if t.vehicle_class == cls]
        if members:
            ET.SubElement(routes, "vTypeDistribution", id=dist, vTypes=" ".join(t.type_id for t in members),
                          probabilities=" ".join(f"{t.probability:.6f}" for t in members))
    for rid, edge_ids in routes_of.items():
        ET.SubElement(routes, "route", id=rid, edges=" ".join(edge_ids))
    total = cfg.inflow_veh_per_s_lane * cfg.n_lanes  # [veh/s] per direction
    for direction in ("d2", "d1"):
        if cfg.has_ramp:  # the ramp's cars and trucks in the inflow's proportions, at the ramp's speed
            for cls, share in (("cars", 1.0 - cfg.truck_share), ("trucks", cfg.truck_share)):
                if share > 0.0:
                    ET.SubElement(routes, "flow", id=f"{direction}_ramp_{cls}", route=f"r_{direction}_ramp",
                                  type=cls, begin="0", end=f"{end_s:.2f}",
                                  probability=f"{cfg.ramp_flow_veh_per_s * share:.6f}", departLane="0",
                                  departSpeed="max", departPos="base")
        # Poisson flows with per-second probabilities (SUMO scales them to the step).
        # Cars enter on every lane; trucks on the rightmost lane (SUMO index 0), where
        # German trucks drive, so that they do not all have to sort themselves out.
        for lane in range(cfg.n_lanes):
            if cfg.truck_share < 1.0:
                ET.SubElement(routes, "flow", id=f"{direction}_car{lane}", route=f"r_{direction}", type="cars",
                              begin="0", end=f"{end_s:.2f}",
                              probability=f"{total * (1.0 - cfg.truck_share) / cfg.n_lanes:.6f}",
                              departLane=str(lane), departSpeed=cfg.depart_speed, departPos="base")
        if cfg.truck_share > 0.0:
            ET.SubElement(routes, "flow", id=f"{direction}_truck", route=f"r_{direction}", type="trucks",
                          begin="0", end=f"{end_s:.2f}", probability=f"{min(total * cfg.truck_share, 1.0):.6f}",
                          departLane="0", departSpeed=cfg.depart_speed, departPos="base")
    rou = folder / "traffic.rou.xml"
    ET.ElementTree(routes).write(rou)
    return Scenario(net, rou, tuple(types), end_s)


def _write_network(cfg: ScenarioConfig, folder: Path) -> tuple[Path, dict[str, list[str]]]:
    """Nodes, edges (and with a ramp, connections) compiled by netconvert; returns the network and
    the routes' edges by route id (``r_d2``, ``r_d1``; ``r_d2_ramp``, ``r_d1_ramp`` with a ramp).

    Every node and edge id ends in its direction's digit (``sim.data.fcd`` reads the direction
    off it); the section's edges are ``d2`` and ``d1``."""
    L, up, down, w, n = cfg.length_m, cfg.upstream_m, cfg.downstream_m, cfg.lane_width_m, cfg.n_lanes
    # Direction 1 lies at larger SUMO y: the image frame flips y, putting it on top.  Each edge's lanes
    # spread to the right of its line (SUMO's default), so adding the acceleration lane keeps the main
    # lanes where they are.
    gap_y = cfg.section_lanes * w + cfg.median_m
    start2, start1 = (-cfg.ramp_join_m, L + cfg.ramp_join_m) if cfg.has_ramp else (-up, L + up)
    node_xy = {"w2": (start2, 0.0), "e2": (L + down, 0.0), "e1": (start1, gap_y), "w1": (-down, gap_y)}
    edge_list: list[tuple[str, str, str, int, float]] = [
        ("d2", "w2", "e2", cfg.section_lanes, cfg.lane_speed_mps),
        ("d1", "e1", "w1", cfg.section_lanes, cfg.lane_speed_mps)]
    routes = {"r_d2": ["d2"], "r_d1": ["d1"]}
    connections: list[tuple[str, str, int, int]] = []
    if cfg.bottleneck_lanes is not None:  # the narrower road after each direction's section
        node_xy |= {"f2": (L + down + cfg.bottleneck_m, 0.0), "v1": (-down - cfg.bottleneck_m, gap_y)}
        edge_list += [("b2", "e2", "f2", cfg.bottleneck_lanes, cfg.lane_speed_mps),
                      ("b1", "w1", "v1", cfg.bottleneck_lanes, cfg.lane_speed_mps)]
        routes = {"r_d2": ["d2", "b2"], "r_d1": ["d1", "b1"]}
    if cfg.has_ramp:
        # Upstream main road (u), the ramp (r) coming in from the outside at a shallow angle, and the road
        # after the acceleration lane's end (a), 200 m long, where vehicles leave.
        ramp_len, off = 250.0, (n + 1) * w + 25.0
        node_xy |= {"s2": (-up, 0.0), "q2": (start2 - ramp_len, -off), "g2": (L + down + 200.0, 0.0),
                    "s1": (L + up, gap_y), "q1": (start1 + ramp_len, gap_y + off), "g1": (-down - 200.0, gap_y)}
        edge_list += [("u2", "s2", "w2", n, cfg.lane_speed_mps), ("r2", "q2", "w2", 1, cfg.ramp_speed_mps),
                      ("a2", "e2", "g2", n, cfg.lane_speed_mps),
                      ("u1", "s1", "e1", n, cfg.lane_speed_mps), ("r1", "q1", "e1", 1, cfg.ramp_speed_mps),
                      ("a1", "w1", "g1", n, cfg.lane_speed_mps)]
        for d in "21":
            connections += [(f"u{d}", f"d{d}", i, i + 1) for i in range(n)]  # the main lanes shift left
            connections += [(f"r{d}", f"d{d}", 0, 0)]  # the ramp becomes the acceleration lane
            connections += [(f"d{d}", f"a{d}", i + 1, i) for i in range(n)]  # the acceleration lane ends
        routes = {"r_d2": ["u2", "d2", "a2"], "r_d1": ["u1", "d1", "a1"],
                  "r_d2_ramp": ["r2", "d2", "a2"], "r_d1_ramp": ["r1", "d1", "a1"]}
    nodes = ET.Element("nodes")
    for nid, (x, y) in node_xy.items():
        ET.SubElement(nodes, "node", id=nid, x=f"{x:.2f}", y=f"{y:.2f}")
    edges = ET.Element("edges")
    for eid, a, b, n_lanes, speed in edge_list:
        ET.SubElement(edges, "edge", id=eid, attrib={"from": a, "to": b}, numLanes=str(n_lanes),
                      speed=f"{speed:.2f}", width=f"{w:.2f}")
    nod, edg, net = folder / "road.nod.xml", folder / "road.edg.xml", folder / "road.net.xml"
    ET.ElementTree(nodes).write(nod)
    ET.ElementTree(edges).write(edg)
    cmd = [str(sumo_binary("netconvert")), "--node-files", str(nod), "--edge-files", str(edg),
           "--output-file", str(net), "--offset.disable-normalization", "true",
           "--no-turnarounds", "true", "--no-warnings", "true"]
    if connections:
        cons = ET.Element("connections")
        for a, b, from_lane, to_lane in connections:
            ET.SubElement(cons, "connection", attrib={"from": a, "to": b, "fromLane": str(from_lane),
                                                      "toLane": str(to_lane)})
        con = folder / "road.con.xml"
        ET.ElementTree(cons).write(con)
        cmd += ["--connection-files", str(con)]
    _run(cmd, "netconvert")
    return net, routes


def lane_centre_sumo_y(net: Path) -> dict[str, np.ndarray]:
    """SUMO y [m] of every lane's centre line, per edge id, by lane index (0 = rightmost)."""
    out: dict[str, dict[int, float]] = {}
    for edge in ET.parse(net).getroot().iter("edge"):
        if edge.get("function") == "internal":
            continue
        for lane in edge.iter("lane"):
            ys = [float(p.split(",")[1]) for p in lane.get("shape", "").split()]
            out.setdefault(edge.get("id", ""), {})[int(lane.get("index", "0"))] = float(np.mean(ys))
    return {e: np.array([v[i] for i in sorted(v)]) for e, v in out.items()}


def run_sumo(cfg: ScenarioConfig, scenario: Scenario, seed: int, fcd_csv: Path) -> pd.DataFrame:
    """Run SUMO headless at 25 Hz and return its floating-car data (one row per vehicle-step)."""
    cmd = [str(sumo_binary("sumo")), "--net-file", str(scenario.net), "--route-files", str(scenario.routes),
           "--step-length", f"{STEP_LENGTH_S:g}", "--lateral-resolution", f"{cfg.lateral_resolution_m:g}",
           "--seed", str(seed), "--begin", "0", "--end", f"{scenario.end_s:.2f}",
           "--fcd-output", str(fcd_csv), "--output.format", "csv", "--precision", "3",
           "--fcd-output.attributes", "x,y,angle,type,speed,lane,acceleration",
           "--device.fcd.begin", f"{cfg.warmup_time_s - STEP_LENGTH_S:.2f}",
           "--no-step-log", "true", "--no-warnings", "true", "--collision.action", "warn",
           "--time-to-teleport", "-1"]
    _run(cmd, "sumo")
    fcd = pd.read_csv(fcd_csv, sep=";")
    fcd.columns = [c.removeprefix("vehicle_").removeprefix("timestep_") for c in fcd.columns]
    return fcd.dropna(subset=["id"])


__all__ = ["FRAME_RATE_HZ", "Scenario", "ScenarioConfig", "VehicleType", "draw_vehicle_types",
           "lane_centre_sumo_y", "run_sumo", "sumo_available", "sumo_binary", "sumo_home", "write_scenario"]
