"""Per-episode metrics, their accumulation tick by tick, and their aggregation over episodes.

* ``MetricsAccumulator``: what an episode updates every tick (speed sum, minimum TTC and
  time headway, peaks, onsets of near misses and hard braking);
* ``EpisodeMetrics``: what one episode measured (the paper's Table I columns and more);
* ``aggregate``: over episodes, ``Stat`` (mean, std, median, p95 of the finite values) of
  every per-episode figure and ``Rate`` (events per 100 km and per hour, exact Poisson
  confidence interval) of the events that matter for safety.  Per-episode counts depend
  on how long episodes are and on whether they stop at the first collision; rates per
  distance do not, and compare with published figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.special import betaincinv, gammaincinv  # not scipy.stats: that import alone takes ~1.3 s

from sim.collisions import Collision, CollisionKind

INF = float("inf")

#: TTC to the leader below which a near miss begins [s]: the critical TTC most traffic-conflict
#: studies use (1.5 s), and the safety labels' threshold (``sim.labels``).
NEAR_MISS_TTC_S = 1.5
#: Deceleration beyond which braking counts as hard [m/s2]: about 0.3 g, the usual threshold of a
#: hard-braking event in naturalistic-driving studies.
HARD_BRAKE_MPS2 = 3.0


class MetricsAccumulator:
    """Running figures of one episode, updated once per tick (``Episode`` owns one).

    A near miss / hard brake is counted at its onset: the tick its condition becomes true
    after a tick where it was false, so one long braking is one event.
    """

    __slots__ = ("sum_vx", "min_ttc_s", "min_thw_s", "peak_ax", "peak_ay", "peak_jerk", "near_misses",
                 "hard_brakes", "_in_near_miss", "_in_hard_brake")

    def __init__(self) -> None:
        self.sum_vx = 0.0  # sum of the ego's vx over ticks [m/s]
        self.min_ttc_s = self.min_thw_s = INF
        self.peak_ax = self.peak_ay = self.peak_jerk = 0.0
        self.near_misses = self.hard_brakes = 0
        self._in_near_miss = self._in_hard_brake = False

    def copy(self) -> MetricsAccumulator:
        other = MetricsAccumulator.__new__(MetricsAccumulator)
        for name in self.__slots__:
            setattr(other, name, getattr(self, name))
        return other

    def tick(self, vx_mps: float, ax_mps2: float, ay_mps2: float, ttc_s: float, thw_s: float,
             jerk_mps3: float | None) -> None:
        """One tick's ego state after the step; ``jerk_mps3`` None on the first tick (no previous
        acceleration of the ego's own)."""
        self.sum_vx += vx_mps
        if ttc_s < self.min_ttc_s:
            self.min_ttc_s = ttc_s
        if thw_s < self.min_thw_s:
            self.min_thw_s = thw_s
        if abs(ax_mps2) > self.peak_ax:
            self.peak_ax = abs(ax_mps2)
        if abs(ay_mps2) > self.peak_ay:
            self.peak_ay = abs(ay_mps2)
        if jerk_mps3 is not None and jerk_mps3 > self.peak_jerk:
            self.peak_jerk = jerk_mps3
        near = ttc_s < NEAR_MISS_TTC_S
        if near and not self._in_near_miss:
            self.near_misses += 1
        self._in_near_miss = near
        hard = ax_mps2 < -HARD_BRAKE_MPS2
        if hard and not self._in_hard_brake:
            self.hard_brakes += 1
        self._in_hard_brake = hard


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
    near_misses: int = 0  # onsets of TTC < NEAR_MISS_TTC_S to the leader
    hard_brakes: int = 0  # onsets of ax < -HARD_BRAKE_MPS2
    takeovers: int = 0  # replayed vehicles that switched to IDM (reactive traffic, sim.reactive)

    @property
    def n_collisions(self) -> int:
        return len(self.collisions)

    @property
    def at_fault_collisions(self) -> int:
        return sum(1 for c in self.collisions if c.kind.at_fault)

    @property
    def rear_ended_collisions(self) -> int:
        return sum(1 for c in self.collisions if c.kind is CollisionKind.REAR_ENDED)

    @property
    def cut_in_collisions(self) -> int:
        return sum(1 for c in self.collisions if c.kind is CollisionKind.CUT_IN)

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
        d["at_fault_collisions"] = self.at_fault_collisions
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Stat:
    """Mean, sample standard deviation, median and 95th percentile of the finite values, and how many
    there were (non-finite values, e.g. an infinite TTC when never closing in, are left out)."""

    mean: float
    std: float
    n: int
    median: float = float("nan")
    p95: float = float("nan")

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        a = np.asarray(values, dtype=float)
        a = a[np.isfinite(a)]
        if len(a) == 0:
            return cls(float("nan"), float("nan"), 0)
        return cls(float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0, int(len(a)),
                   float(np.median(a)), float(np.percentile(a, 95)))

    def ci95(self) -> tuple[float, float]:
        """95 % confidence interval of the mean (normal approximation: n of 30 or more)."""
        half = 1.96 * self.std / math.sqrt(self.n) if self.n else float("nan")
        return self.mean - half, self.mean + half

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "std": self.std, "p50": self.median, "p95": self.p95, "n": self.n}

    def __str__(self) -> str:
        return "n/a" if self.n == 0 else f"{self.mean:.2f} ± {self.std:.2f}"


