"""Safety-layer benchmark: who tells an unsafe lane change from a safe one, measured on rollout labels.

Ground truth: the lane changes of seeded closed-loop episodes on the HELD-OUT
recordings, labelled safe / unsafe by counterfactual rollout (``sim.labels``; built by
``highwayllm finetune labels``; this bench builds them when ``--labels`` is not given).
Every classifier answers "may this lane change run?" for the same windows:

* ``always agree`` (RL+IDM: every proposal runs), ``always keep lane`` (every one vetoed);
* ``gap rule, thresholds only``: the deterministic gap acceptance of ``service.safety`` at the
  instant of the decision (gaps, headways, TTCs; the rule before its prediction);
  ``gap rule + prediction``: the minimum gaps and the 5 s prediction of ``service.prediction``
  (the new follower's braking, the TTCs) instead of the headway / TTC thresholds, the default;
  ``gap rule, thresholds + prediction``: both, to show what the thresholds add to the prediction;
  ``no phantom follower``: the prediction counting an unseen rear (the ego near the recorded
  section's start, ``Observation.visible_behind_m``) as empty instead of holding a follower there;
* ``base model``: SmolLM2-135M without adapter, the paper's safety prompt (it picks an
  action without seeing the proposal; agreeing = picking the proposal);
* ``planner adapter``: the shipped planner adapter answering the safety task as it did
  before the judge (``fast`` style: the same blind choice, compact prompt);
* ``judge-v1``, ``judge-v2``: the previous judge adapters (``fast-judge`` prompt: the proposal and
  the target lane's gaps, relative speeds and TTCs; ``fast-judge-pred``: the same and what the gap
  rule's prediction finds for the proposal), kept beside the shipped one for this comparison, with
  their greedy verdict and merged at Q8_0, as they were served;
* ``judge``: the shipped judge adapter with the prompt its card names (``fast-judge-rule``: v2's
  and the gap rule's verdict, ok or the check that fails) answering safe or the hazard, at the
  service's operating point (its "safe" counts from ``PlannerConfig.judge_min_p_safe`` up) and,
  beside it, its greedy verdict; ``judge + gap rule``: both must allow it (the service's default),
  with the prediction and, for comparison, with the thresholds only; merged at the service's
  weights (``LLMConfig.judge_merge``, IQ4_NL, llama.cpp's extra buffers as the service sets them);
* ``judge-q8_0``: the same judge merged at Q8_0 (its weights before), the baseline of its latency.

A last table scores the prediction's timing assumptions (when the ego's box enters the target lane,
when its centre crosses the marking) on every window: its values are derived, not fitted, and this
shows how much they matter; and the others at constant speed instead of their measured acceleration,
and an unseen rear counted as empty instead of holding a phantom follower.

For the *unsafe* class (the veto is the positive answer): precision, recall and F1;
``safe agreement`` = the share of safe lane changes allowed to run; the confusion
matrix; and, for the LLMs, the latency of ``safety_check`` (the whole layer in-process)
p50 / p90.  LLMs answer a stratified sample (``--max-windows``; unsafe and safe windows
in equal numbers where the data has them, seeded); the rules answer every window, and
on the sample too, so the rows compare on the same windows.

    .venv/bin/python bench/safety.py --quick     # ~5 min: 120 windows per LLM
    .venv/bin/python bench/safety.py             # 400 windows per LLM
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from _common import cpu_name, load_average  # noqa: E402
from tqdm import tqdm  # noqa: E402

from client.models import Action  # noqa: E402
from service.llm import LLMConfig, create_backend, resolve_prompt  # noqa: E402
from service.llm.base import LLMBackend  # noqa: E402
from service.llm.tuned import ADAPTER_DIR, PREVIOUS_JUDGE_NAMES  # noqa: E402
from service.planner import PlannerConfig  # noqa: E402
from service.safety import gap_acceptance, safety_check  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR  # noqa: E402
from training.finetune.judge_data import build_windows, observation_of, read_jsonl, statistics, write_jsonl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Scores:
    name: str
    windows: int
    tp: int  # unsafe, vetoed
    fn: int  # unsafe, allowed
    fp: int  # safe, vetoed
    tn: int  # safe, allowed
    latency_ms: list[float] = field(default_factory=list)
    failures: int = 0  # LLM answers that failed (fail closed = vetoed)
    tp_unseen: int = 0  # of tp / fn: windows whose hazard entered the recording after the decision
    fn_unseen: int = 0

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def recall_in_view(self) -> float:
        """Recall on the unsafe windows whose hazard's vehicle was in the recording at the decision."""
        tp, fn = self.tp - self.tp_unseen, self.fn - self.fn_unseen
        return tp / (tp + fn) if tp + fn else float("nan")

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    @property
    def safe_agreement(self) -> float:
        return self.tn / (self.tn + self.fp) if self.tn + self.fp else float("nan")

    def row(self) -> str:
        lat = (f"{np.percentile(self.latency_ms, 50):.0f} / {np.percentile(self.latency_ms, 90):.0f}"
               if self.latency_ms else "-")
        return (f"| {self.name} | {self.windows} | {self.precision:.2f} | {self.recall:.2f} | "
                f"{self.recall_in_view:.2f} | {self.f1:.2f} | "
                f"{self.safe_agreement:.2f} | {self.tp} {self.fn} / {self.fp} {self.tn} | {lat} | {self.failures} |")


