"""The adapter shipped in service/llm/adapters loads offline and answers through the local backend."""

from __future__ import annotations

import pytest

from client.models import Action, Slot
from service.llm import PromptSpec, resolve_prompt
from service.llm.base import LLMTask

pytestmark = [pytest.mark.llm, pytest.mark.slow]


def test_shipped_adapter_loads_and_answers_a_heldout_state() -> None:
    from service.llm.config import LLMConfig
    from service.llm.prompt_styles import prompt_style
    from service.llm.schema import parse_safety_answer
    from service.llm.tuned import TunedLocalBackend, adapter_prompt_style, default_adapter_path
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings
    from training.windows import observation_at

    path = default_adapter_path()
    assert path.stat().st_size < 8_000_000  # an adapter, not a copy of the base model
    rec = read_recording(sample_recordings("heldout")[0])
    vid = int(rec.tracks["id"].iloc[0])
    frame = int(rec.tracks.loc[rec.tracks["id"] == vid, "frame"].iloc[10])
    obs = observation_at(rec, vid, frame)
    cfg = LLMConfig(n_threads=1, timeout_s=120.0, use_judge_adapter=False)
    backend = TunedLocalBackend(cfg)  # the planner alone
    try:
        # the style its card names, the one it was trained on
        assert resolve_prompt(cfg).style == adapter_prompt_style(path) == "fast"
        _, safety_messages = prompt_style(resolve_prompt(cfg).style)
        reply = backend.generate(LLMTask.SAFETY, safety_messages(obs, Action.LLC))
        answer = parse_safety_answer(reply.text)
        assert answer.reason.startswith(f"{answer.action.value}:")  # the trained reason format
    finally:
        backend.close()


def test_the_shipped_judge_vetoes_a_closing_rear_car_and_allows_an_empty_lane() -> None:
    """The default backend answers /safety-check with the judge adapter in its own context; on two
    scenes whose answer is known it tells the unsafe lane change from the safe one, and a car
    alongside, which the judge before it (v2) let run, is unsafe."""
    from service.llm.config import LLMConfig
    from service.llm.schema import Verdict
    from service.llm.tuned import TunedLocalBackend, default_judge_path
    from service.planner.config import PlannerConfig
    from service.safety import safety_check
    from tests.service.llm.helpers import car, obs

    judge = default_judge_path()
    assert judge is not None and judge.stat().st_size < 8_000_000
    cfg = LLMConfig(n_threads=1, timeout_s=120.0)
    backend = TunedLocalBackend(cfg)
    try:
        assert resolve_prompt(cfg) == PromptSpec("fast-judge-rule") and backend.judge_path == judge
        assert backend.adapter.endswith("+" + judge.name.removesuffix(".gguf"))
        # The judge's own greedy verdict (no gap rule, no operating point).
        no_rule = PlannerConfig(safety_gap_rule=False, judge_min_p_safe=0.0, prompt=resolve_prompt(cfg))
        closing = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -10.0, 21.2, 38.0)])  # 6 m behind, +8 m/s
        out = safety_check(closing, Action.LLC, backend, no_rule)
        assert out.llm_action is Action.LK and out.executed_action is Action.LK, out.reason
        assert "unsafe: left lane rear car gap 6 m, +8.0 m/s" in out.reason
        empty = obs(surrounding=[car(Slot.PRECEDING, 30.0, 25.1, 27.0)])  # slow leader ahead, left lane free
        out = safety_check(empty, Action.LLC, backend, no_rule)
        assert out.llm_action is Action.LLC and out.executed_action is Action.LLC, out.reason
        assert Verdict.SAFE.name.lower() in out.reason.lower()
        alongside = obs(surrounding=[car(Slot.LEFT_ALONGSIDE, 1.0, 21.2, 30.0)])
        out = safety_check(alongside, Action.LLC, backend, no_rule)
        assert out.executed_action is Action.LK and "alongside" in out.reason, out.reason
        # At the section's entry (3 m seen behind), a slower car 40 m ahead in the left lane: "safe" but unsure
        # (P(safe) 0.41 at IQ4_NL, 0.46 at Q8_0): the operating point of scripts/judge_operating_point.py
        # (P(safe) >= 0.58, the default) vetoes it, and still lets the full view run.
        entry = obs(surrounding=[car(Slot.LEFT_PRECEDING, 40.0, 21.2, 28.0)]).model_copy(
            update={"visible_behind_m": 3.0})
        assert safety_check(entry, Action.LLC, backend, no_rule).executed_action is Action.LLC
        at_point = PlannerConfig(safety_gap_rule=False, prompt=resolve_prompt(cfg))
        assert at_point.judge_min_p_safe == 0.58
        out = safety_check(entry, Action.LLC, backend, at_point)
        assert out.executed_action is Action.LK and "P(safe) 0." in out.reason, out.reason
        assert safety_check(empty, Action.LLC, backend, at_point).executed_action is Action.LLC
    finally:
        backend.close()


def test_missing_adapter_is_a_clear_error(tmp_path) -> None:
    from service.llm.config import LLMConfig
    from service.llm.tuned import TunedLocalBackend

    with pytest.raises(ValueError, match="no such file"):
        TunedLocalBackend(LLMConfig(), lora_path=tmp_path / "missing.gguf")
