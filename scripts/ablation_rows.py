"""What the ablation scripts (``abort_ablation.py``, ``phantom_speed.py``, ``lane_keep_clearance.py``)
share: the families they are asked for, checked, and one arm's row of figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.data.families import FAMILIES
from sim.metrics import AggregateMetrics


def family_names(ap: argparse.ArgumentParser, families: str, data: Path) -> list[str]:
    """The comma-separated ``--families``, each a known family with recordings under ``--data``
    (``ap.error`` otherwise, naming the option)."""
    names = [n for n in families.split(",") if n]
    unknown = sorted(set(names) - set(FAMILIES))
    if unknown:
        ap.error(f"--families: {unknown} are not families; choose from {', '.join(FAMILIES)}")
    missing = [n for n in names if not (data / n).is_dir()]
    if missing:
        ap.error(f"--data: no recordings for {missing} in {data}; bash scripts/families.sh generates them")
    return names


def arm_row(agg: AggregateMetrics) -> dict[str, float]:
    """An arm's figures: at-fault collisions (events, per 100 km), rear-endings and cut-ins by
    replayed cars, mean speed [km/h], lane changes per episode, episodes and km."""
    p = agg.per_100km
    return {"episodes": agg.episodes, "km": round(agg.distance_km, 2),
            "at_fault_collisions": p["at_fault_collisions"].events,
            "at_fault_per_100km": round(p["at_fault_collisions"].value, 3),
            "rear_ended_by_replay": p["rear_ended_by_replay"].events,
            "cut_ins_by_replay": p["cut_in_by_replay"].events,
            "mean_speed_kmh": round(agg.stats["mean_speed_kmh"].mean, 2),
            "lane_changes_per_episode": round(agg.stats["lane_changes"].mean, 3)}
