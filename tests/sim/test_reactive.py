"""Reactive traffic: a replayed vehicle that would drive into the ego switches to IDM (sim.reactive)."""

from __future__ import annotations

import dataclasses

import numpy as np

from client.idm import IDMParams
from client.models import Action
from sim.collisions import CollisionKind
from sim.episode import Episode, EpisodeConfig
from sim.reactive import DROP_BEHIND_M, ReactiveAgents
from sim.scenes import TrackSpec
from sim.vehicle import VehicleState
from sim.world import Traffic
from tests.sim.conftest import LANE_Y, SceneFactory

FREE = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=10.0)
REACTIVE = dataclasses.replace(FREE, reactive=True)


def _drive(ep: Episode) -> Episode:
    while not ep.done:
        ep.apply(Action.LK)
    return ep


def test_a_fast_follower_brakes_for_the_ego_instead_of_hitting_it(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 100.0, LANE_Y[1], 30.0), TrackSpec(2, 70.0, LANE_Y[1], 45.0)], n_frames=300)
    replayed = _drive(Episode(rec, 1, FREE))
    assert [c.kind for c in replayed.metrics().collisions] == [CollisionKind.REAR_ENDED]
    assert replayed.takeovers == []
    reactive = _drive(Episode(rec, 1, REACTIVE))
    m = reactive.metrics()
    assert m.collisions == () and m.takeovers == 1
    (vid, t), = reactive.takeovers
    assert vid == 2 and 0.0 < t < 2.0  # as soon as its gap fell below IDM's desired gap
    follower = reactive.traffic()
    i = list(follower.ids).index(2)
    assert follower.vx_mps[i] < 45.0 - 5.0  # it slowed down towards the ego's speed
    # Right after the takeover it brakes, and the traffic (so the ego's radar) reports that braking.
    ep = Episode(rec, 1, REACTIVE)
    while not ep.takeovers:
        ep.apply(Action.LK)
    tr = ep.traffic()
    assert tr.ax_mps2[list(tr.ids).index(2)] < -1.0


def test_a_recorded_merge_into_the_gap_behind_the_ego_is_called_off(scene: SceneFactory) -> None:
    # Vehicle 2 starts in the left lane, just behind the ego, and moves right into the ego's lane.
    merge = TrackSpec(2, 88.0, LANE_Y[0], 36.0, y_velocity_mps=1.5)
    rec = scene([TrackSpec(1, 100.0, LANE_Y[1], 30.0), merge], n_frames=300)
    assert _drive(Episode(rec, 1, FREE)).metrics().collisions != ()  # the replay drives into the ego
    reactive = _drive(Episode(rec, 1, REACTIVE))
    assert reactive.metrics().collisions == () and [v for v, _ in reactive.takeovers] == [2]


def test_a_recorded_lane_change_into_the_egos_side_is_called_off(scene: SceneFactory) -> None:
    # Vehicle 2 is beside the ego, its centre 2 m ahead, already 1 m towards the ego's lane, and
    # moves right into it, a little faster than the ego (which accelerates, but does not pass it).
    cut = TrackSpec(2, 102.0, LANE_Y[0] + 1.0, 31.0, y_velocity_mps=1.0)
    rec = scene([TrackSpec(1, 100.0, LANE_Y[1], 30.0), cut], n_frames=300)
    assert [c.kind for c in _drive(Episode(rec, 1, FREE)).metrics().collisions] == [CollisionKind.CUT_IN]
    reactive = _drive(Episode(rec, 1, REACTIVE))
    assert reactive.metrics().collisions == () and [v for v, _ in reactive.takeovers] == [2]
    tr = reactive.traffic()
    assert abs(tr.y_m[list(tr.ids).index(2)] - reactive.ego.y_m) > 1.9  # it kept out of the ego's lane


def test_vehicles_that_never_come_close_keep_their_replay(scene: SceneFactory) -> None:
    specs = [TrackSpec(1, 100.0, LANE_Y[1], 30.0), TrackSpec(2, 20.0, LANE_Y[1], 30.0),
             TrackSpec(3, 150.0, LANE_Y[0], 25.0)]
    rec = scene(specs, n_frames=300)
    a, b = _drive(Episode(rec, 1, FREE)), _drive(Episode(rec, 1, REACTIVE))
    assert b.takeovers == []
    assert a.metrics() == b.metrics()
    ta, tb = a.traffic(), b.traffic()
    assert list(ta.x_m) == list(tb.x_m) and list(ta.ids) == list(tb.ids)


def test_a_fork_carries_the_agents(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 100.0, LANE_Y[1], 30.0), TrackSpec(2, 70.0, LANE_Y[1], 45.0)], n_frames=300)
    ep = Episode(rec, 1, REACTIVE)
    for _ in range(3):
        ep.apply(Action.LK)
    fork = ep.fork()
    assert fork.takeovers == ep.takeovers != []
    _drive(fork)
    assert len(ep.takeovers) <= len(fork.takeovers) and ep.time_s == 3.0  # the original did not move


def _traffic(xs: list[float], vs: list[float]) -> Traffic:
    n = len(xs)
    return Traffic(ids=np.arange(1, n + 1, dtype=np.int64), x_m=np.array(xs), y_m=np.zeros(n), vx_mps=np.array(vs),
                   vy_mps=np.zeros(n), length_m=np.full(n, 4.5), width_m=np.full(n, 1.9),
                   lane=np.zeros(n, dtype=np.int64), ax_mps2=np.zeros(n))


def test_no_takeover_beyond_the_drop_distance_behind_the_ego() -> None:
    # Vehicle 1 takes over behind the ego; the ego is then far ahead, vehicle 1 just inside the drop
    # distance and vehicle 2 close behind it, beyond it: 2 keeps its replay (it would be dropped at
    # the next step and taken over again, every step).
    agents = ReactiveAgents(IDMParams())
    agents.apply(_traffic([992.0], [40.0]), VehicleState(1000.0, 0.0, 30.0, 0.0), 0.0, 0.04)
    assert [v for v, _ in agents.takeovers] == [1]
    ego = VehicleState(992.0 + DROP_BEHIND_M - 5.0, 0.0, 30.0, 0.0)
    tr = agents.apply(_traffic([992.0, 979.0], [40.0, 40.0]), ego, 0.04, 0.04)
    assert [v for v, _ in agents.takeovers] == [1] and len(agents) == 1
    assert list(tr.ids) == [2, 1]  # the replayed row of 2, then agent 1