@dataclass(frozen=True)
class Rate:
    """``events`` over ``exposure`` units (100 km or hours driven), with an exact Poisson interval."""

    events: int
    exposure: float  # in ``unit``s
    unit: str  # "100 km" | "h"

    @property
    def value(self) -> float:
        return self.events / self.exposure if self.exposure > 0 else float("nan")

    def ci(self, level: float = 0.95) -> tuple[float, float]:
        """Garwood's exact interval: chi-square quantiles of 2k and 2k + 2 degrees of freedom, halved
        (chi2.ppf(q, 2n) / 2 is the inverse regularised gamma function of n at q)."""
        if self.exposure <= 0:
            return float("nan"), float("nan")
        a = 1.0 - level
        lo = 0.0 if self.events == 0 else float(gammaincinv(self.events, a / 2))
        hi = float(gammaincinv(self.events + 1, 1 - a / 2))
        return lo / self.exposure, hi / self.exposure

    def as_dict(self) -> dict[str, float | str]:
        lo, hi = self.ci()
        return {"events": self.events, "exposure": self.exposure, "unit": self.unit, "rate": self.value,
                "ci95_low": lo, "ci95_high": hi}

    def __str__(self) -> str:
        lo, hi = self.ci()
        return f"{self.value:.2f} [{lo:.2f}, {hi:.2f}]" if self.exposure > 0 else "n/a"

    def ratio_to(self, other: Rate, level: float = 0.95) -> tuple[float, float, float]:
        """This rate over ``other``'s (same unit), with the exact conditional interval: given the
        k1 + k2 events of both, k1 is binomial with p = r E1 / (r E1 + E2) for the ratio r, so the
        Clopper-Pearson interval of p gives r's. NaN where neither has an event (nothing to compare);
        the upper bound is infinite where ``other`` has none."""
        k1, k2, n = self.events, other.events, self.events + other.events
        if n == 0 or self.exposure <= 0 or other.exposure <= 0:
            return float("nan"), float("nan"), float("nan")
        a = 1.0 - level
        lo_p = 0.0 if k1 == 0 else float(betaincinv(k1, n - k1 + 1, a / 2))
        hi_p = 1.0 if k1 == n else float(betaincinv(k1 + 1, n - k1, 1 - a / 2))
        scale = other.exposure / self.exposure

        def odds(p: float) -> float:
            return math.inf if p >= 1.0 else p / (1.0 - p) * scale

        return self.value / other.value if k2 else math.inf, odds(lo_p), odds(hi_p)


