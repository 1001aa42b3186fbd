"""Traffic families: named settings of the SUMO generator (``highwayllm data generate --family``).

Each family changes a few ``sim.data.sumo.ScenarioConfig`` fields from the defaults, which
are the shipped sample's free-flow traffic; explicit command-line values override a
family's.  ``congested`` queues traffic behind a lane drop after the section (a bottleneck
that SUMO's flows fill faster than it drains: stop-and-go waves run back through the
section); ``short`` records 420 m, highD's typical section; ``on-ramp`` adds a ramp whose
acceleration lane runs along the whole section and ends just after it, so the ramp's traffic
merges (cuts in) inside it (the section holds the acceleration lane as its rightmost lane
throughout, since highD's layout has one set of markings per direction).  SUMO's flows insert
at most one vehicle per lane and second, which caps the density at about 38 veh/km/lane
(``ScenarioConfig`` says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Family:
    description: str
    settings: dict[str, object] = field(default_factory=dict)  # ScenarioConfig fields


FAMILIES: dict[str, Family] = {
    "free": Family("free flow, 3 lanes, 12 veh/km/lane, 15 % trucks: the shipped sample's settings"),
    # Vehicles enter at the lane's mean speed: at their maximum speed SUMO could not insert more than
    # about 9.5 veh/km/lane (ScenarioConfig.depart_speed; README, Traffic families).
    "dense": Family("dense traffic, 26 veh/km/lane asked, vehicles entering at the lane's mean speed",
                    {"density_veh_per_km_lane": 26.0, "depart_speed": "avg"}),
    "trucks": Family("a higher truck share, 35 %", {"truck_share": 0.35}),
    "assertive": Family("assertive lane changers: eager to overtake, slow to return right, short headways",
                        {"car_lc_speed_gain": 1.5, "lc_keep_right": 0.3, "car_tau_range_s": (0.5, 1.0)}),
    "two-lane": Family("2 lanes per direction, 16 veh/km/lane", {"n_lanes": 2, "density_veh_per_km_lane": 16.0}),
    "five-lane": Family("5 lanes per direction, 14 veh/km/lane", {"n_lanes": 5, "density_veh_per_km_lane": 14.0}),
    "congested": Family("stop-and-go: a 600 m section, 3 lanes narrowing to 2 just after it, demand above the "
                        "bottleneck's capacity (24 veh/km/lane), 240 s of warm-up so the queue reaches the section",
                        {"length_m": 600.0, "downstream_m": 50.0, "bottleneck_lanes": 2,
                         "density_veh_per_km_lane": 24.0, "warmup_s": 240.0}),
    "on-ramp": Family("on-ramp merges: 3 lanes, 16 veh/km/lane, and a ramp of 900 veh/h per direction whose "
                      "acceleration lane (a 4th lane, 490 m) ends 40 m after a 420 m section",
                      {"length_m": 420.0, "downstream_m": 40.0, "density_veh_per_km_lane": 16.0,
                       "ramp_flow_veh_per_s": 0.25}),
    "short": Family("a 420 m section (highD's typical length), 12 veh/km/lane", {"length_m": 420.0}),
}
