"""Checkpoints: round trip, refusal of mismatched configs, and the served policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from client.models import ACTION_ORDER, Action, DecideRequest, Observation
from service.policy import DEFAULT_CHECKPOINT, load_policy
from service.policy.checkpoint import CheckpointConfig, load_checkpoint, save_checkpoint
from service.policy.encoding import OBS_DIM, encode
from service.policy.network import NumpyQNetwork, QNetwork
from service.ports import DecisionPolicy


def _obs(lane: int = 1) -> Observation:
    """The example observation with the ego at the centre of ``lane`` (its neighbours only in lane 1, where
    the example puts them)."""
    d = DecideRequest.model_json_schema()["examples"][0]["observation"]
    m = d["lanes"]["markings_y_m"]
    return Observation.model_validate({**d, "ego": {**d["ego"], "y_m": (m[lane] + m[lane + 1]) / 2.0},
                                       "lanes": {**d["lanes"], "ego_lane": lane},
                                       "surrounding": d["surrounding"] if lane == 1 else []})


@pytest.fixture
def net() -> QNetwork:
    torch.manual_seed(3)
    return QNetwork(OBS_DIM, len(ACTION_ORDER))


def _save_raw(path: Path, config: dict, state: dict) -> Path:
    torch.save({"config": config, "state_dict": state}, path)
    return path


def test_round_trip_keeps_weights_and_config(tmp_path: Path, net: QNetwork) -> None:
    cfg = CheckpointConfig(seed=7, hyperparameters={"lr": 1e-3}, training={"steps": 5})
    p = save_checkpoint(tmp_path / "c.pt", net, cfg)
    cfg2, net2 = load_checkpoint(p)
    assert cfg2 == cfg
    x = torch.from_numpy(encode(_obs()))[None]
    torch.testing.assert_close(net(x), net2(x))


@pytest.mark.parametrize(("field", "value"), [
    ("obs_version", "obs-v0"),
    ("obs_dim", OBS_DIM + 1),
    ("action_order", ["LK", "LLC", "RLC"]),
    ("normalisation", {"vx_scale_mps": 1.0}),
    ("format", "something-else/9"),
])
def test_mismatched_config_is_refused_naming_the_field(tmp_path: Path, net: QNetwork,
                                                       field: str, value: object) -> None:
    cfg = CheckpointConfig().to_dict()
    cfg[field] = value
    p = _save_raw(tmp_path / "bad.pt", cfg, net.state_dict())
    with pytest.raises(ValueError, match=f"{field} mismatch"):
        load_checkpoint(p)
    with pytest.raises(ValueError, match=field):
        load_policy(p)


def test_weights_that_do_not_fit_are_refused(tmp_path: Path) -> None:
    other = QNetwork(OBS_DIM, 3, hidden=(16,))
    p = _save_raw(tmp_path / "bad.pt", CheckpointConfig().to_dict(), other.state_dict())
    with pytest.raises(ValueError, match="do not fit"):
        load_checkpoint(p)


def test_unreadable_and_missing_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(junk)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.pt")


def test_numpy_forward_matches_torch(net: QNetwork) -> None:
    x = np.stack([encode(_obs(lane)) for lane in range(3)])
    with torch.no_grad():
        want = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(NumpyQNetwork(net.state_dict())(x), want, rtol=1e-5, atol=1e-6)


def test_policy_masks_missing_lanes(tmp_path: Path, net: QNetwork) -> None:
    with torch.no_grad():  # make LLC by far the best so the mask must override it
        net.net[-1].bias.copy_(torch.tensor([100.0, 0.0, -100.0]))
    policy = load_policy(save_checkpoint(tmp_path / "c.pt", net, CheckpointConfig()))
    assert isinstance(policy, DecisionPolicy)
    assert policy.decide(_obs(lane=1)).action is Action.LLC
    d = policy.decide(_obs(lane=0))
    assert d.action is Action.RLC and d.masked == (Action.LLC,)
    assert set(d.q_values) == set(ACTION_ORDER)
    assert policy.version.startswith("dqn-obs-v1-")


def test_a_shielded_checkpoint_masks_the_lane_changes_the_gap_rule_rejects(tmp_path: Path, net: QNetwork) -> None:
    with torch.no_grad():  # LLC by far the best, then RLC (ACTION_ORDER)
        net.net[-1].bias.copy_(torch.tensor([100.0, 50.0, 0.0]))  # LLC, RLC, LK
    d = _obs().model_dump()
    alongside = {"slot": "left_alongside", "x_m": 121.0, "y_m": 21.2, "vx_mps": 30.0}
    crowded = Observation.model_validate({**d, "surrounding": [*d["surrounding"], alongside]})
    plain = load_policy(save_checkpoint(tmp_path / "plain.pt", net, CheckpointConfig()))
    shielded = load_policy(save_checkpoint(tmp_path / "shielded.pt", net, CheckpointConfig(shield="gap-rule")))
    assert plain.shield == "none" and shielded.shield == "gap-rule"
    assert plain.decide(crowded).action is Action.LLC and plain.decide(crowded).masked == ()
    decision = shielded.decide(crowded)  # a car alongside on the left: the rule rejects LLC
    assert decision.action is Action.RLC and decision.masked == (Action.LLC,)
    free = Observation.model_validate({**d, "surrounding": [v for v in d["surrounding"] if v["slot"] == "preceding"]})
    assert shielded.decide(free).action is Action.LLC  # nobody in the left lane: the rule lets it run
    bad = CheckpointConfig().to_dict() | {"shield": "rules"}
    with pytest.raises(ValueError, match="unknown shield 'rules'; this code knows none, gap-rule"):
        load_checkpoint(_save_raw(tmp_path / "bad.pt", bad, net.state_dict()))


def test_shipped_checkpoint_loads() -> None:
    policy = load_policy(DEFAULT_CHECKPOINT)
    assert policy.decide(_obs()).action in ACTION_ORDER
    assert DEFAULT_CHECKPOINT.stat().st_size < 1_000_000


def test_the_shielded_checkpoint_ships_with_its_shield_and_the_version_its_card_names() -> None:
    from service.policy.checkpoint import file_digest

    path = DEFAULT_CHECKPOINT.parent / "dqn_shield_reactive.pt"
    policy = load_policy(path)
    assert policy.shield == "gap-rule" and policy.config is not None and policy.config.shield == "gap-rule"
    assert policy.config.hyperparameters["episode"]["reactive"] is True  # trained in reactive traffic
    card = (DEFAULT_CHECKPOINT.parent / "README.md").read_text()
    assert f"`dqn-obs-v1-{file_digest(path)}`" in card
    assert load_policy().shield == "none"  # the default checkpoint: the network alone


def test_serving_path_does_not_import_the_simulator() -> None:
    import subprocess
    import sys

    code = ("import sys; from service.policy import load_policy; load_policy(); "
            "print(sorted(m for m in sys.modules if m == 'sim' or m.startswith('sim.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
