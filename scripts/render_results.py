"""Render the result tables of the READMEs from the committed result files in docs/results/.

Each table sits in README.md or the DQN checkpoint's card (``DOCUMENTS``) between
``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``;
the text between them is what ``TABLES[NAME]`` renders from its JSON files, never typed by
hand.  ``--check`` (run by the tests) fails when the README and the files disagree.

    .venv/bin/python scripts/render_results.py          # rewrite the tables in README.md
    .venv/bin/python scripts/render_results.py --check  # exit 1 when a table is stale
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
#: The files whose result blocks are rendered.
DOCUMENTS = (README, ROOT / "service" / "policy" / "checkpoints" / "README.md")


def _rate(r: dict) -> str:
    return f"{r['rate']:.2f} [{r['ci95_low']:.2f}, {r['ci95_high']:.2f}]"


def _pm(s: dict, fmt: str = ".2f") -> str:
    return f"{s['mean']:{fmt}} ± {s['std']:{fmt}}"


def traffic_modes() -> str:
    """``train evaluate`` in replayed and in reactive traffic (evaluate_replay.json, evaluate_reactive.json)."""
    runs = {name: json.loads((RESULTS / f"evaluate_{name}.json").read_text()) for name in ("replay", "reactive")}
    first = runs["replay"]
    lines = [
        "| policy | traffic | at-fault collisions / episode | at-fault / 100 km [95% CI] | rear-ended by a replayed "
        "car / 100 km | cut in on by a replayed car / 100 km | near misses / 100 km | mean speed [km/h] | "
        "vehicles that switched to IDM / episode |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for policy in first["policies"]:
        for name, run in runs.items():
            p = run["policies"][policy]
            lines.append(f"| {policy} | {name} | {_pm(p['at_fault_collisions_per_episode'], '.3f')} | "
                         f"{_rate(p['per_100km']['at_fault_collisions'])} | "
                         f"{_rate(p['per_100km']['rear_ended_by_replay'])} | "
                         f"{_rate(p['per_100km']['cut_in_by_replay'])} | {_rate(p['per_100km']['near_misses'])} | "
                         f"{_pm(p['mean_speed_kmh'], '.1f')} | {p['takeovers_per_episode']['mean']:.2f} |")
    km = first["policies"][next(iter(first["policies"]))]["distance_km"]
    lines.append("")
    lines.append(f"{first['episodes']} episodes per policy and traffic mode (the same ones), held-out recordings "
                 f"{first['recordings']}, seed {first['seed']}, episodes go on after a collision, about {km:.0f} km "
                 f"per row; DQN checkpoint `{first['model_version']}`. Source: `docs/results/evaluate_replay.json`, "
                 "`docs/results/evaluate_reactive.json`.")
    return "\n".join(lines)


def families() -> str:
    """``train evaluate`` on each generated traffic family, replayed and reactive traffic
    (family_<name>.json, family_<name>_reactive.json)."""
    return _families(RESULTS)


def families_rear() -> str:
    """The same with every episode starting 200 m into the section (docs/results/families_rear/)."""
    return _families(RESULTS / "families_rear")


def _families(folder: Path) -> str:
    sys.path.insert(0, str(ROOT))
    from sim.data.families import FAMILIES

    lines = ["| family | policy | at-fault / 100 km [95% CI], replayed | reactive | rear-ended by a replayed car "
             "/ 100 km, replayed | reactive | cut in on by a replayed car / 100 km, replayed | mean speed [km/h] "
             "| km |",
             "|---|---|---|---|---|---|---|---|---|"]
    first = None
    for name in FAMILIES:
        path = folder / f"family_{name}.json"
        if not path.exists():
            continue
        run = json.loads(path.read_text())
        reactive_path = folder / f"family_{name}_reactive.json"
        reactive = json.loads(reactive_path.read_text()) if reactive_path.exists() else None
        first = first or run
        for policy, p in run["policies"].items():
            r = reactive["policies"][policy] if reactive is not None else None
            lines.append(f"| {name} | {policy} | {_rate(p['per_100km']['at_fault_collisions'])} | "
                         f"{_rate(r['per_100km']['at_fault_collisions']) if r else '-'} | "
                         f"{_rate(p['per_100km']['rear_ended_by_replay'])} | "
                         f"{_rate(r['per_100km']['rear_ended_by_replay']) if r else '-'} | "
                         f"{_rate(p['per_100km']['cut_in_by_replay'])} | "
                         f"{_pm(p['mean_speed_kmh'], '.1f')} | {p['distance_km']:.0f} |")
    if first is not None:
        ep = first["episode"]
        lines += ["", f"{first['episodes']} episodes per policy and family (2 generated recordings each, seed 100), "
                      f"episodes of at most {ep['max_time_s']:g} s that go on after a collision, "
                      f"{ep['min_road_ahead_m']:g} m of road ahead at the start"
                      + (f", starting {ep['min_road_behind_m']:g} m into the section" if ep.get("min_road_behind_m")
                         else "") + "; mean speed in replayed traffic; "
                      f"DQN checkpoint `{first['model_version']}`. Source: "
                      f"`{folder.relative_to(ROOT).as_posix()}/family_*.json`."]
    return "\n".join(lines)


def table_i() -> str:
    """The main job's Table I at its default size (main_job_summary.json)."""
    return _table_i("main_job")


