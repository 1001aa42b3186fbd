"""How far a veto threshold on the judge's verdict can move its recall (issue: unsafe recall >= 0.95).

The judge answers one token, the verdict ``v`` (0 = safe).  Its margin ``m = logit(0) -
max logit(1..4)`` says how sure it is that the lane change is safe; the service vetoes
when ``m < 0`` (greedy decoding).  A veto threshold ``m < b`` trades safe lane changes
for unsafe ones caught.  This bench reads ``m`` for every window (the template decoder's
choice, wrapped here to keep the scores; the served path is unchanged) and sweeps ``b``:

* on CALIBRATION windows (training recordings 1-4, episodes of another seed than the
  judge's training data), where a threshold would be chosen;
* on the HELD-OUT windows of ``bench/safety.py`` (recordings 5-6), where it is judged;

for the judge alone and for judge + gap rule (both must allow the lane change).

    .venv/bin/python bench/safety_margin.py     # ~3 min: builds both label sets, 300 + 120 windows
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from _common import cpu_name, load_average  # noqa: E402
from safety import sample  # noqa: E402
from tqdm import tqdm  # noqa: E402

from client.models import Action  # noqa: E402
from service.llm import LLMConfig, create_backend, jump_forward, resolve_prompt  # noqa: E402
from service.planner import PlannerConfig  # noqa: E402
from service.safety import gap_acceptance, safety_check  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR, TRAIN_IDS  # noqa: E402
from training.finetune.judge_data import build_windows, observation_of  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BIASES = (0.0, 0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 2.2, 2.5)


def margins(rows: list[dict], threads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(margin, unsafe, gap rule allows) per window."""
    seen: list[np.ndarray] = []
    choose = jump_forward.TemplateDecoder._choose

    def keep(self: jump_forward.TemplateDecoder, logits: np.ndarray, allowed: np.ndarray) -> int:
        seen.append(logits[allowed].astype(np.float64).copy())
        return choose(self, logits, allowed)

    jump_forward.TemplateDecoder._choose = keep  # type: ignore[method-assign]
    llm_cfg = LLMConfig(backend="local", n_threads=threads, timeout_s=30.0)
    backend = create_backend(llm_cfg)
    cfg = PlannerConfig()
    no_rule = PlannerConfig(safety_gap_rule=False, prompt=resolve_prompt(llm_cfg))
    m, unsafe, gap = [], [], []
    try:
        for r in tqdm(rows, unit="win", leave=False):
            seen.clear()
            obs, action = observation_of(r), Action(r["action"])
            safety_check(obs, action, backend, no_rule)
            scores = seen[0]  # the verdict is the answer's only choice: digits 0..4
            m.append(float(scores[0] - scores[1:].max()))
            unsafe.append(bool(r["unsafe"]))
            gap.append(gap_acceptance(obs, action, cfg).ok)
    finally:
        jump_forward.TemplateDecoder._choose = choose  # type: ignore[method-assign]
        if backend is not None:
            backend.close()
    return np.asarray(m), np.asarray(unsafe), np.asarray(gap)


def auc(unsafe: np.ndarray, m: np.ndarray) -> float:
    """Probability that an unsafe window has a lower margin than a safe one (ties count half)."""
    u, s = m[unsafe], m[~unsafe]
    return float(((u[:, None] < s[None, :]).sum() + 0.5 * (u[:, None] == s[None, :]).sum()) / (len(u) * len(s)))


def row(unsafe: np.ndarray, allowed: np.ndarray) -> str:
    tp = int((unsafe & ~allowed).sum())
    fn = int((unsafe & allowed).sum())
    fp = int((~unsafe & ~allowed).sum())
    tn = int((~unsafe & allowed).sum())
    p = tp / max(tp + fp, 1)
    r = tp / max(tp + fn, 1)
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return f"{p:.2f} | {r:.2f} | {f1:.2f} | {tn / max(tn + fp, 1):.2f}"


def table(title: str, m: np.ndarray, unsafe: np.ndarray, gap: np.ndarray) -> list[str]:
    out = [f"## {title}: {len(m)} windows, {int(unsafe.sum())} unsafe; judge AUC "
           f"{auc(unsafe, m):.3f}", "",
           "| veto when margin < b | judge: precision | recall | F1 | safe agreement "
           "| judge + gap rule: precision | recall | F1 | safe agreement |",
           "|---|---|---|---|---|---|---|---|---|"]
    for b in BIASES:
        judge = m > b
        out.append(f"| {b:g} | {row(unsafe, judge)} | {row(unsafe, judge & gap)} |")
    return [*out, ""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calibration", type=int, default=300, help="calibration windows (default: 300)")
    ap.add_argument("--heldout", type=int, default=120, help="held-out windows (default: 120, as bench/safety.py)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/safety_margin.md")
    args = ap.parse_args()
    t0 = time.perf_counter()
    calib = build_windows({r.recording_id: r for r in read_folder(SAMPLE_DIR, list(TRAIN_IDS))}, 100, 7)
    held = build_windows({r.recording_id: r for r in read_folder(SAMPLE_DIR, list(HELDOUT_IDS))}, 100, 1234)
    text = [f"# The judge's veto margin ({dt.date.today().isoformat()})", "",
            "Margin m = logit(safe) - max logit(hazard) of the judge's verdict token; the service vetoes at "
            "m < 0. Rows: veto when m < b. Unsafe is the positive class; safe agreement = share of safe lane "
            "changes allowed.", ""]
    for title, rows, n, seed in (("Calibration (training recordings 1-4, episode seed 7)", calib, args.calibration, 0),
                                 ("Held-out (recordings 5-6, episode seed 1234, bench/safety.py's sample)", held,
                                  args.heldout, 0)):
        text += table(title, *margins(sample(rows, n, seed), args.threads))
    text += [f"Conditions: {cpu_name()}, {os.cpu_count()} cores, llama.cpp threads {args.threads}, load "
             f"{load_average()} at the end; {time.perf_counter() - t0:.0f} s in all.",
             "Command: `.venv/bin/python bench/safety_margin.py " + " ".join(sys.argv[1:]) + "`", ""]
    print("\n".join(text))
    args.out.write_text("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
