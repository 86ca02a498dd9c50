"""The default camera framing of the video: follow the action, not the whole run's extent.

Each frame, :class:`ActionFrame` fits a view to the *team* (agents, their slots and the
formation centre, grown by one agent radius) and the *nearby obstacles* (each obstacle's
bounding box clipped to the team box grown by ``reach`` = max(0.6 team span, 8 radii), so a
long wall cannot zoom the view out), then

* caps the view so that an agent is at least ``min_agent_px`` pixels across, unless the team
  itself needs more room (the team always stays in the frame; obstacles give way first);
* smooths the view over time (exponential, time constants in video seconds: centre
  ``CENTRE_TAU``, zooming out ``ZOOM_OUT_TAU``, zooming in ``ZOOM_IN_TAU``), then grows it
  again if the smoothed view would cut the team.

Orthographic views (``top``) are a view height [scene units]; perspective views
(``perspective``, ``follow``) the smallest look-at distance at which the view box's corners
are all inside the frustum.
"""

from __future__ import annotations

import math

import numpy as np

MIN_AGENT_PX = 12.0  # smallest agent diameter [px] at 480 px image height
CENTRE_TAU = 0.25  # [s of video]
ZOOM_OUT_TAU = 0.3  # [s of video]
ZOOM_IN_TAU = 1.2  # [s of video]
PAD = 0.06  # view padding, fraction of the view box size
REACH_SPAN = 0.6  # obstacles count as nearby within this many team spans of the team
REACH_RADII = 8.0  # ... or this many agent radii, whichever is larger


class ActionFrame:
    """Smoothed camera framing of the team and its nearby obstacles.

    Args:
        orthographic: True for a top view (the result is a view height), False for a
            perspective view (a look-at distance).
        width, height: image size [px].
        fovy: the model's vertical field of view [deg] (``model.vis.global_.fovy``).
        radius: agent radius [scene units].
        frame_dt: video seconds per frame (1 / fps).
    """

    def __init__(self, orthographic: bool, width: int, height: int, fovy: float,
                 radius: float, frame_dt: float, min_agent_px: float = MIN_AGENT_PX,
                 azimuth: float = 90.0, elevation: float = -90.0):
        self.orthographic = orthographic
        az, el = math.radians(azimuth), math.radians(elevation)
        # MuJoCo's free camera: forward from azimuth / elevation, up in the vertical plane
        self.forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                 math.sin(el)])
        self.up = np.array([-math.sin(el) * math.cos(az), -math.sin(el) * math.sin(az),
                            math.cos(el)])
        self.right = np.cross(self.forward, self.up)
        self.aspect = width / height
        self.height = height
        self.tan_half = math.tan(math.radians(fovy) / 2.0)
        self.radius = max(float(radius), 1e-6)
        self.min_px = min_agent_px * max(height / 480.0, 1.0)
        self.a_centre = 1.0 - math.exp(-frame_dt / CENTRE_TAU)
        self.a_out = 1.0 - math.exp(-frame_dt / ZOOM_OUT_TAU)
        self.a_in = 1.0 - math.exp(-frame_dt / ZOOM_IN_TAU)
        self.centre: np.ndarray | None = None
        self.size: float | None = None  # view height (ortho) or look-at distance (persp)

    # ------------------------------------------------------------------------ targets
    def _boxes(self, team: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(team box (2, 3), view box (2, 3)) [[lo], [hi]]."""
        r = self.radius
        tlo, thi = team.min(0) - r, team.max(0) + r
        span = float((thi - tlo)[:2].max())
        reach = max(REACH_SPAN * span, REACH_RADII * r)
        lo, hi = tlo.copy(), thi.copy()
        if len(obstacles):
            rlo, rhi = tlo - reach, thi + reach
            olo = np.maximum(obstacles[:, 0], rlo)
            ohi = np.minimum(obstacles[:, 1], rhi)
            near = np.all(olo <= ohi, axis=1)
            if near.any():
                lo = np.minimum(lo, olo[near].min(0))
                hi = np.maximum(hi, ohi[near].max(0))
        return np.array([tlo, thi]), np.array([lo, hi])

    def _ortho_height(self, box: np.ndarray, centre: np.ndarray | None = None) -> float:
        """View height fitting ``box`` (centred on ``centre`` if given), padded."""
        if centre is None:
            half = 0.5 * (box[1] - box[0])
        else:
            half = np.maximum(box[1] - centre, centre - box[0])
        return float(2.0 * (1.0 + PAD) * max(half[1], half[0] / self.aspect))

    def _persp_distance(self, box: np.ndarray, centre: np.ndarray | None = None) -> float:
        """Smallest look-at distance D at which the box's 8 corners q are in view: with
        camera axes (right, up, forward) and look-at c, q's depth is (q - c).f + D, so
        D >= |(q - c).right| / tan(fovx/2) - (q - c).f and the same with up and fovy."""
        c = 0.5 * (box[0] + box[1]) if centre is None else centre
        g = (1.0 + PAD) * (box[0] - c)
        h = (1.0 + PAD) * (box[1] - c)
        corners = np.array([[a[0], b[1], e[2]] for a in (g, h) for b in (g, h) for e in (g, h)])
        x, y, z = corners @ self.right, corners @ self.up, corners @ self.forward
        need = np.maximum(np.abs(x) / (self.tan_half * self.aspect), np.abs(y) / self.tan_half)
        return float(max((need - z).max(), 2.0 * self.radius))

    def max_size(self) -> float:
        """The largest view (height or distance) at which an agent is min_agent_px across."""
        if self.orthographic:
            return self.height * 2.0 * self.radius / self.min_px
        focal = 0.5 * self.height / self.tan_half  # [px]
        return 2.0 * self.radius * focal / self.min_px

    def update(self, team: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, float]:
        """Advance one frame: (look-at point (3,), view height or distance).

        Args:
            team: (P, 3) world points that must be in view (agents, slots, centre).
            obstacles: (G, 2, 3) obstacle bounding boxes [[lo], [hi]] (world).
        """
        team_box, box = self._boxes(np.asarray(team, float), np.asarray(obstacles, float))
        fit = self._ortho_height if self.orthographic else self._persp_distance
        need_team = fit(team_box)
        size = max(min(fit(box), self.max_size()), need_team)
        centre = 0.5 * (box[0] + box[1])
        if size < fit(box):  # capped: keep the team inside, obstacles give way
            if self.orthographic:
                half = 0.5 * size / (1.0 + PAD) * np.array([self.aspect, 1.0, np.inf])
                centre = np.clip(centre, team_box[1] - half, team_box[0] + half)
                centre = np.where(np.isfinite(centre), centre,
                                  0.5 * (team_box[0] + team_box[1]))
            else:  # look at the team; the obstacles get what room is left
                centre = 0.5 * (team_box[0] + team_box[1])
        if self.centre is None or self.size is None:
            self.centre, self.size = centre, size
        else:
            self.centre = self.centre + self.a_centre * (centre - self.centre)
            a = self.a_out if size > self.size else self.a_in
            self.size += a * (size - self.size)
        # the smoothed view must still hold the whole team
        self.size = max(self.size, fit(team_box, self.centre))
        return self.centre.copy(), float(self.size)

    def units_per_px(self, size: float | None = None) -> float:
        """Scene units per pixel at the look-at point."""
        s = self.size if size is None else size
        if s is None:
            return 0.0
        height_units = s if self.orthographic else 2.0 * s * self.tan_half
        return height_units / self.height
