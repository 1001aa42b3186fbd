"""Baseline policies: IDM keep-lane and IDM + MOBIL, from Observations and in episodes."""

from __future__ import annotations

import pytest

from client.models import Action, EgoState, LaneGeometry, Observation, Slot, SurroundingVehicle
from sim.control.mobil import Car, MOBILParams, evaluate_change
from sim.episode import Episode, EpisodeConfig
from sim.policies import IDMKeepLane, MobilPolicy
from sim.scenes import TrackSpec
from tests.sim.conftest import LANE_Y, SceneFactory

MARKINGS = [21.0, 24.75, 28.5, 32.25]


def _obs(lane: int, *others: tuple[Slot, float, float]) -> Observation:
    """Ego at x = 100 m, 30 m/s in ``lane``; others as (slot, x, vx)."""
    lanes = LaneGeometry(markings_y_m=MARKINGS, ego_lane=lane)
    offset = {"left": -1, "right": 1}
    sur = [SurroundingVehicle(slot=s, x_m=x, y_m=lanes.centre_y_m(lane + offset.get(s.value.split("_")[0], 0)),
                              vx_mps=v) for s, x, v in others]
    return Observation(ego=EgoState(x_m=100.0, y_m=lanes.centre_y_m(lane), vx_mps=30.0, vy_mps=0.0,
                                    ax_mps2=0.0, ay_mps2=0.0), surrounding=sur, lanes=lanes)


def test_keep_lane_never_changes() -> None:
    assert IDMKeepLane()(_obs(1, (Slot.PRECEDING, 130.0, 10.0))) is Action.LK


def test_mobil_overtakes_a_slow_leader_when_the_left_lane_is_free() -> None:
    obs = _obs(1, (Slot.PRECEDING, 170.0, 24.0), (Slot.RIGHT_PRECEDING, 150.0, 22.0))
    assert MobilPolicy()(obs) is Action.LLC


def test_mobil_respects_the_safety_criterion() -> None:
    # A fast car 20 m behind in the left lane would have to brake harder than b_safe.
    obs = _obs(1, (Slot.PRECEDING, 170.0, 24.0), (Slot.LEFT_FOLLOWING, 75.0, 38.0),
               (Slot.RIGHT_PRECEDING, 150.0, 22.0))
    assert MobilPolicy()(obs) is Action.LK
    safe, _ = evaluate_change(Car(100, 30, 4.5), Car(140, 20, 4.5), None, None, Car(75, 38, 4.5), True)
    assert not safe
    # A car at 158 km/h 150 m behind: the paper's IDM (v0 = 130 km/h) brakes it at 5 m/s² on an empty
    # road; the braking the change imposes on it (client.idm.imposed_acceleration) is what counts.
    safe, _ = evaluate_change(Car(200, 36, 4.5), Car(300, 30, 4.5), None, None, Car(50, 44, 4.5), True)
    assert safe
    # Nobody alongside may be cut off either.
    assert MobilPolicy()(_obs(1, (Slot.PRECEDING, 140.0, 20.0), (Slot.LEFT_ALONGSIDE, 101.0, 30.0),
                              (Slot.RIGHT_ALONGSIDE, 99.0, 30.0))) is Action.LK


def test_mobil_keeps_right_on_a_free_road_and_stays_put_in_the_right_lane() -> None:
    assert MobilPolicy()(_obs(0)) is Action.RLC  # the keep-right bias alone pays for the change
    assert MobilPolicy()(_obs(2)) is Action.LK
    assert MobilPolicy(mobil=MOBILParams(a_bias_mps2=0.0))(_obs(0)) is Action.LK


def _moving(obs: Observation, dy_m: float, vy_mps: float, time_s: float = 3.0) -> Observation:
    return obs.model_copy(update={"ego": obs.ego.model_copy(update={"y_m": obs.ego.y_m + dy_m, "vy_mps": vy_mps}),
                                  "time_s": time_s})


def test_mobil_lets_a_lane_change_finish() -> None:
    obs = _obs(1, (Slot.PRECEDING, 140.0, 20.0))
    assert MobilPolicy()(_moving(obs, -0.5, -0.8)) is Action.LK  # on its way left, left lane free
    # A car has appeared alongside in the target lane before the ego crossed the marking: abort.
    blocked = _obs(1, (Slot.PRECEDING, 140.0, 20.0), (Slot.LEFT_ALONGSIDE, 98.0, 29.0))
    assert MobilPolicy()(_moving(blocked, -0.5, -0.8)) is Action.RLC
    fast_behind = _obs(1, (Slot.RIGHT_FOLLOWING, 80.0, 38.0))
    assert MobilPolicy()(_moving(fast_behind, 0.6, 0.9)) is Action.LLC
    # Across the marking (centre closer to the new lane, whose centre it approaches): carry on.
    assert MobilPolicy()(_moving(blocked, 0.8, -0.8)) is Action.LK
    # A recorded ego that starts mid-manoeuvre, or one drifting back slowly, is not aborted.
    assert MobilPolicy()(_moving(blocked, -0.5, -0.8, time_s=0.0)) is Action.LK
    assert MobilPolicy()(_moving(blocked, -0.5, -0.1)) is Action.LK


def test_mobil_overtakes_a_slow_truck_in_an_episode(scene: SceneFactory) -> None:
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 30.0),
             TrackSpec(2, 90.0, LANE_Y[1], 20.0, length_m=16.0, width_m=2.5, vehicle_class="Truck")]
    rec = scene(specs, n_frames=1000)
    cfg = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=25.0)
    results = {}
    for name, policy in (("idm", IDMKeepLane()), ("mobil", MobilPolicy())):
        ep = Episode(rec, 1, cfg)
        while not ep.done:
            ep.apply(policy(ep.observe()))
        results[name] = ep.metrics()
    assert results["idm"].lane_changes == 0 and results["idm"].collisions == ()
    assert results["mobil"].collisions == () and results["mobil"].lane_changes >= 1
    assert results["mobil"].mean_speed_kmh > results["idm"].mean_speed_kmh + 5.0
    assert results["idm"].mean_speed_kmh == pytest.approx(72.0, abs=10.0)  # stuck behind the 72 km/h truck
