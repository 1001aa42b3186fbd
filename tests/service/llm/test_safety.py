"""safety_check: consensus of LLM and RL, gap acceptance on top, the LK fast path."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from client.models import Action, LaneGeometry, PlanSource, Slot, SurroundingVehicle
from service.llm.base import LLMTask, LLMTimeoutError
from service.llm.prompt_styles import PromptSpec
from service.planner.config import PlannerConfig
from service.safety import GAP_CHECKS, gap_acceptance, safety_check
from tests.service.llm.helpers import ScriptedBackend, car, obs

CFG = PlannerConfig()


def says(action: Action) -> ScriptedBackend:
    return ScriptedBackend(json.dumps({"action": action.value, "reason": "because"}))


def test_lk_fast_path_never_asks_the_llm():
    backend = says(Action.LLC)
    out = safety_check(obs(), Action.LK, backend, CFG)
    assert backend.calls == []
    assert out.fast_path and out.llm_action is None and out.executed_action is Action.LK and out.llm is None


def test_agreement_executes_the_proposal():
    backend = says(Action.LLC)
    out = safety_check(obs(), Action.LLC, backend, CFG)
    assert out.executed_action is Action.LLC and out.agreed and out.llm_action is Action.LLC
    assert out.source is PlanSource.LLM and not out.fast_path and "because" in out.reason
    task, messages = backend.calls[0]
    assert task is LLMTask.SAFETY
    # The LLM decides from the state alone: the RL's proposal is not in the prompt.
    assert "LLC" not in messages[1]["content"] and "propos" not in messages[1]["content"].lower()


def test_disagreement_keeps_the_lane():
    out = safety_check(obs(), Action.LLC, says(Action.RLC), CFG)
    assert out.executed_action is Action.LK and not out.agreed and out.llm_action is Action.RLC


def test_gap_rejection_overrides_agreement():
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)])  # fast car close behind on the left
    out = safety_check(o, Action.LLC, says(Action.LLC), CFG)
    assert out.agreed and not out.gap_acceptance_ok and out.executed_action is Action.LK


def test_llm_failure_fails_closed():
    out = safety_check(obs(), Action.RLC, ScriptedBackend(LLMTimeoutError("late")), CFG)
    assert out.executed_action is Action.LK and out.source is PlanSource.FALLBACK
    assert out.failed_checks == ("llm_timeout",) and "llm_timeout" in out.reason


def test_malformed_action_fails_closed():
    out = safety_check(obs(), Action.RLC, ScriptedBackend('{"action": "JUMP", "reason": ""}'), CFG)
    assert out.executed_action is Action.LK and out.failed_checks == ("schema",)


def test_none_backend_uses_gap_acceptance_alone():
    assert safety_check(obs(), Action.RLC, None, CFG).executed_action is Action.RLC
    o = obs(surrounding=[car(Slot.RIGHT_ALONGSIDE, 0.0, 28.95, 30.0)])
    out = safety_check(o, Action.RLC, None, CFG)
    assert out.executed_action is Action.LK and out.source is PlanSource.RETRIEVAL and out.llm is None


@pytest.mark.parametrize("surrounding, ok, words", [
    ([], True, "acceptable"),
    ([car(Slot.LEFT_ALONGSIDE, 1.0, 21.2, 30.0)], False, "alongside"),
    ([car(Slot.LEFT_PRECEDING, 6.0, 21.2, 30.0)], False, "gap to the new leader"),
    ([car(Slot.LEFT_PRECEDING, 25.0, 21.2, 30.0)], False, "headway to the new leader"),
    ([car(Slot.LEFT_PRECEDING, 50.0, 21.2, 15.0)], False, "TTC to the new leader"),
    ([car(Slot.LEFT_PRECEDING, 50.0, 21.2, 31.0)], True, "acceptable"),
    ([car(Slot.LEFT_FOLLOWING, -10.0, 21.2, 30.0)], False, "headway of the new follower"),
    ([car(Slot.LEFT_FOLLOWING, -40.0, 21.2, 45.0)], False, "TTC of the new follower"),
    ([car(Slot.LEFT_FOLLOWING, -40.0, 21.2, 28.0)], True, "acceptable"),
])
def test_gap_acceptance_thresholds(surrounding, ok, words):
    """The rule without its prediction: instantaneous headway / TTC thresholds."""
    g = gap_acceptance(obs(surrounding=surrounding), Action.LLC, replace(CFG, safety_prediction=False))
    assert g.ok is ok and words in g.reason


def _truck(slot: Slot, dx: float, y: float) -> SurroundingVehicle:
    return SurroundingVehicle(slot=slot, x_m=120.0 + dx, y_m=y, vx_mps=5.0, length_m=17.0, width_m=2.5)


@pytest.mark.parametrize("truck, action, vetoed", [
    (_truck(Slot.PRECEDING, 4.0, 26.9), Action.RLC, True),  # astride the right marking, boxes alongside
    (_truck(Slot.FOLLOWING, -9.0, 26.9), Action.RLC, True),  # the follower, its front 1.75 m past the ego's rear
    (_truck(Slot.PRECEDING, 4.0, 26.9), Action.LLC, False),  # it reaches into the other lane, not this one
    (_truck(Slot.PRECEDING, 40.0, 26.9), Action.RLC, False),  # far ahead: the ego's leader in both lanes
    (_truck(Slot.PRECEDING, 4.0, 25.1), Action.RLC, False),  # in its lane (0.6 m from the marking)
])
def test_a_vehicle_astride_the_marking_is_alongside_in_the_target_lane(truck, action, vetoed):
    g = gap_acceptance(obs(surrounding=[truck], vx=5.0), action, CFG)
    assert (g.check == "alongside" and "straddles" in g.reason) is vetoed
    # a change under way is not called off for it: its box was there when the change was checked
    assert "straddles" not in gap_acceptance(obs(surrounding=[truck], vx=5.0), action, CFG, under_way=True).reason


def test_no_target_lane_is_rejected():
    assert not gap_acceptance(obs(lane=0), Action.LLC, CFG).ok
    assert gap_acceptance(obs(lane=0), Action.LK, CFG).ok


#: The planner configuration of the shipped judge's prompts.
JUDGE_CFG = PlannerConfig(prompt=PromptSpec("fast-judge"))


def judge(verdict: int) -> ScriptedBackend:
    return ScriptedBackend(json.dumps({"v": verdict}))


def test_the_judge_sees_the_proposal_and_the_target_lane_and_is_asked_for_a_verdict():
    from service.llm.schema import JUDGE

    backend = judge(0)
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -124.5, 21.2, 33.0), car(Slot.PRECEDING, 30.0, 25.1, 28.0)])
    out = safety_check(o, Action.LLC, backend, JUDGE_CFG)
    assert out.executed_action is Action.LLC and out.agreed and out.llm_action is Action.LLC
    assert backend.answers == [JUDGE]
    user = backend.calls[0][1][1]["content"]
    # The proposal, the leader and the target lane's follower: gap [m], speed relative to the ego, TTC.
    assert user.startswith("LLC.") and "front 26 -2 ttc 13" in user and "behind 120 +3 ttc 40" in user
    assert "right" not in user  # the other side does not decide a left change


def test_the_predicted_judge_also_sees_what_the_gap_rules_prediction_finds():
    pred_cfg = PlannerConfig(prompt=PromptSpec("fast-judge-pred"))
    close = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -40.0, 21.2, 33.0)])  # it would brake at its limit
    far = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -150.0, 21.2, 31.0)])  # a long way back, a little faster
    users = {}
    for name, o in (("close", close), ("far", far), ("empty", obs())):
        backend = judge(0)
        safety_check(o, Action.LLC, backend, replace(pred_cfg, safety_gap_rule=False))
        users[name] = backend.calls[0][1][1]["content"]
    # fast-judge's facts first, the prediction's last: the follower's hardest braking [m/s2] and the lowest TTC.
    assert users["close"].startswith("LLC. vx 30.") and "behind 36 +3 ttc 12" in users["close"]
    brake = float(users["close"].split("pred brake ")[1].split()[0])
    assert brake > 4.0 and users["close"].endswith(" rear.")
    assert 0.0 <= float(users["far"].split("pred brake ")[1].split()[0]) < 1.0
    assert users["empty"].endswith("behind none. pred brake none ttc none.")
    # With the rear out of view the prediction's phantom follower is named as assumed.
    blind = obs().model_copy(update={"visible_behind_m": 30.0})
    backend = judge(0)
    safety_check(blind, Action.LLC, backend, replace(pred_cfg, safety_gap_rule=False))
    assert " assumed ttc" in backend.calls[0][1][1]["content"]


def test_the_ruled_judge_also_sees_the_gap_rules_verdict_and_the_check_that_fails():
    rule_cfg = replace(PlannerConfig(prompt=PromptSpec("fast-judge-rule")), safety_gap_rule=False)
    scenes = {"ok": (obs(), "ok"),
              "alongside": (obs(surrounding=[car(Slot.LEFT_ALONGSIDE, 1.0, 21.2, 30.0)]), "veto alongside"),
              "gap": (obs(surrounding=[car(Slot.LEFT_FOLLOWING, -6.0, 21.2, 30.0)]), "veto gap"),
              "brake": (obs(surrounding=[car(Slot.LEFT_FOLLOWING, -40.0, 21.2, 33.0)]), "veto brake"),
              "ttc": (obs(surrounding=[car(Slot.LEFT_PRECEDING, 12.0, 21.2, 22.0)]), "veto ttc")}
    for name, (o, verdict) in scenes.items():
        backend = judge(0)
        safety_check(o, Action.LLC, backend, rule_cfg)
        user = backend.calls[0][1][1]["content"]
        # fast-judge-pred's prompt, then the default rule's verdict (whatever this service's rule is set to).
        assert " pred brake " in user and user.endswith(f" rule {verdict}."), (name, user)
        assert gap_acceptance(o, Action.LLC, CFG).check == ("" if name == "ok" else name)
        assert name == "ok" or name in GAP_CHECKS


def test_the_view_judge_also_sees_how_far_back_the_view_reaches():
    view_cfg = replace(PlannerConfig(prompt=PromptSpec("fast-judge-view")), safety_gap_rule=False)
    users = {}
    for name, o in (("full", obs()), ("entry", obs().model_copy(update={"visible_behind_m": 3.4})),
                    ("further", obs().model_copy(update={"visible_behind_m": 25.0}))):
        backend = judge(0)
        safety_check(o, Action.LLC, backend, view_cfg)
        users[name] = backend.calls[0][1][1]["content"]
    # fast-judge-rule's prompt, then the view behind [m] only when it is shorter than the radar's range.
    assert users["full"].endswith(" rule ok.")
    assert users["entry"].endswith(" assumed ttc none. rule veto brake. view 3.")
    assert users["further"].endswith(" rule veto brake. view 25.")
    # The phantom's braking saturates: the two blind prompts differ only in the view.
    assert users["entry"].rsplit(" view ", 1)[0] == users["further"].rsplit(" view ", 1)[0]


def test_an_operating_point_vetoes_a_safe_verdict_the_judge_is_unsure_of():
    from service.llm.base import LLMReply

    class Unsure(ScriptedBackend):
        def __init__(self, p_safe: float | None) -> None:
            super().__init__(json.dumps({"v": 0}))
            self.p_safe = p_safe

        def generate(self, *args: object, **kwargs: object) -> LLMReply:
            reply = super().generate(*args, **kwargs)  # type: ignore[arg-type]
            if self.p_safe is None:  # a backend without the verdict's distribution (OpenAI-compatible)
                return reply
            return replace(reply, first_choice=(("0", self.p_safe), ("2", 1.0 - self.p_safe)))

    o = obs()
    cfg = replace(JUDGE_CFG, safety_gap_rule=False, judge_min_p_safe=0.58)
    # Greedy, "safe" runs however unsure; at the operating point only a sure enough "safe" does.
    assert safety_check(o, Action.LLC, Unsure(0.54), replace(cfg, judge_min_p_safe=0.0)).executed_action \
        is Action.LLC
    out = safety_check(o, Action.LLC, Unsure(0.54), cfg)
    assert out.executed_action is Action.LK and not out.agreed and "P(safe) 0.540 < 0.58" in out.reason
    assert safety_check(o, Action.LLC, Unsure(0.9), cfg).executed_action is Action.LLC
    # No distribution reported: the greedy verdict stands, and the reason says so.
    out = safety_check(o, Action.LLC, Unsure(None), cfg)
    assert out.executed_action is Action.LLC and "reports no verdict probabilities" in out.reason
    with pytest.raises(ValueError, match=r"judge_min_p_safe must be a number in \[0, 1\)"):
        PlannerConfig(judge_min_p_safe=1.0)


def test_an_unsafe_verdict_keeps_the_lane_and_says_why_with_the_observations_numbers():
    o = obs(surrounding=[car(Slot.RIGHT_FOLLOWING, -16.5, 28.95, 36.0)])
    out = safety_check(o, Action.RLC, judge(2), JUDGE_CFG)
    assert out.executed_action is Action.LK and not out.agreed and out.llm_action is Action.LK
    assert "judge finds RLC unsafe" in out.reason and "right lane rear car gap 12 m, +6.0 m/s" in out.reason


def test_the_gap_rule_vetoes_only_when_it_is_on():
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)])  # fails gap acceptance
    assert safety_check(o, Action.LLC, judge(0), JUDGE_CFG).executed_action is Action.LK
    out = safety_check(o, Action.LLC, judge(0), replace(JUDGE_CFG, safety_gap_rule=False))
    assert out.executed_action is Action.LLC and not out.gap_acceptance_ok and "has no veto" in out.reason
    # Without an LLM the rule decides whatever the setting.
    assert safety_check(o, Action.LLC, None, PlannerConfig(safety_gap_rule=False)).executed_action \
        is Action.LK


def test_a_verdict_outside_the_format_fails_closed():
    out = safety_check(obs(), Action.LLC, ScriptedBackend('{"v": 7}'), JUDGE_CFG)
    assert out.executed_action is Action.LK and out.failed_checks == ("schema",)


def changing_left(surrounding: list | None = None, changing_to: int | None = 0, returning: bool = False):
    """The ego 0.8 m left of its lane's centre (25.1), in an LLC to lane 0 not yet across the marking
    (``returning``: an abort's return to lane 0)."""
    o = obs(surrounding=surrounding, y=24.3)
    return o.model_copy(update={"lanes": o.lanes.model_copy(update={"changing_to": changing_to,
                                                                    "returning": returning})})


def test_a_change_under_way_into_a_lane_gone_unsafe_is_aborted_without_the_llm():
    from service.safety import lane_change_under_way

    closing = [car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)]  # appeared behind on the left, +6 m/s
    assert lane_change_under_way(changing_left(closing)) is Action.LLC
    for proposed in (Action.LK, Action.LLC):
        backend = says(Action.LLC)
        out = safety_check(changing_left(closing), proposed, backend, CFG)
        assert out.executed_action is Action.RLC and backend.calls == [] and not out.gap_acceptance_ok
        assert "aborting with RLC" in out.reason and out.source is PlanSource.RETRIEVAL
    # The RL's own abort heads back into its lane, whatever the right lane holds; a clear
    # target lane lets the change go on, without the LLM either.
    right_taken = closing + [car(Slot.RIGHT_ALONGSIDE, 0.0, 28.95, 30.0)]
    assert safety_check(changing_left(right_taken), Action.RLC, None, CFG).executed_action is Action.RLC
    backend = says(Action.LLC)
    out = safety_check(changing_left(), Action.LK, backend, CFG)
    assert out.executed_action is Action.LK and backend.calls == [] and "still safe" in out.reason
    # Off: a started change always goes on (LK keeps its target lane).
    assert safety_check(changing_left(closing), Action.LK, None,
                        PlannerConfig(safety_abort=False)).executed_action is Action.LK


