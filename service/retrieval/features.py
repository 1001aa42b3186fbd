"""The state vector of the knowledge base: ONE definition for recordings and live observations.

The paper's state S_t is the ego's x, y, velocities and accelerations plus "front and
back sight distance" and the preceding vehicle's x velocity.  This project defines:

* **front sight distance** = ``front_gap_m``: bumper-to-bumper gap [m] from the ego's
  front to the rear of the *preceding* vehicle in the ego's lane;
* **back sight distance** = ``back_gap_m``: gap [m] from the rear of the ego to the
  front of the *following* vehicle in the ego's lane;
* both capped at ``client.models.RADAR_RANGE_M`` (200 m) when there is no such
  vehicle within that range.  highD's ``frontSightDistance`` / ``backSightDistance``
  columns (distance to the end of the recorded section) are NOT used.

Absolute x is meaningless across recordings (it is where the drone happened to look),
and absolute y depends on the road's placement in the image, so the vector uses the
lateral offset from the centre of the ego's lane plus the lane index and the number
of lanes to the right instead.  The adjacent lanes contribute, for the preceding and
following vehicle on each side, the gap [m], the relative speed [m/s] and a presence
flag, plus an "alongside" flag and whether the lane exists at all.

Slot rules (identical for both inputs, because both go through ``compute_features``):

* a neighbour counts as present only when its centre is within ``RADAR_RANGE_M``
  of the ego's along x (the simulator's radar, ``sim/sensors.py``, reports exactly
  those), so a recorded neighbour id beyond the radar is ignored;
* absent in an existing lane: gap = ``RADAR_RANGE_M``, relative speed = 0;
* the lane does not exist: gap = 0 (the side is blocked), relative speed = 0, flags 0;
* gaps are clipped to [0, RADAR_RANGE_M] (0 = touching or overlapping);
* ``preceding_vx_mps`` is the preceding vehicle's x velocity, the ego's own when none.

``feature_inputs_from_observation`` turns a ``client.models.Observation`` into the
same ``FeatureInputs`` arrays that ``service.retrieval.windows`` builds from highD
tracks, and ``Normaliser`` standardises the raw vectors with statistics fitted on
the knowledge base (flags use a fixed scale, see ``Normaliser.fit``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from client.models import RADAR_RANGE_M, Observation, Slot

#: Slots used as (side, position) pairs for the adjacent lanes.
_SIDES: tuple[str, ...] = ("left", "right")

FEATURE_NAMES: tuple[str, ...] = (
    "vx_mps", "vy_mps", "ax_mps2", "ay_mps2",
    "lane_offset_m",  # y - centre of the ego's lane [m], positive = right of the centre
    "lane_index",  # 0 = leftmost lane (next to the median)
    "lanes_right",  # number of lanes to the right of the ego's lane
    "length_m",  # ego box length [m] (cars vs trucks)
    "front_gap_m", "back_gap_m",  # the paper's front / back sight distance (see above)
    "preceding_vx_mps",  # the paper's preceding vehicle's x velocity
    "following_dv_mps",  # following vx - ego vx [m/s]
    "preceding_present", "following_present",
    "left_lane_exists", "right_lane_exists",
    *(f"{side}_{name}" for side in _SIDES for name in (
        "preceding_gap_m", "preceding_dv_mps", "preceding_present",
        "following_gap_m", "following_dv_mps", "following_present",
        "alongside_present")),
)
FEATURE_DIM = len(FEATURE_NAMES)
_COL = {name: i for i, name in enumerate(FEATURE_NAMES)}

#: Features that are 0/1 flags (normalised with a fixed scale, see ``Normaliser.fit``).
FLAG_FEATURES: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if n.endswith(("_present", "_exists")))


def col(name: str) -> int:
    """Column index of a feature name (raises KeyError naming the valid ones)."""
    try:
        return _COL[name]
    except KeyError:
        raise KeyError(f"unknown feature {name!r}; features are {FEATURE_NAMES}") from None


@dataclass(frozen=True)
class SlotArrays:
    """One neighbour slot for n states: position [m], speed [m/s], length [m], presence."""

    x_m: np.ndarray
    vx_mps: np.ndarray
    length_m: np.ndarray
    present: np.ndarray  # bool


@dataclass(frozen=True)
class FeatureInputs:
    """Everything the feature vector is computed from, for n states (arrays of length n).

    Positions are road-frame box centres [m]; ``lane`` is 0 at the median.
    """

    x_m: np.ndarray
    y_m: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    ax_mps2: np.ndarray
    ay_mps2: np.ndarray
    length_m: np.ndarray
    lane: np.ndarray  # int
    n_lanes: np.ndarray  # int, lanes of the ego's carriageway
    lane_centre_y_m: np.ndarray  # centre line of the ego's lane [m]
    slots: dict[Slot, SlotArrays]

    def __len__(self) -> int:
        return len(self.x_m)


def _gap_ahead(inp: FeatureInputs, s: SlotArrays) -> np.ndarray:
    gap: np.ndarray = (s.x_m - s.length_m / 2.0) - (inp.x_m + inp.length_m / 2.0)
    return gap


def _gap_behind(inp: FeatureInputs, s: SlotArrays) -> np.ndarray:
    gap: np.ndarray = (inp.x_m - inp.length_m / 2.0) - (s.x_m + s.length_m / 2.0)
    return gap


def _slot(inp: FeatureInputs, slot: Slot, ahead: bool,
          lane_exists: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gap_m, dv_mps, present) of one slot with the absent / no-lane rules above."""
    s = inp.slots[slot]
    gap = _gap_ahead(inp, s) if ahead else _gap_behind(inp, s)
    present = s.present.astype(bool) & lane_exists & (np.abs(s.x_m - inp.x_m) <= RADAR_RANGE_M)
    gap = np.where(present, np.clip(gap, 0.0, RADAR_RANGE_M), np.where(lane_exists, RADAR_RANGE_M, 0.0))
    dv = np.where(present, s.vx_mps - inp.vx_mps, 0.0)
    return gap, dv, present.astype(np.float64)


