"""Rendering: highway-env's top view with visibility.

* vehicles listed by the perception mode are filled with a colour from red (visibility 0) to blue (1);
* vehicles within range that the perception mode hides are drawn as outlines in that colour;
* vehicles beyond ``perception_range`` are grey; the ego keeps highway-env's green;
* static occluders are brown blocks;
* the occluded area is shaded: the ground-level 2D shadow of every object within range and every occluder, seen
  from the sensor. It is an illustration (it ignores heights); the numbers come from the 3D visibility;
* the road's hidden stretches (``env.road_visibility()``: where a road user of the reference class could stand
  unseen, from the exact 3D probes) are drawn along the lanes' centre lines in magenta.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

# SDL prints "XDG_RUNTIME_DIR is invalid or not set" on machines without a session (CI, containers); an empty
# private directory satisfies it. Set before pygame loads SDL.
if not os.environ.get("XDG_RUNTIME_DIR"):
    os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="simvis-xdg-")
import pygame  # noqa: E402
from highway_env.envs.common.graphics import EnvViewer
from highway_env.road.graphics import RoadGraphics
from highway_env.vehicle.graphics import VehicleGraphics

from simvis.boxes import bev_corners

OCCLUDER_COLOR = (120, 90, 70)
OUT_OF_RANGE_COLOR = (150, 150, 150)
SHADOW_COLOR = (20, 20, 30)
SHADOW_ALPHA = 110
HIDDEN_ROAD_COLOR = (220, 0, 200)


def visibility_color(v: float) -> tuple[int, int, int]:
    """Colour of a visibility in [0, 1]: red (0) to blue (1), linear in RGB."""
    v = float(np.clip(v, 0.0, 1.0))
    lo, hi = np.array([230, 50, 50]), np.array([60, 140, 255])
    c = lo + v * (hi - lo)
    return int(c[0]), int(c[1]), int(c[2])


def shadow_polygons(origin: np.ndarray, footprints: np.ndarray, reach: float) -> list[np.ndarray]:
    """2D shadows of footprints (K, 4, 2) seen from ``origin`` (2,), each a convex polygon out to ``reach`` m.

    Each shadow is the convex hull of the footprint and its corners pushed away from the origin to distance
    ``reach``. Footprints containing the origin cast none.
    """
    out = []
    for fp in footprints:
        d = fp - origin
        r = np.linalg.norm(d, axis=1)
        if (r < 1e-6).any():
            continue
        # origin inside the footprint: skip (winding test on the convex quad)
        e, w = np.roll(fp, -1, axis=0) - fp, origin - fp
        cross = e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]
        if (cross > 0).all() or (cross < 0).all():
            continue
        far = origin + d / r[:, None] * max(reach, float(r.max()) + 1.0)
        out.append(_convex_hull(np.concatenate([fp, far])))
    return out


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _convex_hull(points: np.ndarray) -> np.ndarray:
    pts = sorted(map(tuple, points))

    def half(seq):
        h: list = []
        for p in seq:
            while len(h) >= 2 and _cross(h[-2], h[-1], p) <= 0:
                h.pop()
            h.append(p)
        return h

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


class SimvisViewer(EnvViewer):
    """highway-env's viewer drawing visibility colours, hidden outlines, occluders and shadows.

    Unlike highway-env's, it also draws offscreen (``rgb_array``) under ``SDL_VIDEODRIVER=dummy``, where
    highway-env returns black frames: drawing on a pygame surface needs no display.
    """

    #: Draw :data:`LEGEND` over the scene's top left corner; the video writer turns it off and draws the legend
    #: beside the scene instead (over the scene it can hide the ego).
    show_legend = True

    def __init__(self, env, config: dict | None = None) -> None:
        super().__init__(env, config)
        if self.offscreen:
            self.enabled = True

    def display(self) -> None:
        if not self.enabled:
            return
        env = self.env
        surf = self.sim_surface
        surf.move_display_window_to(self.window_position())
        RoadGraphics.display(env.road, surf)
        st = env.simvis_state()
        ego = env.vehicle
        occ_world = np.asarray(env.static_occluders).reshape(-1, 7)

        # shadows of everything within range, and of the occluders
        casters = [st.objects[i] for i in np.flatnonzero(st.in_range)]
        fps = [np.array(o.polygon()[:4]) for o in casters]
        if len(occ_world):
            fps += list(bev_corners(occ_world))
        if fps:
            reach = max(surf.get_width(), surf.get_height()) / surf.scaling * 1.5
            overlay = pygame.Surface(surf.get_size())
            overlay.set_colorkey((0, 0, 0))
            for poly in shadow_polygons(np.asarray(ego.position), np.array(fps), reach):
                pygame.draw.polygon(overlay, SHADOW_COLOR, [surf.vec2pix(p) for p in poly])
            overlay.set_alpha(SHADOW_ALPHA)
            surf.blit(overlay, (0, 0))

        draw_hidden_stretches(env, surf)

        for fp in bev_corners(occ_world) if len(occ_world) else []:
            pts = [surf.vec2pix(p) for p in fp]
            pygame.draw.polygon(surf, OCCLUDER_COLOR, pts)
            pygame.draw.polygon(surf, VehicleGraphics.BLACK, pts, 1)

        RoadGraphics.display_road_objects(env.road, surf, offscreen=self.offscreen)

        for v in env.road.vehicles:
            if v is ego:
                VehicleGraphics.display(v, surf, offscreen=self.offscreen)
                continue
            r = st.row(v)
            if r < 0 or not st.in_range[r]:
                self._display_colored(v, OUT_OF_RANGE_COLOR)
            elif st.listed[r]:
                self._display_colored(v, visibility_color(st.visibility[r]))
            else:
                pts = [surf.vec2pix(p) for p in v.polygon()[:4]]
                pygame.draw.polygon(surf, visibility_color(st.visibility[r]), pts, 2)

        if self.show_legend:
            draw_legend(surf)

        if not self.offscreen:
            self.screen.blit(surf, (0, 0))
            pygame.display.flip()

    def _display_colored(self, v, color) -> None:
        had = "color" in v.__dict__
        old = v.__dict__.get("color")
        v.color = color
        try:
            VehicleGraphics.display(v, self.sim_surface, offscreen=self.offscreen)
        finally:
            if had:
                v.color = old
            else:
                del v.color


def draw_hidden_stretches(env, surf) -> None:
    """Draw the road's hidden stretches of the env's current step along the lanes' centre lines, half a lane wide
    (points every ~2 m, so curved lanes stay curved)."""
    network = env.road.network
    width = max(2, int(surf.pix(1.75)))
    for lv in env.road_visibility().lanes:
        lane = network.get_lane(lv.lane_index)
        for a, b in lv.stretches:
            ss = np.linspace(a, b, max(2, int((b - a) / 2.0) + 2))
            pts = [surf.vec2pix(lane.position(float(x), 0.0)) for x in ss]
            pygame.draw.lines(surf, HIDDEN_ROAD_COLOR, False, pts, width)


#: The legend's entries: label, colour, filled (False: outline only).
LEGEND = (
    ("ego", (50, 200, 0), True),
    ("visible (blue: visibility 1 ... red: 0)", (60, 140, 255), True),
    ("partly visible", visibility_color(0.3), True),
    ("hidden by perception (outline)", visibility_color(0.0), False),
    ("beyond perception_range", OUT_OF_RANGE_COLOR, True),
    ("static occluder", OCCLUDER_COLOR, True),
    ("occluded area (2D shadow)", SHADOW_COLOR, True),
    ("hidden road (3D probes)", HIDDEN_ROAD_COLOR, True),
)


def draw_legend(surface: pygame.Surface) -> None:
    """Draw :data:`LEGEND` in the top left corner of a surface, on a white panel."""
    if not pygame.font.get_init():
        pygame.font.init()
    font = pygame.font.Font(None, 16)
    pad, box, line = 4, 10, 14
    width = pad * 3 + box + max(font.size(label)[0] for label, _, _ in LEGEND)
    panel = pygame.Rect(pad, pad, width, pad * 2 + line * len(LEGEND))
    pygame.draw.rect(surface, (255, 255, 255), panel)
    pygame.draw.rect(surface, (0, 0, 0), panel, 1)
    for k, (label, color, filled) in enumerate(LEGEND):
        y = panel.top + pad + k * line
        swatch = pygame.Rect(panel.left + pad, y + 1, box, box)
        pygame.draw.rect(surface, color, swatch, 0 if filled else 2)
        surface.blit(font.render(label, True, (0, 0, 0)), (swatch.right + pad, y))