def test_the_rls_abort_runs_unless_the_way_back_is_unsafe_and_the_target_lane_is_not():
    from service.safety import return_acceptance

    filled_in = [car(Slot.FOLLOWING, -9.0, 25.1, 37.0)]  # own follower closed up at +7 m/s behind
    assert not return_acceptance(changing_left(filled_in), CFG).ok
    assert return_acceptance(changing_left(), CFG).ok
    # Way back unsafe, target lane clear: the change goes on, without the LLM.
    backend = says(Action.RLC)
    out = safety_check(changing_left(filled_in), Action.RLC, backend, CFG)
    assert out.executed_action is Action.LLC and backend.calls == [] and not out.gap_acceptance_ok
    assert "the way back is not safe" in out.reason and "the LLC goes on" in out.reason
    assert "follower would have to brake" in out.reason or "TTC with the follower" in out.reason
    # Way back clear: the abort runs.
    out = safety_check(changing_left(), Action.RLC, None, CFG)
    assert out.executed_action is Action.RLC and out.gap_acceptance_ok and "back into the ego's lane" in out.reason
    # Both unsafe: back into the ego's lane (the layer does not push on into a lane that fails the rule).
    both = filled_in + [car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)]
    out = safety_check(changing_left(both), Action.RLC, None, CFG)
    assert out.executed_action is Action.RLC and "not either" in out.reason
    # Off: the RL's abort always runs.
    off = PlannerConfig(safety_check_return=False)
    assert safety_check(changing_left(filled_in), Action.RLC, None, off).executed_action is Action.RLC