@dataclass(frozen=True)
class PairedDifference:
    """Per-pair differences ``x - y`` of one figure over the same episodes driven two ways: their mean
    (the difference of the two means), its 95 % interval (normal approximation of the differences),
    the pairs and how many of them differ by more than ``tolerance``."""

    mean: float
    ci95: tuple[float, float]
    n: int
    differ: int

    @classmethod
    def of(cls, x: Sequence[float], y: Sequence[float], tolerance: float = 0.05) -> PairedDifference:
        if len(x) != len(y):
            raise ValueError(f"paired figures need as many values on each side, got {len(x)} and {len(y)}")
        d = np.asarray(x, dtype=float) - np.asarray(y, dtype=float)
        n = len(d)
        if n == 0:
            return cls(float("nan"), (float("nan"), float("nan")), 0, 0)
        mean = float(d.mean())
        half = 1.96 * float(d.std(ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
        return cls(mean, (mean - half, mean + half), n, int(np.sum(np.abs(d) > tolerance)))

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "ci95_low": self.ci95[0], "ci95_high": self.ci95[1], "n": self.n,
                "differ": self.differ}


#: Numeric per-episode fields that :func:`aggregate` summarises.
AGGREGATED_FIELDS: tuple[str, ...] = (
    "n_collisions", "at_fault_collisions", "rear_ended_collisions", "cut_in_collisions", "mean_speed_kmh",
    "distance_m", "duration_s", "lane_changes", "min_ttc_s", "min_thw_s", "peak_abs_ay_mps2", "peak_abs_ax_mps2",
    "peak_jerk_mps3", "decisions", "invalid_actions", "near_misses", "hard_brakes", "takeovers",
)

#: Events that :func:`aggregate` reports as rates: name -> per-episode count field.
RATE_EVENTS: dict[str, str] = {
    "at_fault_collisions": "at_fault_collisions", "rear_ended_by_replay": "rear_ended_collisions",
    "cut_in_by_replay": "cut_in_collisions", "near_misses": "near_misses", "hard_brakes": "hard_brakes",
}


@dataclass(frozen=True)
class AggregateMetrics:
    """Metrics over N episodes."""

    episodes: int
    stats: dict[str, Stat]  # per field of AGGREGATED_FIELDS (min TTC / THW over episodes where finite)
    collisions_by_kind: dict[CollisionKind, Stat]  # collisions of each kind per episode
    episodes_with_collision: int
    terminations: dict[str, int] = field(default_factory=dict)
    distance_km: float = 0.0  # driven in all episodes [km]
    hours: float = 0.0  # simulated in all episodes [h]
    per_100km: dict[str, Rate] = field(default_factory=dict)  # per RATE_EVENTS name
    per_hour: dict[str, Rate] = field(default_factory=dict)

    @property
    def collision_rate(self) -> float:
        """Fraction of episodes with at least one collision."""
        return self.episodes_with_collision / self.episodes if self.episodes else float("nan")


def aggregate(metrics: Sequence[EpisodeMetrics]) -> AggregateMetrics:
    """Per-episode statistics and rates over episodes."""
    if len(metrics) == 0:
        raise ValueError("aggregate: need at least one episode")
    stats = {f: Stat.of([float(getattr(m, f)) for m in metrics]) for f in AGGREGATED_FIELDS}
    by_kind = {k: Stat.of([float(m.collisions_by_kind[k]) for m in metrics]) for k in CollisionKind}
    terms: dict[str, int] = {}
    for m in metrics:
        key = m.termination or "running"
        terms[key] = terms.get(key, 0) + 1
    km = sum(max(m.distance_m, 0.0) for m in metrics) / 1e3
    hours = sum(m.duration_s for m in metrics) / 3600.0
    counts = {name: sum(int(getattr(m, f)) for m in metrics) for name, f in RATE_EVENTS.items()}
    return AggregateMetrics(episodes=len(metrics), stats=stats, collisions_by_kind=by_kind,
                            episodes_with_collision=sum(1 for m in metrics if m.collisions),
                            terminations=terms, distance_km=km, hours=hours,
                            per_100km={n: Rate(c, km / 100.0, "100 km") for n, c in counts.items()},
                            per_hour={n: Rate(c, hours, "h") for n, c in counts.items()})