def table_i_50() -> str:
    """Table I at the issue's 50 episodes, the modes whose per-decision cost allows it (main_job_50_summary.json)."""
    return _table_i("main_job_50")


def _table_i(stem: str) -> str:
    """Table I from ``docs/results/STEM_summary.json`` (the experiment's summary.json)."""
    sys.path.insert(0, str(ROOT))
    from sim.experiment.modes import Mode
    from sim.experiment.table import proposal_confusion

    modes = json.loads((RESULTS / f"{stem}_summary.json").read_text())["modes"]

    def paper(m: dict, key: str, fmt: str) -> str:
        return f" (paper {m['paper'][key]:{fmt}})" if m.get("paper") else ""

    def latency(m: dict) -> str:
        lat = m["decision_latency_s"]
        if not Mode(m["mode"]).uses_service:
            return "in-process"
        return f"{lat['p50']:.4f}" + paper(m, "inference_s", ".3f")

    rows = [
        ("episodes N", lambda m: str(m["n_episodes"])),
        ("collisions / episode, ego at fault",
         lambda m: _pm(m["collisions"]["ego_at_fault"]) + paper(m, "collisions", ".2f")),
        ("at-fault collisions / 100 km [95% CI]", lambda m: _rate(m["per_100km"]["at_fault_collisions"])),
        ("rear-ended by a replayed car / episode", lambda m: _pm(m["collisions"]["rear_ended"])),
        ("cut in on by a replayed car / episode", lambda m: _pm(m["collisions"]["cut_in"])),
        ("mean velocity [km/h]", lambda m: _pm(m["velocity_kmh"], ".1f") + paper(m, "velocity_kmh", ".1f")),
        ("lane changes / episode", lambda m: _pm(m["lane_changes"])),
        ("proposed lane changes, rollout-labelled: unsafe that ran / unsafe; safe vetoed / safe",
         lambda m: proposal_confusion(m.get("shares", {}))),
        ("inference time / decision, p50 [s]", latency),
    ]
    lines = ["| metric | " + " | ".join(Mode(m["mode"]).paper_label for m in modes) + " |",
             "|---|" + "---|" * len(modes)]
    lines += [f"| {name} | " + " | ".join(cell(m) for m in modes) + " |" for name, cell in rows]
    km = sum(m["distance_km"] for m in modes) / len(modes)
    lines += ["", f"About {km:.0f} km per mode. Source: `docs/results/{stem}_summary.json` "
                  f"(the report: `docs/results/{stem}.md`)."]
    return "\n".join(lines)


