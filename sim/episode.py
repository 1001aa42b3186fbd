"""One simulated episode: a recorded vehicle replaced by the controlled ego among replayed traffic.

Layering (docs/architecture.md): a policy picks a meta-action (:class:`client.models.Action`);
:meth:`Episode.apply` turns it into a target lane; controllers turn targets into
accelerations (IDM longitudinal, PID lateral, or the waypoint tracker on both
axes); ``sim.vehicle`` integrates; ``sim.collisions`` checks.  Each tick, at the
recording's rate (25 Hz in highD): act -> step -> collisions.

Meta-actions and lane changes (continue, abort, invalid) follow ``sim.lane_change``;
``lane_changes`` in the metrics counts how often the lane of the ego's centre changed.

IDM's leader is the nearest vehicle ahead in the ego lane and, during a lane change,
in the target lane (and any vehicle whose box overlaps the ego's laterally).

Termination: ``collision`` (first collision, with ``stop_on_collision``), then
``end_of_road`` (the ego's front reaches the end of the recorded section), then
``time_limit`` (``max_time_s`` reached, or the recording has no more frames).
Contacts that exist at the ego's initial state are not reported (they are data,
not driving).
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from client.idm import IDMParams, idm_acceleration
from client.models import RADAR_RANGE_M, Action, Observation, Waypoint
from sim.collisions import Collision, CollisionDetector
from sim.control.pid import PIDGains
from sim.control.waypoints import WaypointTracker, WaypointTrackerParams
from sim.data.highd import Recording
from sim.lane_change import LaneChange, keep_clear_ref
from sim.metrics import EpisodeMetrics, MetricsAccumulator
from sim.reactive import ReactiveAgents
from sim.sensors import neighbour_indices, observe
from sim.vehicle import VehicleLimits, VehicleState, step
from sim.world import Replay, Traffic, traffic_index

log = logging.getLogger(__name__)

INF = float("inf")
_NO_HITS = np.empty(0, dtype=np.int64)
#: Lane keeping keeps clear of boxes this close to the ego's along x [m] (a bumper gap), not
#: only of those alongside: it starts moving over before the ego draws level.
BESIDE_MARGIN_M = 2.0


@dataclass(frozen=True)
class EpisodeConfig:
    """Tunables of an episode."""

    decision_period_s: float = 1.0  # time between decisions [s]
    max_time_s: float = 60.0  # time limit [s]
    stop_on_collision: bool = True  # end the episode at the first collision
    min_road_ahead_m: float = 300.0  # ego candidates need this much road ahead of their front at start [m]
    # The episode starts at the ego's first recorded frame with this much recorded road behind its
    # rear [m]. 0 = its first frame, at the section's entry, where nothing behind it is in the
    # recording yet; >= radar_range_m = a full rear view from the first decision (``start_rows``).
    min_road_behind_m: float = 0.0
    idm: IDMParams = IDMParams()  # longitudinal control (paper's values, client/idm.py)
    pid: PIDGains = PIDGains()  # lateral control (sim/control/pid.py)
    # Lateral control while aborting a lane change: a safety manoeuvre, so the comfort
    # limits give way to firmer ones (same gains; |ay| <= 3 m/s2, jerk <= 10 m/s3).
    abort_pid: PIDGains = PIDGains(output_limit_mps2=3.0, rate_limit_mps3=10.0)
    limits: VehicleLimits = VehicleLimits()  # physical limits of the ego (sim/vehicle.py)
    waypoint_tracker: WaypointTrackerParams = WaypointTrackerParams()  # LLM-trajectory mode
    idm_guard_waypoints: bool = False  # in waypoint mode, never accelerate more than IDM allows
    lane_change_done_m: float = 0.3  # a lane change ends this close to the target centre [m]
    # Lane keeping keeps this lateral clearance [m] from the box of a vehicle alongside (its
    # centre outside the ego's width, boxes within BESIDE_MARGIN_M along x) by moving over within the lane
    # (sim.lane_change.keep_clear_ref); 0 = always the lane's centre.
    lane_keep_clearance_m: float = 0.5
    sim_rate_hz: float | None = None  # dynamics rate [Hz]; None = the recording's frame rate
    radar_range_m: float = RADAR_RANGE_M  # sensor range along x [m]
    reactive: bool = False  # replayed vehicles switch to IDM once their replay is implausible (sim.reactive)
    record_trace: bool = True  # keep the per-tick ego trace (plots, rendering)

    def __post_init__(self) -> None:
        for name in ("decision_period_s", "max_time_s", "lane_change_done_m", "radar_range_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"EpisodeConfig.{name} must be a positive finite number, got {v!r}")
        for name in ("min_road_ahead_m", "min_road_behind_m", "lane_keep_clearance_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"EpisodeConfig.{name} must be >= 0, got {v!r}")
        if self.sim_rate_hz is not None and not (math.isfinite(self.sim_rate_hz) and self.sim_rate_hz > 0):
            raise ValueError(f"EpisodeConfig.sim_rate_hz must be positive or None, got {self.sim_rate_hz!r}")


def start_rows(tracks: pd.DataFrame, min_road_behind_m: float) -> np.ndarray:
    """Row of each vehicle's start in ``tracks`` (sorted by id, then frame), in id order: its first
    row, or with ``min_road_behind_m`` > 0 its first row whose rear is that far into the recorded
    section (x = 0 at the section's entry); vehicles that never get that far have no row."""
    ids = tracks["id"].to_numpy()
    if min_road_behind_m > 0:
        rear = tracks["x_m"].to_numpy() - tracks["length_m"].to_numpy() / 2.0
        rows = np.flatnonzero(rear >= min_road_behind_m)
    else:
        rows = np.arange(len(ids))
    _, first = np.unique(ids[rows], return_index=True)
    return rows[first]


@dataclass(frozen=True)
class DecisionOutcome:
    """What one decision period (one :meth:`Episode.apply`) did."""

    ticks: int  # dynamics steps run
    collisions: tuple[Collision, ...]  # collisions that began during the period
    invalid_action: bool  # a lane change towards a lane that does not exist (run as LK)
    lane_change_started: bool
    done: bool
    termination: str | None
    speed_mps: float  # ego speed at the end [m/s]
    mean_speed_mps: float  # mean ego speed over the period [m/s]
    min_ttc_s: float  # minimum time to collision to the leader [s]; inf when not closing in
    min_thw_s: float  # minimum time headway to the leader [s]; inf when no leader
    lane_change_aborted: bool = False  # the opposite action during a lane change
    time_s: float = 0.0  # episode time at the end [s]
    target_lane: int = 0  # target lane after the action


@dataclass
class _Trace:
    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)
    vx_mps: list[float] = field(default_factory=list)
    vy_mps: list[float] = field(default_factory=list)
    ax_mps2: list[float] = field(default_factory=list)
    ay_mps2: list[float] = field(default_factory=list)
    target_lane: list[int] = field(default_factory=list)

    def add(self, t: float, ego: VehicleState, target_lane: int) -> None:
        self.t_s.append(t)
        self.x_m.append(ego.x_m)
        self.y_m.append(ego.y_m)
        self.vx_mps.append(ego.vx_mps)
        self.vy_mps.append(ego.vy_mps)
        self.ax_mps2.append(ego.ax_mps2)
        self.ay_mps2.append(ego.ay_mps2)
        self.target_lane.append(target_lane)


