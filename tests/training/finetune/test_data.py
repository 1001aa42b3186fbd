"""The training-data builder: balance, no held-out leakage, answers the service accepts."""

from __future__ import annotations

import json
import re

import pytest

from client.models import ACTION_ORDER, Action
from service.llm.base import LLMTask
from service.llm.prompt_styles import prompt_style
from service.llm.prompts import to_absolute
from service.llm.schema import GBNF, parse_plan_answer, parse_safety_answer
from service.planner.config import PlannerConfig
from service.planner.validation import validate_waypoints
from training.finetune.data import DataConfig, build_examples, load_examples, save_examples
from training.windows import observation_at


@pytest.fixture(scope="module")
def train_recordings():
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings

    return [read_recording(f) for f in sample_recordings("train")]


@pytest.fixture(scope="module")
def built(train_recordings):
    from sim.data.sample import HELDOUT_IDS

    cfg = DataConfig(plan_per_maneuver=4, safety_per_maneuver=3, data_seed=1, prompt_style="compact")
    return build_examples(train_recordings, cfg, forbidden_ids=HELDOUT_IDS, progress=False)


def test_balanced_across_maneuvers(built) -> None:
    examples, report = built
    for task, n in ((LLMTask.PLAN, 4), (LLMTask.SAFETY, 3)):
        counts = {a: sum(1 for e in examples if e.task is task and e.maneuver is a) for a in ACTION_ORDER}
        assert counts == {a: n for a in ACTION_ORDER}
    assert report.counts == {a.value: {"plan": 4, "safety": 3} for a in ACTION_ORDER}


def test_no_heldout_leakage(built) -> None:
    from sim.data.sample import HELDOUT_IDS, TRAIN_IDS

    examples, _ = built
    for e in examples:
        assert e.recording_id in TRAIN_IDS and e.recording_id not in HELDOUT_IDS
        for src in e.neighbour_sources:
            rec = int(src.split("/")[0])
            # neighbours come from the OTHER training recordings (never the window's own)
            assert rec in TRAIN_IDS and rec != e.recording_id
    assert sum(len(e.neighbour_sources) == 3 for e in examples if e.task is LLMTask.PLAN) == 12


def test_refuses_heldout_recordings(train_recordings) -> None:
    from sim.data.highd import read_recording
    from sim.data.sample import HELDOUT_IDS, sample_recordings

    held = [read_recording(f) for f in sample_recordings("heldout")]
    with pytest.raises(ValueError, match="held out"):
        build_examples(train_recordings[:1] + held[:1], DataConfig(plan_per_maneuver=1), forbidden_ids=HELDOUT_IDS,
                       progress=False)
    with pytest.raises(ValueError, match="at least two recordings"):
        build_examples(train_recordings[:1], DataConfig(plan_per_maneuver=1), progress=False)


def test_answers_are_what_the_human_did_and_pass_validation(built, train_recordings) -> None:
    examples, _ = built
    recs = {r.recording_id: r for r in train_recordings}
    cfg = PlannerConfig()
    plan_fn, safety_fn = prompt_style("compact")
    for e in examples:
        rec_id, vid, frame = (int(v) for v in e.source.split("/"))
        obs = observation_at(recs[rec_id], vid, frame)
        if e.task is LLMTask.PLAN:
            ans = parse_plan_answer(e.answer)
            assert ans.xs_m == pytest.approx(e.future_dx_m, abs=0.051)  # relative, 1 decimal
            assert ans.ys_m == pytest.approx(e.future_dy_m, abs=0.051)
            xs, ys = to_absolute(obs, ans.xs_m, ans.ys_m, True)
            assert validate_waypoints(obs, e.maneuver, xs, ys, cfg) == []
            assert ans.reason.startswith(f"{e.maneuver.value}:") and "by t3" in ans.reason
            assert e.messages[1]["content"].startswith(f"cmd {e.maneuver.value}.")
            assert e.messages[0] == plan_fn(obs, e.maneuver, [], cfg.plan_step_s, True)[0]
        else:
            ans = parse_safety_answer(e.answer)
            assert ans.action is e.maneuver
            assert e.messages == safety_fn(obs)
        assert '"' not in ans.reason and "\\" not in ans.reason


