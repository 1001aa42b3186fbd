"""Observation -> fixed-size normalised vector for the DQN (training and serving alike).

The same :func:`encode` turns a :class:`client.models.Observation` into the network's
input whether it comes from the simulator (``sim.episode.Episode.observe()``) during
training or from an HTTP request at serving time, so the two can never drift apart.

Layout (``OBS_DIM`` = 37 float32 values, every one in [-1, 1]):

* ego (7): lateral offset from its lane centre / lane width, lane index / (n_lanes - 1),
  vx / VX_SCALE, vy / VY_SCALE, ax / AX_SCALE, left lane exists, right lane exists;
* for each of the six front/rear slots (preceding, following, left_preceding,
  left_following, right_preceding, right_following), 4 values: present, bumper gap /
  radar range (1 when empty), relative speed (other - ego) / DV_SCALE (0 when empty),
  and the closing rate / gap = 1 / TTC scaled by TTC_REF_S (0 when opening or empty);
* for each alongside slot (left, right), 3 values: present, longitudinal centre offset
  / ALONGSIDE_SCALE, relative speed / DV_SCALE.

Where an adjacent lane does not exist its slots read as empty; the "lane exists"
flags tell the network (and :func:`action_mask` the decision rule) that the lane
change is impossible.

Unknown space is not an empty lane: when the sensors see less far back than the radar's range
(``Observation.visible_behind_m``, a simulator at the start of a recorded section) an adjacent
lane's empty rear slot reads as the phantom follower of ``service.occlusion`` (a car at the edge
of the view at that lane's speed), the one the gap rule's prediction assumes.  The layout and
scales are unchanged, so ``obs-v1`` checkpoints trained before read it as a car close behind; on
the congested family with the episode starting at the section's entry it took the shipped DQN
from 8 at-fault collisions to 2 in 100 episodes (README, robustness).  The ego lane's own rear slot
stays as seen: the policy does not change lanes into it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from client.models import ACTION_ORDER, RADAR_RANGE_M, Observation, Slot, SurroundingVehicle
from service.occlusion import phantom_follower

OBS_VERSION = "obs-v1"
"""Identifier of the layout and scales below; stored in every checkpoint."""


@dataclass(frozen=True)
class Normalisation:
    """Fixed scales of the encoding (stored in checkpoints; a change needs a new OBS_VERSION)."""

    vx_scale_mps: float = 50.0  # ego vx / this, clipped to [0, 1] (180 km/h)
    vy_scale_mps: float = 4.0  # lateral velocity during a lane change is ~1-2 m/s
    ax_scale_mps2: float = 5.0  # IDM's comfortable deceleration range
    gap_scale_m: float = RADAR_RANGE_M  # an empty slot reads as the radar's full range
    dv_scale_mps: float = 20.0  # relative speeds beyond +-72 km/h are clipped
    ttc_ref_s: float = 1.0  # inverse-TTC feature = ttc_ref / TTC, clipped to [0, 1]
    alongside_scale_m: float = 10.0  # longitudinal centre offset of an alongside vehicle
    min_gap_m: float = 0.5  # floor of the gap in the inverse-TTC, avoids division by ~0


NORMALISATION = Normalisation()

_FRONT_REAR_SLOTS: tuple[tuple[Slot, bool], ...] = (
    # (slot, is_ahead)
    (Slot.PRECEDING, True),
    (Slot.FOLLOWING, False),
    (Slot.LEFT_PRECEDING, True),
    (Slot.LEFT_FOLLOWING, False),
    (Slot.RIGHT_PRECEDING, True),
    (Slot.RIGHT_FOLLOWING, False),
)
_ALONGSIDE_SLOTS: tuple[Slot, ...] = (Slot.LEFT_ALONGSIDE, Slot.RIGHT_ALONGSIDE)
#: The adjacent lanes' rear slots an unseen rear fills with a phantom, each with its lane's front slot.
_PHANTOM_SLOTS: dict[Slot, Slot] = {Slot.LEFT_FOLLOWING: Slot.LEFT_PRECEDING,
                                    Slot.RIGHT_FOLLOWING: Slot.RIGHT_PRECEDING}
_EGO_DIM = 7
OBS_DIM = _EGO_DIM + 4 * len(_FRONT_REAR_SLOTS) + 3 * len(_ALONGSIDE_SLOTS)
"""Length of the vector :func:`encode` returns."""

FEATURE_NAMES: tuple[str, ...] = (
    "ego_lane_offset", "ego_lane_index", "ego_vx", "ego_vy", "ego_ax", "left_lane_exists",
    "right_lane_exists",
    *(f"{s.value}_{f}" for s, _ in _FRONT_REAR_SLOTS for f in ("present", "gap", "dv", "inv_ttc")),
    *(f"{s.value}_{f}" for s in _ALONGSIDE_SLOTS for f in ("present", "dx", "dv")),
)


def _clip(v: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return lo if v < lo else hi if v > hi else v


def _front_rear(v: SurroundingVehicle | None, obs: Observation, ahead: bool,
                n: Normalisation) -> tuple[float, float, float, float]:
    if v is None:
        return 0.0, 1.0, 0.0, 0.0
    ego = obs.ego
    half_lengths = (v.length_m + ego.length_m) / 2.0
    gap_m = (v.x_m - ego.x_m if ahead else ego.x_m - v.x_m) - half_lengths
    dv = v.vx_mps - ego.vx_mps
    # Closing speed: ego faster than the one ahead, or the one behind faster than the ego.
    closing_mps = -dv if ahead else dv
    inv_ttc = closing_mps * n.ttc_ref_s / max(gap_m, n.min_gap_m) if closing_mps > 0.0 else 0.0
    return 1.0, _clip(gap_m / n.gap_scale_m), _clip(dv / n.dv_scale_mps), _clip(inv_ttc, 0.0, 1.0)


def encode(obs: Observation, norm: Normalisation = NORMALISATION, phantom_rear: bool = True) -> np.ndarray:
    """The observation as a float32 vector of shape ``(OBS_DIM,)``, values in [-1, 1]; without
    ``phantom_rear`` an unseen rear reads as empty (as before 2026-12-24, for comparisons)."""
    lanes = obs.lanes
    ego = obs.ego
    lane = lanes.ego_lane
    lane_w_m = lanes.markings_y_m[lane + 1] - lanes.markings_y_m[lane]
    has_left = lane > 0
    has_right = lane < lanes.n_lanes - 1
    out = [
        _clip((ego.y_m - lanes.centre_y_m(lane)) / lane_w_m),
        lane / (lanes.n_lanes - 1) if lanes.n_lanes > 1 else 0.0,
        _clip(ego.vx_mps / norm.vx_scale_mps, 0.0, 1.0),
        _clip(ego.vy_mps / norm.vy_scale_mps),
        _clip(ego.ax_mps2 / norm.ax_scale_mps2),
        float(has_left),
        float(has_right),
    ]
    by_slot = {v.slot: v for v in obs.surrounding}
    if phantom_rear:  # phantom_follower says whether the view behind is short (None when it is not)
        for rear, front in _PHANTOM_SLOTS.items():
            if rear not in by_slot and (phantom := phantom_follower(obs, rear, by_slot.get(front))) is not None:
                by_slot[rear] = phantom
    for slot, ahead in _FRONT_REAR_SLOTS:
        exists = has_left if slot.value.startswith("left") else has_right if slot.value.startswith("right") else True
        out.extend(_front_rear(by_slot.get(slot) if exists else None, obs, ahead, norm))
    for slot in _ALONGSIDE_SLOTS:
        exists = has_left if slot is Slot.LEFT_ALONGSIDE else has_right
        v = by_slot.get(slot) if exists else None
        if v is None:
            out.extend((0.0, 0.0, 0.0))
        else:
            out.extend((1.0, _clip((v.x_m - ego.x_m) / norm.alongside_scale_m),
                        _clip((v.vx_mps - ego.vx_mps) / norm.dv_scale_mps)))
    return np.asarray(out, dtype=np.float32)


def action_mask(obs: Observation) -> np.ndarray:
    """Boolean mask over ``ACTION_ORDER``: False where the target lane does not exist."""
    return np.array([obs.lanes.target_lane(a) is not None for a in ACTION_ORDER], dtype=bool)


def normalisation_config(norm: Normalisation = NORMALISATION) -> dict[str, float]:
    """The scales as a plain dict, for checkpoints."""
    return asdict(norm)


if len(FEATURE_NAMES) != OBS_DIM:  # pragma: no cover - guards edits of the layout
    raise RuntimeError("FEATURE_NAMES and OBS_DIM disagree")
