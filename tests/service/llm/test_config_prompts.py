"""LLMConfig validation, create_backend, the schemas and the prompts."""

from __future__ import annotations

import json

import pytest

from client.models import Action, Slot
from service.llm import LLMConfig, create_backend
from service.llm.base import LLMMalformedError, LLMTask
from service.llm.prompts import (
    PLAN_ROLE,
    plan_messages,
    plan_system_message,
    safety_messages,
    to_absolute,
)
from service.llm.schema import GBNF, PLAN_POSITION_KEYS, TOOLS, parse_plan_answer, parse_safety_answer
from tests.service.llm.helpers import car, neighbour, obs


@pytest.mark.parametrize("kwargs, words", [
    ({"backend": "gpt"}, "backend"),
    ({"n_threads": 0}, "n_threads"),
    ({"n_ctx": 100}, "n_ctx"),
    ({"timeout_s": 0}, "timeout_s"),
    ({"timeout_s": float("nan")}, "timeout_s"),
    ({"backend": "openai"}, "openai_base_url"),
    ({"backend": "openai", "openai_base_url": "localhost:8080"}, "http"),
    ({"backend": "openai", "openai_base_url": "http://h/v1"}, "openai_model"),
])
def test_bad_config_is_a_clear_value_error(kwargs, words):
    with pytest.raises(ValueError, match=words):
        LLMConfig(**kwargs)


def test_create_backend_none_is_no_backend():
    assert create_backend(LLMConfig(backend="none")) is None


def test_create_backend_missing_gguf_is_value_error(tmp_path):
    with pytest.raises(ValueError, match="GGUF"):
        create_backend(LLMConfig(backend="local", model_path=tmp_path / "nope.gguf"))


def test_schemas_agree():
    params = TOOLS[LLMTask.PLAN]["function"]["parameters"]
    assert TOOLS[LLMTask.PLAN]["function"]["name"] == "predict_next_states"
    assert list(params["properties"]) == [*PLAN_POSITION_KEYS, "reason"]
    for key in PLAN_POSITION_KEYS:
        assert f'"\\"{key}\\":"' in GBNF[LLMTask.PLAN]
    assert set(TOOLS[LLMTask.SAFETY]["function"]["parameters"]["properties"]["action"]["enum"]) == {
        "LLC", "RLC", "LK"}


def test_parse_answers():
    text = json.dumps({**{k: float(i) for i, k in enumerate(PLAN_POSITION_KEYS)}, "reason": " r "})
    a = parse_plan_answer(text)
    assert a.xs_m == (0.0, 2.0, 4.0) and a.ys_m == (1.0, 3.0, 5.0) and a.reason == "r"
    assert parse_safety_answer('{"action": "RLC", "reason": "x"}').action is Action.RLC
    with pytest.raises(LLMMalformedError, match="t1_x"):
        parse_plan_answer('{"t1_x": true}')


def test_plan_prompt_follows_the_paper_and_has_a_stable_prefix():
    o1 = obs(surrounding=[car(Slot.PRECEDING, 40.0, 25.1, 25.0)])
    o2 = obs(vx=25.0)
    m1 = plan_messages(o1, Action.LLC, [neighbour(Action.LLC, dy=-3.0)], 1.0, relative=False)
    m2 = plan_messages(o2, Action.RLC, [], 1.0, relative=False)
    assert m1[0] == m2[0]  # the system message does not depend on the request
    assert m1[0]["content"].startswith(PLAN_ROLE) and "predict_next_states" in m1[0]["content"]
    assert "smooth speed transitions" in m1[0]["content"]  # the paper's constant sentences are cached
    user = m1[1]["content"]
    assert user.startswith("You are given the current state with x position 120.0, y position 25.1")
    assert "front sight distance 35.5" in user  # 40 m centre distance - 4.5 m of boxes
    assert "back sight distance 200.0" in user  # nobody behind: the radar range
    assert "preceding vehicle's x velocity 25.0" in user
    assert "command to change to the left lane" in user
    assert '[1] LLC {"t1_x": 150.0, "t1_y": 24.5,' in user  # the neighbour's first future point, aligned to the ego
    assert "19.2 and 30.9" in user and "target lane centre y 21.2" in user


def test_relative_prompt_and_conversion():
    o = obs()
    m = plan_messages(o, Action.LK, [neighbour(Action.LK)], 1.0, relative=True)
    assert "x position 0.0, y position 0.0" in m[1]["content"]
    assert "x 0, y 0" in m[0]["content"]
    assert plan_system_message(1.0, True) != plan_system_message(1.0, False)
    xs, ys = to_absolute(o, (30.0, 60.0, 90.0), (0.0, -1.0, -2.0), relative=True)
    assert xs == (150.0, 180.0, 210.0) and ys == pytest.approx((25.1, 24.1, 23.1))


def test_safety_prompt_describes_neighbouring_lanes_without_the_proposal():
    o = obs(lane=0, surrounding=[car(Slot.RIGHT_FOLLOWING, -20.0, 25.1, 33.0)])
    m = safety_messages(o)
    user = m[1]["content"]
    assert "There is no lane to the left." in user
    assert "a vehicle behind at gap 15.5 with x velocity 33.0" in user
    assert "LLC" not in user