#: The closed-loop runs of the safety layer (scripts/safety_loops.sh): file stem under docs/results,
#: the recordings and episode start they share with other runs, and what the run changes.
SAFETY_LOOPS = (
    ("safety_loop_heldout", "held-out, blind start", "default"),
    ("safety_loop_heldout_no_phantom", "held-out, blind start", "no phantom follower"),
    ("safety_loop_heldout_no_gap_rule", "held-out, blind start", "judge alone (no gap rule)"),
    ("safety_loop_heldout_no_llm", "held-out, blind start", "gap rule alone (no LLM)"),
    ("safety_loop_heldout_rear", "held-out, rear in view", "default"),
    ("safety_loop_heldout_rear_no_gap_rule", "held-out, rear in view", "judge alone (no gap rule)"),
    ("safety_loop_heldout_rear_no_llm", "held-out, rear in view", "gap rule alone (no LLM)"),
    ("safety_loop_congested", "congested, blind start", "default"),
    ("safety_loop_congested_no_phantom", "congested, blind start", "no phantom follower"),
    ("safety_loop_congested_no_abort", "congested, blind start", "no abort"),
    ("safety_loop_congested_no_gap_rule", "congested, blind start", "judge alone (no gap rule)"),
    ("safety_loop_congested_no_llm", "congested, blind start", "gap rule alone (no LLM)"),
    ("safety_loop_congested_rear", "congested, rear in view", "default"),
    ("safety_loop_congested_rear_no_gap_rule", "congested, rear in view", "judge alone (no gap rule)"),
    ("safety_loop_congested_rear_no_llm", "congested, rear in view", "gap rule alone (no LLM)"),
    ("safety_loop_congested_reactive", "congested, blind start, reactive traffic", "default"),
    ("safety_loop_congested_rear_reactive", "congested, rear in view, reactive traffic", "default"),
)


def _aborts(shares: dict) -> str:
    """``N`` aborts by the layer, ``N (+K refused)`` with K of the DQN's own aborts it refused."""
    refused = shares.get("aborts_refused", 0)
    return f"{shares.get('aborts', '-')}" + (f" (+{refused:.0f} refused)" if refused else "")


def _paired(m: dict) -> str:
    """`` (-1.85 [-4.02, +0.31])``: the mode's mean speed minus the first mode's, paired by episode; "" without."""
    p = m.get("paired_speed")
    return "" if p is None else f" ({p['mean_kmh']:+.2f} [{p['ci95_low']:+.2f}, {p['ci95_high']:+.2f}])"


def _paired_causes(m: dict) -> str:
    """``-1.81 / -0.05``: the part of the paired difference from episodes whose first veto was unsafe / safe."""
    p = m.get("paired_speed")
    return "-" if p is None else f"{p['by_cause_kmh']['unsafe vetoed']:+.2f} / {p['by_cause_kmh']['safe vetoed']:+.2f}"


