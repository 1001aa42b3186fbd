"""Stepping the world: episodes over crafted highD-format scenes."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import Action, Slot, Waypoint
from sim.collisions import CollisionKind
from sim.episode import Episode, EpisodeConfig
from sim.sampling import candidate_egos, sample_episodes
from sim.scenes import TrackSpec
from tests.sim.conftest import LANE_Y, SceneFactory

FREE = EpisodeConfig(min_road_ahead_m=0.0)


def test_idm_stops_behind_a_standing_obstacle_without_collision(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 300.0, LANE_Y[1], 0.0)], n_frames=1000)
    ep = Episode(rec, 1, FREE)
    while not ep.done:
        out = ep.apply(Action.LK)
        assert not out.collisions
    m = ep.metrics()
    assert m.collisions == () and ep.termination == "time_limit"
    assert ep.ego.vx_mps == pytest.approx(0.0, abs=1e-6)
    gap = 300.0 - ep.ego.x_m - 4.5
    assert 8.0 < gap < 10.5  # stops about s0 = 10 m behind
    assert m.peak_abs_ax_mps2 <= 5.0 + 1e-9  # never brakes harder than b_max
    assert m.min_ttc_s > 1.0


def test_replayed_vehicles_are_exactly_where_their_tracks_say(scene: SceneFactory) -> None:
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 25.0),
             TrackSpec(2, 80.0, LANE_Y[0], 31.0, y_velocity_mps=0.3, x_acceleration_mps2=0.5),
             TrackSpec(3, 150.0, LANE_Y[2], 22.0, first_frame=30, n_frames=200),
             TrackSpec(4, 40.0, 10.0, -28.0, direction=1)]  # other carriageway: never replayed
    rec = scene(specs, n_frames=400)
    ep = Episode(rec, 1, FREE)
    t = rec.tracks
    for _ in range(6):
        ep.apply(Action.LK)
        tr = ep.traffic()
        frame = ep.first_frame + ep.tick
        rows = t[(t["frame"] == frame) & (t["direction"] == 2) & (t["id"] != 1)].sort_values("id")
        np.testing.assert_array_equal(tr.ids, rows["id"].to_numpy())
        for col in ("x_m", "y_m", "vx_mps", "vy_mps", "length_m", "width_m", "ax_mps2"):
            np.testing.assert_array_equal(getattr(tr, col), rows[col].to_numpy())
        assert 1 not in tr.ids and 4 not in tr.ids
    assert 3 in ep.traffic().ids  # entered at frame 30
    # The radar reports the measured acceleration of the vehicle it sees.
    seen = ep.observe().neighbour(Slot.LEFT_PRECEDING)
    assert seen is not None and seen.ax_mps2 == pytest.approx(0.5)
    # Behind the ego the replay knows the traffic only back to the section's start (x = 0): 20 m at
    # the start; once that is beyond the radar's range (200 m) the radar's range is what limits.
    assert Episode(rec, 1, FREE).observe().visible_behind_m == pytest.approx(20.0)
    assert ep.ego.x_m > 200.0 and ep.observe().visible_behind_m is None


def test_interpolated_replay_at_another_rate(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 25.0), TrackSpec(2, 80.0, LANE_Y[0], 30.0)], n_frames=100)
    ep = Episode(rec, 1, EpisodeConfig(min_road_ahead_m=0.0, sim_rate_hz=50.0))
    assert ep.ticks_per_decision == 50
    x = rec.track(2)["x_m"].to_numpy()
    assert ep.replay.at(1).x_m[0] == pytest.approx((x[0] + x[1]) / 2)
    assert ep.replay.at(2).x_m[0] == x[1]


def test_direction_one_traffic_is_mirrored(scene: SceneFactory) -> None:
    # Upper carriageway 6.0 | 9.75 | 13.5 | 17.25 (image y); 17.25 is the median.
    # Ego in the image's middle lane at x=400 moving towards -x; vehicle 2 is ahead of it
    # (smaller image x), vehicle 3 is to the ego's left (next to the median, larger image y).
    specs = [TrackSpec(1, 400.0, 11.625, -30.0, direction=1),
             TrackSpec(2, 350.0, 11.625, -25.0, direction=1),
             TrackSpec(3, 401.0, 15.375, -30.0, direction=1),
             TrackSpec(4, 100.0, LANE_Y[1], 30.0)]  # other carriageway
    rec = scene(specs, n_frames=50)
    ep = Episode(rec, 1, FREE)
    extent = rec.carriageways[1].x_extent_m
    assert ep.ego.x_m == pytest.approx(extent - 400.0)
    assert ep.ego.vx_mps == pytest.approx(30.0)
    np.testing.assert_allclose(ep.road.markings_y_m, [6.0, 9.75, 13.5, 17.25])
    obs = ep.observe()
    assert obs.lanes.ego_lane == 1
    pre = obs.neighbour(Slot.PRECEDING)
    assert pre is not None and pre.x_m == pytest.approx(extent - 350.0) and pre.x_m > obs.ego.x_m
    left = obs.neighbour(Slot.LEFT_ALONGSIDE)
    assert left is not None and left.y_m < obs.ego.y_m and obs.lanes.centre_y_m(0) == pytest.approx(left.y_m, abs=0.01)
    assert {v.slot for v in obs.surrounding} == {Slot.PRECEDING, Slot.LEFT_ALONGSIDE}
    ep.apply(Action.LK)
    # Moves forward in the road frame (IDM brakes a little for the slower vehicle 2 ahead).
    assert 25.0 < ep.ego.x_m - (extent - 400.0) < 30.1


def test_neighbour_slots_follow_highd_semantics(scene: SceneFactory) -> None:
    specs = [TrackSpec(1, 100.0, LANE_Y[1], 30.0),
             TrackSpec(2, 140.0, LANE_Y[1], 30.0), TrackSpec(3, 170.0, LANE_Y[1], 30.0),  # preceding = 2
             TrackSpec(4, 60.0, LANE_Y[1], 30.0),  # following
             TrackSpec(5, 103.0, LANE_Y[0], 30.0),  # left alongside (overlaps)
             TrackSpec(6, 130.0, LANE_Y[0], 30.0),  # left preceding
             TrackSpec(7, 50.0, LANE_Y[2], 30.0),  # right following
             TrackSpec(8, 500.0, LANE_Y[2], 30.0)]  # beyond the radar
    ep = Episode(scene(specs, n_frames=30), 1, FREE)
    assert ep.neighbour_ids() == {"preceding": 2, "following": 4, "left_alongside": 5,
                                  "left_preceding": 6, "right_following": 7}
    obs = ep.observe()
    assert obs.neighbour(Slot.PRECEDING).x_m == pytest.approx(140.0)  # type: ignore[union-attr]
    assert obs.neighbour(Slot.RIGHT_PRECEDING) is None


def test_a_truck_astride_the_marking_beside_the_ego_is_alongside_in_the_next_lane(scene: SceneFactory) -> None:
    # Its centre 0.1 m inside the ego lane, on the marking to lane 2 (28.5 m), its box beside the
    # ego's: highD would make it the ego lane's follower, where the nearer car 4 would hide it.
    ego = TrackSpec(1, 100.0, LANE_Y[1] - 1.0, 5.0)
    specs = [ego, TrackSpec(2, 95.0, 28.4, 5.0, length_m=17.0, width_m=2.5, vehicle_class="Truck"),
             TrackSpec(4, 93.0, LANE_Y[1] - 1.0, 5.0),
             TrackSpec(5, 60.0, 28.4, 5.0, length_m=17.0, width_m=2.5, vehicle_class="Truck")]  # not alongside
    ep = Episode(scene(specs, n_frames=30), 1, FREE)
    assert ep.neighbour_ids() == {"following": 4, "right_alongside": 2}
    assert ep.observe().neighbour(Slot.RIGHT_ALONGSIDE) is not None  # the wire form accepts it (lane tolerance)


def test_lane_change_through_episode_and_invalid_actions(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[0], 30.0)], n_frames=1000)
    ep = Episode(rec, 1, FREE)
    assert ep.valid_actions() == (Action.RLC, Action.LK)
    assert ep.observe().lanes.changing_to is None  # the client tells the service of no change
    out = ep.apply(Action.LLC)  # no lane left of lane 0
    assert out.invalid_action and not out.lane_change_started and ep.target_lane == 0
    out = ep.apply(Action.RLC)
    assert out.lane_change_started and ep.lane_change_in_progress
    assert ep.observe().lanes.changing_to == 1  # the change under way, as /safety-check reads it
    assert not ep.observe().lanes.returning
    assert ep.valid_actions() == (Action.LLC, Action.RLC, Action.LK)
    for _ in range(5):
        ep.apply(Action.LK)  # LK continues the change
    assert ep.ego.y_m == pytest.approx(LANE_Y[1], abs=0.1)
    assert not ep.lane_change_in_progress and ep.metrics().lane_changes == 1
    assert ep.observe().lanes.changing_to is None
    assert ep.metrics().invalid_actions == 1 and ep.metrics().collisions == ()
    # Abort: RLC then LLC before crossing the marking returns to lane 1.
    ep.apply(Action.RLC)
    out = ep.apply(Action.LLC)
    assert out.lane_change_aborted and ep.target_lane == 1
    assert ep._lc.pid.gains is ep.config.abort_pid  # firmer limits while aborting
    assert ep.lane_change_in_progress and ep.observe().lanes.changing_to == 1  # the return, as the API says
    assert ep.observe().lanes.returning
    out = ep.apply(Action.LLC)  # the direction back: the return goes on, no new change to lane 0
    assert not out.lane_change_started and ep.target_lane == 1
    for _ in range(5):
        ep.apply(Action.LK)
    assert ep.ego.y_m == pytest.approx(LANE_Y[1], abs=0.15)
    assert not ep.observe().lanes.returning and ep.observe().lanes.changing_to is None
    assert ep._lc.pid.gains is ep.config.pid and ep.metrics().peak_abs_ay_mps2 <= 3.0 + 1e-9
    with pytest.raises(ValueError, match="Action"):
        ep.apply("LK")  # type: ignore[arg-type]


def test_waypoint_mode_follows_the_plan(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0)], n_frames=400)
    ep = Episode(rec, 1, FREE)
    x0, y0 = ep.ego.x_m, ep.ego.y_m
    wps = [Waypoint(t_s=1.0, x_m=x0 + 30, y_m=y0 - 0.5), Waypoint(t_s=2.0, x_m=x0 + 60, y_m=y0 - 1.5),
           Waypoint(t_s=3.0, x_m=x0 + 90, y_m=y0 - 3.0)]
    out = ep.apply(Action.LLC, wps)
    assert out.ticks == 25 and len(ep.plans) == 1
    assert ep.ego.x_m == pytest.approx(x0 + 30, abs=1.0)
    assert ep.ego.y_m < y0 - 0.2
    with pytest.raises(ValueError, match="t_s"):
        ep.apply(Action.LK, [Waypoint(t_s=0.0, x_m=0.0, y_m=0.0)])


def _ego_among(scene: SceneFactory, other: TrackSpec, ego: TrackSpec | None = None) -> Episode:
    ego = ego or TrackSpec(1, 100.0, LANE_Y[1], 30.0)
    return Episode(scene([ego, other], n_frames=300), 1, FREE)


def test_idm_brakes_for_a_vehicle_in_the_target_lane(scene: SceneFactory) -> None:
    # Changing lanes next to a vehicle slightly ahead in the target lane: IDM (leader in the
    # current AND the target lane) drops back behind it instead of swiping it.
    ep = _ego_among(scene, TrackSpec(2, 101.0, LANE_Y[0], 30.0))
    ep.apply(Action.LLC)
    for _ in range(6):
        ep.apply(Action.LK)
    assert ep.metrics().collisions == () and ep.lane == 0
    assert ep.ego.x_m < ep.traffic().x_m[0] - 4.5


def test_ego_rear_ends_a_vehicle_when_it_ignores_it(scene: SceneFactory) -> None:
    # Waypoints straight through a slow vehicle ahead: the ego hits its rear.
    ep = _ego_among(scene, TrackSpec(2, 130.0, LANE_Y[1], 10.0))
    while not ep.done:
        x0, y0 = ep.ego.x_m, ep.ego.y_m
        out = ep.apply(Action.LK, [Waypoint(t_s=float(k), x_m=x0 + 30.0 * k, y_m=y0) for k in (1, 2, 3)])
    assert [c.kind for c in out.collisions] == [CollisionKind.EGO_REAR_END]
    assert out.collisions[0].other_id == 2 and out.done and out.termination == "collision"
    assert out.collisions[0].relative_speed_mps == pytest.approx(20.0, abs=1.0)


def test_rear_ended_by_a_replayed_vehicle(scene: SceneFactory) -> None:
    # A fast replayed car from behind does not react to the ego.
    ep = _ego_among(scene, TrackSpec(2, 70.0, LANE_Y[1], 45.0))
    while not ep.done:
        ep.apply(Action.LK)
    m = ep.metrics()
    assert [c.kind for c in m.collisions] == [CollisionKind.REAR_ENDED]
    assert m.collisions_by_kind[CollisionKind.REAR_ENDED] == 1 and ep.termination == "collision"


def test_side_swipe_when_changing_into_an_occupied_lane(scene: SceneFactory) -> None:
    # Just behind the ego in the left lane (not a leader, so IDM does not brake for it).
    ep = _ego_among(scene, TrackSpec(2, 99.0, LANE_Y[0], 30.0))
    ep.apply(Action.LLC)
    while not ep.done:
        ep.apply(Action.LK)
    kinds = [c.kind for c in ep.metrics().collisions]
    assert kinds == [CollisionKind.SIDE_SWIPE]


def test_a_replayed_car_changing_into_a_lane_keeping_ego_cuts_in_on_it(scene: SceneFactory) -> None:
    # Alongside in the left lane, drifting right at 1 m/s (image y grows to the right): the ego keeps
    # its lane and the replayed car, which never saw it, moves into it.
    ep = _ego_among(scene, TrackSpec(2, 100.0, LANE_Y[0], 30.0, y_velocity_mps=1.0))
    while not ep.done:
        ep.apply(Action.LK)
    m = ep.metrics()
    assert [c.kind for c in m.collisions] == [CollisionKind.CUT_IN]
    assert m.at_fault_collisions == 0 and m.cut_in_collisions == 1 and not CollisionKind.CUT_IN.at_fault


def test_a_lane_change_into_a_car_that_changes_lanes_too_is_the_egos_side_swipe(scene: SceneFactory) -> None:
    # Both move towards each other: the ego's own lane change keeps the fault with the ego.
    ep = _ego_among(scene, TrackSpec(2, 99.0, LANE_Y[0], 30.0, y_velocity_mps=0.5))
    ep.apply(Action.LLC)
    while not ep.done:
        ep.apply(Action.LK)
    m = ep.metrics()
    assert [c.kind for c in m.collisions] == [CollisionKind.SIDE_SWIPE] and m.at_fault_collisions == 1


def _beside_a_truck_astride_the_marking(scene: SceneFactory, config: EpisodeConfig) -> Episode:
    # The ego drives 1 m off its lane's centre, away from a 16 m, 2.5 m wide truck alongside whose
    # centre sits on the marking to lane 2 (28.5 m): at the centre its box would overlap the truck's.
    ego = TrackSpec(1, 100.0, LANE_Y[1] - 1.0, 20.0)
    truck = TrackSpec(2, 100.0, 28.5, 20.0, length_m=16.0, width_m=2.5, vehicle_class="Truck", n_frames=150)
    return Episode(scene([ego, truck], n_frames=400), 1, config)


def test_lane_keeping_moves_over_for_a_truck_astride_the_marking(scene: SceneFactory) -> None:
    ep = _beside_a_truck_astride_the_marking(scene, FREE)
    alongside: list[float] = []  # the ego's y while the truck's box is within 2 m of its own along x

    def record(e: Episode) -> None:
        tr = e.traffic()
        if len(tr) and abs(float(tr.x_m[0]) - e.ego.x_m) < (16.0 + 4.5) / 2 + 2.0:
            alongside.append(e.ego.y_m)

    while not ep.done:
        ep.apply(Action.LK, on_tick=record)
    assert ep.metrics().collisions == () and len(alongside) > 50
    # towards the centre only as far as 0.5 m from the truck's box (28.5 - 2.5 / 2 - 1.9 / 2 - 0.5)
    assert max(alongside) == pytest.approx(25.8, abs=0.03)
    assert ep.ego.y_m == pytest.approx(LANE_Y[1], abs=0.05)  # once past it: back to the centre


def test_without_the_clearance_lane_keeping_steers_into_the_truck(scene: SceneFactory) -> None:
    ep = _beside_a_truck_astride_the_marking(scene, EpisodeConfig(min_road_ahead_m=0.0, lane_keep_clearance_m=0.0))
    while not ep.done:
        ep.apply(Action.LK)
    m = ep.metrics()
    assert [c.kind for c in m.collisions] == [CollisionKind.SIDE_SWIPE] and m.at_fault_collisions == 1


def test_off_road_and_continuing_after_collisions(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[2], 30.0)], n_frames=300)
    ep = Episode(rec, 1, EpisodeConfig(min_road_ahead_m=0.0, stop_on_collision=False))
    x0, y0 = ep.ego.x_m, ep.ego.y_m
    out = ep.apply(Action.LK, [Waypoint(t_s=float(k), x_m=x0 + 30.0 * k, y_m=y0 + 2.0 * k) for k in (1, 2, 3)])
    out2 = ep.apply(Action.LK, [Waypoint(t_s=1.0, x_m=ep.ego.x_m + 30.0, y_m=y0 + 4.0)])
    kinds = [c.kind for c in out.collisions + out2.collisions]
    assert kinds == [CollisionKind.OFF_ROAD] and not ep.done  # reported once, episode goes on


def test_end_of_road_termination(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0, n_frames=2), TrackSpec(2, 300.0, LANE_Y[0], 0.0)],
                n_frames=400)
    ep = Episode(rec, 1, FREE)
    while not ep.done:
        ep.apply(Action.LK)
    assert ep.termination == "end_of_road"
    assert ep.ego.x_m + 2.25 >= rec.carriageways[2].x_extent_m
    m = ep.metrics()
    assert m.distance_m == pytest.approx(ep.ego.x_m - 20.0) and m.mean_speed_kmh > 100


def test_candidates_and_seeded_sampling(scene: SceneFactory) -> None:
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 30.0, n_frames=30), TrackSpec(2, 30.0, LANE_Y[0], 30.0, n_frames=30),
             TrackSpec(3, 400.0, LANE_Y[2], 30.0, n_frames=2),  # too little road ahead
             TrackSpec(4, 25.0, LANE_Y[2], 30.0, first_frame=590),  # recording ends too soon
             TrackSpec(5, 600.0, LANE_Y[2], 0.0, n_frames=2)]  # marks the road's end (x = 602.25)
    rec = scene(specs, n_frames=600)
    cfg = EpisodeConfig(min_road_ahead_m=300.0)
    np.testing.assert_array_equal(candidate_egos(rec, cfg), [1, 2])
    a = sample_episodes([rec], 2, seed=7, config=cfg)
    assert sorted(a) == [(1, 1), (1, 2)] and a == sample_episodes([rec], 2, seed=7, config=cfg)
    assert len(sample_episodes([rec], 5, seed=7, config=cfg)) == 5
    with pytest.raises(ValueError, match="no ego candidates"):
        sample_episodes([rec], 1, seed=0, config=EpisodeConfig(min_road_ahead_m=1e4))
    with pytest.raises(ValueError, match="ego_id 99"):
        Episode(rec, 99)


def test_episodes_can_start_with_recorded_road_behind_the_ego(scene: SceneFactory) -> None:
    """min_road_behind_m: the episode starts at the ego's first frame with that much road behind its
    rear, so its radar sees the full range behind from the first decision."""
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 25.0),  # rear (x - 2.25 m) passes 200 m at frame 1 + 183
             TrackSpec(2, 10.0, LANE_Y[0], 25.0, n_frames=100),  # leaves the recording at x = 110 m
             TrackSpec(3, 0.0, LANE_Y[2], 25.0),  # 20 m behind the ego, in the next lane
             TrackSpec(5, 900.0, LANE_Y[2], 0.0, n_frames=2)]  # marks the road's end
    rec = scene(specs, n_frames=1000)
    cfg = EpisodeConfig(min_road_ahead_m=300.0, min_road_behind_m=200.0)
    np.testing.assert_array_equal(candidate_egos(rec, EpisodeConfig(min_road_ahead_m=300.0)), [1, 2, 3])
    np.testing.assert_array_equal(candidate_egos(rec, cfg), [1, 3])  # 2 never gets 200 m in
    ep = Episode(rec, 1, cfg)
    assert ep.first_frame == 184 and ep.ego.x_m == pytest.approx(203.0)
    assert Episode(rec, 1, FREE).observe().visible_behind_m == pytest.approx(20.0)  # blind start
    assert ep.observe().visible_behind_m is None  # the radar's whole range behind is recorded
    assert 3 in ep.neighbour_ids().values()
    while not ep.done:  # a regular episode from there on: time and distance count from its start
        ep.apply(Action.LK)
    assert ep.termination == "end_of_road"
    assert ep.metrics().distance_m == pytest.approx(ep.road_end_m - 2.25 - 203.0, abs=2.0)
    with pytest.raises(ValueError, match="min_road_behind_m"):
        Episode(rec, 2, cfg)
    with pytest.raises(ValueError, match="lower min_road_ahead_m or min_road_behind_m"):
        sample_episodes([rec], 1, seed=0, config=EpisodeConfig(min_road_behind_m=1e4))
    with pytest.raises(ValueError, match="min_road_behind_m must be >= 0"):
        EpisodeConfig(min_road_behind_m=-1.0)

def test_config_validation() -> None:
    with pytest.raises(ValueError, match="decision_period_s"):
        EpisodeConfig(decision_period_s=0.0)
    with pytest.raises(ValueError, match="sim_rate_hz"):
        EpisodeConfig(sim_rate_hz=-1.0)
    with pytest.raises(ValueError, match="lane_keep_clearance_m"):
        EpisodeConfig(lane_keep_clearance_m=-0.5)


def test_fast_scan_matches_the_reference_functions(scene: SceneFactory) -> None:
    from sim.collisions import overlaps
    from sim.policies import MobilPolicy
    from sim.scenes import dense_traffic_specs
    from sim.sensors import leader_index

    rec = scene(dense_traffic_specs(40, spacing_m=25.0, seed=3), n_frames=500)
    ep = Episode(rec, 1, EpisodeConfig(min_road_ahead_m=0.0, stop_on_collision=False))
    checked = 0

    def check(e: Episode) -> None:
        nonlocal checked
        lanes = (e.lane, e.target_lane) if e.target_lane != e.lane else (e.lane,)
        assert (e._leader, e._gap_m) == leader_index(e.ego, e.traffic(), lanes)
        np.testing.assert_array_equal(e._scan(), overlaps(e.ego, e.traffic()))
        checked += 1

    policy = MobilPolicy()
    while not ep.done:
        ep.apply(policy(ep.observe()), on_tick=check)
    assert checked == ep.tick and ep.metrics().lane_changes >= 1


def test_idm_follower_settles_at_the_equilibrium_gap(scene: SceneFactory) -> None:
    # Behind a leader at a constant 25 m/s the IDM ego converges to the equilibrium gap
    # s_e = s*(v, 0) / sqrt(1 - (v / v0)^delta) with s*(v, 0) = s0 + v T.
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 120.0, LANE_Y[1], 25.0)], n_frames=2000)
    ep = Episode(rec, 1, EpisodeConfig(min_road_ahead_m=0.0, max_time_s=70.0))
    while not ep.done:
        ep.apply(Action.LK)
    p = ep.config.idm
    v = 25.0
    s_e = (p.s0_m + v * p.time_headway_s) / np.sqrt(1.0 - (v / p.v0_mps) ** p.delta)
    gap = float(ep.traffic().x_m[0]) - ep.ego.x_m - 4.5
    assert ep.ego.vx_mps == pytest.approx(v, abs=0.05)
    assert gap == pytest.approx(s_e, rel=0.02)
    assert ep.metrics().min_thw_s > 1.0 and ep.metrics().collisions == ()
