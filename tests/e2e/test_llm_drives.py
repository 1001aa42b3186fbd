"""End to end: the fine-tuned local LLM's own waypoints drive, through real uvicorn and real Redis.

The service runs as ``highwayllm serve`` on its defaults (backend ``local`` = the
shipped LoRA adapters merged into SmolLM2-135M, the ``fast-judge-rule`` prompts, jump-forward
decoding) with a knowledge base built from the shipped sample's training recordings
and a Redis namespace of its own.  The deadline is raised from 2.5 s to 10 s so that a
loaded CI machine does not turn answers into fallbacks; the test is about *whether*
the LLM answers and drives, the latency is measured in ``bench/llm.py``.

Unlike ``test_closed_loop.py`` this fails when the LLM does not answer: a backend
whose ``generate()`` always raises makes every plan the fallback's, and the share of
``source: llm`` plans falls to 0.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from client.http import HighwayClient
from client.models import Action, CacheStatus, PlanSource
from service.llm.tuned import DEFAULT_ADAPTER_NAME, DEFAULT_JUDGE_NAME
from service.retrieval.windows import MANEUVER_CODES, WindowConfig
from sim.data.highd import read_folder
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
from sim.episode import EpisodeConfig
from sim.experiment.modes import Mode
from sim.experiment.runner import ExperimentConfig, ServiceTarget, run_experiment
from tests.e2e.service import running_service
from training.windows import build_windows_many, observation_at

#: What /readyz and every llm block name: the planner adapter, then the judge.
ADAPTERS = f"{DEFAULT_ADAPTER_NAME.removesuffix('.gguf')}+{DEFAULT_JUDGE_NAME.removesuffix('.gguf')}"

pytestmark = [pytest.mark.slow, pytest.mark.llm, pytest.mark.redis]


@pytest.fixture(scope="module")
def tuned_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    env = {"HIGHWAYLLM_REDIS_URL": "redis://127.0.0.1:6379/0",
           "HIGHWAYLLM_CACHE_PREFIX": f"e2e-tuned-{uuid.uuid4().hex[:8]}", "HIGHWAYLLM_LLM_TIMEOUT_S": "10"}
    # the defaults are what is tested; the first start merges the adapter into the base (~10 s)
    with running_service(tmp_path_factory.mktemp("kb-tuned"), env, ready_within_s=240.0,
                         unset=("HIGHWAYLLM_LLM_BACKEND", "HIGHWAYLLM_LLM_ADAPTER",
                                "HIGHWAYLLM_LLM_PROMPT_STYLE")) as url:
        yield url


def _held_out_lane_changes(n_per_direction: int) -> list[tuple[object, Action]]:
    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    by_id = {r.recording_id: r for r in recordings}
    w = build_windows_many(recordings, WindowConfig(), progress=False)
    rng = np.random.default_rng(0)
    out = []
    for action in (Action.LLC, Action.RLC):
        for i in rng.permutation(np.flatnonzero(w.maneuver == MANEUVER_CODES[action]))[:n_per_direction]:
            out.append((observation_at(by_id[int(w.recording_id[i])], int(w.vehicle_id[i]), int(w.frame[i])),
                        action))
    return out


def test_readyz_names_the_tuned_model(tuned_service: str) -> None:
    with HighwayClient(tuned_service) as c:
        versions = c.readyz().body["versions"]
    assert versions["llm_backend"] == "local"
    assert versions["llm_adapter"] == ADAPTERS
    assert versions["llm_prompt_style"] == "fast-judge-rule"
    assert versions["llm_weights"] == "plan merged Q8_0, safety merged IQ4_NL"


def test_the_llm_plans_held_out_lane_changes_and_the_cache_serves_repeats(tuned_service: str) -> None:
    cases = _held_out_lane_changes(5)
    with HighwayClient(tuned_service, timeout=30.0) as c:
        plans = [c.plan(obs, action) for obs, action in cases]  # type: ignore[arg-type]
        again = c.plan(*cases[0])  # type: ignore[arg-type]
    sources = [p.source for p in plans]
    assert sources.count(PlanSource.LLM) >= 8, [(p.source, p.validation.failed_checks) for p in plans]
    for p in plans:
        assert p.llm is not None and p.llm.adapter == ADAPTERS
        assert p.llm.prompt_style == "fast-judge-rule"
        if p.source is PlanSource.LLM:  # a late answer (a loaded machine) is a fallback with no tokens
            assert p.llm.completion_tokens > 0
            assert p.validation.passed and p.reason.startswith(p.action.value), p.reason
    assert again.cache is CacheStatus.HIT  # the same state again: retrieval came from Redis
    # Greedy decoding of the same prompt, but llama.cpp reuses the KV state of the prompt prefix the
    # previous call left, and a different batch split rounds the logits differently: the last digit
    # of a decimetre position may flip. Same plan up to that, not bit for bit.
    assert again.source is PlanSource.LLM
    for w, w0 in zip(again.waypoints, plans[0].waypoints, strict=True):
        assert abs(w.x_m - w0.x_m) < 0.5 and abs(w.y_m - w0.y_m) < 0.5, (again.waypoints, plans[0].waypoints)


def test_in_the_closed_loop_the_llm_waypoints_drive(tuned_service: str) -> None:
    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    config = ExperimentConfig(modes=(Mode.RL_LLM_TRAJECTORY,), episodes=4, seed=0,
                              episode=EpisodeConfig(max_time_s=30.0), figures=False)
    results = run_experiment(recordings, config, ServiceTarget((tuned_service,), timeout_s=30.0))
    plans = [call for r in results for call in r.calls if call.endpoint == "plan"]
    assert len(plans) >= 3, "the DQN made no lane change in these episodes: pick another seed"
    llm = [p for p in plans if p.source is PlanSource.LLM and p.valid]
    assert len(llm) / len(plans) >= 0.8, [(p.source, p.failed_checks) for p in plans]


def test_the_judge_answers_safety_checks_through_the_service(tuned_service: str) -> None:
    """/safety-check over HTTP: the judge adapter vetoes a lane change in front of a closing rear car
    and lets one into a free lane run; both answers are the LLM's own (source llm)."""
    from client.models import Slot
    from tests.service.llm.helpers import car, obs

    with HighwayClient(tuned_service, timeout=30.0) as c:
        unsafe = c.safety_check(obs(surrounding=[car(Slot.LEFT_FOLLOWING, -10.0, 21.2, 38.0)]), Action.LLC)
        safe = c.safety_check(obs(surrounding=[car(Slot.PRECEDING, 30.0, 25.1, 27.0)]), Action.LLC)
    assert unsafe.source is PlanSource.LLM and unsafe.llm_action is Action.LK, unsafe.reason
    assert unsafe.executed_action is Action.LK and "judge finds LLC unsafe" in unsafe.reason
    assert safe.source is PlanSource.LLM and safe.llm_action is Action.LLC, safe.reason
    assert safe.executed_action is Action.LLC and safe.llm is not None and safe.llm.adapter == ADAPTERS