def safety_loop() -> str:
    """RL+IDM against RL+IDM+LLM_safety in closed loop, per run of ``SAFETY_LOOPS`` (their summary.json);
    RL+IDM once per group (the same episodes in every run of a group)."""
    sys.path.insert(0, str(ROOT))
    from sim.experiment.table import proposal_confusion

    lines = ["| episodes | safety layer | mode | at-fault / episode (events; cut-ins by replayed cars apart) | "
             "at-fault / 100 km [95% CI] | "
             "rear-ended by a replayed car / episode | mean speed [km/h] (paired difference [95% CI]) | "
             "of the difference: after an unsafe veto / a safe veto [km/h] | lane changes / episode (kept) | "
             "proposed lane changes, rollout-labelled: unsafe that ran / unsafe | safe vetoed / safe | "
             "aborts | judge agreed |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    shown: dict[str, float] = {}  # group -> RL+IDM's lane changes / episode
    for stem, group, setting in SAFETY_LOOPS:
        path = RESULTS / f"{stem}_summary.json"
        if not path.exists():
            continue
        base, layer = json.loads(path.read_text())["modes"]
        for m in (base, layer):
            if m is base and group in shown:
                continue
            sh = m.get("shares", {})
            lc = m["lane_changes"]["mean"]
            kept = "" if m is base else f" ({lc / shown[group]:.0%})" if shown.get(group) else ""
            agreed = f"{sh['llm_agreed_share']:.0%} of {sh['llm_consulted']:.0f}" if "llm_consulted" in sh else "-"
            mode = "RL+IDM" if m is base else "RL+IDM+LLM_safety"
            events = m["per_100km"]["at_fault_collisions"]["events"]
            cut_ins = m["per_100km"]["cut_in_by_replay"]["events"]
            cut = f"; {cut_ins} cut in on" if cut_ins else ""
            lines.append(f"| {group} | {'-' if m is base else setting} | {mode} | "
                         f"{_pm(m['collisions']['ego_at_fault'])} ({events}{cut}) | "
                         f"{_rate(m['per_100km']['at_fault_collisions'])} | {_pm(m['collisions']['rear_ended'])} | "
                         f"{_pm(m['velocity_kmh'], '.1f')}{_paired(m)} | {_paired_causes(m)} | "
                         f"{_pm(m['lane_changes'])}{kept} | "
                         f"{proposal_confusion(sh).replace('; ', ' | ') if 'proposals_labelled' in sh else '- | -'} | "
                         f"{_aborts(sh) if m is layer else '-'} | {agreed} |")
            if m is base:
                shown[group] = lc
    lines += ["", "100 episodes per mode and run, seed 0, the same episodes for both modes; blind start: the ego "
                  "enters at the recorded section's start; rear in view: it starts 200 m into the section "
                  "(`--min-road-behind-m 200`). aborts: the lane changes under way the layer aborted (their target "
                  "lane failing the gap rule again), and in brackets the DQN's own aborts it refused (the way back "
                  "into the ego's lane failing the rule: the change went on). Paired difference: the layer's "
                  "per-episode mean speed minus RL+IDM's in the same episode, averaged, with its 95 % interval; its "
                  "parts: from the episodes whose first vetoed proposal was unsafe by its rollout label, and safe "
                  "(`sim/experiment/paired.py`). "
                  "Source: `docs/results/safety_loop_*_summary.json` "
                  "(each run's report beside it, `safety_loop_*.md`)."]
    return "\n".join(lines)


def dqn_previous() -> str:
    """The shipped DQN against the one it replaced and IDM + MOBIL, per family and traffic mode
    (docs/results/family_*.json and families_rear/ beside docs/results/dqn_previous/)."""
    sys.path.insert(0, str(ROOT))
    from sim.data.families import FAMILIES

    lines = ["| family | traffic | at-fault / 100 km: previous DQN | shipped DQN | IDM + MOBIL | mean speed [km/h]: "
             "previous | shipped | MOBIL |", "|---|---|---|---|---|---|---|---|"]
    versions: dict[str, str] = {}
    modes = (("", "", "replayed"), ("_reactive", "", "reactive"), ("", "rear", "replayed, rear in view"))
    for name in FAMILIES:
        for suffix, sub, traffic in modes:
            now_dir = RESULTS / "families_rear" if sub else RESULTS
            before = json.loads((RESULTS / "dqn_previous" / sub / f"family_{name}{suffix}.json").read_text())
            now = json.loads((now_dir / f"family_{name}{suffix}.json").read_text())
            versions["previous"], versions["shipped"] = before["model_version"], now["model_version"]
            b, n = before["policies"]["DQN"], now["policies"]
            lines.append(f"| {name} | {traffic} | {_rate(b['per_100km']['at_fault_collisions'])} | "
                         f"{_rate(n['DQN']['per_100km']['at_fault_collisions'])} | "
                         f"{_rate(n['IDM + MOBIL']['per_100km']['at_fault_collisions'])} | "
                         f"{b['mean_speed_kmh']['mean']:.1f} | {n['DQN']['mean_speed_kmh']['mean']:.1f} | "
                         f"{n['IDM + MOBIL']['mean_speed_kmh']['mean']:.1f} |")
    lines += ["", f"Previous DQN `{versions['previous']}`, shipped DQN `{versions['shipped']}`; the same 100 "
                  "episodes per policy, family and traffic mode as the README's robustness tables, both checkpoints "
                  "measured with the same simulator (cut-ins by replayed cars apart). Source: "
                  "`docs/results/family_*.json`, `docs/results/families_rear/`, `docs/results/dqn_previous/`."]
    return "\n".join(lines)


def _num(x: float | None) -> str:
    """A rate ratio or its bound; None is infinite (the reference had no event)."""
    return "inf" if x is None else f"{x:.2f}"


def _verdict(low: float | None, high: float | None, bound: float, below: str, above: str) -> str:
    """Where a 95 % interval lies against ``bound``: wholly ``below``, wholly ``above``, or neither
    (``low`` None: no interval, nothing to compare; ``high`` None: unbounded above)."""
    if low is None:
        return "nothing to compare"
    if high is not None and high < bound:
        return below
    if low is not None and low > bound:
        return above
    return "not resolved"


def dqn_vs_mobil(folder: Path = RESULTS) -> str:
    """The robustness target, row by row: the DQN of ``folder`` (by default the shipped one's, docs/results)
    against IDM + MOBIL on the same episodes (``vs_reference`` of ``folder``/family_*.json and
    families_rear/, ``train evaluate``)."""
    sys.path.insert(0, str(ROOT))
    from sim.data.families import FAMILIES

    lines = ["| family | traffic | at-fault events: DQN / MOBIL | rate ratio [95% CI] | | "
             "mean speed, DQN - MOBIL [km/h] (paired, 95% CI) | episodes that differ | |",
             "|---|---|---|---|---|---|---|---|"]
    counts = {"met": 0, "rows": 0, "slower": 0, "more": 0}
    src = folder.relative_to(ROOT).as_posix()
    modes = (("", folder, "replayed"), ("_reactive", folder, "reactive"),
             ("", folder / "families_rear", "replayed, rear in view"))
    for name in FAMILIES:
        for suffix, folder, traffic in modes:
            pol = json.loads((folder / f"family_{name}{suffix}.json").read_text())["policies"]
            vs = pol["DQN"]["vs_reference"]
            ev = [pol[k]["per_100km"]["at_fault_collisions"]["events"] for k in ("DQN", "IDM + MOBIL")]
            r, v = vs["at_fault_rate_ratio"], vs["mean_speed_kmh"]
            ratio = "-" if r["ci95_low"] is None else (  # None: no event in either
                f"{_num(r['ratio'])} [{_num(r['ci95_low'])}, {_num(r['ci95_high'])}]")
            rate_ok = pol["DQN"]["per_100km"]["at_fault_collisions"]["rate"] <= \
                pol["IDM + MOBIL"]["per_100km"]["at_fault_collisions"]["rate"]
            speed_ok = v["mean"] >= 0.0
            counts["rows"] += 1
            counts["met"] += rate_ok and speed_ok
            coll = _verdict(r["ci95_low"], r["ci95_high"], 1.0, "fewer", "more")
            speed = _verdict(v["ci95_low"], v["ci95_high"], 0.0, "slower", "faster")
            counts["slower"] += speed == "slower"
            counts["more"] += coll == "more"
            lines.append(f"| {name} | {traffic} | {ev[0]} / {ev[1]} | {ratio} | {coll} | {v['mean']:+.2f} "
                         f"[{v['ci95_low']:+.2f}, {v['ci95_high']:+.2f}] | {v['differ']} of {v['n']} | {speed} |")
    lines += ["", f"Both targets met (at-fault rate at most MOBIL's, mean speed at least MOBIL's) on {counts['met']} "
                  f"of {counts['rows']} rows; resolved at 95 %: more at-fault collisions than MOBIL on "
                  f"{counts['more']} rows, slower on {counts['slower']}. The rate ratio's interval is the exact "
                  "conditional one (`sim.metrics.Rate.ratio_to`), the speed difference's the normal approximation "
                  "of the 100 paired per-episode differences; the same episodes as the README's robustness tables. "
                  f"Source: the `vs_reference` entries of `{src}/family_*.json` and `{src}/families_rear/`."]
    return "\n".join(lines)


def dqn_vs_mobil_shield_reactive() -> str:
    """The same table for the shielded DQN trained in reactive traffic (``dqn_shield_reactive.pt``)."""
    return dqn_vs_mobil(RESULTS / "dqn_shield_reactive")


def family_stats() -> str:
    """Each family's traffic statistics beside highD's (family_stats.json, ``python -m sim.data.sample``)."""
    sys.path.insert(0, str(ROOT))
    from sim.data.families import FAMILIES
    from sim.data.sumo import ScenarioConfig

    stats = json.loads((RESULTS / "family_stats.json").read_text())
    lines = ["| family | vehicles (trucks) | section [m] | density asked / measured [veh/km/lane] | mean speed "
             "cars / trucks [km/h] | THW p10 / median / p90 [s] | lane changes / vehicle-km | lane-change "
             "duration median [s] |", "|---|---|---|---|---|---|---|---|"]
    for name, st in stats.items():
        asked = ScenarioConfig(**FAMILIES[name].settings).density_veh_per_km_lane  # type: ignore[arg-type]
        lines.append(f"| {name} | {st['vehicles']:.0f} ({st['trucks']:.0f}) | {st['section_length_m']:.0f} | "
                     f"{asked:g} / {st['density_veh_per_km_lane']:.1f} | "
                     f"{st['mean_speed_car_kmh']:.1f} / {st['mean_speed_truck_kmh']:.1f} | "
                     f"{st['thw_p10_s']:.2f} / {st['thw_median_s']:.2f} / {st['thw_p90_s']:.1f} | "
                     f"{st['lane_changes_per_vehicle_km']:.2f} | {st['lc_duration_median_s']:.1f} |")
    lines.append("| highD [1] | ~110,000 in 16.5 h | ~420 | | ~100-120 / ~85 | typically 1-2 (median) | 0.12 "
                 "| about 4-6 |")
    lines += ["", "Each family: its 2 evaluation recordings of 120 s (seed 100); measured density = vehicles per "
                  "frame over both directions' lane-km. Source: "
                  "`docs/results/family_stats.json`; definitions and the highD references [1] in "
                  "`sim/data/sample/README.md`."]
    return "\n".join(lines)


#: The abort ablation's runs (scripts/abort_ablation.py): file, the traffic it drove in.
ABORT_RUNS = (("abort_ablation", "replayed, blind start"), ("abort_ablation_rear", "replayed, rear in view"),
              ("abort_ablation_reactive", "reactive, blind start"))


def _all_collisions(arm: dict) -> int:
    """At-fault + rear-ended + cut in on by a replayed car, one arm of one family (abort_ablation.json)."""
    return int(arm["at_fault_collisions"] + arm["rear_ended_by_replay"] + arm["cut_ins_by_replay"])


def abort_ablation() -> str:
    """The safety layer's abort settings, DQN + gap rule, pooled over the families and for congestion
    alone, in each run of ``ABORT_RUNS`` (scripts/abort_ablation.py)."""
    lines = ["| traffic | abort setting | at-fault (congested) | rear-ended by a replayed car (congested) | "
             "all collisions (congested) | congested: at-fault / 100 km | congested: mean speed [km/h] | "
             "congested: lane changes / episode |",
             "|---|---|---|---|---|---|---|---|"]
    episodes = set()
    for file, traffic in ABORT_RUNS:
        run = json.loads((RESULTS / f"{file}.json").read_text())
        fams = run["families"]
        for arm in next(iter(fams.values())):
            rows = [f[arm] for f in fams.values()]
            episodes.add((len(fams), rows[0]["episodes"]))
            c = fams["congested"][arm]
            lines.append(f"| {traffic} | {arm} | {sum(r['at_fault_collisions'] for r in rows)} "
                         f"({c['at_fault_collisions']}) | {sum(r['rear_ended_by_replay'] for r in rows)} "
                         f"({c['rear_ended_by_replay']}) | {sum(map(_all_collisions, rows))} ({_all_collisions(c)}) | "
                         f"{c['at_fault_per_100km']:.1f} | {c['mean_speed_kmh']:.1f} | "
                         f"{c['lane_changes_per_episode']:.2f} |")
    (n_fam, n_ep), = episodes
    lines += ["", f"Events, the shipped DQN behind the deterministic layer, {n_ep} episodes per family and arm "
                  f"({n_fam} families, seed 1234, the episodes of the families table), pooled, congestion in "
                  "brackets; all collisions = at-fault + rear-ended + cut in on by a replayed car. Source: "
                  + ", ".join(f"`docs/results/{f}.json`" for f, _ in ABORT_RUNS) + " (`scripts/abort_ablation.py`)."]
    return "\n".join(lines)


ORACLE_RUNS = (("congested", "blind start"), ("congested_rear", "rear in view"),
               ("congested_reactive", "blind start, reactive traffic"),
               ("congested_rear_reactive", "rear in view, reactive traffic"))


def oracle_veto() -> str:
    """The DQN alone, behind a perfect judge (the rollout label) and behind the gap rule, congested
    family, each run of ``ORACLE_RUNS`` (scripts/oracle_veto.py)."""
    lines = ["| congested traffic | safety layer | mean speed [km/h] (against RL+IDM) | at-fault collisions | "
             "lane changes / episode | proposed lane changes: unsafe that ran / unsafe | safe vetoed / safe |",
             "|---|---|---|---|---|---|---|"]
    meta = set()
    for file, start in ORACLE_RUNS:
        run = json.loads((RESULTS / "oracle_veto" / f"{file}.json").read_text())
        meta.add((run["episodes"], run["seed"], run["policy"]))
        arms = list(run["arms"].items())
        base = arms[0][1]["mean_speed_kmh"]
        for name, a in arms:
            delta = "" if a is arms[0][1] else f" ({a['mean_speed_kmh'] - base:+.2f})"
            safe = a["proposed"] - a["unsafe"]
            lines.append(f"| {start} | {name} | {a['mean_speed_kmh']:.2f}{delta} | {a['at_fault_collisions']} | "
                         f"{a['lane_changes_per_episode']:.2f} | {a['unsafe_ran']} / {a['unsafe']} | "
                         f"{a['safe_vetoed']} / {safe} |")
    (n, seed, policy), = meta
    lines += ["", f"{n} episodes per arm and run, seed {seed} (the safety loops' episodes), 200 m of road ahead, "
                  f"going on after a collision; DQN `{policy}`; proposals counted as in the safety-loop table "
                  "(a vetoed change proposed again counts again). Source: "
                  + ", ".join(f"`docs/results/oracle_veto/{f}.json`" for f, _ in ORACLE_RUNS)
                  + " (`scripts/oracle_veto.py`)."]
    return "\n".join(lines)


TABLES: dict[str, Callable[[], str]] = {"traffic_modes": traffic_modes, "table_i": table_i, "table_i_50": table_i_50,
                                        "families": families,
                                        "family_stats": family_stats, "dqn_previous": dqn_previous,
                                        "safety_loop": safety_loop, "families_rear": families_rear,
                                        "abort_ablation": abort_ablation, "oracle_veto": oracle_veto,
                                        "dqn_vs_mobil": dqn_vs_mobil,
                                        "dqn_vs_mobil_shield_reactive": dqn_vs_mobil_shield_reactive}


def render(text: str) -> str:
    """``text`` with every results block re-rendered; ValueError when a block has no renderer."""
    def block(m: re.Match[str]) -> str:
        name = m.group(1)
        if name not in TABLES:
            raise ValueError(f"block results:{name} has no renderer; known: {sorted(TABLES)}")
        return f"<!-- results:{name} -->\n{TABLES[name]()}\n<!-- /results:{name} -->"

    return re.sub(r"<!-- results:(\w+) -->\n(?:.*?\n)?<!-- /results:\1 -->", block, text, flags=re.S)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when a document's tables are stale")
    args = ap.parse_args()
    stale = []
    for doc in DOCUMENTS:
        text = doc.read_text()
        new = render(text)
        if new != text:
            stale.append(doc.relative_to(ROOT))
            if not args.check:
                doc.write_text(new)
    if args.check and stale:
        print(f"result tables of {', '.join(map(str, stale))} differ from docs/results/: run "
              "scripts/render_results.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
