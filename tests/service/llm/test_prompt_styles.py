"""Prompt styles: what each one writes, that the planner and the safety layer send the backend's
style, and how the style is chosen (config, the adapter's card)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from client.models import Action, Slot
from service.llm.base import LLMTask
from service.llm.config import PROMPT_STYLE_NAMES, LLMConfig
from service.llm.prompt_styles import PROMPT_STYLES, PromptSpec, guided_plan_messages, prompt_style
from service.llm.template import Int
from service.planner import plan_trajectory
from service.planner.config import PlannerConfig
from service.planner.fallback import fallback_plan
from service.safety import safety_check
from tests.service.llm.helpers import ScriptedBackend, car, neighbour, obs, plan_json


def test_every_style_is_registered_and_unknown_ones_are_refused() -> None:
    assert tuple(PROMPT_STYLES) == PROMPT_STYLE_NAMES
    with pytest.raises(ValueError, match="choose one of paper, compact, guided"):
        prompt_style("verbose")
    with pytest.raises(ValueError, match="LLMConfig.prompt_style"):
        LLMConfig(prompt_style="verbose")


def test_guided_prompt_writes_the_reference_plan_relative_to_the_ego() -> None:
    o = obs(lane=1, x=500.0)
    ref = [(530.0, o.ego.y_m - 0.4), (560.0, o.ego.y_m - 1.6), (590.0, o.ego.y_m - 3.0)]
    user = guided_plan_messages(o, Action.LLC, [neighbour(Action.LLC, dy=-3.5)], 1.0, True, reference=ref)[1]
    assert user["content"].endswith("ref 30.0,-0.4 60.0,-1.6 90.0,-3.0.")
    assert user["content"].startswith("cmd LLC. vx 30.0")
    assert "past LLC 30.0,-0.7 60.0,-2.1 90.0,-3.5" in user["content"]  # speed-aligned, like the answer
    absolute = guided_plan_messages(o, Action.LLC, [], 1.0, False, reference=ref)[1]["content"]
    assert f"ref 530.0,{o.ego.y_m - 0.4:.1f}" in absolute and "past none" in absolute
    assert guided_plan_messages(o, Action.LK, [], 1.0, True)[1]["content"].endswith("ref none.")


def test_guided_prompt_names_the_target_lane_traffic() -> None:
    left_y = 21.2
    o = obs(lane=1, surrounding=[car(Slot.LEFT_PRECEDING, 30.0, left_y, 32.0),
                                 car(Slot.LEFT_FOLLOWING, -25.0, left_y, 28.0)])
    user = guided_plan_messages(o, Action.LLC, [], 1.0, True)[1]["content"]
    assert "left lane: ahead 25.5 vx 32.0, alongside none, behind 20.5 vx 28.0." in user
    assert "left lane" not in guided_plan_messages(o, Action.LK, [], 1.0, True)[1]["content"]
    edge = obs(lane=0)
    assert "left lane: no lane." in guided_plan_messages(edge, Action.LLC, [], 1.0, True)[1]["content"]


def test_planner_sends_its_configured_style_with_the_deterministic_plan() -> None:
    o = obs(lane=1)
    nbs = [neighbour(Action.RLC, dy=3.8)]
    cfg = PlannerConfig()
    backend = ScriptedBackend(lambda task, msgs: plan_json(o, (30, 60, 90), (0.5, 1.8, 3.2), True))
    out = plan_trajectory(o, Action.RLC, nbs, backend, PlannerConfig(prompt=PromptSpec("guided")))
    assert out.source.value == "llm"
    det = fallback_plan(o, Action.RLC, nbs, cfg)
    task, messages = backend.calls[0]
    assert task is LLMTask.PLAN
    assert messages == guided_plan_messages(o, Action.RLC, nbs, cfg.plan_step_s, True,
                                            reference=list(zip(det.xs_m, det.ys_m)))
    paper = ScriptedBackend(lambda task, msgs: plan_json(o, (30, 60, 90), (0.5, 1.8, 3.2), True))
    plan_trajectory(o, Action.RLC, nbs, paper, cfg)
    assert paper.calls[0][1] == prompt_style("paper")[0](o, Action.RLC, nbs, cfg.plan_step_s, True)


def test_safety_layer_sends_its_configured_style() -> None:
    o = obs(lane=1)
    backend = ScriptedBackend('{"action": "LLC", "reason": "LLC: left lane free"}')
    safety_check(o, Action.LLC, backend, PlannerConfig(prompt=PromptSpec("compact")))
    assert backend.calls[0][1] == prompt_style("compact")[1](o)


def _adapter(folder: Path, card: object | None) -> Path:
    """A copy of the shipped adapter in ``folder``, with ``card`` (JSON, or raw text) beside it."""
    from service.llm.tuned import default_adapter_path

    folder.mkdir()
    path = folder / "tuned.gguf"
    path.write_bytes(default_adapter_path().read_bytes())
    if card is not None:
        path.with_suffix(".json").write_text(card if isinstance(card, str) else json.dumps(card))
    return path


def test_adapter_card_names_the_prompt_style(tmp_path: Path) -> None:
    from service.llm.tuned import adapter_prompt_style

    assert adapter_prompt_style(_adapter(tmp_path / "no-card", None)) == "paper"
    assert adapter_prompt_style(_adapter(tmp_path / "guided", {"prompt_style": "guided"})) == "guided"
    with pytest.raises(ValueError, match="prompt_style 'verbose'"):
        adapter_prompt_style(_adapter(tmp_path / "bad-style", {"prompt_style": "verbose"}))
    with pytest.raises(ValueError, match="not a JSON object"):
        adapter_prompt_style(_adapter(tmp_path / "bad-json", "[1, 2"))


def test_adapter_card_names_the_frame(tmp_path: Path) -> None:
    from service.llm.tuned import AdapterCard, read_adapter_card

    path = _adapter(tmp_path / "absolute", {"prompt_style": "compact", "relative": False})
    assert read_adapter_card(path) == AdapterCard(prompt_style="compact", relative=False)
    with pytest.raises(ValueError, match="relative must be true or false"):
        read_adapter_card(_adapter(tmp_path / "bad-frame", {"relative": "yes"}))


def test_settings_select_the_prompt_style(monkeypatch: pytest.MonkeyPatch) -> None:
    from service.settings import Settings

    monkeypatch.setenv("HIGHWAYLLM_LLM_PROMPT_STYLE", "guided")
    assert Settings().llm_prompt_style == "guided"
    monkeypatch.setenv("HIGHWAYLLM_LLM_PROMPT_STYLE", "verbose")
    with pytest.raises(ValidationError, match="llm_prompt_style"):
        Settings()


def test_fast_prompt_writes_the_neighbours_and_the_plan_in_decimetres() -> None:
    o = obs(lane=1)
    ref = [(o.ego.x_m + 30.0, o.ego.y_m - 0.5), (o.ego.x_m + 60.0, o.ego.y_m - 1.9),
           (o.ego.x_m + 90.0, o.ego.y_m - 3.5)]
    system, user = (m["content"] for m in prompt_style("fast")[0](
        o, Action.LLC, [neighbour(Action.LLC, dy=-3.5)], 1.0, True, reference=ref))
    assert '"p"' in system and "dm" in system
    assert user.startswith("LLC. vx 30.0 vy 0.00 ax 0.0 ay 0.00. lane dy -")
    # the neighbour, speed-aligned: 30 m/s for 1, 2, 3 s, y -0.7, -2.1, -3.5 m
    assert user.endswith(" nb 300 -7 600 -21 900 -35. ref 300 -5 600 -19 900 -35.")
    assert "-0.0" not in user
    with pytest.raises(ValueError, match="needs the deterministic plan"):
        prompt_style("fast")[0](o, Action.LLC, [], 1.0, True)


def test_the_planner_reads_a_decimetre_answer_relative_to_the_ego() -> None:
    from service.llm.schema import PLAN_DM, plan_dm_for

    o = obs(lane=1)
    nbs = [neighbour(Action.LLC, dy=-3.8)]
    cfg = PlannerConfig(prompt=PromptSpec("fast", relative_positions=False))  # the format is relative anyway
    backend = ScriptedBackend('{"p":[301,-6,602,-19,903,-35],"r":"LLC: left gap ahead free, behind free"}')
    out = plan_trajectory(o, Action.LLC, nbs, backend, cfg)
    assert out.source.value == "llm", out.validation.failed_checks
    assert [w.x_m for w in out.waypoints] == pytest.approx([o.ego.x_m + d for d in (30.1, 60.2, 90.3)])
    assert [w.y_m for w in out.waypoints] == pytest.approx([o.ego.y_m + d for d in (-0.6, -1.9, -3.5)])
    assert out.reason == "LLC: left gap ahead free, behind free"
    assert out.llm is not None and out.llm.prompt_style == "fast"
    # the decimetre format, its last lateral position bounded to validation's 0.5 m (+1 dm) to the left
    assert backend.answers[0] is plan_dm_for(Action.LLC, 6) and backend.answers[0].name == PLAN_DM.name
    assert backend.answers[0].template[-4] == Int(4, hi=-6)
    plan_trajectory(o, Action.LK, nbs, backend, cfg)
    assert backend.answers[1] is PLAN_DM
    bad = ScriptedBackend('{"p":[1,2,3],"r":"short"}')
    out = plan_trajectory(o, Action.LLC, nbs, bad, cfg)
    assert out.source.value == "fallback" and out.validation.failed_checks == ["schema"]


def test_a_prompt_spec_names_the_valid_styles_and_belongs_to_the_planner_config() -> None:
    with pytest.raises(ValueError, match="choose one of paper"):
        PromptSpec("verbose")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="PlannerConfig.prompt"):
        PlannerConfig(prompt="fast")  # type: ignore[arg-type]
    spec = PlannerConfig(prompt=PromptSpec("fast-judge")).prompt
    assert spec.plan.style == spec.safety.style == "fast-judge" and spec.safety.judge
