"""The answer formats: the function ``predict_next_states`` (two encodings) and the safety action.

Each format (``AnswerFormat``) exists as a JSON schema (the OpenAI ``tools``
parameters, or ``response_format``) and as a GBNF grammar for llama.cpp, kept in step
by construction here.  The grammar is stricter than the JSON schema: fixed key order,
bounded numbers, a bounded reason in plain prose; that keeps a small model's answer
short (fewer generated tokens = lower latency) and always parseable.

* ``positions`` (``PLAN_POSITIONS``): the paper's six coordinates ``t1_x`` ... ``t3_y``
  [m] and a reason (~105 tokens for a small model: a token per digit, every key generated);
* ``positions_dm`` (``PLAN_DM``): ``{"p": [x1, y1, x2, y2, x3, y3], "r": reason}``, the
  same positions relative to the ego as integer decimetres (one token per digit, no
  decimal point) and a reason of at most ``DM_REASON_MAX_CHARS``.  It has a template
  (``service.llm.template``): the local backend feeds its fixed text as a batch and
  generates the slots only, ~40 tokens;
* ``SAFETY``: ``{"action": "LLC|RLC|LK", "reason": ...}``, the paper's safety answer:
  the LLM picks an action without seeing the proposal;
* ``JUDGE``: ``{"v": 0-4}``, the safety judge's verdict on the proposed lane change:
  0 = safe (run it), else the hazard that makes it unsafe (``Verdict``).  One generated
  token: the service writes the reason from the verdict and the observation's numbers
  (``service.llm.prompt_styles.judge_reason``), so the reason costs no decoding time and
  never misquotes a gap.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
from dataclasses import dataclass
from typing import Any

from client.models import Action
from service.llm.base import LLMMalformedError, LLMTask
from service.llm.template import Int, Lit, Template, Text
from service.llm.template import gbnf as template_gbnf

PLAN_FUNCTION_NAME = "predict_next_states"
SAFETY_FUNCTION_NAME = "choose_action"
JUDGE_FUNCTION_NAME = "judge_lane_change"
N_WAYPOINTS = 3
#: Position keys in answer order: t1_x, t1_y, t2_x, ... (the paper's Func_x / Func_y, n = 1..3).
PLAN_POSITION_KEYS: tuple[str, ...] = tuple(f"t{k}_{a}" for k in range(1, N_WAYPOINTS + 1) for a in ("x", "y"))
PLAN_REASON_MAX_CHARS = 100
SAFETY_REASON_MAX_CHARS = 80

PLAN_PARAMETERS: dict[str, Any] = {
    "type": "object",
    "properties": {
        **{k: {"type": "number", "description": f"{'x' if k.endswith('x') else 'y'} position [m] of the "
                                                  f"ego-vehicle at state {k[1]}"} for k in PLAN_POSITION_KEYS},
        "reason": {"type": "string", "maxLength": PLAN_REASON_MAX_CHARS,
                   "description": "Brief explanation of the predicted states."},
    },
    "required": [*PLAN_POSITION_KEYS, "reason"],
    "additionalProperties": False,
}

SAFETY_PARAMETERS: dict[str, Any] = {
    "type": "object",
    "properties": {
        "action": {"type": "string", "enum": [a.value for a in Action],
                   "description": "LLC = change to the left lane, RLC = change to the right lane, "
                                  "LK = keep the lane."},
        "reason": {"type": "string", "maxLength": SAFETY_REASON_MAX_CHARS,
                   "description": "Brief explanation of the choice."},
    },
    "required": ["action", "reason"],
    "additionalProperties": False,
}

TOOLS: dict[LLMTask, dict[str, Any]] = {
    LLMTask.PLAN: {"type": "function", "function": {
        "name": PLAN_FUNCTION_NAME,
        "description": "Predict the next x,y coordinate of the ego-vehicle for the next three states, "
                       "with a reason.",
        "parameters": PLAN_PARAMETERS}},
    LLMTask.SAFETY: {"type": "function", "function": {
        "name": SAFETY_FUNCTION_NAME,
        "description": "Choose the safe high-level action of the ego-vehicle, with a reason.",
        "parameters": SAFETY_PARAMETERS}},
}

_GBNF_COMMON = r'''
ws ::= " "?
num ::= "-"? [0-9] [0-9]? [0-9]? [0-9]? [0-9]? ("." [0-9] [0-9]?)?
'''


def _gbnf_string(max_chars: int) -> str:
    # Plain prose: a letter first, then letters, digits, spaces and light punctuation.  Without
    # braces and quotes a small model cannot wander into pseudo-JSON ("}; }; }") in its reason.
    return f'str ::= "\\"" [A-Za-z] [A-Za-z0-9 ,.:;!?()%/+=\'-]{{0,{max_chars - 1}}} "\\""'


def plan_gbnf() -> str:
    """GBNF of the ``predict_next_states`` arguments, keys in the schema's order."""
    parts = [f'"\\"{k}\\":" ws num' for k in PLAN_POSITION_KEYS]
    body = ' "," ws '.join(parts)
    return (f'root ::= "{{" ws {body} "," ws "\\"reason\\":" ws str ws "}}"\n'
            f"{_gbnf_string(PLAN_REASON_MAX_CHARS)}{_GBNF_COMMON}")