def test_the_layers_abort_can_require_a_safe_way_back():
    closing = [car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)]  # the target lane gone unsafe
    filled_in = [car(Slot.FOLLOWING, -9.0, 25.1, 37.0)]  # and the ego's own lane filled in behind
    way_back = PlannerConfig(safety_abort_way_back=True)
    # Only the target lane unsafe: the abort runs in either setting.
    out = safety_check(changing_left(closing), Action.LK, None, way_back)
    assert out.executed_action is Action.RLC and "the way back is:" in out.reason
    # Both unsafe: without the setting the abort runs anyway; with it the change goes on.
    anyway = PlannerConfig(safety_abort_way_back=False)
    assert safety_check(changing_left(closing + filled_in), Action.LK, None, anyway).executed_action is Action.RLC
    for proposed in (Action.LK, Action.LLC):
        backend = says(Action.LLC)
        out = safety_check(changing_left(closing + filled_in), proposed, backend, way_back)
        assert out.executed_action is proposed and backend.calls == [] and not out.gap_acceptance_ok
        assert "the way back is not either" in out.reason and "the LLC goes on" in out.reason


def test_an_aborts_return_is_aborted_again_by_its_own_setting():
    closing = [car(Slot.LEFT_FOLLOWING, -8.0, 21.2, 36.0)]  # the lane the return heads back to gone unsafe
    filled_in = [car(Slot.FOLLOWING, -9.0, 25.1, 37.0)]  # and the lane it called off still unsafe
    always, way_back, never = (PlannerConfig(safety_abort_return=v) for v in ("always", "way-back", "never"))
    # A change, not a return: the setting does not apply (the abort runs in all three).
    for cfg in (always, way_back, never):
        assert safety_check(changing_left(closing + filled_in), Action.LK, None, cfg).executed_action is Action.RLC
    returning = changing_left(closing + filled_in, returning=True)
    assert safety_check(returning, Action.LK, None, always).executed_action is Action.RLC
    for cfg in (way_back, never):
        for proposed in (Action.LK, Action.LLC):
            out = safety_check(returning, proposed, None, cfg)
            assert out.executed_action is proposed and not out.gap_acceptance_ok and "goes on" in out.reason
    # The lane it called off is clear now: way-back aborts the return, never lets it go on.
    only_closing = changing_left(closing, returning=True)
    assert safety_check(only_closing, Action.LK, None, way_back).executed_action is Action.RLC
    out = safety_check(only_closing, Action.LK, None, never)
    assert out.executed_action is Action.LK and "a return is not aborted" in out.reason
    with pytest.raises(ValueError, match="safety_abort_return must be one of always, way-back, never"):
        PlannerConfig(safety_abort_return="sometimes")  # type: ignore[arg-type]


def test_only_a_change_the_client_reports_and_not_yet_across_is_under_way():
    from service.safety import lane_change_under_way

    assert lane_change_under_way(changing_left(changing_to=None)) is None  # none, or the client does not say
    assert lane_change_under_way(changing_left(changing_to=1)) is None  # across: the ego's own lane
    assert lane_change_under_way(changing_left(changing_to=2)) is Action.RLC
    with pytest.raises(ValueError, match="returning needs changing_to"):
        LaneGeometry.model_validate({**obs().lanes.model_dump(), "changing_to": None, "returning": True})
    with pytest.raises(ValueError, match="changing_to 3 does not exist"):
        obs(lane=2).lanes.model_validate({**obs(lane=2).lanes.model_dump(), "changing_to": 3})