def compute_features(inp: FeatureInputs) -> np.ndarray:
    """Raw (un-normalised) feature matrix, shape (n, FEATURE_DIM), float32.

    Fully vectorised; the only definition used for both recordings and observations.
    """
    n = len(inp)
    out = np.zeros((n, FEATURE_DIM), dtype=np.float64)
    lane = np.asarray(inp.lane, dtype=np.int64)
    n_lanes = np.asarray(inp.n_lanes, dtype=np.int64)
    if np.any((lane < 0) | (lane >= n_lanes)):
        raise ValueError("lane must lie in [0, n_lanes) for every state (off-road states have no features)")
    out[:, _COL["vx_mps"]] = inp.vx_mps
    out[:, _COL["vy_mps"]] = inp.vy_mps
    out[:, _COL["ax_mps2"]] = inp.ax_mps2
    out[:, _COL["ay_mps2"]] = inp.ay_mps2
    out[:, _COL["lane_offset_m"]] = inp.y_m - inp.lane_centre_y_m
    out[:, _COL["lane_index"]] = lane
    out[:, _COL["lanes_right"]] = n_lanes - 1 - lane
    out[:, _COL["length_m"]] = inp.length_m

    own = np.ones(n, dtype=bool)
    fgap, fdv, fp = _slot(inp, Slot.PRECEDING, True, own)
    bgap, bdv, bp = _slot(inp, Slot.FOLLOWING, False, own)
    out[:, _COL["front_gap_m"]] = fgap
    out[:, _COL["back_gap_m"]] = bgap
    out[:, _COL["preceding_vx_mps"]] = inp.vx_mps + fdv  # preceding's vx, ego's when none
    out[:, _COL["following_dv_mps"]] = bdv
    out[:, _COL["preceding_present"]] = fp
    out[:, _COL["following_present"]] = bp

    exists = {"left": lane > 0, "right": lane < n_lanes - 1}
    slots = {"left": (Slot.LEFT_PRECEDING, Slot.LEFT_FOLLOWING, Slot.LEFT_ALONGSIDE),
             "right": (Slot.RIGHT_PRECEDING, Slot.RIGHT_FOLLOWING, Slot.RIGHT_ALONGSIDE)}
    for side in _SIDES:
        pre, fol, along = slots[side]
        out[:, _COL[f"{side}_lane_exists"]] = exists[side]
        for slot, ahead, name in ((pre, True, "preceding"), (fol, False, "following")):
            gap, dv, p = _slot(inp, slot, ahead, exists[side])
            out[:, _COL[f"{side}_{name}_gap_m"]] = gap
            out[:, _COL[f"{side}_{name}_dv_mps"]] = dv
            out[:, _COL[f"{side}_{name}_present"]] = p
        out[:, _COL[f"{side}_alongside_present"]] = inp.slots[along].present.astype(bool) & exists[side]
    return out.astype(np.float32)