def safety_gbnf() -> str:
    """GBNF of the safety answer {"action": "LLC|RLC|LK", "reason": "..."}."""
    actions = " | ".join(f'"\\"{a.value}\\""' for a in Action)
    return (f'root ::= "{{" ws "\\"action\\":" ws ({actions}) "," ws "\\"reason\\":" ws str ws "}}"\n'
            f"{_gbnf_string(SAFETY_REASON_MAX_CHARS)}{_GBNF_COMMON}")


GBNF: dict[LLMTask, str] = {LLMTask.PLAN: plan_gbnf(), LLMTask.SAFETY: safety_gbnf()}

#: Positions of the ``positions_dm`` format are integers of at most this many digits [dm] (|p| < 1 km).
DM_MAX_DIGITS = 4
DM_REASON_MAX_CHARS = 48


def to_dm(v_m: float) -> int:
    """Metres as the format's integer decimetres (never -0)."""
    return int(round(v_m * 10.0)) or 0


def dm_template(y3_lo_dm: int | None = None, y3_hi_dm: int | None = None) -> Template:
    """The ``positions_dm`` template; the last lateral position may be bounded [dm]."""
    last = 2 * N_WAYPOINTS - 1
    ints = [Int(DM_MAX_DIGITS)] * last + [Int(DM_MAX_DIGITS, lo=y3_lo_dm, hi=y3_hi_dm)]
    numbers = [p for k, i in enumerate(ints) for p in ((i, Lit(",")) if k < last else (i,))]
    return (Lit('{"p":['), *numbers, Lit('],"r":"'), Text(DM_REASON_MAX_CHARS), Lit('"}'))


DM_TEMPLATE: Template = dm_template()
DM_PARAMETERS: dict[str, Any] = {
    "type": "object",
    "properties": {
        "p": {"type": "array", "items": {"type": "integer", "minimum": -9999, "maximum": 9999},
              "minItems": 2 * N_WAYPOINTS, "maxItems": 2 * N_WAYPOINTS,
              "description": "Ego positions [dm] relative to the ego at t1, t2, t3: x1, y1, x2, y2, x3, y3."},
        "r": {"type": "string", "maxLength": DM_REASON_MAX_CHARS,
              "description": "Brief reason for the predicted states."},
    },
    "required": ["p", "r"],
    "additionalProperties": False,
}


@dataclass(frozen=True)
class AnswerFormat:
    """What a backend is asked to return: one JSON object, as a tool and as a grammar.

    ``template``: the same format as literal text and typed slots, for jump-forward
    decoding (``service.llm.template``); None when the format has none.
    """

    name: str
    task: LLMTask
    tool: dict[str, Any]  # OpenAI tool: {"type": "function", "function": {name, description, parameters}}
    grammar: str  # GBNF
    template: Template | None = None

    @property
    def function_name(self) -> str:
        return str(self.tool["function"]["name"])


PLAN_POSITIONS = AnswerFormat("positions", LLMTask.PLAN, TOOLS[LLMTask.PLAN], GBNF[LLMTask.PLAN])
PLAN_DM = AnswerFormat(
    "positions_dm", LLMTask.PLAN,
    {"type": "function", "function": {
        "name": PLAN_FUNCTION_NAME,
        "description": "Predict the x,y positions of the ego-vehicle for the next three states, in decimetres "
                       "relative to the ego, with a reason.",
        "parameters": DM_PARAMETERS}},
    template_gbnf(DM_TEMPLATE), DM_TEMPLATE)
SAFETY = AnswerFormat("safety", LLMTask.SAFETY, TOOLS[LLMTask.SAFETY], GBNF[LLMTask.SAFETY])


@functools.lru_cache(maxsize=32)
def plan_dm_for(action: Action, min_lateral_dm: int) -> AnswerFormat:
    """``PLAN_DM`` for ``action``: a lane change's last lateral position is bounded to at least
    ``min_lateral_dm`` towards the target lane (what validation's ``maneuver`` check asks), so
    that the jump-forward decoder cannot write a lane change that hardly moves."""
    if action is Action.LK:
        return PLAN_DM
    bounds = (None, -min_lateral_dm) if action is Action.LLC else (min_lateral_dm, None)
    template = dm_template(*bounds)
    return dataclasses.replace(PLAN_DM, template=template, grammar=template_gbnf(template))
class Verdict(enum.IntEnum):
    """The judge's answer: the lane change is safe, or the hazard that makes it unsafe."""

    SAFE = 0
    ALONGSIDE = 1  # a vehicle alongside in the target lane
    REAR = 2  # the target lane's follower closes in / would have to brake hard
    AHEAD = 3  # the target lane's leader is too close / closing
    OTHER = 4  # another hazard within the horizon (a vehicle that arrives later)


