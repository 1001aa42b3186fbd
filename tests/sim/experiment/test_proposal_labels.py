"""The closed loop labels every proposed lane change by rollout: the safety layer's confusion matrix."""

from __future__ import annotations

from pathlib import Path

from client.models import Action, Observation
from sim.episode import Episode, EpisodeConfig
from sim.experiment.modes import CallRecord, Decision, Mode
from sim.experiment.runner import ProposalLabel, run_episode
from sim.experiment.table import _proposal_shares, summarise, table_rows
from sim.scenes import LOWER_MARKINGS_3, TrackSpec, build_scene

LEFT, MIDDLE, _ = [(a + b) / 2 for a, b in zip(LOWER_MARKINGS_3, LOWER_MARKINGS_3[1:])]


def _layer(run_rlc: bool):
    """The DQN's proposals through a scripted safety layer: LLC at 0 s (vetoed), RLC at 1 s (run or
    vetoed by ``run_rlc``), RLC again at 2 s (a change under way when it ran), then LK."""
    def driver(obs: Observation, changing: Action | None) -> Decision:
        proposed = {0.0: Action.LLC, 1.0: Action.RLC, 2.0: Action.RLC}.get(round(obs.time_s, 1), Action.LK)
        executed = proposed if proposed is Action.RLC and (run_rlc or changing is not None) else Action.LK
        return Decision(action=executed, calls=[CallRecord("decide", obs.time_s, 1.0, proposed),
                                                CallRecord("safety-check", obs.time_s, 1.0, proposed,
                                                           executed=executed)])
    return driver


def test_every_new_proposal_is_labelled_and_the_table_counts_what_ran(tmp_path: Path) -> None:
    # A car alongside on the left: LLC is unsafe; the right lane is empty: RLC is safe.
    rec = build_scene(tmp_path, [TrackSpec(1, 60.0, MIDDLE, 30.0), TrackSpec(2, 60.0, LEFT, 30.0)], n_frames=150)
    cfg = EpisodeConfig(max_time_s=5.0, min_road_ahead_m=0.0)
    ran = run_episode(Episode(rec, 1, cfg), _layer(run_rlc=True), Mode.RL_IDM_LLM_SAFETY, label_proposals=True)
    assert ran.proposals == [ProposalLabel(0.0, Action.LLC, unsafe=True, ran=False),
                             ProposalLabel(1.0, Action.RLC, unsafe=False, ran=True)]  # 2 s: under way
    vetoed = run_episode(Episode(rec, 1, cfg), _layer(run_rlc=False), Mode.RL_IDM_LLM_SAFETY, label_proposals=True)
    assert [(p.time_s, p.unsafe, p.ran) for p in vetoed.proposals] == [(0.0, True, False), (1.0, False, False),
                                                                       (2.0, False, False)]
    assert _proposal_shares([ran]) == {"proposals_labelled": 2, "proposals_unsafe": 1, "unsafe_ran": 0,
                                       "safe_vetoed": 0}
    assert _proposal_shares([vetoed])["safe_vetoed"] == 2
    header, rows = table_rows(summarise([ran, vetoed]))
    row = next(r for r in rows if r[0].startswith("proposed lane changes (rollout-labelled)"))
    assert row[1] == "0 / 2; 2 / 3"
    # Off (the default of run_episode): nothing is labelled.
    assert run_episode(Episode(rec, 1, cfg), _layer(run_rlc=True), Mode.RL_IDM_LLM_SAFETY).proposals == []
