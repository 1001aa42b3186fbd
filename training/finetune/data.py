"""Training examples for the local LLM: the prompt the service sends + the target function call.

For each selected knowledge-base window (``service.retrieval.windows``) of a training
recording:

* **/plan** example: the prompt of the chosen style (``PROMPT_STYLES``) for the
  window's ``Observation`` (``observation_at``), the command = the maneuver the human
  actually took, and the 3 neighbours the service would retrieve (same maneuver) from
  a knowledge base built from the *other* training recordings (leave one recording
  out: the window, its vehicle and its recording can never be their own neighbour).
  A ``guided`` prompt also carries the deterministic plan for those neighbours
  (``service.planner.fallback``), exactly as ``/plan`` computes it.
  Target: the positions the human actually drove at t = k * plan_step_s (relative or
  absolute, as the prompt says), 1 decimal, and a reason (``plan_reason``).
* **/safety-check** example: the safety prompt for the same kind of window; target:
  the maneuver the human took and a reason (``safety_reason``).  The judge styles
  (``fast-judge-rule``, the default, ``fast-judge-pred`` and ``fast-judge``) replace these by the judge's
  examples: lane changes of closed-loop episodes labelled safe / unsafe by counterfactual
  rollout, balanced per class
  (``training.finetune.judge_data``).

Selection rules (documented, seeded):

* balance: the same number of windows per maneuver (LLC, RLC, LK) for each task;
* a /safety-check lane-change example is the maneuver's *decision window* (the first
  window of the vehicle that carries the label, ``decision_windows``): later windows
  show the lateral motion already under way, and a model trained on them learns to
  read the answer off ``vy`` and to veto every lane change that has not begun;
  lane changes are ~2% of windows, so LK is subsampled.  When a maneuver has fewer
  usable windows than asked for, all are used (and the shortfall is logged);
* a /plan window is used only when the human's own future passes the service's
  validation (``validate_waypoints``) for that command, so the model is never
  taught an answer the service would reject;
* the answer is written exactly as the grammar of ``service.llm.schema`` accepts it.

The ``fast`` style's target is the human's positions relative to the ego in integer
decimetres (``service.llm.schema.PLAN_DM``) and a short reason (``short_plan_reason``:
the command and the gaps that matter for it, at most 48 characters, ~13 tokens).

Reason rules: ``<cmd>: `` then, for a lane change, the gaps [m] and relative speeds
[m/s] (other minus ego) to the new leader and follower in the target lane; for lane
keeping, the gap and relative speed to the leader; finally the lateral motion
``y <dy> m by t3`` (plan) or the state of the other lanes (safety).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from client.models import ACTION_ORDER, Action, Observation, Slot
from service.llm.base import ChatMessage, LLMTask
from service.llm.config import PROMPT_STYLE_NAMES
from service.llm.prompt_styles import plan_spec, prompt_style, safety_spec
from service.llm.schema import (
    DM_MAX_DIGITS,
    DM_REASON_MAX_CHARS,
    PLAN_DM,
    PLAN_POSITION_KEYS,
    PLAN_REASON_MAX_CHARS,
    SAFETY_REASON_MAX_CHARS,
    to_dm,
)
from service.llm.template import clean_text, render
from service.planner.config import PlannerConfig
from service.planner.fallback import fallback_plan
from service.planner.validation import validate_waypoints
from service.retrieval.windows import MANEUVER_CODES, WindowConfig, Windows
from service.scene import TARGET_LANE_SLOTS, bumper_gap_m, target_lane
from training.windows import build_windows_many, observation_at

if TYPE_CHECKING:
    from service.retrieval.kb import KnowledgeBase
    from sim.data.highd import Recording

log = logging.getLogger(__name__)

_SIDE = {Action.LLC: "left", Action.RLC: "right"}


@dataclass(frozen=True)
class DataConfig:
    """How training examples are selected (the field docstrings are the CLI help)."""

    plan_per_maneuver: int = 80
    """/plan examples per maneuver (LLC, RLC, LK)."""
    safety_per_maneuver: int = 40
    """/safety-check examples per maneuver (LLC, RLC, LK)."""
    data_seed: int = 0
    """Seed of the window selection."""
    prompt_style: str = "fast-judge-rule"
    """Prompt style the examples use: paper, compact, guided, fast, fast-judge, fast-judge-pred,
    fast-judge-rule or fast-judge-view (service.llm.prompt_styles)."""
    relative: bool = True
    """Positions relative to the ego in prompts and answers (the local backend's default)."""
    neighbours: int = 3
    """Retrieved neighbours per /plan prompt."""
    judge_episodes: int = 60
    """A judge style (fast-judge*): DQN episodes (and as many driver episodes) whose lane changes
    are labelled by rollout."""
    judge_per_class: int = 150
    """A judge style (fast-judge*): judge examples per class (unsafe, safe), in place of the safety examples."""
    judge_balance_hazards: bool = False
    """A judge style: draw the unsafe examples evenly over the hazards (a car alongside, the rear car, the
    car ahead, other) instead of in the data's proportions, so the rare ones are learnt too."""
    judge_phantom_share: float = 0.0
    """A judge style: this share of each class's examples drawn from the windows the default gap rule vetoes
    for a phantom follower alone (``judge_data.phantom_vetoed``), where there are enough; 0 = in the data's
    proportions (a few per cent).  Those windows are the ones where the rule's veto is a guess about
    unseen traffic: a judge that is to tell when the guess is right needs them in numbers."""
    judge_rear_view_m: float = 0.0
    """A judge style (fast-judge*): > 0 labels as many episodes again that start this far into the section
    (EpisodeConfig.min_road_behind_m; 200 = the radar's full range behind in view), so the judge
    also sees followers that are far back; 0 = only episodes from the section's entry [m]."""

    def __post_init__(self) -> None:
        for name in ("plan_per_maneuver", "safety_per_maneuver", "judge_episodes", "judge_per_class"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"DataConfig.{name} must be an integer >= 0, got {v!r}")
        if self.prompt_style not in PROMPT_STYLE_NAMES:
            raise ValueError(f"DataConfig.prompt_style {self.prompt_style!r}: choose one of "
                             f"{', '.join(PROMPT_STYLE_NAMES)}")
        share = self.judge_phantom_share
        if isinstance(share, bool) or not (isinstance(share, int | float) and 0.0 <= share <= 1.0):
            raise ValueError(f"DataConfig.judge_phantom_share must be a number in [0, 1], "
                             f"got {self.judge_phantom_share!r}")
        if not (isinstance(self.judge_rear_view_m, int | float) and math.isfinite(self.judge_rear_view_m)
                and self.judge_rear_view_m >= 0):
            raise ValueError(f"DataConfig.judge_rear_view_m must be a finite number >= 0, "
                             f"got {self.judge_rear_view_m!r}")
        if isinstance(self.neighbours, bool) or not isinstance(self.neighbours, int) or self.neighbours < 0:
            raise ValueError(f"DataConfig.neighbours must be an integer >= 0, got {self.neighbours!r}")


@dataclass(frozen=True)
class Example:
    """One supervised example: chat messages and the answer text the model should produce."""

    task: LLMTask
    messages: list[ChatMessage]
    answer: str  # the JSON object, exactly as the grammar accepts it
    maneuver: Action  # what the human did (the command for /plan, the target for /safety-check)
    source: str  # "recording/vehicle/frame" of the window
    neighbour_sources: tuple[str, ...] = ()  # sources of the retrieved neighbours (/plan)
    future_dx_m: tuple[float, ...] = ()  # the human's future offsets [m] (for evaluation)
    future_dy_m: tuple[float, ...] = ()
    answer_format: str = ""  # "positions_dm" when the answer is that template's (tokenised as it decodes)

    @property
    def recording_id(self) -> int:
        return int(self.source.split("/")[0])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["task"], d["maneuver"] = self.task.value, self.maneuver.value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Example:
        return cls(task=LLMTask(d["task"]), messages=list(d["messages"]), answer=str(d["answer"]),
                   maneuver=Action(d["maneuver"]), source=str(d["source"]),
                   neighbour_sources=tuple(d.get("neighbour_sources", ())),
                   future_dx_m=tuple(d.get("future_dx_m", ())), future_dy_m=tuple(d.get("future_dy_m", ())),
                   answer_format=str(d.get("answer_format", "")))


def _num(v: float) -> float:
    r = round(float(v), 1)
    return 0.0 if r == 0 else r  # never "-0.0"


def _clean(text: str, max_chars: int) -> str:
    """A reason the grammar accepts: no quotes, backslashes or control characters, bounded."""
    text = "".join(c for c in text if c not in '"\\' and ord(c) >= 0x20)
    return text[:max_chars].rstrip()


def _gap_text(obs: Observation, slot: Slot, where: str) -> str:
    v = obs.neighbour(slot)
    if v is None:
        return f"no vehicle {where}"
    return f"{where} {max(0.0, bumper_gap_m(obs.ego, v)):.0f} m ({v.vx_mps - obs.ego.vx_mps:+.1f} m/s)"


def _target_lane_text(obs: Observation, action: Action) -> str:
    lead, along, follow = TARGET_LANE_SLOTS[action]
    if target_lane(obs, action) is None:
        return f"no {_SIDE[action]} lane"
    alongside = ", vehicle alongside" if obs.neighbour(along) is not None else ""
    return (f"{_SIDE[action]} lane {_gap_text(obs, lead, 'ahead')}, "
            f"{_gap_text(obs, follow, 'behind')}{alongside}")


def plan_reason(obs: Observation, action: Action, dy3_m: float) -> str:
    """The /plan target reason (module docstring rules); ``dy3_m`` = lateral motion by t3 [m]."""
    if action is Action.LK:
        facts = f"keep lane at {obs.ego.vx_mps:.0f} m/s, {_gap_text(obs, Slot.PRECEDING, 'leader')}"
    else:
        facts = _target_lane_text(obs, action)
    return _clean(f"{action.value}: {facts}; y {dy3_m:+.1f} m by t3", PLAN_REASON_MAX_CHARS)


def safety_reason(obs: Observation, action: Action) -> str:
    """The /safety-check target reason (module docstring rules)."""
    if action is Action.LK:
        sides = []
        for a in (Action.LLC, Action.RLC):
            lead, along, follow = TARGET_LANE_SLOTS[a]
            if target_lane(obs, a) is None:
                sides.append(f"no {_SIDE[a]} lane")
            elif obs.neighbour(along) is not None:
                sides.append(f"{_SIDE[a]} occupied")
        facts = f"{_gap_text(obs, Slot.PRECEDING, 'leader')}" + (f"; {', '.join(sides)}" if sides else "")
    else:
        facts = _target_lane_text(obs, action)
    return _clean(f"{action.value}: {facts}", SAFETY_REASON_MAX_CHARS)


def plan_answer(obs: Observation, action: Action, dx_m: Sequence[float], dy_m: Sequence[float],
                relative: bool) -> str:
    """The target ``predict_next_states`` arguments as JSON text (keys in the grammar's order)."""
    x0, y0 = (0.0, 0.0) if relative else (obs.ego.x_m, obs.ego.y_m)
    values = [v for a, b in zip(dx_m, dy_m) for v in (_num(x0 + a), _num(y0 + b))]
    obj: dict[str, Any] = dict(zip(PLAN_POSITION_KEYS, values))
    obj["reason"] = plan_reason(obs, action, float(dy_m[-1]))
    return json.dumps(obj)


def short_plan_reason(obs: Observation, action: Action) -> str:
    """The ``fast`` style's target reason: the command and its gaps [m], at most 48 characters."""
    def gap(slot: Slot) -> str:
        v = obs.neighbour(slot)
        return "free" if v is None else f"{max(0.0, bumper_gap_m(obs.ego, v)):.0f} m"

    if action is Action.LK:
        lead = obs.neighbour(Slot.PRECEDING)
        text = ("LK: lane free ahead" if lead is None else
                f"LK: leader {gap(Slot.PRECEDING)}, {lead.vx_mps - obs.ego.vx_mps:+.1f} m/s")
    elif target_lane(obs, action) is None:
        text = f"{action.value}: no {_SIDE[action]} lane"
    else:
        ahead, _, behind = TARGET_LANE_SLOTS[action]
        text = f"{action.value}: {_SIDE[action]} gap ahead {gap(ahead)}, behind {gap(behind)}"
    return clean_text(text, DM_REASON_MAX_CHARS)


def dm_answer(obs: Observation, action: Action, dx_m: Sequence[float], dy_m: Sequence[float]) -> str | None:
    """The ``fast`` target: the human's offsets [dm]; None when one does not fit the format."""
    p = [to_dm(v) for a, b in zip(dx_m, dy_m) for v in (a, b)]
    if any(abs(v) >= 10 ** DM_MAX_DIGITS for v in p):
        return None
    return render(PLAN_DM.template or (), [*p, short_plan_reason(obs, action)])


def safety_answer(obs: Observation, action: Action) -> str:
    return json.dumps({"action": action.value, "reason": safety_reason(obs, action)})


@dataclass
class _Fold:
    """One training recording and the knowledge base built from the others."""

    recording: Recording
    kb: KnowledgeBase | None


@dataclass
class BuildReport:
    """What the builder did: counts per task and maneuver, windows rejected by validation."""

    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    rejected_by_validation: dict[str, int] = field(default_factory=dict)
    recording_ids: tuple[int, ...] = ()


def build_examples(recordings: Sequence[Recording], cfg: DataConfig = DataConfig(),
                   forbidden_ids: Iterable[int] = (), planner: PlannerConfig = PlannerConfig(),
                   progress: bool = True) -> tuple[list[Example], BuildReport]:
    """Balanced /plan and /safety-check examples from ``recordings`` (module docstring).

    ``forbidden_ids``: recording ids that must never be used (the held-out ones); a
    recording with such an id is refused with ValueError.  Needs at least two
    recordings (each window's neighbours come from the others).
    """
    from service.retrieval.kb import KBConfig
    from training.kb import build_knowledge_base

    recordings = list(recordings)
    forbidden = set(int(i) for i in forbidden_ids)
    ids = [r.recording_id for r in recordings]
    if bad := sorted(set(ids) & forbidden):
        raise ValueError(f"recordings {bad} are held out: training data must not come from them")
    if len(set(ids)) != len(ids):
        raise ValueError(f"recording ids must be unique, got {ids}")
    if cfg.neighbours > 0 and len(recordings) < 2:
        raise ValueError("training data needs at least two recordings: each window's neighbours are "
                         "retrieved from a knowledge base of the other recordings")
    window_cfg = WindowConfig(plan_step_s=planner.plan_step_s)
    kb_cfg = KBConfig(window=window_cfg)
    folds: dict[int, _Fold] = {}
    for rec in recordings:
        others = [r for r in recordings if r.recording_id != rec.recording_id]
        kb = build_knowledge_base(others, kb_cfg, progress=False) if cfg.neighbours > 0 else None
        folds[rec.recording_id] = _Fold(rec, kb)
    windows = build_windows_many(recordings, window_cfg, progress=False)
    plan_fn, safety_fn = prompt_style(cfg.prompt_style)
    rng = np.random.default_rng(cfg.data_seed)
    report = BuildReport(recording_ids=tuple(ids))
    examples: list[Example] = []
    decision = decision_windows(windows, window_cfg.stride_frames)
    judge = safety_spec(cfg.prompt_style).judge  # the judge learns from rollout labels, not from the humans
    # Plan and safety examples use disjoint windows: safety draws first, from the decision
    # windows of lane changes (any LK window), plan from the rest.
    for action in ACTION_ORDER:
        of_action = windows.maneuver == MANEUVER_CODES[action]
        pool = of_action & decision if action is not Action.LK else of_action
        safety_idx = rng.permutation(np.flatnonzero(pool))[:0 if judge else cfg.safety_per_maneuver]
        rest = of_action.copy()
        rest[safety_idx] = False
        safety: list[Example] = []
        for i in safety_idx:
            obs = _observation(windows, int(i), folds)
            safety.append(Example(task=LLMTask.SAFETY, messages=safety_fn(obs, action),
                                  answer=safety_answer(obs, action),
                                  maneuver=action, source=windows.source(int(i))))
        plan: list[Example] = []
        rejected = 0
        bar = tqdm(total=cfg.plan_per_maneuver, desc=f"plan examples {action.value}", unit="ex",
                   disable=not progress)
        for i in rng.permutation(np.flatnonzero(rest)):
            if len(plan) >= cfg.plan_per_maneuver:
                break
            fold = folds[int(windows.recording_id[i])]
            ex = _plan_example(_observation(windows, int(i), folds), action, windows, int(i), fold, cfg,
                               plan_fn, planner)
            if ex is None:
                rejected += 1
                continue
            plan.append(ex)
            bar.update(1)
        bar.close()
        if len(plan) < cfg.plan_per_maneuver or (len(safety) < cfg.safety_per_maneuver and not judge):
            log.warning("%s: only %d/%d plan and %d/%d safety examples available", action.value, len(plan),
                        cfg.plan_per_maneuver, len(safety), cfg.safety_per_maneuver)
        report.counts[action.value] = {"plan": len(plan), "safety": len(safety)}
        report.rejected_by_validation[action.value] = rejected
        examples += plan + safety
    if judge:
        from sim.episode import EpisodeConfig
        from training.finetune.judge_data import build_windows, judge_examples

        by_id = {r.recording_id: r for r in recordings}
        rows = build_windows(by_id, cfg.judge_episodes, cfg.data_seed, progress=progress)
        if cfg.judge_rear_view_m > 0:  # other episodes (seed + 1), each starting with the rear in view
            rows += build_windows(by_id, cfg.judge_episodes, cfg.data_seed + 1,
                                  EpisodeConfig(min_road_behind_m=cfg.judge_rear_view_m), progress=progress)
        verdicts = judge_examples(rows, cfg.judge_per_class, cfg.data_seed, cfg.prompt_style,
                                  cfg.judge_balance_hazards, cfg.judge_phantom_share)
        report.counts["judge"] = {"windows": len(rows), "unsafe": sum(bool(r["unsafe"]) for r in rows),
                                  "examples": len(verdicts)}
        examples += verdicts
    order = rng.permutation(len(examples))
    return [examples[int(k)] for k in order], report


def decision_windows(windows: Windows, stride_frames: int) -> np.ndarray:
    """Mask of the windows where a maneuver begins: the vehicle's previous window (``stride_frames``
    earlier) is missing or had another maneuver.  A lane-change label holds for every window
    whose horizon contains the lane crossing; its first window is the moment of the decision,
    before the lateral motion gives the answer away."""
    same = np.zeros(len(windows), dtype=bool)
    same[1:] = ((windows.recording_id[1:] == windows.recording_id[:-1])
                & (windows.vehicle_id[1:] == windows.vehicle_id[:-1])
                & (windows.frame[1:] - windows.frame[:-1] == stride_frames)
                & (windows.maneuver[1:] == windows.maneuver[:-1]))
    return ~same


def _observation(windows: Windows, i: int, folds: dict[int, _Fold]) -> Observation:
    return observation_at(folds[int(windows.recording_id[i])].recording, int(windows.vehicle_id[i]),
                          int(windows.frame[i]))


def _plan_example(obs: Observation, action: Action, windows: Windows, i: int, fold: _Fold, cfg: DataConfig,
                  plan_fn: Any, planner: PlannerConfig) -> Example | None:
    dx = [float(v) for v in windows.future_dx_m[i]]
    dy = [float(v) for v in windows.future_dy_m[i]]
    xs = [obs.ego.x_m + _num(v) for v in dx]
    ys = [obs.ego.y_m + _num(v) for v in dy]
    if validate_waypoints(obs, action, xs, ys, planner):
        return None  # the service would reject the human's own future for this command
    neighbours = []
    if fold.kb is not None:
        neighbours = fold.kb.search(fold.kb.features(obs), k=cfg.neighbours, maneuver=action)
    ref = fallback_plan(obs, action, neighbours, planner)  # what /plan puts in a guided or fast prompt
    reference = list(zip(ref.xs_m, ref.ys_m))
    messages = plan_fn(obs, action, neighbours, planner.plan_step_s, cfg.relative, reference=reference)
    if plan_spec(cfg.prompt_style).answer_format.name == PLAN_DM.name:  # the fast style's format
        answer, fmt = dm_answer(obs, action, dx, dy), PLAN_DM.name
        if answer is None:
            return None
    else:
        answer, fmt = plan_answer(obs, action, dx, dy, cfg.relative), ""
    return Example(task=LLMTask.PLAN, messages=messages, answer=answer, maneuver=action,
                   source=windows.source(i), neighbour_sources=tuple(nb.source for nb in neighbours),
                   future_dx_m=tuple(dx), future_dy_m=tuple(dy), answer_format=fmt)


def save_examples(examples: Sequence[Example], path: Path | str) -> Path:
    """Write examples as JSON lines."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for ex in examples:
            f.write(json.dumps(ex.to_dict()) + "\n")
    return path


def load_examples(path: Path | str) -> list[Example]:
    """Read examples written by ``save_examples``; ValueError naming the bad line."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(Example.from_dict(json.loads(line)))
        except (json.JSONDecodeError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}:{n}: not a training example ({exc})") from exc
    return out