def _grammar_string_regex(gbnf: str) -> re.Pattern[str]:
    """The GBNF rule ``str`` (the reason) as a Python regex: its character classes carry over,
    the spaces between its items (outside brackets) do not."""
    m = re.search(r'^str ::= "\\"" (.*) "\\""$', gbnf, flags=re.M)
    if m is None:
        pytest.skip("the reason grammar has an unfamiliar shape")
    out, depth = [], 0
    for ch in m.group(1):
        depth += ch == "["
        depth -= ch == "]"
        if ch != " " or depth > 0:
            out.append(ch)
    return re.compile("".join(out) + "$")


def test_answers_match_the_grammar(built) -> None:
    """Every target reason is one the service's grammar lets the model generate."""
    examples, _ = built
    for task in LLMTask:
        pattern = _grammar_string_regex(GBNF[task])
        for e in (x for x in examples if x.task is task):
            reason = json.loads(e.answer)["reason"]
            assert pattern.match(reason), (task, reason)
    e = next(x for x in examples if x.task is LLMTask.PLAN)
    assert e.answer.startswith('{"t1_x": ') and e.answer.endswith('"}')


def test_round_trip_jsonl(built, tmp_path) -> None:
    examples, _ = built
    path = save_examples(examples, tmp_path / "ex.jsonl")
    assert load_examples(path) == examples
    (tmp_path / "bad.jsonl").write_text(json.dumps({"task": "plan"}) + "\n")
    with pytest.raises(ValueError, match="bad.jsonl:1"):
        load_examples(tmp_path / "bad.jsonl")


def test_paper_style_is_the_service_prompt(train_recordings) -> None:
    from service.llm.prompts import plan_messages, safety_messages

    examples, _ = build_examples(train_recordings, DataConfig(plan_per_maneuver=1, safety_per_maneuver=1,
                                                              prompt_style="paper"), progress=False)
    recs = {r.recording_id: r for r in train_recordings}
    for e in examples:
        rec_id, vid, frame = (int(v) for v in e.source.split("/"))
        obs = observation_at(recs[rec_id], vid, frame)
        if e.task is LLMTask.SAFETY:
            assert e.messages == safety_messages(obs)
        else:
            assert e.messages[0] == plan_messages(obs, e.maneuver, [], 1.0, True)[0]


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="prompt_style"):
        DataConfig(prompt_style="verbose")
    with pytest.raises(ValueError, match="plan_per_maneuver"):
        DataConfig(plan_per_maneuver=-1)
    with pytest.raises(ValueError, match="judge_rear_view_m must be a finite number >= 0"):
        DataConfig(judge_rear_view_m=-200.0)
    for share in (1.5, -0.1, float("nan"), True):
        with pytest.raises(ValueError, match=r"judge_phantom_share must be a number in \[0, 1\]"):
            DataConfig(judge_phantom_share=share)
    assert Action.LK in ACTION_ORDER


def test_guided_examples_carry_the_deterministic_plan(train_recordings) -> None:
    """A guided /plan prompt ends with a reference plan (tests/service/llm/test_prompt_styles.py checks
    that it is the deterministic plan, as /plan sends it)."""
    examples, _ = build_examples(train_recordings, DataConfig(plan_per_maneuver=2, safety_per_maneuver=0,
                                                              prompt_style="guided"), progress=False)
    recs = {r.recording_id: r for r in train_recordings}
    plans = [e for e in examples if e.task is LLMTask.PLAN]
    assert len(plans) == 6
    for e in plans:
        rec_id, vid, frame = (int(v) for v in e.source.split("/"))
        observation_at(recs[rec_id], vid, frame)  # the source names a real window (raises otherwise)
        user = e.messages[1]["content"]
        assert user.startswith(f"cmd {e.maneuver.value}.") and " ref " in user and "ref none" not in user
        ref = user.rsplit(" ref ", 1)[1].rstrip(".").split(" ")
        xs = [float(p.split(",")[0]) for p in ref]
        assert len(xs) == 3 and xs == sorted(xs) and xs[0] > 0  # forward, relative to the ego


