"""sim.highway_env_adapter: highway-env's highway-v0 seen through the project's sensor and driven
by the real service over HTTP; highway-env's own IDM + MOBIL on the same seeds."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import pytest

pytest.importorskip("highway_env")

from client.http import HighwayClient  # noqa: E402
from client.models import Action, Slot  # noqa: E402
from sim.experiment.modes import Mode, service_driver  # noqa: E402
from sim.highway_env_adapter import (  # noqa: E402
    FASTER,
    LANE_LEFT,
    LANE_RIGHT,
    SLOWER,
    observation,
    run_highway_episode,
    to_action,
)
from tests.e2e.service import running_service  # noqa: E402


@pytest.fixture()
def env() -> gym.Env:
    e = gym.make("highway-v0")
    e.unwrapped.configure({"duration": 6})  # policy steps of 1 s
    return e


def test_the_observation_is_highway_envs_scene_in_the_road_frame(env: gym.Env) -> None:
    env.reset(seed=3)
    obs = observation(env)
    u = env.unwrapped
    assert obs.lanes.markings_y_m == [-2.0, 2.0, 6.0, 10.0, 14.0]
    assert obs.lanes.ego_lane == u.vehicle.lane_index[2]  # lane 0 leftmost in both
    assert obs.ego.x_m == pytest.approx(u.vehicle.position[0]) and obs.ego.vx_mps == pytest.approx(u.vehicle.speed)
    ahead = [s for s in obs.surrounding if s.slot is Slot.PRECEDING]
    for s in ahead:
        assert s.x_m > obs.ego.x_m and abs(s.y_m - obs.ego.y_m) < 2.0
    assert to_action(Action.LLC, obs) == LANE_LEFT and to_action(Action.RLC, obs) == LANE_RIGHT


def test_lane_keeping_follows_the_idm_acceleration(env: gym.Env) -> None:
    env.reset(seed=3)
    obs = observation(env)
    free = obs.model_copy(update={"surrounding": [], "ego": obs.ego.model_copy(update={"vx_mps": 10.0})})
    assert to_action(Action.LK, free) == FASTER  # far below IDM's desired speed, nobody ahead
    lead = obs.model_copy(update={"surrounding": [s.model_copy(update={"x_m": obs.ego.x_m + 8.0, "vx_mps": 5.0})
                                                  for s in obs.surrounding if s.slot is Slot.PRECEDING][:1]})
    if lead.surrounding:
        assert to_action(Action.LK, lead) == SLOWER


@pytest.fixture(scope="module")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_service(tmp_path_factory.mktemp("kb"), {"HIGHWAYLLM_LLM_BACKEND": "none",
                                                         "HIGHWAYLLM_CACHE_ENABLED": "false"}) as url:
        yield url


@pytest.mark.slow
def test_the_service_drives_highway_env_and_idm_mobil_runs_the_same_seed(env: gym.Env, service_url: str) -> None:
    with HighwayClient(service_url, timeout=30.0) as client:
        calls = []
        driver = service_driver(Mode.RL_IDM_LLM_SAFETY, client)

        def counted(obs, changing):  # type: ignore[no-untyped-def]
            d = driver(obs, changing)
            calls.extend(d.calls)
            return d

        ep = run_highway_episode(env, 5, counted)
    assert ep.steps >= 1 and {c.endpoint for c in calls} == {"decide", "safety-check"}
    assert len([c for c in calls if c.endpoint == "decide"]) == ep.steps
    assert ep.distance_m > 0 and 30.0 < ep.mean_speed_kmh < 150.0
    ref = run_highway_episode(env, 5, None)
    assert type(env.unwrapped.vehicle).__name__ == "IDMVehicle" and ref.steps >= 1


@pytest.mark.slow
def test_the_example_compares_the_policies(tmp_path: Path) -> None:
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    p = subprocess.run([sys.executable, str(root / "examples" / "highway_env_service.py"), "--modes", "mobil",
                        "--episodes", "2", "--sb3-minutes", "0", "--workers", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=root)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "| mobil | 2 |" in p.stdout and "| highway-env IDM+MOBIL | 2 |" in p.stdout
