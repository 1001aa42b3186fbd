"""Top-down rendering of an episode with pygame (the only module that imports pygame).

Like the paper's simulation figure: the ego black, the replayed vehicles red, black
radar lines from the ego to the vehicles in its neighbour slots, and planned
waypoints as green boxes.  Drawing happens on an off-screen surface under SDL's
dummy video driver, so it runs headless; frames come back as RGB arrays that
:func:`write_png` and :func:`write_gif` (imageio) save.

pygame is imported lazily, when the first :class:`Renderer` is built: simulating
without rendering never imports it, and an episode without an ``on_tick`` hook pays
nothing for rendering.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from client.models import Waypoint

if TYPE_CHECKING:
    from sim.episode import Episode

log = logging.getLogger(__name__)

_GREY = (90, 90, 90)
_VERGE = (60, 120, 60)
_WHITE = (240, 240, 240)
_RED = (200, 30, 30)
_BLACK = (0, 0, 0)
_GREEN = (40, 200, 60)


@dataclass(frozen=True)
class RenderConfig:
    width_px: int = 960  # image width [px]
    scale_px_per_m: float = 4.0  # zoom [px/m]
    behind_m: float = 60.0  # road shown behind the ego's centre [m]
    verge_m: float = 4.0  # grass shown beyond the outer markings [m]
    lateral_zoom: float = 2.0  # lateral exaggeration (lanes are narrow next to 240 m of road)
    radar_lines: bool = True
    text: bool = True


class Renderer:
    """Draws one frame of an :class:`~sim.episode.Episode` as an RGB array (H, W, 3)."""

    def __init__(self, config: RenderConfig = RenderConfig()) -> None:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame  # lazy: the only pygame import of the project

        self._pg = pygame
        self.config = config
        self._font: Any = None
        if config.text:
            pygame.font.init()
            self._font = pygame.font.Font(None, 20)

    def frame(self, episode: Episode, waypoints: Sequence[Waypoint] | None = None) -> np.ndarray:
        """The current scene of ``episode``; ``waypoints`` default to the plan of the last
        decision when it is still running."""
        pg, c = self._pg, self.config
        m = episode.road.markings_y_m
        sx = c.scale_px_per_m
        sy = sx * c.lateral_zoom
        top_m = m[0] - c.verge_m
        height = int(round((m[-1] - m[0] + 2 * c.verge_m) * sy))
        x0 = episode.ego.x_m - c.behind_m
        x1 = x0 + c.width_px / sx
        surf = pg.Surface((c.width_px, height))
        surf.fill(_VERGE)

        def px(x_m: float) -> float:
            return (x_m - x0) * sx

        def py(y_m: float) -> float:
            return (y_m - top_m) * sy

        pg.draw.rect(surf, _GREY, pg.Rect(0, py(m[0]), c.width_px, (m[-1] - m[0]) * sy))
        road_end = px(episode.road_end_m)
        if road_end < c.width_px:  # beyond the recorded section
            pg.draw.rect(surf, _VERGE, pg.Rect(road_end, 0, c.width_px - road_end, height))
        for i, y in enumerate(m):
            yy = py(y)
            if i in (0, len(m) - 1):
                pg.draw.line(surf, _WHITE, (0, yy), (c.width_px, yy), 2)
            else:  # dashed: 6 m lines, 12 m gaps, fixed to the road
                start = np.floor(x0 / 18.0) * 18.0
                for xs in np.arange(start, x1, 18.0):
                    pg.draw.line(surf, _WHITE, (px(xs), yy), (px(xs + 6.0), yy), 1)

        def box(x: float, y: float, length: float, width: float, colour: tuple[int, int, int],
                border: int = 0) -> None:
            r = pg.Rect(0, 0, max(2.0, length * sx), max(2.0, width * sy))
            r.center = (int(round(px(x))), int(round(py(y))))
            pg.draw.rect(surf, colour, r, border)

        tr = episode.traffic()
        visible = (tr.x_m > x0 - 20.0) & (tr.x_m < x1 + 20.0)
        for j in np.flatnonzero(visible):
            box(float(tr.x_m[j]), float(tr.y_m[j]), float(tr.length_m[j]), float(tr.width_m[j]), _RED)
        ego = episode.ego
        if c.radar_lines:
            ids = episode.neighbour_ids()
            where = {int(v): k for k, v in enumerate(tr.ids)}
            for vid in ids.values():
                k = where[vid]
                pg.draw.line(surf, _BLACK, (px(ego.x_m), py(ego.y_m)),
                             (px(float(tr.x_m[k])), py(float(tr.y_m[k]))), 1)
        if waypoints is None and episode.plans:
            t_plan, plan = episode.plans[-1]
            if episode.time_s - t_plan <= episode.config.decision_period_s + 1e-9:
                waypoints = plan
        for w in waypoints or ():
            box(w.x_m, w.y_m, ego.length_m, ego.width_m, _GREEN, 2)
        box(ego.x_m, ego.y_m, ego.length_m, ego.width_m, _BLACK)
        if self._font is not None:
            label = (f"t = {episode.time_s:5.1f} s   v = {ego.vx_mps * 3.6:5.1f} km/h   lane {episode.lane}"
                     f" -> {episode.target_lane}   rec {episode.recording_id} ego {episode.ego_id}")
            surf.blit(self._font.render(label, True, _WHITE), (6, 4))
        # surfarray is (W, H, 3); images are (H, W, 3)
        return np.ascontiguousarray(pg.surfarray.array3d(surf).transpose(1, 0, 2))


class FrameRecorder:
    """An ``on_tick`` hook for :meth:`Episode.apply` that keeps every ``every``-th tick's frame."""

    def __init__(self, renderer: Renderer, every: int = 5, max_frames: int = 2000) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.renderer = renderer
        self.every = every
        self.max_frames = max_frames
        self.frames: list[np.ndarray] = []

    def __call__(self, episode: Episode) -> None:
        if episode.tick % self.every == 0 and len(self.frames) < self.max_frames:
            self.frames.append(self.renderer.frame(episode))


def write_png(frame: np.ndarray, path: Path | str) -> Path:
    """Save one RGB frame as PNG."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, frame)
    return path


def write_gif(frames: Sequence[np.ndarray], path: Path | str, fps: float = 5.0) -> Path:
    """Save frames as an animated GIF (looping) at ``fps`` frames per second."""
    if len(frames) == 0:
        raise ValueError("write_gif: no frames")
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), duration=int(round(1000.0 / fps)), loop=0)
    return path