def feature_inputs_from_observation(obs: Observation) -> FeatureInputs:
    """The ``FeatureInputs`` (n = 1) of a live observation."""
    e = obs.ego
    lane = obs.lanes.ego_lane

    def a(v: float) -> np.ndarray:
        return np.array([v], dtype=np.float64)

    slots = {}
    for slot in Slot:
        v = obs.neighbour(slot)
        slots[slot] = SlotArrays(x_m=a(v.x_m if v else 0.0), vx_mps=a(v.vx_mps if v else 0.0),
                                 length_m=a(v.length_m if v else 0.0), present=np.array([v is not None]))
    return FeatureInputs(
        x_m=a(e.x_m), y_m=a(e.y_m), vx_mps=a(e.vx_mps), vy_mps=a(e.vy_mps), ax_mps2=a(e.ax_mps2),
        ay_mps2=a(e.ay_mps2), length_m=a(e.length_m), lane=np.array([lane]),
        n_lanes=np.array([obs.lanes.n_lanes]), lane_centre_y_m=a(obs.lanes.centre_y_m(lane)), slots=slots)


def from_observation(obs: Observation) -> np.ndarray:
    """Raw feature vector of one observation, shape (FEATURE_DIM,), float32."""
    row: np.ndarray = compute_features(feature_inputs_from_observation(obs))[0]
    return row


#: Scale used for 0/1 flags instead of their standard deviation: the largest std a
#: Bernoulli variable can have, so a flipped flag costs 2 units, like a 2-sigma change.
FLAG_SCALE = 0.5


@dataclass(frozen=True)
class Normaliser:
    """Per-feature standardisation ``(x - mean) / std * weight`` fitted on the knowledge base."""

    mean: np.ndarray  # (dim,)
    std: np.ndarray  # (dim,)
    weights: np.ndarray  # (dim,), 1 by default

    @classmethod
    def fit(cls, raw: np.ndarray, weights: dict[str, float] | None = None) -> Normaliser:
        """Fit on raw features (n, FEATURE_DIM).

        Continuous features use their std (floored at 1e-6 -> 1, for constant
        columns); flags use ``FLAG_SCALE``: a rare flag standardised by its tiny std
        would otherwise dominate every distance it appears in.
        """
        raw = np.asarray(raw, dtype=np.float64)
        if raw.ndim != 2 or raw.shape[1] != FEATURE_DIM or len(raw) == 0:
            raise ValueError(f"need a non-empty (n, {FEATURE_DIM}) feature matrix, got shape {raw.shape}")
        mean = raw.mean(axis=0)
        std = raw.std(axis=0)
        std = np.where(std < 1e-6, 1.0, std)
        for name in FLAG_FEATURES:
            std[_COL[name]] = FLAG_SCALE
        w = np.ones(FEATURE_DIM)
        for name, value in (weights or {}).items():
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"feature weight {name}={value}: must be finite and >= 0")
            w[col(name)] = value
        return cls(mean=mean, std=std, weights=w)

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """Normalised float32 features, same shape as ``raw`` ((dim,) or (n, dim))."""
        raw = np.asarray(raw, dtype=np.float64)
        if raw.shape[-1] != FEATURE_DIM:
            raise ValueError(f"expected {FEATURE_DIM} features in the last axis, got shape {raw.shape}")
        out: np.ndarray = ((raw - self.mean) / self.std * self.weights).astype(np.float32)
        return out

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std, "weights": self.weights,
                "names": np.array(FEATURE_NAMES)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Normaliser:
        names = tuple(str(n) for n in arrays["names"])
        if names != FEATURE_NAMES:
            raise ValueError(f"normalisation was fitted on features {names}, this code computes {FEATURE_NAMES}")
        return cls(mean=np.asarray(arrays["mean"], dtype=np.float64),
                   std=np.asarray(arrays["std"], dtype=np.float64),
                   weights=np.asarray(arrays["weights"], dtype=np.float64))