def test_safety_lane_changes_are_decision_windows(train_recordings) -> None:
    """Lane-change safety examples are the first window of their maneuver (vehicle's previous window
    was another maneuver or absent), not windows where the lateral motion already shows it."""
    from service.retrieval.windows import WindowConfig
    from training.finetune.data import decision_windows
    from training.windows import build_windows_many

    examples, _ = build_examples(train_recordings, DataConfig(plan_per_maneuver=0, safety_per_maneuver=5,
                                                              prompt_style="fast"), progress=False)
    w = build_windows_many(train_recordings, WindowConfig(), progress=False)
    first = decision_windows(w, WindowConfig().stride_frames)
    index = {w.source(i): i for i in range(len(w))}
    lane_changes = [e for e in examples if e.task is LLMTask.SAFETY and e.maneuver is not Action.LK]
    assert len(lane_changes) == 10
    for e in lane_changes:
        i = index[e.source]
        assert first[i]
        rec, vid, frame = (int(v) for v in e.source.split("/"))
        prev = f"{rec}/{vid}/{frame - WindowConfig().stride_frames}"
        assert prev not in index or w.maneuver[index[prev]] != w.maneuver[i]
    assert not first.all()  # most lane-change windows follow another one of the same maneuver


def test_fast_examples_are_decimetres_tokenised_as_the_decoder_writes_them(train_recordings) -> None:
    """The fast style's /plan target: the human's offsets [dm] in the positions_dm template, a
    short reason, and training ids equal to what the jump-forward decoder produces."""
    from service.llm.schema import DM_TEMPLATE, PLAN_DM, dm_values, parse_dm_answer
    from service.llm.template import answer_token_ids
    from training.finetune.train import encode

    examples, _ = build_examples(train_recordings, DataConfig(plan_per_maneuver=2, safety_per_maneuver=0,
                                                              prompt_style="fast"), progress=False)
    assert len(examples) == 6

    class Tok:  # a character-level stand-in: only the token boundaries matter here
        def __call__(self, text: str, add_special_tokens: bool = False) -> dict[str, list[int]]:
            return {"input_ids": [ord(c) for c in text]}

        def apply_chat_template(self, messages, tokenize: bool, add_generation_prompt: bool) -> str:
            return "".join(m["content"] for m in messages)

    for e in examples:
        assert e.answer_format == PLAN_DM.name
        ans = parse_dm_answer(e.answer)
        assert ans.xs_m == pytest.approx(e.future_dx_m, abs=0.051)  # decimetres
        assert ans.ys_m == pytest.approx(e.future_dy_m, abs=0.051)
        assert ans.reason.startswith(f"{e.maneuver.value}:") and len(ans.reason) <= 48
        assert e.messages[1]["content"].startswith(f"{e.maneuver.value}. vx ") and " ref " in e.messages[1]["content"]
        _, a_ids = encode(Tok(), e)  # no end-of-turn token: the template ends the answer
        assert a_ids == answer_token_ids(DM_TEMPLATE, dm_values(e.answer), lambda t: [ord(c) for c in t])


def test_the_judge_style_learns_from_rollout_labels_not_from_the_humans_choice(train_recordings) -> None:
    """fast-judge: no human-choice safety examples; judge verdicts of labelled lane changes instead."""
    from service.llm.schema import JUDGE, parse_judge_answer

    examples, report = build_examples(train_recordings, DataConfig(
        plan_per_maneuver=0, safety_per_maneuver=5, judge_episodes=2, judge_per_class=3), progress=False)
    assert report.counts["judge"]["windows"] > 0 and report.counts["judge"]["examples"] == len(examples)
    assert examples and all(e.task is LLMTask.SAFETY and e.answer_format == JUDGE.name for e in examples)
    verdicts = [parse_judge_answer(e.answer) for e in examples]
    assert sum(v == 0 for v in verdicts) <= 3 and sum(v != 0 for v in verdicts) <= 3
    for e in examples:
        assert e.messages[1]["content"].split(".")[0] in ("LLC", "RLC")  # the proposal is in the prompt
