"""The sonar mapper: ``sonar_pings`` + ``pose_actual`` -> ``cspace/sonar`` (and ``/updates``).

The classic cone model (Moravec & Elfes 1985): a ping of range ``r`` from a sonar with beam
width ``beam_width_rad`` says the cone is free out to ``r - range_uncertainty_m`` and that
something lies on the arc ``|d - r| <= range_uncertainty_m``, somewhere across the cone.
Updates are weighted by ``1 - (bearing / half_width)^2``, so the cone's axis counts fully and
its edges little; the arc's evidence is spread over it (one ``target_width_m`` target's
worth), so a wide arc at long range cannot paint a wall where there is one small object.
A reading at or beyond ``range_max`` (no echo) clears the cone only.
Pings from one place are not independent: a sonar that stands still with a box corner at
the edge of its cone hears the same echo every time, and counting each would paint the
whole arc across free space. So one view (the sonar's pose and range, within
``view_change_m``, ``view_change_rad`` and twice ``range_uncertainty_m``) counts
``pings_per_view`` times, enough to mark an unknown cell on the axis of a near echo
occupied; its further echoes say nothing new about the arc until the robot moves or turns,
or the range changes. They do say it is still so: they hold the arc's cells where the
counted pings left them, against forgetting, so a robot standing beside a wall only its
sonars see does not forget the wall while it looks at it. The free part of the cone counts
at every ping, as before: nothing lies nearer than the echo anywhere across the cone, which
does not depend on where the echo came from.
Each sonar's mount comes from ``RobotProfile.sonar_mounts``, in the order of the ranges.
Same grid, C-space and publication as the LIDAR mapper (:mod:`perception.mapper_base`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from optctl.core.config import param
from optctl.core.geometry import sensor_pose
from optctl.core.messages import SonarPings
from optctl.core.robot import RobotProfile
from perception.grid import GridParams, LogOddsModel
from perception.mapper_base import GridMapperNode, build_grid


@dataclass(frozen=True)
class SonarMapperParams:
    grid: GridParams = param(default_factory=GridParams)
    beam_width_rad: float = param(0.4, lo=0.0, hi=math.pi, open_lo=True)
    range_uncertainty_m: float = param(0.05, lo=0.0, hi=5.0)
    target_width_m: float = param(0.3, lo=0.01, hi=10.0,
                                  doc="width of what one echo is taken to come from")
    log_odds_hit: float = param(0.3, lo=0.0, hi=10.0,
                                doc="on the cone's axis; less toward its edges")
    log_odds_miss: float = param(-0.3, lo=-10.0, hi=0.0)
    log_odds_min: float = param(-2.0, lo=-50.0, hi=0.0)
    log_odds_max: float = param(3.5, lo=0.0, hi=50.0)
    decay_per_s: float = param(0.05, lo=0.0, hi=100.0, doc="forgetting toward unknown")
    pings_per_view: int = param(3, lo=1, hi=1000,
                                doc="echoes of one sonar from one view whose arc counts (one "
                                    "observation's weight); more say nothing new")
    view_change_m: float = param(0.05, lo=0.0, hi=10.0,
                                 doc="a sonar moved this far is at a new view")
    view_change_rad: float = param(0.1, lo=0.0, hi=math.pi,
                                   doc="a sonar turned this far is at a new view")


def sonar_model(params: SonarMapperParams) -> LogOddsModel:
    g = params.grid
    return LogOddsModel(params.log_odds_hit, params.log_odds_miss, params.log_odds_min,
                        params.log_odds_max, g.occupied_above, g.free_below)


class SonarMapper:
    """Log-odds grid + C-space from a ring of sonars."""

    def __init__(self, params: SonarMapperParams, robot: RobotProfile,
                 center: tuple[float, float] = (0.0, 0.0)):
        self.params = params
        self.mounts = robot.sonar_mounts
        self.grid, self.cspace = build_grid(params.grid, sonar_model(params), robot, center)
        self.bad_pings = 0
        self.pings = 0
        self.repeated_pings = 0
        # per sonar: the view its pings last counted from (x, y, yaw, range) and how often
        self._views: list[tuple[float, float, float, float] | None] = [None] * len(self.mounts)
        self._view_counts = [0] * len(self.mounts)
        # per sonar: its view's arc cells (rows, cols), their log-odds after the view's
        # last counted ping, and the grid origin the cells refer to
        self._held: list[tuple | None] = [None] * len(self.mounts)
        # load the kernels now (numba's cache), not at the first ping on the move
        none = np.zeros(0)
        _cone_cells(np.zeros((0, 4), dtype=np.int64), none, none, none, none, none,
                    np.zeros(0, dtype=bool), 0.1, 0.1)
        _cone_offsets(np.zeros((0, 4), dtype=np.int64), none, none, 0.0, 0.0, 0.1)

    def cone_cells(self, sx: np.ndarray, sy: np.ndarray, yaw: np.ndarray, r: np.ndarray,
                   echo: np.ndarray):
        """(rows, cols, deltas, arcs) of the readings of one ping, one per sonar in the
        arrays: every arc cell (sonar by sonar) before every free one, so a cell on one
        cone's arc and another's free part counts as hit; ``arcs`` counts each cone's arc
        cells. Each cone is tested over the box of its
        apex and 9 points of its rim; the cells of all the boxes are laid out flat, one box
        after the other, for numpy's vectorised ``arctan2`` between two numba passes. The
        grid must already contain the cones."""
        p = self.params
        g = self.grid
        res = g.resolution_m
        half = 0.5 * p.beam_width_rad
        reach = np.where(echo, r + p.range_uncertainty_m, r)
        rim = yaw[:, None] + np.linspace(-half, half, 9)
        xs = sx[:, None] + reach[:, None] * np.cos(rim)
        ys = sy[:, None] + reach[:, None] * np.sin(rim)

        def cell(v, origin):
            return np.floor((v - origin) / res).astype(np.int64)

        # per cone: first row, last row + 1, first col, last col + 1
        box = np.column_stack((cell(np.minimum(ys.min(axis=1), sy), g.origin_y),
                               cell(np.maximum(ys.max(axis=1), sy), g.origin_y) + 1,
                               cell(np.minimum(xs.min(axis=1), sx), g.origin_x),
                               cell(np.maximum(xs.max(axis=1), sx), g.origin_x) + 1))
        dx, dy = _cone_offsets(box, sx, sy, g.origin_x, g.origin_y, res)
        rows, cols, weight, arcs = _cone_cells(
            box, np.arctan2(dy, dx), dx, dy, yaw, r, echo, half,
            max(p.range_uncertainty_m, 0.5 * res))
        # the echo came from somewhere on the arc, not from all of it: spread one target's
        # worth of evidence over the arc, so only cells that several pings agree on (seen
        # from different places) become occupied, and phantom arc cells clear
        target_cells = p.target_width_m / res
        bounds = np.concatenate(([0], np.cumsum(arcs))).tolist()
        deltas = np.empty(len(weight))
        for k in range(len(r)):
            arc = slice(bounds[k], bounds[k + 1])
            spread = min(1.0, target_cells / weight[arc].sum()) if arcs[k] else 1.0
            deltas[arc] = p.log_odds_hit * spread * weight[arc]
        deltas[bounds[-1]:] = p.log_odds_miss * weight[bounds[-1]:]
        return rows, cols, deltas, arcs

    def _same_view(self, last: tuple[float, float, float, float] | None,
                   view: tuple[float, float, float, float]) -> bool:
        if last is None:
            return False
        p = self.params
        return (math.hypot(view[0] - last[0], view[1] - last[1]) < p.view_change_m
                and abs(math.remainder(view[2] - last[2], 2 * math.pi)) < p.view_change_rad
                and abs(view[3] - last[3]) <= 2 * p.range_uncertainty_m)

    def integrate(self, pings: SonarPings, pose: tuple[float, float, float]) -> str | None:
        if len(pings.ranges) != len(self.mounts):
            return "sonar_count"
        if not all(math.isfinite(v) for v in pose):
            return "bad_pose"
        if not (math.isfinite(pings.range_max) and pings.range_max > 0):
            return "bad_geometry"
        reach = pings.range_max + self.params.range_uncertainty_m + max(
            (math.hypot(m.x, m.y) for m in self.mounts), default=0.0)
        x, y, _ = pose
        self.grid.ensure_contains(x - reach, y - reach, x + reach, y + reach,
                                  self.params.grid.growth_margin_m)
        cones = []
        sonars = []
        for i, (mount, r) in enumerate(zip(self.mounts, pings.ranges.astype(np.float64).tolist(),
                                           strict=True)):
            if math.isnan(r) or r < max(pings.range_min, 0.0):
                self.bad_pings += 1
                continue
            view = (*sensor_pose(*pose, mount), min(r, pings.range_max))
            if not self._same_view(self._views[i], view):
                self._views[i], self._view_counts[i] = view, 0
            self._view_counts[i] += 1
            sonars.append(i)
            cones.append((*view, r < pings.range_max))
        if cones:
            sx, sy, yaw, r, echo = (np.array(v) for v in zip(*cones, strict=True))
            rows, cols, deltas, arcs = self.cone_cells(sx, sy, yaw, r, echo)
            counts = np.array([self._view_counts[i] for i in sonars])
            repeated = counts > self.params.pings_per_view
            self.repeated_pings += int(np.count_nonzero(repeated & echo))
            self._hold([i for i, again in zip(sonars, repeated, strict=True) if again])
            arc_of = np.repeat(np.arange(len(sonars)), arcs)  # the cone of each arc cell
            keep = np.ones(len(rows), dtype=bool)
            keep[:len(arc_of)] = ~repeated[arc_of]
            self.grid.apply(rows[keep], cols[keep], deltas[keep])
            ends = np.concatenate(([0], np.cumsum(arcs)))
            g = self.grid
            for k, i in enumerate(sonars):
                # the arc as the view's last counted ping left it, all _hold needs (a
                # moving robot's views rarely get that far: no copy per ping)
                if counts[k] == self.params.pings_per_view:
                    arc = slice(ends[k], ends[k + 1])
                    self._held[i] = (rows[arc], cols[arc], g.logodds[rows[arc], cols[arc]],
                                     g.origin_x, g.origin_y)
        self.pings += 1
        return None

    def _hold(self, sonars: list[int]) -> None:
        """Arc cells of the views these sonars still hear back up to where the views' counted
        pings left them, if forgetting has lowered them since; nothing more."""
        g = self.grid
        res = g.resolution_m
        parts = []
        for i in sonars:
            rows, cols, levels, origin_x, origin_y = self._held[i]
            rows = rows + round((origin_y - g.origin_y) / res)  # the grid may have grown
            cols = cols + round((origin_x - g.origin_x) / res)
            deltas = levels - g.logodds[rows, cols]
            up = deltas > 0
            parts.append((rows[up], cols[up], deltas[up]))
        if parts:
            g.apply(*(np.concatenate(v) for v in zip(*parts, strict=True)))


class SonarMapperNode(GridMapperNode):
    """Seed node "sonar mapper"."""

    reading_type = SonarPings

    def __init__(self, params: SonarMapperParams, robot: RobotProfile, *,
                 sonar_topic: str = "sonar_pings", pose_topic: str = "pose_actual",
                 map_topic: str = "cspace/sonar", name: str = "sonar_mapper"):
        super().__init__(name, params.grid, params.decay_per_s, sonar_topic, 20, pose_topic,
                         map_topic)
        self.mapper = SonarMapper(params, robot)
        self.grid = self.mapper.grid
        self.cspace = self.mapper.cspace

    def integrate(self, pings: SonarPings, pose) -> str | None:
        return self.mapper.integrate(pings, pose)


@njit(cache=True, nogil=True)
def _cone_offsets(box, sx, sy, origin_x, origin_y, res):
    """x and y from each cone's apex to the centres of the cells of its box, flat."""
    n = 0
    for k in range(box.shape[0]):
        n += (box[k, 1] - box[k, 0]) * (box[k, 3] - box[k, 2])
    dx = np.empty(n)
    dy = np.empty(n)
    i = 0
    for k in range(box.shape[0]):
        for row in range(box[k, 0], box[k, 1]):
            y = origin_y + (row + 0.5) * res - sy[k]
            for col in range(box[k, 2], box[k, 3]):
                dx[i] = origin_x + (col + 0.5) * res - sx[k]
                dy[i] = y
                i += 1
    return dx, dy


