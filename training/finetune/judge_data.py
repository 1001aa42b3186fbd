"""The safety judge's data: lane changes labelled by counterfactual rollout, and training examples.

Windows (``sim.labels``) come from two kinds of closed-loop episodes of the same
seeded (recording, ego) pairs:

* ``dqn``: the shipped DQN drives (as in RL+IDM); each lane change it proposes is
  labelled, and so is every other feasible lane change at the same decision
  (``alternative``: what a proposer could have asked);
* ``driver``: the ego follows the recorded human's own lane changes
  (``sim.labels.recorded_driver``), on the episodes of vehicles that changed lanes in
  the recording; the human's changes are labelled (``driver``) beside the alternatives.

The judge's examples (``judge_examples``) are a judge style's (``JUDGE_STYLES``) safety prompt
of a window and the verdict the rollout gives (``verdict_of``): safe, or the hazard that made
the lane change unsafe, named by the vehicle of the prompt it comes from.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from client.models import Action, Observation
from service.llm.base import LLMTask
from service.llm.prompt_styles import JUDGE_STYLES, safety_spec
from service.llm.schema import JUDGE, Verdict
from service.llm.template import render
from service.scene import TARGET_LANE_SLOTS
from sim.data.highd import Recording
from sim.episode import Episode, EpisodeConfig
from sim.labels import LabelRule, Proposer, label_episode, recorded_driver
from sim.parallel import Parallelism, run_resumable
from sim.sampling import candidate_egos, sample_episodes

log = logging.getLogger(__name__)

ORIGINS = ("dqn", "driver", "alternative")


def dqn_proposer() -> Proposer:
    """The shipped DQN as a proposer (its greedy action on the episode's observation)."""
    from service.policy import load_policy

    policy = load_policy()
    return lambda ep, obs: policy.decide(obs).action


def _changers(recording: Recording) -> set[int]:
    """Ids of the recording's vehicles that changed lanes (their own track)."""
    t = recording.tracks
    lanes = t.groupby("id")["lane"].nunique()
    return set(int(i) for i in lanes.index[lanes > 1])


#: One labelling episode: (origin "dqn" | "driver", recording id, ego id).
LabelTask = tuple[str, int, int]


@dataclass(frozen=True)
class LabelWorker:
    """Picklable factory of a worker that labels episodes (``sim.parallel``); ``proposer``
    None = the shipped DQN, loaded once per worker (a lambda proposer runs in-process only)."""

    recordings: tuple[Recording, ...]
    config: EpisodeConfig
    rule: LabelRule
    proposer: Proposer | None = None

    def __call__(self, index: int) -> Callable[[LabelTask], list[dict[str, Any]]]:
        by_id = {r.recording_id: r for r in self.recordings}
        proposers = {"dqn": self.proposer or dqn_proposer(), "driver": recorded_driver()}

        def run(task: LabelTask) -> list[dict[str, Any]]:
            origin, rid, ego = task
            ep = Episode(by_id[rid], ego, self.config)
            return [w.to_json() for w in label_episode(ep, proposers[origin], origin, self.rule)]

        return run


def label_tasks(recordings: Sequence[Recording], n_episodes: int, seed: int,
                config: EpisodeConfig = EpisodeConfig()) -> list[LabelTask]:
    """The episodes ``build_windows`` labels: ``n_episodes`` seeded DQN episodes, then up to
    ``n_episodes`` of drivers who changed lanes (seeded, without replacement)."""
    tasks: list[LabelTask] = [("dqn", r, e) for r, e in sample_episodes(recordings, n_episodes, seed, config)]
    pool: list[tuple[int, int]] = []
    for rec in recordings:
        changed = _changers(rec)
        pool += [(int(rec.recording_id), int(e)) for e in candidate_egos(rec, config) if int(e) in changed]
    rng = np.random.default_rng(seed)
    return tasks + [("driver", *pool[int(i)]) for i in rng.permutation(len(pool))[:n_episodes]]


def build_windows(recordings: Mapping[int, Recording], n_episodes: int, seed: int,
                  config: EpisodeConfig = EpisodeConfig(), rule: LabelRule = LabelRule(),
                  proposer: Proposer | None = None, progress: bool = True,
                  parallel: Parallelism = Parallelism()) -> list[dict[str, Any]]:
    """Labelled windows (``sim.labels.Window.to_json`` rows) of ``n_episodes`` seeded DQN episodes
    and of up to ``n_episodes`` seeded episodes of lane-changing drivers, in that order."""
    recs = list(recordings.values())
    tasks = label_tasks(recs, n_episodes, seed, config)
    worker = LabelWorker(tuple(recs), config, rule, proposer)
    per_episode = run_resumable(worker, tasks, parallel, desc="label episodes", progress=progress)
    return [row for rows in per_episode for row in rows]


def statistics(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts of windows and of unsafe ones per origin, per recording, per action, per cause; how many
    unsafe ones were so by a vehicle that entered the recording after the decision (``unseen_hazard``)."""
    def split(key: str) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        for r in rows:
            d = out.setdefault(str(r[key]), {"windows": 0, "unsafe": 0})
            d["windows"] += 1
            d["unsafe"] += int(bool(r["unsafe"]))
        return dict(sorted(out.items()))

    causes = Counter(c for r in rows for c in r["causes"])
    return {"windows": len(rows), "unsafe": sum(bool(r["unsafe"]) for r in rows),
            "unseen_hazard": sum(bool(r.get("unseen_hazard", False)) for r in rows),
            "by_origin": split("origin"), "by_recording": split("recording_id"), "by_action": split("action"),
            "by_cause": dict(sorted(causes.items()))}


def write_jsonl(rows: Iterable[Mapping[str, Any]], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    return path


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Rows written by ``write_jsonl``; ValueError naming the bad line."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{n}: not a JSON line ({exc})") from exc
    return out


def observation_of(row: Mapping[str, Any]) -> Observation:
    return Observation.model_validate(row["observation"])


def verdict_of(row: Mapping[str, Any], obs: Observation) -> Verdict:
    """The verdict the rollout gives: safe, or the hazard, named by what the prompt shows.

    Order: a vehicle alongside; the new follower (it would brake harder than b_safe, it
    closes under the TTC threshold, or it ran into the ego); the new leader (a TTC conflict
    or the ego ran into it, with a leader in sight); otherwise ``OTHER`` (a hazard the
    prompt cannot show yet, e.g. a vehicle that arrives during the change).
    """
    if not row["unsafe"]:
        return Verdict.SAFE
    lead, along, follow = TARGET_LANE_SLOTS[Action(row["action"])]
    causes, lc = row["causes"], row["lane_change"]
    if obs.neighbour(along) is not None:
        return Verdict.ALONGSIDE
    follower_ttc = obs.neighbour(follow) is not None and "ttc" in causes and lc.get("follower_id") is not None
    if "follower_brake" in causes or lc.get("collision") == "rear_ended" or follower_ttc:
        return Verdict.REAR if obs.neighbour(follow) is not None else Verdict.OTHER
    if obs.neighbour(lead) is not None and ("ttc" in causes or lc.get("collision") == "ego_rear_end"):
        return Verdict.AHEAD
    return Verdict.OTHER


def judge_answer(row: Mapping[str, Any], obs: Observation) -> str:
    """The target verdict as the ``judge`` template writes it."""
    assert JUDGE.template is not None
    return render(JUDGE.template, [int(verdict_of(row, obs))])


def _balanced(groups: Sequence[Sequence[int]], n: int, rng: np.random.Generator) -> list[int]:
    """Up to ``n`` indices drawn from the groups in turn (each shuffled), so that a small group is
    drawn whole before a large one fills the rest."""
    queues = [list(rng.permutation(np.asarray(g, dtype=int))) for g in groups if len(g)]
    out: list[int] = []
    while len(out) < n and queues:
        for q in list(queues):
            if len(out) == n:
                break
            out.append(int(q.pop()))
            if not q:
                queues.remove(q)
    return out


def phantom_vetoed(row: Mapping[str, Any]) -> bool:
    """Whether the default gap rule (``PlannerConfig()``) vetoes the window's lane change for a phantom
    follower alone: it vetoes it, and allows it with an unseen rear counted as empty."""
    from service.planner.config import PlannerConfig
    from service.safety import gap_acceptance

    cfg = PlannerConfig()
    obs, action = observation_of(row), Action(row["action"])
    if obs.visible_behind_m is None or gap_acceptance(obs, action, cfg).ok:
        return False
    seen_only = replace(cfg, prediction=replace(cfg.prediction, phantom_follower=False))
    return gap_acceptance(obs, action, seen_only).ok


def judge_examples(rows: Sequence[Mapping[str, Any]], n_per_class: int, seed: int,
                   style: str = "fast-judge", balance_hazards: bool = False,
                   phantom_share: float = 0.0) -> list[Any]:
    """Balanced judge examples (``n_per_class`` unsafe and safe windows, seeded) for
    ``training.finetune.train``; every origin is drawn in proportion to its share, and the unsafe
    windows' hazards too unless ``balance_hazards`` (then evenly over the verdicts, ``_balanced``).
    ``phantom_share`` > 0: that share of each class from the windows ``phantom_vetoed`` (as many as
    there are, up to it), the rest from the others as above."""
    from training.finetune.data import Example

    spec = safety_spec(style)
    if not spec.judge:
        raise ValueError(f"prompt style {style!r} has no judge (use one of {', '.join(JUDGE_STYLES)})")
    rng = np.random.default_rng(seed)
    out = []
    for unsafe in (True, False):
        idx = [i for i, r in enumerate(rows) if bool(r["unsafe"]) is unsafe]
        n_rest, phantom = n_per_class, []
        if phantom_share > 0:
            flagged = {i for i in idx if phantom_vetoed(rows[i])}
            phantom = [int(i) for i in rng.permutation(sorted(flagged))[:round(phantom_share * n_per_class)]]
            idx = [i for i in idx if i not in flagged]
            n_rest = n_per_class - len(phantom)
        if unsafe and balance_hazards:
            by_verdict: dict[Verdict, list[int]] = {}
            for i in idx:
                by_verdict.setdefault(verdict_of(rows[i], observation_of(rows[i])), []).append(i)
            drawn = _balanced([by_verdict[v] for v in sorted(by_verdict)], n_rest, rng)
        else:
            drawn = [int(i) for i in rng.permutation(idx)[:n_rest]]
        for i in phantom + drawn:
            row = rows[int(i)]
            obs = observation_of(row)
            action = Action(row["action"])
            out.append(Example(task=LLMTask.SAFETY, messages=spec.messages(obs, action),
                               answer=judge_answer(row, obs), maneuver=action if not unsafe else Action.LK,
                               source=f"{row['recording_id']}/{row['ego_id']}/{row['time_s']}",
                               answer_format=JUDGE.name))
    return out
