"""Traffic families: named settings of the SUMO generator (``highwayllm data generate --family``).

Each family changes a few ``sim.data.sumo.ScenarioConfig`` fields from the defaults, which
are the shipped sample's free-flow traffic; explicit command-line values override a
family's.  What the generator cannot make yet is not listed: stop-and-go congestion and
on-ramp merges need a bottleneck in the network (a lane drop, a ramp), and SUMO's flows
insert at most one vehicle per lane and second, which caps the density at about
38 veh/km/lane (``ScenarioConfig`` says so).  Short sections (400-600 m, as real datasets
have) are not a family yet: the generator writes a vehicle twice in one frame there.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Family:
    description: str
    settings: dict[str, object] = field(default_factory=dict)  # ScenarioConfig fields


FAMILIES: dict[str, Family] = {
    "free": Family("free flow, 3 lanes, 12 veh/km/lane, 15 % trucks: the shipped sample's settings"),
    "dense": Family("dense traffic, 26 veh/km/lane", {"density_veh_per_km_lane": 26.0}),
    "trucks": Family("a higher truck share, 35 %", {"truck_share": 0.35}),
    "assertive": Family("assertive lane changers: eager to overtake, slow to return right, short headways",
                        {"car_lc_speed_gain": 1.5, "lc_keep_right": 0.3, "car_tau_range_s": (0.5, 1.0)}),
    "two-lane": Family("2 lanes per direction, 16 veh/km/lane", {"n_lanes": 2, "density_veh_per_km_lane": 16.0}),
    "five-lane": Family("5 lanes per direction, 14 veh/km/lane", {"n_lanes": 5, "density_veh_per_km_lane": 14.0}),
}