@njit(cache=True, nogil=True)
def _cone_cells(box, angle, dx, dy, yaw, r, echo, half, band):
    """The cells of the cones (flat, as :func:`_cone_offsets` lays them out, with their
    ``angle`` from the apex): rows, cols and the weight ``1 - (bearing / half)²`` of every
    arc cell, cone by cone, then of every free cell; and the arc cell count per cone."""
    n = angle.shape[0]
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    weight = np.empty(n)
    free_rows = np.empty(n, dtype=np.int64)
    free_cols = np.empty(n, dtype=np.int64)
    free_weight = np.empty(n)
    arcs = np.zeros(box.shape[0], dtype=np.int64)
    two_pi = 2 * math.pi
    hits = 0
    frees = 0
    i = -1
    for k in range(box.shape[0]):
        for row in range(box[k, 0], box[k, 1]):
            for col in range(box[k, 2], box[k, 3]):
                i += 1
                # Python's float %, numpy's remainder: the same fmod-based rule
                bearing = abs((angle[i] - yaw[k] + math.pi) % two_pi - math.pi)
                if bearing > half:
                    continue
                b = bearing / half
                d = math.sqrt(dx[i] * dx[i] + dy[i] * dy[i])
                if echo[k] and abs(d - r[k]) <= band:
                    rows[hits], cols[hits], weight[hits] = row, col, 1.0 - b * b
                    hits += 1
                    arcs[k] += 1
                elif d < r[k] - band if echo[k] else d <= r[k]:
                    free_rows[frees], free_cols[frees] = row, col
                    free_weight[frees] = 1.0 - b * b
                    frees += 1
    rows[hits:hits + frees] = free_rows[:frees]
    cols[hits:hits + frees] = free_cols[:frees]
    weight[hits:hits + frees] = free_weight[:frees]
    return rows[:hits + frees], cols[:hits + frees], weight[:hits + frees], arcs
