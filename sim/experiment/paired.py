"""A mode's mean speed against the first mode's, episode by episode, and where the difference comes from.

Every mode drives the same seeded episodes in lockstep, so two modes' runs of one episode are
identical until the first decision they take differently; per-episode speeds are bimodal in
congestion (the ego gets out of a queue or waits in it until the time limit), so the spread over
episodes (±40 km/h) hides a difference that pairing shows.  For a safety layer the first
different decision is almost always its first veto, and the rollout label of that proposal
(``ProposalLabel``) says what the speed was traded for: an *unsafe* lane change that the baseline
ran (and got away with, or not) or a *safe* one the layer should have let run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.experiment.modes import Mode
from sim.experiment.runner import EpisodeResult
from sim.metrics import PairedDifference

#: What a paired difference is put down to: the label of the mode's first vetoed proposal in that
#: episode, or ``no veto`` (it vetoed none: an abort, or a lane change the baseline did not propose).
CAUSES = ("unsafe vetoed", "safe vetoed", "no veto")


@dataclass(frozen=True)
class PairedSpeed:
    """``mode``'s per-episode mean speed minus ``baseline``'s over the episodes both drove [km/h]."""

    baseline: Mode
    pairs: int  # episodes both modes drove
    differ: int  # of them, with speeds more than 0.05 km/h apart
    mean_kmh: float  # the mean of the differences: the difference of the two modes' mean speeds
    ci95_kmh: tuple[float, float]  # its 95 % interval (normal approximation of the paired differences)
    by_cause_kmh: dict[str, float]  # the share of mean_kmh from the episodes of each of CAUSES [km/h]
    by_cause_episodes: dict[str, int]  # how many of the differing episodes had each cause

    def as_dict(self) -> dict[str, object]:
        return {"baseline": self.baseline.value, "pairs": self.pairs, "differ": self.differ,
                "mean_kmh": self.mean_kmh, "ci95_low": self.ci95_kmh[0], "ci95_high": self.ci95_kmh[1],
                "by_cause_kmh": self.by_cause_kmh, "by_cause_episodes": self.by_cause_episodes}


def _cause(r: EpisodeResult) -> str:
    vetoed = [p for p in r.proposals if not p.ran]
    if not vetoed:
        return "no veto"
    return "unsafe vetoed" if min(vetoed, key=lambda p: p.time_s).unsafe else "safe vetoed"


def paired_speed(results: Sequence[EpisodeResult], mode: Mode, baseline: Mode) -> PairedSpeed | None:
    """``mode`` against ``baseline`` on the episodes (recording, ego) both drove; None when none."""
    base = {(r.recording_id, r.ego_id): r for r in results if r.mode is baseline}
    pairs = [(r, base[k]) for r in results if r.mode is mode and (k := (r.recording_id, r.ego_id)) in base]
    if not pairs:
        return None
    diff = PairedDifference.of([r.metrics.mean_speed_kmh for r, _ in pairs],
                               [b.metrics.mean_speed_kmh for _, b in pairs])
    d = np.array([r.metrics.mean_speed_kmh - b.metrics.mean_speed_kmh for r, b in pairs])
    n = diff.n
    by_kmh, by_n = dict.fromkeys(CAUSES, 0.0), dict.fromkeys(CAUSES, 0)
    for (r, _), dv in zip(pairs, d, strict=True):
        if abs(dv) > 0.05:
            cause = _cause(r)
            by_kmh[cause] += float(dv) / n
            by_n[cause] += 1
    return PairedSpeed(baseline, n, sum(by_n.values()), diff.mean, diff.ci95, by_kmh, by_n)
