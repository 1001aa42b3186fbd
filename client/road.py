"""The road model: one carriageway's lanes, shared by the client, the service and the simulator.

Road frame (docs/architecture.md): x along the driving direction, y lateral, downwards as in
highD (to the right of the driving direction); lane ``i`` lies between markings ``i`` and
``i+1``, lane 0 is the leftmost (next to the median).  The wire form is
:class:`client.models.LaneGeometry` (markings plus the ego's lane); recordings
(``sim.data.highd.Carriageway``), the simulator, the sensors and the policy's action mask all
hold a :class:`Road` and ask it the target-lane rule.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, SupportsFloat

if TYPE_CHECKING:
    from client.models import Action


def lane_after(lane: int, n_lanes: int, action: Action) -> int | None:
    """The target-lane rule: the lane ``action`` leads to from ``lane`` (0 = leftmost) on a road of
    ``n_lanes`` lanes, or None when that lane does not exist."""
    step = {"LLC": -1, "RLC": 1, "LK": 0}[action.value]
    target = lane + step
    return target if 0 <= target < n_lanes else None


@dataclass(frozen=True)
class Road:
    """Lateral positions of one carriageway's lane markings [m], ascending."""

    markings_y_m: tuple[float, ...]

    def __post_init__(self) -> None:
        m = self.markings_y_m
        if len(m) < 2 or not all(math.isfinite(v) for v in m) or any(b <= a for a, b in zip(m, m[1:])):
            raise ValueError(f"a road needs at least two finite, strictly ascending markings, got {m!r}")

    @classmethod
    def of(cls, markings_y_m: Iterable[SupportsFloat]) -> Road:
        """A road from any sequence of markings [m] (a list, a numpy array)."""
        return cls(tuple(float(v) for v in markings_y_m))

    @property
    def n_lanes(self) -> int:
        return len(self.markings_y_m) - 1

    @cached_property
    def centres_y_m(self) -> tuple[float, ...]:
        """Lateral position of each lane's centre line [m]."""
        m = self.markings_y_m
        return tuple((a + b) / 2.0 for a, b in zip(m, m[1:]))

    def centre_y_m(self, lane: int) -> float:
        """Lateral position of one lane's centre line [m]."""
        return self.centres_y_m[lane]

    def width_m(self, lane: int) -> float:
        """Width of one lane [m]."""
        return self.markings_y_m[lane + 1] - self.markings_y_m[lane]

    def lane_of(self, y_m: float) -> int:
        """Lane index of a lateral position [m]; -1 outside the road."""
        i = bisect.bisect_right(self.markings_y_m, y_m) - 1
        return i if 0 <= i < self.n_lanes else -1

    def nearest_lane(self, y_m: float) -> int:
        """Lane index of ``y_m`` [m], or the nearest lane when it lies outside the road."""
        i = bisect.bisect_right(self.markings_y_m, y_m) - 1
        return min(max(i, 0), self.n_lanes - 1)

    def lane_after(self, lane: int, action: Action) -> int | None:
        """The target-lane rule on this road (:func:`lane_after`)."""
        return lane_after(lane, self.n_lanes, action)
