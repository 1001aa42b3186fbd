"""Rendering under SDL's dummy driver writes real images; plots write real PNGs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from client.models import Action, Waypoint
from sim.episode import Episode, EpisodeConfig
from sim.scenes import TrackSpec
from tests.sim.conftest import LANE_Y, SceneFactory


@pytest.fixture
def episode(scene: SceneFactory) -> Episode:
    specs = [TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 70.0, LANE_Y[1], 25.0),
             TrackSpec(3, 40.0, LANE_Y[0], 33.0), TrackSpec(4, 0.0, LANE_Y[2], 28.0, length_m=16.0, width_m=2.5)]
    return Episode(scene(specs, n_frames=300), 1, EpisodeConfig(min_road_ahead_m=0.0))


def test_render_writes_a_real_image_and_gif(episode: Episode, tmp_path: Path) -> None:
    import imageio.v3 as iio

    from sim.render import FrameRecorder, Renderer, write_gif, write_png

    renderer = Renderer()
    rec = FrameRecorder(renderer, every=5)
    x0, y0 = episode.ego.x_m, episode.ego.y_m
    episode.apply(Action.LLC, [Waypoint(t_s=float(k), x_m=x0 + 30.0 * k, y_m=y0 - 1.2 * k) for k in (1, 2, 3)],
                  on_tick=rec)
    episode.apply(Action.LK, on_tick=rec)
    assert len(rec.frames) == 10
    frame = renderer.frame(episode, [Waypoint(t_s=1.0, x_m=episode.ego.x_m + 30, y_m=LANE_Y[0])])
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    png = write_png(frame, tmp_path / "frame.png")
    img = iio.imread(png)
    assert img.shape == frame.shape
    colours = {tuple(c) for c in img.reshape(-1, 3)[::7]}
    assert (0, 0, 0) in colours and (200, 30, 30) in colours and (40, 200, 60) in colours  # ego, others, plan
    gif = write_gif(rec.frames, tmp_path / "ep.gif")
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert iio.imread(gif, index=None).shape[0] == 10


def test_plots_write_pngs(episode: Episode, tmp_path: Path) -> None:
    from sim.plots import plot_episode, plot_trajectory

    x0, y0 = episode.ego.x_m, episode.ego.y_m
    episode.apply(Action.LLC, [Waypoint(t_s=1.0, x_m=x0 + 30.0, y_m=y0 - 1.0)])
    episode.apply(Action.LK)
    for p in (plot_episode(episode, tmp_path / "a.png"), plot_trajectory(episode, tmp_path / "b.png")):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_simulating_does_not_import_pygame() -> None:
    code = ("import sys; from sim.episode import Episode; from sim.policies import MobilPolicy; "
            "import sim.plots, sim.cli; assert 'pygame' not in sys.modules and 'matplotlib' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
