"""Per-episode metrics and their aggregation over episodes (mean, standard deviation, N)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from sim.collisions import Collision, CollisionKind


@dataclass(frozen=True)
class EpisodeMetrics:
    """What one episode measured (the paper's Table I columns and more)."""

    recording_id: int
    ego_id: int
    termination: str | None  # "end_of_road" | "time_limit" | "collision" | None (still running)
    duration_s: float  # simulated time [s]
    distance_m: float  # distance driven along x [m]
    mean_speed_kmh: float  # mean longitudinal speed over the ticks [km/h]
    collisions: tuple[Collision, ...]
    lane_changes: int  # completed changes of the lane the ego's centre is in
    min_ttc_s: float  # minimum time to collision to the leader [s]; inf when never closing in
    min_thw_s: float  # minimum time headway to the leader [s]; inf when no leader
    peak_abs_ay_mps2: float  # peak |lateral acceleration| [m/s2]
    peak_abs_ax_mps2: float  # peak |longitudinal acceleration| [m/s2]
    peak_jerk_mps3: float  # peak |da/dt| over both axes [m/s3] (from the second tick on)
    decisions: int  # number of apply() calls
    invalid_actions: int  # lane changes asked towards a lane that does not exist
    ticks: int

    @property
    def n_collisions(self) -> int:
        return len(self.collisions)

    @property
    def collisions_by_kind(self) -> dict[CollisionKind, int]:
        counts = {k: 0 for k in CollisionKind}
        for c in self.collisions:
            counts[c.kind] += 1
        return counts

    def as_dict(self) -> dict[str, object]:
        """JSON-friendly dict (inf becomes None; kinds as strings)."""
        d = asdict(self)
        d["collisions"] = [{"kind": c.kind.value, "other_id": c.other_id, "time_s": c.time_s,
                            "relative_speed_mps": c.relative_speed_mps} for c in self.collisions]
        d["collisions_by_kind"] = {k.value: n for k, n in self.collisions_by_kind.items()}
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Stat:
    """Mean, sample standard deviation and median of the finite values, and how many there were."""

    mean: float
    std: float
    n: int
    median: float = float("nan")

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        a = np.asarray(values, dtype=float)
        a = a[np.isfinite(a)]
        if len(a) == 0:
            return cls(float("nan"), float("nan"), 0)
        return cls(float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0, int(len(a)),
                   float(np.median(a)))

    def __str__(self) -> str:
        return "n/a" if self.n == 0 else f"{self.mean:.2f} ± {self.std:.2f}"


#: Numeric per-episode fields that :func:`aggregate` summarises.
AGGREGATED_FIELDS: tuple[str, ...] = (
    "n_collisions", "mean_speed_kmh", "distance_m", "duration_s", "lane_changes", "min_ttc_s",
    "min_thw_s", "peak_abs_ay_mps2", "peak_abs_ax_mps2", "peak_jerk_mps3", "decisions", "invalid_actions",
)


@dataclass(frozen=True)
class AggregateMetrics:
    """Metrics over N episodes."""

    episodes: int
    stats: dict[str, Stat]  # per field of AGGREGATED_FIELDS (min TTC / THW over episodes where finite)
    collisions_by_kind: dict[CollisionKind, Stat]  # collisions of each kind per episode
    episodes_with_collision: int
    terminations: dict[str, int] = field(default_factory=dict)

    @property
    def collision_rate(self) -> float:
        """Fraction of episodes with at least one collision."""
        return self.episodes_with_collision / self.episodes if self.episodes else float("nan")


def aggregate(metrics: Sequence[EpisodeMetrics]) -> AggregateMetrics:
    """Mean, standard deviation and count of every metric over episodes."""
    if len(metrics) == 0:
        raise ValueError("aggregate: need at least one episode")
    stats = {f: Stat.of([float(getattr(m, f)) for m in metrics]) for f in AGGREGATED_FIELDS}
    by_kind = {k: Stat.of([float(m.collisions_by_kind[k]) for m in metrics]) for k in CollisionKind}
    terms: dict[str, int] = {}
    for m in metrics:
        key = m.termination or "running"
        terms[key] = terms.get(key, 0) + 1
    return AggregateMetrics(episodes=len(metrics), stats=stats, collisions_by_kind=by_kind,
                            episodes_with_collision=sum(1 for m in metrics if m.collisions),
                            terminations=terms)