class Episode:
    """Replay of ``recording`` with vehicle ``ego_id`` replaced by the controlled ego."""

    def __init__(self, recording: Recording, ego_id: int, config: EpisodeConfig = EpisodeConfig()) -> None:
        if ego_id not in recording.vehicles.index:
            raise ValueError(f"ego_id {ego_id} is not a vehicle of recording {recording.recording_id}")
        self.recording = recording
        self.recording_id = int(recording.recording_id)
        self.ego_id = int(ego_id)
        self.config = config
        self.direction = int(recording.vehicles["drivingDirection"].loc[ego_id])
        cw = recording.carriageways[self.direction]
        self.road = cw.road
        self.road_end_m = float(cw.x_extent_m)

        track = recording.track(ego_id)
        start = start_rows(track, config.min_road_behind_m)
        if len(start) == 0:
            raise ValueError(f"vehicle {ego_id} of recording {recording.recording_id} never has "
                             f"{config.min_road_behind_m:g} m of recorded road behind it (min_road_behind_m)")
        first = track.iloc[int(start[0])]
        self.first_frame = int(first["frame"])
        self.ego = VehicleState(
            x_m=float(first["x_m"]), y_m=float(first["y_m"]), vx_mps=max(0.0, float(first["vx_mps"])),
            vy_mps=float(first["vy_mps"]), ax_mps2=float(first["ax_mps2"]), ay_mps2=float(first["ay_mps2"]),
            length_m=float(first["length_m"]), width_m=float(first["width_m"]))
        index = traffic_index(recording, self.direction)
        fps = recording.frame_rate_hz
        last_frame = min(index.last_frame, self.first_frame + int(math.ceil(config.max_time_s * fps - 1e-9)))
        self.replay = Replay(recording, self.direction, self.first_frame, max(last_frame, self.first_frame),
                             exclude_id=self.ego_id, sim_rate_hz=config.sim_rate_hz)
        self.dt_s = self.replay.dt_s
        self.ticks_per_decision = max(1, int(round(config.decision_period_s * self.replay.sim_rate_hz)))
        self._max_ticks = int(round(config.max_time_s * self.replay.sim_rate_hz))

        self.tick = 0
        self.time_s = 0.0
        self.done = False
        self.termination: str | None = None
        self._lc = LaneChange(self.road, self.ego.y_m, config.pid, config.abort_pid, config.lane_change_done_m)
        self._detector = CollisionDetector(self.road.markings_y_m[0], self.road.markings_y_m[-1])
        # Per-row sums of half sizes with the ego's, for the overlap and gap tests of every tick.
        self._half_len_all = (self.replay.column("length_m") + self.ego.length_m) / 2.0
        self._half_wid_all = (self.replay.column("width_m") + self.ego.width_m) / 2.0
        self._near_len_all = self._half_len_all + BESIDE_MARGIN_M  # lane keeping's clearance
        self._reactive = ReactiveAgents(config.idm) if config.reactive else None
        # Lane keeping's clearance: bounds on the ego centre's y set by _scan [m] (no bound: -inf, inf).
        self._clear_min_m, self._clear_max_m = -INF, INF
        self._traffic = self.replay.at(0)
        hits = self._scan()
        self._detector.check(self.ego, self._traffic, 0.0, hits)  # prime: contacts at the start are not reported

        self._x0_m = self.ego.x_m
        self._collisions: list[Collision] = []
        self._acc = MetricsAccumulator()
        self._decisions = 0
        self._invalid = 0
        self._trace = _Trace() if config.record_trace else None
        if self._trace is not None:
            self._trace.add(0.0, self.ego, self.target_lane)
        self.plans: list[tuple[float, tuple[Waypoint, ...]]] = []  # (time given [s], waypoints)
        if self.replay.last_tick == 0:
            self._finish("time_limit")

    def fork(self) -> Episode:
        """An independent copy of the episode now, for counterfactual rollouts (``sim.labels``).

        The replay (read-only arrays) is shared; the ego, its controllers, the collision
        detector and the counters are copied, so stepping the fork leaves this episode as it
        was.  The fork keeps no trace (it is not a run anyone plots).
        """
        other = copy.copy(self)
        other.ego = copy.copy(self.ego)
        other._lc = self._lc.copy()
        other._detector = self._detector.copy()
        other._collisions = list(self._collisions)
        other._acc = self._acc.copy()
        other._reactive = self._reactive.copy() if self._reactive is not None else None
        other.plans = list(self.plans)
        other._trace = None
        return other

    # ------------------------------------------------------------------ sensing
    def traffic(self) -> Traffic:
        """The replayed vehicles now (views: do not modify)."""
        return self._traffic

    def observe(self) -> Observation:
        """The paper's radar: 8 neighbour slots within the radar range, lanes (with the target lane
        of a change under way), ego state."""
        changing_to = self._lc.target_lane if self._lc.in_progress else None
        # The recorded section starts at x = 0 (road frame): nothing behind it is in the replay yet.
        behind = self.ego.x_m if self.ego.x_m < self.config.radar_range_m else None
        return observe(self.ego, self._traffic, self.road, self.time_s, self.config.radar_range_m, changing_to,
                       behind, returning=self._lc.aborted_lane is not None)

    def neighbour_ids(self) -> dict[str, int]:
        """Vehicle id in each occupied neighbour slot (``sim.sensors``: highD's, a vehicle astride a
        marking beside the ego alongside), by slot name."""
        idx = neighbour_indices(self.ego, self._traffic, self.road, self.lane, self.config.radar_range_m)
        return {slot.value: int(self._traffic.ids[i]) for slot, i in idx.items()}

    @property
    def n_lanes(self) -> int:
        return self.road.n_lanes

    @property
    def lane(self) -> int:
        """Lane of the ego's centre (0 = leftmost)."""
        return self._lc.lane

    @property
    def target_lane(self) -> int:
        return self._lc.target_lane

    @property
    def lane_change_in_progress(self) -> bool:
        return self._lc.in_progress

    def valid_actions(self) -> tuple[Action, ...]:
        """The meta-actions that are not invalid now (``sim.lane_change``)."""
        return self._lc.valid_actions()

    # ------------------------------------------------------------------ acting
    def apply(self, action: Action, waypoints: Sequence[Waypoint] | None = None,
              on_tick: Callable[[Episode], None] | None = None) -> DecisionOutcome:
        """Run one decision period with ``action`` (and, in the LLM-trajectory mode, ``waypoints``:
        absolute road-frame positions at ``t_s`` after now, followed on both axes).

        ``on_tick`` is called after every tick (rendering); None costs nothing.
        """
        if self.done:
            raise RuntimeError(f"episode is over ({self.termination}); start a new one")
        if not isinstance(action, Action):
            raise ValueError(f"action must be an Action (LLC, RLC, LK), got {action!r}")
        cmd = self._lc.command(action)
        self._decisions += 1
        self._invalid += int(cmd.invalid)
        tracker = None
        if waypoints is not None:
            tracker = WaypointTracker(waypoints, self.ego.x_m, self.ego.y_m, self.config.waypoint_tracker,
                                      pid=self._lc.pid)
            self.plans.append((self.time_s, tuple(waypoints)))
        n_coll = len(self._collisions)
        sum_vx = 0.0
        min_ttc = min_thw = INF
        ticks = 0
        while ticks < self.ticks_per_decision and not self.done:
            ttc, thw = self._tick(tracker, ticks * self.dt_s)
            ticks += 1
            sum_vx += self.ego.vx_mps
            min_ttc = min(min_ttc, ttc)
            min_thw = min(min_thw, thw)
            if on_tick is not None:
                on_tick(self)
        return DecisionOutcome(
            ticks=ticks, collisions=tuple(self._collisions[n_coll:]), invalid_action=cmd.invalid,
            lane_change_started=cmd.started, done=self.done, termination=self.termination,
            speed_mps=self.ego.vx_mps, mean_speed_mps=sum_vx / ticks if ticks else self.ego.vx_mps,
            min_ttc_s=min_ttc, min_thw_s=min_thw, lane_change_aborted=cmd.aborted, time_s=self.time_s,
            target_lane=self.target_lane)

    def _scan(self) -> np.ndarray:
        """One vectorised pass over the traffic now: sets the leader (``_leader``, ``_gap_m``) and
        lane keeping's clearance bounds (``_clear_min_m``, ``_clear_max_m``), and returns the
        indices of the boxes that overlap the ego.

        Same semantics as :func:`sim.collisions.overlaps` and :func:`sim.sensors.leader_index`
        (the tests check both against each other), with the half sizes precomputed.
        """
        tr, ego = self._traffic, self.ego
        self._clear_min_m, self._clear_max_m = -INF, INF
        if self._reactive is not None and len(self._reactive):  # agents joined: rows no longer the replay's
            if len(tr) == 0:
                self._leader, self._gap_m = -1, INF
                return _NO_HITS
            half_len = (tr.length_m + ego.length_m) / 2.0
            half_wid = (tr.width_m + ego.width_m) / 2.0
            near_len = half_len + BESIDE_MARGIN_M
        else:
            lo, hi = self.replay.rows_at(self.tick)
            if hi == lo:
                self._leader, self._gap_m = -1, INF
                return _NO_HITS
            half_len, half_wid = self._half_len_all[lo:hi], self._half_wid_all[lo:hi]
            near_len = self._near_len_all[lo:hi]
        dx = tr.x_m - ego.x_m
        dy = tr.y_m - ego.y_m
        abs_dx = np.abs(dx)
        lateral = np.abs(dy) < half_wid
        hits = lateral & (abs_dx < half_len)
        lane = tr.lane
        ego_lane, target = self._lc.lane, self._lc.target_lane
        clearance = self.config.lane_keep_clearance_m
        if clearance > 0.0 and not self._lc.in_progress:  # lane keeping only
            near = abs_dx < near_len
            if near.any():  # rarely more than a few: plain floats from here (the hot path)
                half_w = ego.width_m / 2.0
                for k in np.flatnonzero(near).tolist():
                    d = float(dy[k])
                    if d < -half_w:  # beside, below in y (its centre outside the ego's width: not a leader)
                        self._clear_min_m = max(self._clear_min_m, float(tr.y_m[k] + half_wid[k]) + clearance)
                    elif d > half_w:
                        self._clear_max_m = min(self._clear_max_m, float(tr.y_m[k] - half_wid[k]) - clearance)
        follow = lateral | (lane == ego_lane)
        if target != ego_lane:
            follow |= lane == target
        gap = np.where(follow & (dx > 0.0), dx - half_len, INF)
        i = int(gap.argmin())
        g = float(gap[i])
        self._leader, self._gap_m = (i, g) if g != INF else (-1, INF)
        return np.flatnonzero(hits) if hits.any() else _NO_HITS

    def _tick(self, tracker: WaypointTracker | None, tau_s: float) -> tuple[float, float]:
        """act -> step -> collisions; returns (TTC, THW) to the leader after the step."""
        ego, cfg, dt = self.ego, self.config, self.dt_s
        tr = self._traffic
        # act
        if self._leader >= 0:
            a_idm = idm_acceleration(ego.vx_mps, self._gap_m, float(tr.vx_mps[self._leader]), cfg.idm)
        else:
            a_idm = idm_acceleration(ego.vx_mps, None, None, cfg.idm)
        if tracker is None:
            ax = a_idm
            ref = None
            if self._clear_min_m != -INF or self._clear_max_m != INF:
                lane, half_w = self._lc.target_lane, ego.width_m / 2.0
                m = self.road.markings_y_m
                ref = keep_clear_ref(self.road.centres_y_m[lane], m[lane] + half_w, m[lane + 1] - half_w,
                                     self._clear_min_m, self._clear_max_m)
            ay = self._lc.lateral(ego.y_m, ego.vy_mps, dt, ref)
        else:
            ax, ay = tracker.command(tau_s, ego.x_m, ego.y_m, ego.vx_mps, ego.vy_mps, dt)
            if cfg.idm_guard_waypoints:
                ax = min(ax, a_idm)
        prev_ax, prev_ay = ego.ax_mps2, ego.ay_mps2
        # step
        step(ego, ax, ay, dt, cfg.limits)
        self.tick += 1
        self.time_s = self.tick * dt
        self._traffic = tr = self.replay.at(self.tick)
        if self._reactive is not None:
            self._traffic = tr = self._reactive.apply(tr, ego, self.time_s, dt)
        self._lc.observe(ego.y_m)  # lanes first: the leader search below needs them
        # collisions (and the leader for the next tick, in the same pass)
        hits = self._scan()
        new = self._detector.check(ego, tr, self.time_s, hits)
        if new:
            self._collisions.extend(new)
        ttc = thw = INF
        if self._leader >= 0:
            gap = self._gap_m
            closing = ego.vx_mps - float(tr.vx_mps[self._leader])
            if gap <= 0.0:
                ttc = thw = 0.0
            else:
                if closing > 0.0:
                    ttc = gap / closing
                if ego.vx_mps > 0.0:
                    thw = gap / ego.vx_mps
        # the first step's "previous" acceleration is the recorded one: no jerk of the ego's own
        jerk = max(abs(ego.ax_mps2 - prev_ax), abs(ego.ay_mps2 - prev_ay)) / dt if self.tick > 1 else None
        self._acc.tick(ego.vx_mps, ego.ax_mps2, ego.ay_mps2, ttc, thw, jerk)
        if self._trace is not None:
            self._trace.add(self.time_s, ego, self.target_lane)
        # termination
        if new and cfg.stop_on_collision:
            self._finish("collision")
        elif ego.x_m + ego.length_m / 2.0 >= self.road_end_m:
            self._finish("end_of_road")
        elif self.tick >= self._max_ticks or self.tick >= self.replay.last_tick:
            self._finish("time_limit")
        return ttc, thw

    def _finish(self, termination: str) -> None:
        self.done = True
        self.termination = termination

    # ------------------------------------------------------------------ results
    def metrics(self) -> EpisodeMetrics:
        """Metrics so far (final once ``done``)."""
        acc = self._acc
        return EpisodeMetrics(
            recording_id=self.recording_id, ego_id=self.ego_id, termination=self.termination,
            duration_s=self.time_s, distance_m=self.ego.x_m - self._x0_m,
            mean_speed_kmh=(acc.sum_vx / self.tick if self.tick else self.ego.vx_mps) * 3.6,
            collisions=tuple(self._collisions), lane_changes=self._lc.lane_changes,
            min_ttc_s=acc.min_ttc_s, min_thw_s=acc.min_thw_s, peak_abs_ay_mps2=acc.peak_ay,
            peak_abs_ax_mps2=acc.peak_ax, peak_jerk_mps3=acc.peak_jerk, decisions=self._decisions,
            invalid_actions=self._invalid, ticks=self.tick, near_misses=acc.near_misses,
            hard_brakes=acc.hard_brakes, takeovers=len(self.takeovers))

    @property
    def takeovers(self) -> list[tuple[int, float]]:
        """Replayed vehicles that switched to IDM (reactive mode): (vehicle id, episode time [s])."""
        return list(self._reactive.takeovers) if self._reactive is not None else []

    def trace(self) -> dict[str, np.ndarray]:
        """Per-tick ego trace (t_s, x_m, y_m, vx_mps, vy_mps, ax_mps2, ay_mps2, target_lane)."""
        if self._trace is None:
            raise ValueError("the trace was not recorded (EpisodeConfig.record_trace=False)")
        return {k: np.asarray(v) for k, v in vars(self._trace).items()}

    def recorded_ego(self) -> dict[str, np.ndarray]:
        """What the human driver of ``ego_id`` actually did (t_s, x_m, y_m, vx_mps) over the episode's frames."""
        tr = self.recording.track(self.ego_id)
        f = tr["frame"].to_numpy()
        sel = (f >= self.first_frame) & (f <= self.replay.last_frame)
        return {"t_s": (f[sel] - self.first_frame) / self.recording.frame_rate_hz,
                "x_m": tr["x_m"].to_numpy()[sel], "y_m": tr["y_m"].to_numpy()[sel],
                "vx_mps": tr["vx_mps"].to_numpy()[sel]}
