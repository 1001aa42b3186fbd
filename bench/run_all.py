"""Run every benchmark of ``bench/`` and rewrite ``bench/RESULTS.md`` with their output.

Each benchmark prints its own figures and conditions; this runner records the exact
command, the date, the machine, the wall time and the printed output of each, plus a
dependency audit (pip-audit) of the environment.

    .venv/bin/python bench/run_all.py            # quick sizes (minutes)
    .venv/bin/python bench/run_all.py --full     # the sizes quoted in the issues (longer)
    .venv/bin/python bench/run_all.py --only sim,policy   # the other sections are kept from RESULTS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from _common import cpu_name  # bench/ is sys.path[0] when run as a script

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent

#: name -> (script, quick args, full args); in the order they appear in RESULTS.md.
BENCHMARKS: dict[str, tuple[str, list[str], list[str]]] = {
    "sim": ("sim.py", ["--quick"], []),
    "policy": ("policy.py", [], []),
    "retrieval": ("retrieval.py", ["--quick"], []),
    "service": ("service.py", ["--quick"], []),
    "load": ("load.py", ["--quick"], []),
    "llm": ("llm.py", ["--quick"], []),
    "llm_levers": ("llm_finetune.py", ["--levers", "--quick", "--no-safety"], ["--levers"]),
    "llm_quant": ("llm_quant.py", ["--repeats", "1"], []),
    "safety": ("safety.py", ["--quick"], []),
    "safety_margin": ("safety_margin.py", [], []),
    "safety_misses": ("safety_misses.py", [], []),
    "scale": ("scale.py", ["--quick"], []),
}


def previous_sections() -> dict[str, str]:
    """The sections of the current RESULTS.md by benchmark name (for ``--only``)."""
    path = BENCH_DIR / "RESULTS.md"
    if not path.exists():
        return {}
    text = path.read_text()
    names = "|".join(re.escape(n) for n in BENCHMARKS)
    out = {}
    # A section kept from an earlier run starts "(Kept from the previous run.) Command:": keep it again.
    head = r"\n\n(?:\(Kept from the previous run\.\) )?Command: "
    for m in re.finditer(rf"\n## ({names}){head}.*?(?=\n## (?:{names}){head}|\n## Dependency audit|"
                         rf"\n## Full-size runs|\Z)", text, re.S):
        out[m.group(1)] = m.group(0)
    return out


def machine() -> str:
    cpu = cpu_name()
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return (f"{cpu}, {os.cpu_count()} cores{mem}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def run(cmd: list[str], timeout_s: float) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "SDL_VIDEODRIVER": "dummy"}
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=env)
        out, rc = p.stdout + (("\n[stderr]\n" + p.stderr[-3000:]) if p.returncode else ""), p.returncode
    except subprocess.TimeoutExpired as exc:
        out, rc = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or ""), 124
        out += f"\n[timed out after {timeout_s:.0f} s]"
    return rc, out.strip(), time.perf_counter() - t0


def audit() -> str:
    exe = shutil.which("pip-audit") or str(Path(sys.executable).parent / "pip-audit")
    if not Path(exe).exists():
        return "pip-audit is not installed (`.venv/bin/pip install pip-audit`)."
    rc, out, _ = run([exe, "--progress-spinner", "off", "--skip-editable"], 600)
    if not out:
        return f"pip-audit exited {rc} with no output"
    skipped = [ln.split()[0] for ln in out.splitlines() if "could not be audited" in ln]
    if skipped:
        # pip-audit asks PyPI's JSON API for each package's advisories; where only the
        # package index is reachable every lookup fails, which is no verdict at all.
        vulns = [ln for ln in out.splitlines() if "GHSA-" in ln or "PYSEC-" in ln or "CVE-" in ln]
        return (f"pip-audit (exit {rc}) could not audit {len(skipped)} packages: it found no advisory data "
                "for them (PyPI's JSON API, which it queries, is not reachable from this machine; only the "
                "package index is). This is NOT a clean bill of health.\n"
                + ("Advisories it did report:\n" + "\n".join(vulns) if vulns else "It reported no advisories.")
                + f"\nUnaudited: {', '.join(sorted(skipped))}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the full sizes instead of --quick")
    ap.add_argument("--only", default="", help="comma-separated subset of " + ",".join(BENCHMARKS))
    ap.add_argument("--timeout-s", type=float, default=1800, help="per benchmark (default %(default)s)")
    ap.add_argument("--no-audit", action="store_true", help="skip pip-audit")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or list(BENCHMARKS)
    unknown = sorted(set(names) - set(BENCHMARKS))
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; have {list(BENCHMARKS)}")

    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts = [
        "# Benchmark results\n",
        f"Regenerated by `.venv/bin/python bench/run_all.py{' --full' if args.full else ''}"
        f"{' --only ' + args.only if args.only else ''}` on {now}"
        + (" (the sections marked as kept come from the run before)" if args.only else "") + ".\n",
        f"Machine: {machine()}.\n",
        "Every figure below is printed by the benchmark itself, with its conditions; ratios compare "
        "against a baseline measured in the same run.\n",
    ]
    failed = []
    kept = previous_sections() if args.only else {}
    for name in BENCHMARKS:
        if name not in names:
            if name in kept:
                parts.append(kept[name].replace("\n\nCommand: ", "\n\n(Kept from the previous run.) Command: ", 1)
                             if "(Kept from the previous run.)" not in kept[name] else kept[name])
            continue
        script, quick, full = BENCHMARKS[name]
        cmd = [sys.executable, str(BENCH_DIR / script), *(full if args.full else quick)]
        shown = " ".join([".venv/bin/python", f"bench/{script}", *cmd[2:]])
        print(f"[bench] {shown}", flush=True)
        if not (BENCH_DIR / script).exists():
            parts.append(f"\n## {name}\n\n`bench/{script}` does not exist yet.\n")
            failed.append(name)
            continue
        rc, out, wall = run(cmd, args.timeout_s)
        status = "ok" if rc == 0 else f"FAILED (exit {rc})"
        if rc:
            failed.append(name)
        parts.append(f"\n## {name}\n\nCommand: `{shown}` — {status}, {wall:.0f} s wall.\n\n```\n{out}\n```\n")
    if not args.no_audit:
        print("[bench] pip-audit", flush=True)
        parts.append(f"\n## Dependency audit (pip-audit)\n\n```\n{audit()}\n```\n")
    full_runs = BENCH_DIR / "FULL_RUNS.md"
    if full_runs.exists():
        parts.append("\n" + full_runs.read_text())
    (BENCH_DIR / "RESULTS.md").write_text("".join(parts))
    print(f"[bench] wrote {BENCH_DIR / 'RESULTS.md'}" + (f"; failed: {failed}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
