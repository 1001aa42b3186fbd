"""Reactive agents: replayed vehicles that switch to IDM once their replay stops being plausible.

A replayed car follows its recorded track whatever the ego does.  Once the ego drives
differently from the recorded human (slower, or into another lane), a recorded
follower may drive straight into it: "rear-ended by a replayed car", a collision no
human there would have had.  In reactive mode (``EpisodeConfig.reactive``, as nuPlan's
and Waymax's IDM agents) a replayed vehicle *takes over* from its replay when

* it is behind a *leader* (the ego, or a vehicle that already took over) whose lateral
  band it occupies, or enters within ``LOOKAHEAD_S`` at their relative lateral speed (it
  would hit it, it is merging in behind it, or the ego is changing into its lane), and
* its bumper gap to that leader is below IDM's desired gap ``s*(v, v - v_leader)``
  (``client.idm.desired_gap_m``): a human there would already be braking;

or when it is *beside* a leader, the two boxes overlapping along the road, and its recorded
lateral motion brings it into the leader's band within ``LOOKAHEAD_S``: a recorded lane change
into the side of the ego, which a human there would have called off (otherwise a cut-in,
``sim.collisions``).

From then on it drives IDM (the ego's parameters, its own speed at takeover as the desired
speed) behind the nearest leader in its
lateral band (the ego, another agent or a replayed car), keeps its lateral position
(no lane changes: the recorded lane changes are what the replay stopped being
plausible for), and is removed once it is far behind the ego.  The cascade is built in:
a vehicle behind an agent can take over in turn.  Takeovers are recorded (vehicle id,
episode time [s]).

Off (the default) the replay is untouched and costs nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from client.idm import IDMParams, idm_acceleration
from sim.vehicle import VehicleState
from sim.world import Traffic

#: Agents more than this far behind the ego [m] are dropped: beyond the radar, they matter to nobody.
DROP_BEHIND_M = 300.0
#: A replayed vehicle whose recorded lateral motion brings it into a leader's band within this time
#: [s] counts as in the band: a recorded merge into the gap behind the ego is what a human there
#: would not have done.
LOOKAHEAD_S = 1.0


@dataclass
class _Agent:
    x_m: float
    y_m: float  # kept from the takeover: an agent does not change lanes
    vx_mps: float
    length_m: float
    width_m: float
    lane: int
    idm: IDMParams  # the ego's parameters with the agent's own desired speed (its speed at takeover)
    ax_mps2: float = 0.0  # its IDM acceleration of the last step [m/s2]


class ReactiveAgents:
    """The vehicles of one episode that took over from their replay (module docstring)."""

    def __init__(self, idm: IDMParams) -> None:
        self.idm = idm
        self._agents: dict[int, _Agent] = {}
        self.takeovers: list[tuple[int, float]] = []  # (vehicle id, episode time [s])

    def copy(self) -> ReactiveAgents:
        other = ReactiveAgents(self.idm)
        other._agents = {i: replace(a) for i, a in self._agents.items()}
        other.takeovers = list(self.takeovers)
        return other

    def __len__(self) -> int:
        return len(self._agents)

    def apply(self, replayed: Traffic, ego: VehicleState, time_s: float, dt_s: float) -> Traffic:
        """The traffic of this tick: ``replayed`` with the agents advanced one step by IDM, and the
        vehicles whose replay became implausible taken over."""
        if self._agents:
            self._advance(replayed, ego, dt_s)
        self._take_over(replayed, ego, time_s)
        if not self._agents:
            return replayed
        return self._merge(replayed)

    # ------------------------------------------------------------------ internals
    def _leaders_ahead(self, x: float, y: float, width: float, replayed: Traffic, ego: VehicleState,
                       self_id: int) -> tuple[float, float] | None:
        """(bumper gap [m], speed [m/s]) of the nearest vehicle ahead in the lateral band of a vehicle
        at (x, y); None when there is none.  Agents are seen where they are simulated."""
        best: tuple[float, float] | None = None

        def consider(ox: float, oy: float, ov: float, olen: float, owid: float, half_len: float) -> None:
            nonlocal best
            if ox > x and abs(oy - y) < (owid + width) / 2.0:
                gap = ox - x - half_len - olen / 2.0
                if best is None or gap < best[0]:
                    best = (gap, ov)

        me = self._agents[self_id]
        half = me.length_m / 2.0
        consider(ego.x_m, ego.y_m, ego.vx_mps, ego.length_m, ego.width_m, half)
        for i, a in self._agents.items():
            if i != self_id:
                consider(a.x_m, a.y_m, a.vx_mps, a.length_m, a.width_m, half)
        ahead = (replayed.x_m > x) & (np.abs(replayed.y_m - y) < (replayed.width_m + width) / 2.0)
        ahead &= ~np.isin(replayed.ids, list(self._agents))
        if ahead.any():
            gaps = replayed.x_m[ahead] - x - half - replayed.length_m[ahead] / 2.0
            j = int(np.argmin(gaps))
            if best is None or float(gaps[j]) < best[0]:
                best = (float(gaps[j]), float(replayed.vx_mps[ahead][j]))
        return best

    def _advance(self, replayed: Traffic, ego: VehicleState, dt_s: float) -> None:
        # Accelerations first, from the same instant for every agent; then the step.
        acc = {}
        for i, a in self._agents.items():
            lead = self._leaders_ahead(a.x_m, a.y_m, a.width_m, replayed, ego, i)
            acc[i] = idm_acceleration(a.vx_mps, lead[0] if lead else None, lead[1] if lead else None, a.idm)
        for i, a in list(self._agents.items()):
            a.ax_mps2 = acc[i] if a.vx_mps > 0.0 or acc[i] > 0.0 else 0.0
            a.vx_mps = max(0.0, a.vx_mps + acc[i] * dt_s)
            a.x_m += a.vx_mps * dt_s
            if a.x_m < ego.x_m - DROP_BEHIND_M:
                del self._agents[i]

    def _take_over(self, replayed: Traffic, ego: VehicleState, time_s: float) -> None:
        if len(replayed) == 0:
            return
        p = self.idm
        leaders = [(ego.x_m, ego.y_m, ego.vx_mps, ego.vy_mps, ego.length_m, ego.width_m)]
        leaders += [(a.x_m, a.y_m, a.vx_mps, 0.0, a.length_m, a.width_m) for a in self._agents.values()]
        free = ~np.isin(replayed.ids, list(self._agents)) if self._agents else np.ones(len(replayed), bool)
        x, y, v = replayed.x_m, replayed.y_m, replayed.vx_mps
        # Not beyond the drop distance: such an agent would be dropped at the next step and its
        # replay taken over again behind the agent ahead of it, every step.
        free &= x > ego.x_m - DROP_BEHIND_M
        while leaders:
            lx, ly, lv, lvy, llen, lwid = leaders.pop()
            # In the leader's lateral band now or within LOOKAHEAD_S: a recorded merge into its lane,
            # or the ego's own lane change into the vehicle's.
            dy0 = y - ly
            dy1 = dy0 + (replayed.vy_mps - lvy) * LOOKAHEAD_S
            band = (replayed.width_m + lwid) / 2.0  # centre distance across the road below which boxes overlap
            lateral = (np.minimum(np.abs(dy0), np.abs(dy1)) < band) | (np.sign(dy0) != np.sign(dy1))
            gap = lx - x - (llen + replayed.length_m) / 2.0
            s_star = p.s0_m + np.maximum(0.0, v * p.time_headway_s
                                         + v * (v - lv) / (2.0 * math.sqrt(p.a_max_mps2 * p.b_safe_mps2)))
            behind = (x < lx) & (gap < s_star)
            # Beside it (ahead of its centre, the boxes overlapping along the road), outside its band
            # and closing in sideways: its recorded lane change would cut into the leader's side.
            beside = (x >= lx) & (x - lx < (llen + replayed.length_m) / 2.0) & (np.abs(dy0) >= band) & \
                     (np.abs(dy1) < np.abs(dy0))
            for j in np.flatnonzero(free & lateral & (behind | beside)):
                vid = int(replayed.ids[j])
                agent = _Agent(float(x[j]), float(y[j]), float(v[j]), float(replayed.length_m[j]),
                               float(replayed.width_m[j]), int(replayed.lane[j]),
                               replace(p, v0_mps=max(float(v[j]), 1.0)))
                self._agents[vid] = agent
                self.takeovers.append((vid, time_s))
                free[j] = False
                # A new agent is a leader too: the vehicle behind it may have to react in turn.
                leaders.append((agent.x_m, agent.y_m, agent.vx_mps, 0.0, agent.length_m, agent.width_m))

    def _merge(self, replayed: Traffic) -> Traffic:
        """``replayed`` without the agents' recorded rows, plus the agents where they are simulated."""
        keep = ~np.isin(replayed.ids, list(self._agents))
        ids = np.fromiter(self._agents, dtype=np.int64, count=len(self._agents))
        agents = list(self._agents.values())

        def col(name: str, values: list[float]) -> np.ndarray:
            return np.concatenate([getattr(replayed, name)[keep], np.asarray(values, dtype=np.float64)])

        return Traffic(
            ids=np.concatenate([replayed.ids[keep], ids]),
            x_m=col("x_m", [a.x_m for a in agents]), y_m=col("y_m", [a.y_m for a in agents]),
            vx_mps=col("vx_mps", [a.vx_mps for a in agents]), vy_mps=col("vy_mps", [0.0] * len(agents)),
            length_m=col("length_m", [a.length_m for a in agents]),
            width_m=col("width_m", [a.width_m for a in agents]),
            lane=np.concatenate([replayed.lane[keep], np.asarray([a.lane for a in agents], dtype=np.int64)]),
            ax_mps2=col("ax_mps2", [a.ax_mps2 for a in agents]))
