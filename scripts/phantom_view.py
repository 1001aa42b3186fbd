"""The gap rule's phantom vetoes by how far back the view reaches: how often each was right.

The rule vetoes some lane changes for a phantom follower alone (``training.finetune.judge_data.phantom_vetoed``:
the sensors see less far back than the radar, ``Observation.visible_behind_m``, and the rule allows the change
with the unseen rear counted as empty).  The phantom's predicted braking saturates (it stands at the edge of the
view, right behind the ego), so what tells a right veto from a wrong one is mostly the view: this counts, per
labels file, those vetoes and the unsafe ones among them by ``visible_behind_m`` [m], and what a phantom
restricted to a view shorter than ``--within-m`` would catch and cost.

    .venv/bin/highwayllm finetune labels --ids 1,2,3,4 --episodes 60 --seed 0 --out out/safety/labels_train.jsonl
    .venv/bin/python scripts/phantom_view.py out/safety/labels_train.jsonl out/bench/safety_labels.jsonl \\
        --out docs/results/phantom_view.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from labels_report import check_labels, emit

from training.finetune.judge_data import observation_of, phantom_vetoed, read_jsonl

BINS_M = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 80.0, 120.0, 200.0)


def table(path: Path, within_m: float) -> list[str]:
    """Markdown lines for one labels file."""
    rows = read_jsonl(path)
    vetoed = [(float(observation_of(r).visible_behind_m or 0.0), bool(r["unsafe"])) for r in rows if phantom_vetoed(r)]
    unsafe_all = sum(bool(r["unsafe"]) for r in rows)
    out = [f"## {path}", "",
           f"{len(rows)} windows, {unsafe_all} unsafe; vetoed for the phantom alone: {len(vetoed)}, "
           f"{sum(u for _, u in vetoed)} of them unsafe.", "",
           "| view behind [m] | phantom vetoes | unsafe | share unsafe |", "|---|---|---|---|"]
    for lo, hi in zip(BINS_M, BINS_M[1:]):
        in_bin = [u for v, u in vetoed if lo <= v < hi]
        if in_bin:
            out.append(f"| {lo:g}-{hi:g} | {len(in_bin)} | {sum(in_bin)} | {sum(in_bin) / len(in_bin):.2f} |")
    near = [u for v, u in vetoed if v < within_m]
    far = [u for v, u in vetoed if v >= within_m]
    out += ["", f"A phantom only with a view shorter than {within_m:g} m: {sum(near)} unsafe lane changes vetoed "
                f"and {len(near) - sum(near)} safe ones; beyond it the phantom vetoes {sum(far)} unsafe and "
                f"{len(far) - sum(far)} safe.", ""]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("labels", type=Path, nargs="+", help="labels files (highwayllm finetune labels)")
    ap.add_argument("--within-m", type=float, default=10.0, help="the view a restricted phantom needs [m] (10)")
    ap.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    args = ap.parse_args(argv)
    check_labels(ap, args.labels)
    lines = ["# The gap rule's phantom vetoes by the view behind", "",
             f"`scripts/phantom_view.py {' '.join(map(str, args.labels))} --within-m {args.within_m:g}`", ""]
    for p in args.labels:
        lines += table(p, args.within_m)
    return emit(lines, args.out)


if __name__ == "__main__":
    sys.exit(main())
