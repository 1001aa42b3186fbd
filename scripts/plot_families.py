"""Plot the robustness table: at-fault collisions per 100 km with 95 % intervals, per traffic
family and policy, in replayed and in reactive traffic (docs/results/family_*.json).

    .venv/bin/python scripts/plot_families.py                       # -> docs/figures/families.png
    .venv/bin/python scripts/plot_families.py --results out/mix-eval --out out/mix-eval/families.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=ROOT / "docs" / "results",
                    help="folder of family_NAME.json and family_NAME_reactive.json (default: docs/results)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "families.png",
                    help="PNG to write (default: docs/figures/families.png)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.data.families import FAMILIES

    names = [n for n in FAMILIES if (args.results / f"family_{n}.json").exists()]
    if not names:
        ap.error(f"--results: no family_NAME.json in {args.results}; scripts/families.sh writes them")
    fig, axes = plt.subplots(1, 2, figsize=(11, 1.1 * len(names) + 1.5), sharey=True)
    colours = {"DQN": "tab:red", "DQN + gap rule": "tab:orange", "IDM keep-lane": "tab:grey", "IDM + MOBIL": "tab:blue"}
    rows = 5  # vertical slots per family: up to four policies and a gap
    version = ""
    for ax, suffix, title in ((axes[0], "", "replayed traffic"), (axes[1], "_reactive", "reactive traffic")):
        for i, name in enumerate(names):
            run = json.loads((args.results / f"family_{name}{suffix}.json").read_text())
            version = run["model_version"]
            for j, (policy, p) in enumerate(run["policies"].items()):
                r = p["per_100km"]["at_fault_collisions"]
                y = -(i * rows + j)
                ax.errorbar(r["rate"], y, xerr=[[r["rate"] - r["ci95_low"]], [r["ci95_high"] - r["rate"]]],
                            fmt="o", color=colours.get(policy, "k"), capsize=3,
                            label=policy if i == 0 else None)
        ax.set_title(title)
        ax.set_xlabel("ego-at-fault collisions per 100 km (95 % Poisson interval)")
        ax.grid(axis="x", alpha=0.3)
        ax.set_xlim(left=0)
    axes[0].set_yticks([-(i * rows + 1.5) for i in range(len(names))], names)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"Policies on traffic families (DQN {version})", fontsize=11)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
