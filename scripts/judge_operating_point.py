"""The judge's operating points: veto when its probability of "safe" is under a threshold.

The judge answers one verdict digit (``{"v": 0-4}``, 0 = safe) greedily.  This records, for every window of
a labels file, the softmax of the verdict slot's allowed digits at that choice (``LLMReply.first_choice``,
what the safety check reads) and scores vetoing when P(safe) < tau for a range of tau.  A threshold
chosen on the training recordings' windows trades recall for safe agreement without retraining; the service
applies one with ``HIGHWAYLLM_SAFETY_JUDGE_MIN_P_SAFE`` (``PlannerConfig.judge_min_p_safe``; its default, 0.58,
was chosen here as the smallest tau reaching 0.95 recall on the training windows).

    .venv/bin/python scripts/judge_operating_point.py out/safety/labels_train.jsonl out/bench/safety_labels.jsonl \\
        --out docs/results/judge_operating_point.md          # ~5 + 8 min on 2 cores
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, cast

import numpy as np
from labels_report import check_labels, emit
from tqdm.auto import tqdm

from client.models import Action
from service.llm import create_backend, resolve_prompt
from service.llm.base import LLMTask
from service.llm.config import MERGE_WEIGHTS, LLMConfig, MergeWeights
from service.llm.schema import Verdict
from training.finetune.judge_data import observation_of, read_jsonl

TAUS = (0.45, 0.5, 0.52, 0.55, 0.58, 0.6, 0.65)


def p_safe(rows: list[dict[str, Any]], judge_lora: Path | None, weights: str = LLMConfig.judge_merge) -> list[float]:
    """P(verdict safe) at the judge's verdict choice, per window (``LLMReply.first_choice``), with the adapter
    merged at ``weights`` (``LLMConfig.judge_merge``)."""
    llm_cfg = LLMConfig(backend="local", n_threads=2, timeout_s=30.0, judge_lora_path=judge_lora,
                        judge_merge=cast("MergeWeights", weights))  # argparse checked it
    spec = resolve_prompt(llm_cfg).safety
    backend = create_backend(llm_cfg)
    assert backend is not None  # noqa: S101 (a local configuration)
    safe = str(int(Verdict.SAFE))
    try:
        return [dict(backend.generate(LLMTask.SAFETY, spec.messages(observation_of(r), Action(r["action"])),
                                      answer=spec.answer_format).first_choice)[safe]
                for r in tqdm(rows, desc="judge", unit="win")]
    finally:
        backend.close()


def table(rows: list[dict[str, Any]], p: list[float]) -> list[str]:
    u = np.array([bool(r["unsafe"]) for r in rows])
    in_view = u & ~np.array([bool(r.get("unseen_hazard", False)) for r in rows])
    ps = np.array(p)
    lines = ["| veto when P(safe) < | precision | recall | recall, hazard in view | F1 | safe agreement "
             "| TP FN / FP TN |", "|---|---|---|---|---|---|---|"]
    for tau in TAUS:
        veto = ps < tau
        tp, fn = int((veto & u).sum()), int((~veto & u).sum())
        fp, tn = int((veto & ~u).sum()), int((~veto & ~u).sum())
        prec, rec = tp / max(1, tp + fp), tp / max(1, tp + fn)
        f1 = 2 * prec * rec / max(1e-9, prec + rec)
        rec_in_view = int((veto & in_view).sum()) / max(1, int(in_view.sum()))
        lines.append(f"| {tau:g} | {prec:.2f} | {rec:.3f} | {rec_in_view:.3f} | {f1:.3f} | "
                     f"{tn / max(1, tn + fp):.3f} | {tp} {fn} / {fp} {tn} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("labels", type=Path, nargs="+", help="labels files (highwayllm finetune labels)")
    ap.add_argument("--judge-lora", type=Path, default=None, help="a judge adapter (default: the shipped one)")
    ap.add_argument("--weights", choices=MERGE_WEIGHTS, default=LLMConfig.judge_merge,
                    help=f"weight type of the merged judge (LLMConfig.judge_merge; default: {LLMConfig.judge_merge})")
    ap.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    args = ap.parse_args(argv)
    check_labels(ap, args.labels)
    lines = ["# The judge's operating points", "",
             f"`scripts/judge_operating_point.py {' '.join(map(str, args.labels))}`"
             + (f" `--judge-lora {args.judge_lora}`" if args.judge_lora else " (the shipped judge)")
             + f", weights {args.weights}", ""]
    for path in args.labels:
        rows = read_jsonl(path)
        lines += [f"## {path} ({len(rows)} windows, {sum(bool(r['unsafe']) for r in rows)} unsafe)", "",
                  *table(rows, p_safe(rows, args.judge_lora, args.weights)), ""]
    return emit(lines, args.out)


if __name__ == "__main__":
    sys.exit(main())
