"""plan_trajectory: LLM answers used when valid, the fallback otherwise, and it says so."""

from __future__ import annotations

from dataclasses import replace

import pytest

from client.models import Action, PlanSource
from service.llm import PromptSpec
from service.llm.base import LLMMalformedError, LLMTask, LLMTimeoutError, LLMUnavailableError
from service.planner import PlannerConfig, plan_trajectory
from service.planner.validation import validate_waypoints
from tests.service.llm.helpers import ScriptedBackend, neighbour, obs, plan_json

CFG = PlannerConfig()


def test_none_backend_is_retrieval_never_llm():
    o = obs()
    out = plan_trajectory(o, Action.LLC, [neighbour(Action.LLC, dy=-3.0)], None, CFG)
    assert out.source is PlanSource.RETRIEVAL and out.llm is None
    assert out.validation.passed and out.validation.failed_checks == []
    assert [w.t_s for w in out.waypoints] == [1.0, 2.0, 3.0]
    assert "fallback" in out.timings_ms and "llm" not in out.timings_ms


@pytest.mark.parametrize("relative", [True, False])
def test_valid_llm_answer_is_used_and_converted_to_absolute(relative):
    o = obs()
    answer = plan_json(o, (30.0, 60.0, 90.0), (-0.5, -1.8, -3.0), relative, reason="move left")
    backend = ScriptedBackend(answer)
    cfg = replace(CFG, prompt=PromptSpec(relative_positions=relative))
    out = plan_trajectory(o, Action.LLC, [neighbour(Action.LLC)], backend, cfg)
    assert out.source is PlanSource.LLM and out.validation.passed
    assert out.reason == "move left"
    assert [c for w in out.waypoints for c in (w.x_m, w.y_m)] == pytest.approx(
        [150.0, 24.6, 180.0, 23.3, 210.0, 22.1])
    assert out.llm is not None and out.llm.model == "scripted-model" and out.llm.prompt_tokens == 100
    assert {"prompt", "llm", "validate", "total"} <= out.timings_ms.keys()
    task, messages = backend.calls[0]
    assert task is LLMTask.PLAN and messages[0]["role"] == "system"
    assert "change to the left lane" in messages[1]["content"]


def test_invalid_answer_falls_back_naming_the_checks():
    o = obs()
    answer = plan_json(o, (30.0, 60.0, 90.0), (0.5, 1.8, 3.0), True)  # goes right on LLC
    out = plan_trajectory(o, Action.LLC, [], ScriptedBackend(answer), CFG)
    assert out.source is PlanSource.FALLBACK
    assert out.validation.passed is False and out.validation.failed_checks == ["maneuver"]
    assert "maneuver" in out.reason and out.llm is not None and out.llm.completion_tokens == 20
    xs, ys = [w.x_m for w in out.waypoints], [w.y_m for w in out.waypoints]
    assert validate_waypoints(o, Action.LLC, xs, ys, CFG) == []  # the fallback itself is valid


@pytest.mark.parametrize("error, check", [
    (LLMTimeoutError("late"), "llm_timeout"),
    (LLMUnavailableError("gone"), "llm_unavailable"),
    (LLMMalformedError("bad"), "schema"),
])
def test_llm_failures_fall_back(error, check):
    out = plan_trajectory(obs(), Action.LK, [], ScriptedBackend(error), CFG)
    assert out.source is PlanSource.FALLBACK and out.validation.failed_checks == [check]
    assert len(out.waypoints) == 3


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"t1_x": 1}', '{"t1_x": "a", "t1_y": 1}'])
def test_malformed_text_falls_back_with_schema_check(text):
    out = plan_trajectory(obs(), Action.LK, [], ScriptedBackend(text), CFG)
    assert out.validation.failed_checks == ["schema"]


def test_nan_in_answer_is_the_finite_check():
    text = '{"t1_x": NaN, "t1_y": 0, "t2_x": 60, "t2_y": 0, "t3_x": 90, "t3_y": 0, "reason": "x"}'
    out = plan_trajectory(obs(), Action.LK, [], ScriptedBackend(text), CFG)
    assert out.validation.failed_checks == ["finite"]


def test_backend_bug_does_not_raise():
    def boom(task, messages):
        raise RuntimeError("bug")
    out = plan_trajectory(obs(), Action.LK, [], ScriptedBackend(boom), CFG)
    assert out.source is PlanSource.FALLBACK and out.validation.failed_checks == ["llm_error"]