@dataclass(frozen=True)
class Truth:
    """The labels of a window set: unsafe, and unsafe by a vehicle not yet in the recording."""

    unsafe: list[bool]
    unseen: list[bool]

    @classmethod
    def of(cls, rows: list[dict]) -> Truth:
        # Label files written before the field existed count every hazard as in view.
        return cls([bool(r["unsafe"]) for r in rows], [bool(r.get("unseen_hazard", False)) for r in rows])


def score(name: str, truth: Truth, allowed: list[bool], latency_ms: list[float] | None = None,
          failures: int = 0) -> Scores:
    unsafe = truth.unsafe
    tp = sum(u and not a for u, a in zip(unsafe, allowed))
    fn = sum(u and a for u, a in zip(unsafe, allowed))
    fp = sum((not u) and not a for u, a in zip(unsafe, allowed))
    tn = sum((not u) and a for u, a in zip(unsafe, allowed))
    tp_unseen = sum(u and not a for u, a in zip(truth.unseen, allowed))
    fn_unseen = sum(u and a for u, a in zip(truth.unseen, allowed))
    return Scores(name, len(unsafe), tp, fn, fp, tn, latency_ms or [], failures, tp_unseen, fn_unseen)


def sample(rows: list[dict], n: int, seed: int) -> list[dict]:
    """Up to ``n`` rows, half unsafe and half safe where there are enough (seeded)."""
    rng = np.random.default_rng(seed)
    unsafe = [r for r in rows if r["unsafe"]]
    safe = [r for r in rows if not r["unsafe"]]
    k_u = min(len(unsafe), n // 2)
    k_s = min(len(safe), n - k_u)
    pick = [unsafe[i] for i in rng.permutation(len(unsafe))[:k_u]] + [safe[i] for i in rng.permutation(len(safe))[:k_s]]
    return [pick[i] for i in rng.permutation(len(pick))]


def rule_allowed(rows: list[dict], cfg: PlannerConfig) -> list[bool]:
    return [gap_acceptance(observation_of(r), Action(r["action"]), cfg).ok for r in rows]


def llm_allowed(backend: LLMBackend, rows: list[dict], cfg: PlannerConfig, desc: str
                ) -> tuple[list[bool], list[float], int]:
    """Whether the LLM (without the gap rule's veto) lets each lane change run; latencies [ms]."""
    no_rule = replace(cfg, safety_gap_rule=False)
    allowed, latency, failures = [], [], 0
    for r in tqdm(rows, desc=desc, unit="win", leave=False):
        t0 = time.perf_counter()
        out = safety_check(observation_of(r), Action(r["action"]), backend, no_rule)
        latency.append((time.perf_counter() - t0) * 1e3)
        allowed.append(out.executed_action is not Action.LK)
        failures += int(out.llm_action is None)
    return allowed, latency, failures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--labels", type=Path, default=None,
                    help="labelled windows (highwayllm finetune labels); default: build them from the held-out "
                         "recordings into out/bench/safety_labels.jsonl")
    ap.add_argument("--episodes", type=int, default=100, help="episodes when building labels (default: 100)")
    ap.add_argument("--max-windows", type=int, default=400, help="windows the LLMs answer (default: 400)")
    ap.add_argument("--quick", action="store_true", help="--max-windows 120")
    ap.add_argument("--llms", nargs="*", default=["base", "previous", "judge-v1", "judge-v2", "judge", "judge-q8_0"],
                    choices=("base", "previous", "judge-v1", "judge-v2", "judge", "judge-q8_0"),
                    help="LLM classifiers to run (default: all)")
    ap.add_argument("--judge-lora", type=Path, default=None, metavar="GGUF",
                    help="score this judge adapter in place of the shipped one (e.g. a new training run's)")
    ap.add_argument("--threads", type=int, default=2, help="llama.cpp threads (default: 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/safety.md")
    args = ap.parse_args()
    if args.judge_lora is not None and not args.judge_lora.is_file():
        ap.error(f"--judge-lora: no file {args.judge_lora}")
    n_llm = 120 if args.quick else args.max_windows

    t_start = time.perf_counter()
    if args.labels is None:
        path = ROOT / "out/bench/safety_labels.jsonl"
        recs = {r.recording_id: r for r in read_folder(SAMPLE_DIR, list(HELDOUT_IDS))}
        rows = build_windows(recs, args.episodes, 1234)
        write_jsonl(rows, path)
        source = f"built now: {args.episodes} DQN + driver episodes of held-out recordings {list(HELDOUT_IDS)}"
    else:
        rows = read_jsonl(args.labels)
        source = str(args.labels)
    stats = statistics(rows)
    cfg = PlannerConfig()
    thresholds = replace(cfg, safety_prediction=False)
    picked = sample(rows, n_llm, args.seed)
    truth_all, truth = Truth.of(rows), Truth.of(picked)
    gap_all, gap = rule_allowed(rows, cfg), rule_allowed(picked, cfg)
    no_phantom = replace(cfg, prediction=replace(cfg.prediction, phantom_follower=False))
    gap_seen_only = rule_allowed(picked, no_phantom)  # an unseen rear counted as empty
    instant_all, instant = rule_allowed(rows, thresholds), rule_allowed(picked, thresholds)

    table_all = [score("always agree (RL+IDM)", truth_all, [True] * len(rows)),
                 score("always keep lane", truth_all, [False] * len(rows)),
                 score("gap rule, thresholds only", truth_all, instant_all),
                 score("gap rule + prediction", truth_all, gap_all),
                 # Both must allow it: what the thresholds add to the prediction.
                 score("gap rule, thresholds + prediction", truth_all, [a and g for a, g in zip(instant_all, gap_all)])]
    table = [score("always agree (RL+IDM)", truth, [True] * len(picked)),
             score("always keep lane", truth, [False] * len(picked)),
             score("gap rule, thresholds only", truth, instant),
             score("gap rule + prediction", truth, gap),
             score("gap rule + prediction, no phantom follower", truth, gap_seen_only)]
    timing = []
    for entry, cross in ((1.5, 2.0), (0.5, 2.0), (2.5, 2.0), (1.5, 1.0), (1.5, 3.0), (0.0, 0.0)):
        pc = replace(cfg.prediction, lane_entry_s=entry, lane_cross_s=cross)
        label = f"entry {entry:g} s, crossing {cross:g} s" + (" (default)" if pc == cfg.prediction else "")
        timing.append(score(label, truth_all, rule_allowed(rows, replace(cfg, prediction=pc))))
    # The others' measured acceleration against the constant speed the prediction assumed before.
    timing.append(score("default timing, the others at constant speed", truth_all,
                        rule_allowed(rows, replace(cfg, prediction=replace(cfg.prediction, constant_accel=False)))))
    # An unseen rear (the ego near the section's start) counted as empty, as before the phantom follower.
    timing.append(score("default timing, no phantom follower", truth_all, rule_allowed(rows, no_phantom)))
    fast_phantom = replace(cfg, prediction=replace(cfg.prediction, phantom_speed_mps=36.1))
    timing.append(score("default timing, the phantom at 36.1 m/s (130 km/h)", truth_all,
                        rule_allowed(rows, fast_phantom)))
    judge_name = "shipped judge adapter" if args.judge_lora is None else str(args.judge_lora)
    llm_configs = {
        "base": ("base model, paper prompt (blind choice)",
                 LLMConfig(backend="local", n_threads=args.threads, use_adapter=False, timeout_s=30.0)),
        # The planner adapter answering both tasks, with its own (fast) style: the safety layer before the judge.
        "previous": ("planner adapter, fast (blind choice)",
                     LLMConfig(n_threads=args.threads, timeout_s=30.0, use_judge_adapter=False)),
        **{key: (f"judge {key.removeprefix('judge-')} (a previous judge adapter, {{style}}), greedy verdict",
                 LLMConfig(backend="local", n_threads=args.threads, timeout_s=30.0,
                           judge_lora_path=ADAPTER_DIR / name, judge_merge="q8_0"))  # as they were scored
            for key, name in PREVIOUS_JUDGE_NAMES.items()},
        "judge": (f"judge ({judge_name}, {{style}}), merged {LLMConfig().judge_merge.upper()}",
                  LLMConfig(backend="local", n_threads=args.threads, timeout_s=30.0, judge_lora_path=args.judge_lora)),
        # The same judge merged at Q8_0 (the planner's weights, the judge's before IQ4_NL): the baseline of its
        # latency and of what the 4-bit weights cost in scores.
        "judge-q8_0": (f"judge ({judge_name}, {{style}}), merged Q8_0",
                       LLMConfig(backend="local", n_threads=args.threads, timeout_s=30.0,
                                 judge_lora_path=args.judge_lora, judge_merge="q8_0")),
    }
    for key in args.llms:
        label, llm_cfg = llm_configs[key]
        label = label.replace("{style}", resolve_prompt(llm_cfg).style)  # the judge card's prompt style
        llm_plan_cfg = replace(cfg, prompt=resolve_prompt(llm_cfg))
        if key in PREVIOUS_JUDGE_NAMES:  # the operating point was chosen for the shipped judge: theirs is greedy
            llm_plan_cfg = replace(llm_plan_cfg, judge_min_p_safe=0.0)
        backend = create_backend(llm_cfg)
        assert backend is not None  # noqa: S101 (every configuration above names a model)
        try:
            allowed, lat, fails = llm_allowed(backend, picked, llm_plan_cfg, key)
            if key == "judge":  # its greedy verdict beside the operating point (PlannerConfig.judge_min_p_safe)
                greedy = llm_allowed(backend, picked, replace(llm_plan_cfg, judge_min_p_safe=0.0), f"{key} greedy")
        finally:
            backend.close()
        if key == "judge":
            table.append(score(f"{label}, greedy verdict", truth, *greedy))
        if key in ("judge", "judge-q8_0"):
            label += f", P(safe) >= {cfg.judge_min_p_safe:g} (the default operating point)"
        table.append(score(label, truth, allowed, lat, fails))
        if key == "judge":
            table.append(score("judge + gap rule + prediction", truth, [a and g for a, g in zip(allowed, gap)],
                               lat, fails))
            table.append(score("judge + gap rule + prediction, no phantom follower", truth,
                               [a and g for a, g in zip(allowed, gap_seen_only)], lat, fails))
            table.append(score("judge + gap rule, thresholds only", truth,
                               [a and g for a, g in zip(allowed, instant)], lat, fails))

    head = ("| classifier | windows | unsafe precision | unsafe recall | recall, hazard in view | unsafe F1 | "
            "safe agreement | confusion TP FN / FP TN | latency p50 / p90 [ms] | LLM failures |\n"
            "|---|---|---|---|---|---|---|---|---|---|")
    unseen = sum(truth_all.unseen)
    by = "; ".join(f"{k}: {v['windows']} ({v['unsafe']} unsafe)" for k, v in stats["by_origin"].items())
    text = "\n".join([
        f"# Safety layer vs rollout ground truth ({dt.date.today().isoformat()})", "",
        f"Labels: {source}. {stats['windows']} lane-change windows, {stats['unsafe']} unsafe "
        f"({stats['unsafe'] / max(stats['windows'], 1):.1%}); by origin {by}; causes {stats['by_cause']}.",
        "Positive class = unsafe (a veto is the positive answer); safe agreement = share of safe lane changes "
        "allowed; confusion: TP = unsafe vetoed, FN = unsafe allowed, FP = safe vetoed, TN = safe allowed.",
        f"Recall, hazard in view: recall on the unsafe windows whose hazard's vehicle was in the recording at the "
        f"decision ({sum(truth_all.unsafe) - unseen} of {sum(truth_all.unsafe)}; in the other {unseen} it entered "
        f"the recorded section behind the ego afterwards, where no observation of the recording can show it: "
        f"sim.labels, unseen_hazard).", "",
        f"## Stratified sample the LLMs answered ({len(picked)} windows, {sum(truth.unsafe)} unsafe, "
        f"seed {args.seed})", "",
        head, *(s.row() for s in table), "",
        f"## Rules on every window ({len(rows)})", "", head, *(s.row() for s in table_all), "",
        f"## The prediction's assumptions, gap rule + prediction on every window ({len(rows)})", "",
        head.replace("| classifier |", "| timing |"), *(s.row() for s in timing), "",
        f"Conditions: {cpu_name()}, {os.cpu_count()} cores, llama.cpp threads {args.threads}, load "
        f"{load_average()} at the end; latency = service.safety.safety_check in-process (prompt + LLM + "
        f"parse), without the gap rule's veto; {time.perf_counter() - t_start:.0f} s in all.",
        "Command: `.venv/bin/python bench/safety.py " + " ".join(sys.argv[1:]) + "`"
        + (" (the labels file is what `highwayllm finetune labels --episodes 100 --seed 1234` "
           "writes, and what this bench builds itself without --labels)" if args.labels else ""), ""])
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    (args.out.with_suffix(".json")).write_text(json.dumps(
        {"stats": stats, "sample": [s.__dict__ | {"latency_ms": None, "f1": s.f1, "recall": s.recall,
                                                  "recall_in_view": s.recall_in_view,
                                                  "precision": s.precision, "safe_agreement": s.safe_agreement,
                                                  "latency_p50_ms": float(np.percentile(s.latency_ms, 50))
                                                  if s.latency_ms else None} for s in table]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
