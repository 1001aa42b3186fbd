"""Episodes over the shipped generated sample (both carriageways)."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import Observation
from sim.data.highd import read_recording
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR
from sim.episode import Episode, EpisodeConfig
from sim.policies import MobilPolicy
from sim.sampling import candidate_egos

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recording():  # type: ignore[no-untyped-def]
    if not (SAMPLE_DIR / f"{HELDOUT_IDS[0]:02d}_tracks.csv.gz").exists() and \
            not (SAMPLE_DIR / f"{HELDOUT_IDS[0]:02d}_tracks.csv").exists():
        pytest.skip("the generated sample is not in the tree")
    return read_recording(SAMPLE_DIR, HELDOUT_IDS[0])


@pytest.mark.parametrize("direction", [1, 2])
def test_mobil_episodes_on_each_carriageway(recording, direction: int) -> None:  # type: ignore[no-untyped-def]
    cands = candidate_egos(recording, EpisodeConfig())
    dirs = recording.vehicles.loc[cands, "drivingDirection"].to_numpy()
    egos = cands[dirs == direction][:3]
    assert len(egos) == 3
    raw = recording.tracks
    extent = recording.carriageways[direction].x_extent_m
    upper = [float(v) for v in str(recording.meta["upperLaneMarkings"]).split(";")]
    for ego in egos:
        ep = Episode(recording, int(ego), EpisodeConfig(max_time_s=20.0))
        policy = MobilPolicy()
        while not ep.done:
            obs = ep.observe()
            Observation.model_validate(obs.model_dump())  # what the service would receive
            assert obs.lanes.n_lanes == recording.carriageways[direction].n_lanes
            ep.apply(policy(obs))
            # Replayed positions against the raw highD columns (upper-left corner, image frame).
            tr = ep.traffic()
            rows = raw[(raw["frame"] == ep.first_frame + ep.tick) & (raw["direction"] == direction)
                       & (raw["id"] != ego)].sort_values("id")
            xc = rows["x"].to_numpy() + rows["width"].to_numpy() / 2
            yc = rows["y"].to_numpy() + rows["height"].to_numpy() / 2
            if direction == 1:  # rotated by 180 degrees: x' = extent - x, y' = m_first + m_last - y
                xc, yc = extent - xc, upper[0] + upper[-1] - yc
            np.testing.assert_allclose(tr.x_m, xc)
            np.testing.assert_allclose(tr.y_m, yc)
            assert np.all(tr.vx_mps > 0)  # everybody drives forward in the road frame
        m = ep.metrics()
        assert m.decisions >= 1 and 40.0 < m.mean_speed_kmh < 200.0
