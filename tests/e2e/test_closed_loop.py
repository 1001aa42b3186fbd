"""End to end: real uvicorn on loopback, real Redis, the local LLM, every mode through the client.

The service runs as a separate process (``highwayllm serve``) on a free port with a
knowledge base built from the shipped sample's training recordings; the simulator
drives one short held-out episode of each mode through ``client.http``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator

import pytest

from client.http import HighwayClient
from client.models import Action, PlanSource
from sim.data.highd import read_folder
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
from sim.episode import Episode, EpisodeConfig
from sim.experiment.modes import Mode
from sim.experiment.runner import ExperimentConfig, ServiceTarget, run_experiment
from sim.experiment.table import summarise
from sim.parallel import Parallelism
from sim.sampling import sample_episodes
from tests.e2e.service import running_service

pytestmark = [pytest.mark.slow, pytest.mark.llm, pytest.mark.redis]


@pytest.fixture(scope="module")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_service(tmp_path_factory.mktemp("kb"), {"HIGHWAYLLM_LLM_BACKEND": "local",
                                                         "HIGHWAYLLM_REDIS_URL": "redis://127.0.0.1:6379/0"}) as url:
        yield url


def test_every_mode_drives_an_episode_through_the_service(service_url: str) -> None:
    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    config = ExperimentConfig(modes=tuple(Mode), episodes=1, seed=3,
                              episode=EpisodeConfig(max_time_s=15.0), figures=False)
    results = run_experiment(recordings, config, ServiceTarget((service_url,), timeout_s=30.0))
    assert [r.mode for r in results] == list(Mode)
    for r in results:
        m = r.metrics
        assert m.decisions >= 5, r.mode
        assert 20.0 < m.mean_speed_kmh < 200.0, (r.mode, m.mean_speed_kmh)
        for k, v in m.as_dict().items():
            assert not (isinstance(v, float) and math.isnan(v)), (r.mode, k)
        if r.mode.uses_service:
            # Every decision was answered: one /decide per decision, all with a latency.
            decides = [c for c in r.calls if c.endpoint == "decide"]
            assert len(decides) == m.decisions == len(r.decision_latency_ms)
            assert all(c.latency_ms > 0 for c in r.calls)
        if r.mode is Mode.RL_IDM_LLM_SAFETY:
            assert len([c for c in r.calls if c.endpoint == "safety-check"]) == m.decisions
    summaries = summarise(results)
    assert {s.mode for s in summaries} == set(Mode)


def test_service_modes_in_two_worker_processes_equal_the_sequential_run(service_url: str) -> None:
    """RL+IDM (the DQN through /decide) in 2 processes, a URL each (here the same service
    twice), episode by episode as in this process. (The LLM modes hang on the service's
    deadline, i.e. on timing, so they are not expected to repeat exactly.)"""
    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    config = ExperimentConfig(modes=(Mode.RL_IDM, Mode.MOBIL), episodes=3, seed=4,
                              episode=EpisodeConfig(max_time_s=15.0), figures=False)
    sequential = run_experiment(recordings, config, ServiceTarget((service_url,), timeout_s=30.0))
    parallel = run_experiment(recordings, config, ServiceTarget((service_url, service_url + "/"), timeout_s=30.0),
                              Parallelism(workers=2))
    assert [(r.mode, r.recording_id, r.ego_id) for r in parallel] == \
        [(r.mode, r.recording_id, r.ego_id) for r in sequential]
    assert [json.dumps(r.metrics.as_dict(), default=str) for r in parallel] == \
        [json.dumps(r.metrics.as_dict(), default=str) for r in sequential]
    assert [[c.action for c in r.calls] for r in parallel] == [[c.action for c in r.calls] for r in sequential]


def test_lane_change_plan_and_safety_check_through_the_local_llm(service_url: str) -> None:
    """The DQN may never change lanes in a short episode: ask for one explicitly."""
    rec = read_folder(SAMPLE_DIR, [HELDOUT_IDS[0]])[0]
    (rid, ego), = sample_episodes([rec], 1, seed=1)
    episode = Episode(rec, ego)
    obs = episode.observe()
    action = next(a for a in episode.valid_actions() if a is not Action.LK)
    with HighwayClient(service_url, timeout=30.0) as client:
        plan = client.plan(obs, action)
        safe = client.safety_check(obs, action)
    assert plan.source in (PlanSource.LLM, PlanSource.FALLBACK)
    assert plan.llm is not None and "SmolLM2" in plan.llm.model
    assert len(plan.waypoints) == 3 and all(w.x_m > obs.ego.x_m for w in plan.waypoints)
    assert plan.source is PlanSource.LLM or plan.validation.failed_checks, "a fallback names its failed checks"
    assert not safe.fast_path and safe.llm is not None
    assert safe.executed_action in (action, Action.LK)
    # The proposal runs when the judge agrees and the gap rule passes (here at the recorded section's
    # start the rule may assume a follower just out of view behind and veto it).
    assert (safe.executed_action is action) == (safe.agreed and safe.gap_acceptance_ok)
