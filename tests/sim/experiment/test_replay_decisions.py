"""What the viewer shows of a decision (sim.experiment.runner._replay_decision) and the replay JSON."""

from __future__ import annotations

import json

from client.models import Action, PlanSource, Waypoint
from sim.data.highd import read_folder
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
from sim.episode import Episode, EpisodeConfig
from sim.experiment.modes import CallRecord, Decision, Mode, baseline_driver
from sim.experiment.runner import _replay_decision, run_episode
from sim.sampling import sample_episodes


def _safety(proposed: Action, executed: Action, fast: bool) -> Decision:
    return Decision(action=executed, calls=[
        CallRecord("decide", 1.0, 1.0, proposed),
        CallRecord("safety-check", 1.0, 2.0, proposed, source=PlanSource.LLM, reason="gap 12 m",
                   executed=executed, fast_path=fast)])


def test_a_vetoed_lane_change_shows_what_was_proposed_and_what_ran() -> None:
    d = _replay_decision(1.0, _safety(Action.LLC, Action.LK, fast=False))
    assert (d.action, d.executed, d.verdict, d.source, d.reason) == ("LLC", "LK", "veto", "llm", "gap 12 m")
    assert _replay_decision(1.0, _safety(Action.RLC, Action.RLC, fast=False)).verdict == "agree"
    assert _replay_decision(1.0, _safety(Action.LK, Action.LK, fast=True)).verdict == "fast path"
    assert _replay_decision(1.0, _safety(Action.LK, Action.RLC, fast=False)).verdict == "abort"
    # The RL aborts an LLC under way (proposes RLC) and the layer refuses: the LLC goes on.
    refused = CallRecord("safety-check", 1.0, 2.0, Action.RLC, executed=Action.LLC, fast_path=False,
                         changing=Action.LLC)
    assert refused.verdict == "abort refused"
    assert CallRecord("safety-check", 1.0, 2.0, Action.LK, executed=Action.RLC, fast_path=False,
                      changing=Action.LLC).verdict == "abort"


def test_the_safety_shares_count_llm_consultations_apart_from_deterministic_answers() -> None:
    from sim.experiment.table import _shares

    def check(proposed: Action, executed: Action, source: PlanSource, fast: bool = False,
              llm: Action | None = None) -> CallRecord:
        return CallRecord("safety-check", 1.0, 2.0, proposed, source=source, executed=executed, fast_path=fast,
                          llm_action=llm)

    calls = [check(Action.LK, Action.LK, PlanSource.RETRIEVAL, fast=True),
             check(Action.LLC, Action.LLC, PlanSource.LLM, llm=Action.LLC),  # the judge agreed, it ran
             check(Action.RLC, Action.LK, PlanSource.LLM, llm=Action.LK),  # vetoed
             check(Action.LK, Action.RLC, PlanSource.RETRIEVAL),  # a change under way aborted, no LLM
             check(Action.LLC, Action.LLC, PlanSource.RETRIEVAL)]  # a change under way goes on, no LLM
    shares = _shares(calls)
    assert (shares["safety_calls"], shares["llm_consulted"], shares["aborts"]) == (5, 2, 1)
    assert shares["llm_agreed_share"] == shares["lane_changes_allowed_share"] == 0.5
    assert shares["fast_path_share"] == 0.2


def test_a_plan_carries_its_waypoints_and_reason() -> None:
    wps = tuple(Waypoint(t_s=t, x_m=10.0 * t, y_m=1.0 + t) for t in (1.0, 2.0, 3.0))
    dec = Decision(action=Action.LLC, waypoints=wps, calls=[
        CallRecord("decide", 2.0, 1.0, Action.LLC),
        CallRecord("plan", 2.0, 800.0, Action.LLC, source=PlanSource.LLM, reason="LLC: left lane faster",
                   waypoints=wps)])
    d = _replay_decision(2.0, dec)
    assert d.waypoints == [(10.0, 2.0), (20.0, 3.0), (30.0, 4.0)] and d.reason.startswith("LLC")
    assert d.verdict == ""


def test_an_episode_replay_samples_the_scene_and_every_decision() -> None:
    rec = read_folder(SAMPLE_DIR, [HELDOUT_IDS[0]])[0]
    (_, ego), = sample_episodes([rec], 1, seed=0)
    ep = Episode(rec, ego, EpisodeConfig(max_time_s=10.0))
    res = run_episode(ep, baseline_driver(Mode.MOBIL), Mode.MOBIL, replay=True)
    rp = res.replay
    assert rp is not None and len(rp.decisions) == res.metrics.decisions
    assert len(rp.times_s) == len(rp.ego_xy_m) == len(rp.traffic) and rp.times_s[0] == 0.0
    assert abs(rp.times_s[1] - rp.times_s[0] - rp.dt_s) < 1e-9 and rp.termination == ep.termination
    assert all(vid in rp.sizes_m for sample in rp.traffic for vid, _, _ in sample)
    j = json.loads(json.dumps(rp.to_json()))
    assert len(j["t"]) == len(rp.times_s) and j["decisions"][0]["executed"] in {"LK", "LLC", "RLC"}
    assert run_episode(Episode(rec, ego, EpisodeConfig(max_time_s=10.0)), baseline_driver(Mode.MOBIL),
                       Mode.MOBIL).replay is None