JUDGE_TEMPLATE: Template = (Lit('{"v":'), Int(1, lo=int(min(Verdict)), hi=int(max(Verdict))), Lit("}"))
JUDGE = AnswerFormat(
    "judge", LLMTask.SAFETY,
    {"type": "function", "function": {
        "name": JUDGE_FUNCTION_NAME,
        "description": "Judge whether the proposed lane change is safe to start now.",
        "parameters": {
            "type": "object",
            "properties": {
                "v": {"type": "integer", "enum": [int(v) for v in Verdict],
                      "description": "0 = safe; unsafe because of: 1 = a vehicle alongside, 2 = the rear car in "
                                     "the target lane, 3 = the car ahead in the target lane, 4 = another hazard."},
            },
            "required": ["v"],
            "additionalProperties": False}}},
    template_gbnf(JUDGE_TEMPLATE), JUDGE_TEMPLATE)

#: The format of each task when the caller names none.
DEFAULT_FORMATS: dict[LLMTask, AnswerFormat] = {LLMTask.PLAN: PLAN_POSITIONS, LLMTask.SAFETY: SAFETY}


@dataclass(frozen=True)
class PlanAnswer:
    """Parsed ``predict_next_states`` arguments, positions as the model gave them [m]."""

    xs_m: tuple[float, ...]
    ys_m: tuple[float, ...]
    reason: str


@dataclass(frozen=True)
class SafetyAnswer:
    action: Action
    reason: str


def _load_object(text: str) -> dict[str, Any]:
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise LLMMalformedError(f"answer is not JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise LLMMalformedError(f"answer is not a JSON object but {type(obj).__name__}")
    return obj


def parse_plan_answer(text: str) -> PlanAnswer:
    """Parse the function arguments; raises LLMMalformedError naming the bad field.

    Non-finite numbers are accepted here (JSON allows NaN/Infinity in Python's parser)
    so that validation can report them as the ``finite`` check.
    """
    obj = _load_object(text)
    values: list[float] = []
    for key in PLAN_POSITION_KEYS:
        v = obj.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise LLMMalformedError(f"field {key!r} must be a number, got {v!r}")
        values.append(float(v))
    reason = obj.get("reason", "")
    if not isinstance(reason, str):
        raise LLMMalformedError(f"field 'reason' must be a string, got {reason!r}")
    return PlanAnswer(xs_m=tuple(values[0::2]), ys_m=tuple(values[1::2]), reason=reason.strip())


def parse_safety_answer(text: str) -> SafetyAnswer:
    """Parse {"action", "reason"}; raises LLMMalformedError naming the bad field."""
    obj = _load_object(text)
    raw = obj.get("action")
    try:
        action = Action(raw)
    except ValueError as exc:
        raise LLMMalformedError(f"field 'action' must be one of LLC, RLC, LK, got {raw!r}") from exc
    reason = obj.get("reason", "")
    if not isinstance(reason, str):
        raise LLMMalformedError(f"field 'reason' must be a string, got {reason!r}")
    return SafetyAnswer(action=action, reason=reason.strip())


def judge_values(text: str) -> list[int | str]:
    """The template's slot value of a ``judge`` answer (the verdict code)."""
    return [int(parse_judge_answer(text))]


def parse_judge_answer(text: str) -> Verdict:
    """Parse {"v": 0-4}; raises LLMMalformedError naming the bad field."""
    obj = _load_object(text)
    v = obj.get("v")
    if isinstance(v, bool) or not isinstance(v, int) or v not in set(Verdict):
        raise LLMMalformedError(f"field 'v' must be one of {[int(x) for x in Verdict]}, got {v!r}")
    return Verdict(v)


def dm_values(text: str) -> list[int | str]:
    """The template's slot values of a ``positions_dm`` answer (six integers [dm], the reason)."""
    obj = _load_object(text)
    p = obj.get("p")
    if not isinstance(p, list) or len(p) != 2 * N_WAYPOINTS:
        raise LLMMalformedError(f"field 'p' must be a list of {2 * N_WAYPOINTS} integers, got {p!r}")
    for v in p:
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) >= 10 ** DM_MAX_DIGITS:
            raise LLMMalformedError(f"field 'p' must hold integers [dm] with |p| < {10 ** DM_MAX_DIGITS}, got {v!r}")
    reason = obj.get("r", "")
    if not isinstance(reason, str):
        raise LLMMalformedError(f"field 'r' must be a string, got {reason!r}")
    return [*p, reason]


def parse_dm_answer(text: str) -> PlanAnswer:
    """Parse a ``positions_dm`` answer into positions [m] relative to the ego; raises
    LLMMalformedError naming the bad field."""
    values = dm_values(text)
    p = [float(v) / 10.0 for v in values[:-1]]
    return PlanAnswer(xs_m=tuple(p[0::2]), ys_m=tuple(p[1::2]), reason=str(values[-1]).strip())


def template_values(format_name: str, text: str) -> tuple[Template, list[int | str]] | None:
    """(template, slot values) of an answer written in a template format; None for the others
    (the fine-tuning data tokenises template answers exactly as the decoder produces them)."""
    if format_name == PLAN_DM.name:
        return DM_TEMPLATE, dm_values(text)
    if format_name == JUDGE.name:
        return JUDGE_TEMPLATE, judge_values(text)
    return None
