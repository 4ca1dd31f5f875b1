"""The sonar mapper: ``sonar_pings`` + ``pose_actual`` -> ``cspace/sonar`` (and ``/updates``).

The classic cone model (Moravec & Elfes 1985): a ping of range ``r`` from a sonar with beam
width ``beam_width_rad`` says the cone is free out to ``r - range_uncertainty_m`` and that
something lies on the arc ``|d - r| <= range_uncertainty_m``, somewhere across the cone.
Updates are weighted by ``1 - (bearing / half_width)^2``, so the cone's axis counts fully and
its edges little; the arc's evidence is spread over it (one ``target_width_m`` target's
worth), so a wide arc at long range cannot paint a wall where there is one small object.
A reading at or beyond ``range_max`` (no echo) clears the cone only.
Each sonar's mount comes from ``RobotProfile.sonar_mounts``, in the order of the ranges.
Same grid, C-space and publication as the LIDAR mapper (:mod:`perception.mapper_base`).
"""

from __future__ import annotations

import math

import numpy as np

from optctl.messages import SonarPings
from optctl.params import RobotProfile, SonarMapperParams
from perception.grid import LogOddsModel
from perception.mapper_base import GridMapperNode, build_grid, sensor_pose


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

    def cone_cells(self, sx: float, sy: float, yaw: float, r: float, echo: bool):
        """(rows, cols, deltas, n_arc) of one reading: the arc's ``n_arc`` cells first, then
        the free ones. The grid must already contain the cone."""
        p = self.params
        g = self.grid
        half = 0.5 * p.beam_width_rad
        reach = r + p.range_uncertainty_m if echo else r
        rim = yaw + np.linspace(-half, half, 9)
        xs = np.concatenate(([sx], sx + reach * np.cos(rim)))
        ys = np.concatenate(([sy], sy + reach * np.sin(rim)))
        res = g.resolution_m
        c0 = int(math.floor((xs.min() - g.origin_x) / res))
        c1 = int(math.floor((xs.max() - g.origin_x) / res)) + 1
        r0 = int(math.floor((ys.min() - g.origin_y) / res))
        r1 = int(math.floor((ys.max() - g.origin_y) / res)) + 1
        cols = np.arange(c0, c1)
        rows = np.arange(r0, r1)
        dx = (g.origin_x + (cols + 0.5) * res - sx)[None, :]
        dy = (g.origin_y + (rows + 0.5) * res - sy)[:, None]
        d = np.hypot(dx, dy)
        bearing = np.abs(np.remainder(np.arctan2(dy, dx) - yaw + math.pi, 2 * math.pi) - math.pi)
        inside = bearing <= half
        weight = 1.0 - (bearing / half) ** 2
        if echo:
            arc = inside & (np.abs(d - r) <= max(p.range_uncertainty_m, 0.5 * res))
            free = inside & (d < r - max(p.range_uncertainty_m, 0.5 * res))
        else:
            arc = np.zeros_like(inside)
            free = inside & (d <= r)
        ar, ac = np.nonzero(arc)
        fr, fc = np.nonzero(free)
        out_rows = np.concatenate((ar + r0, fr + r0))
        out_cols = np.concatenate((ac + c0, fc + c0))
        hit_weight = weight[ar, ac]
        # the echo came from somewhere on the arc, not from all of it: spread one target's
        # worth of evidence over the arc, so only cells that several pings agree on (seen
        # from different places) become occupied, and phantom arc cells clear
        target_cells = p.target_width_m / res
        spread = min(1.0, target_cells / hit_weight.sum()) if hit_weight.size else 1.0
        deltas = np.concatenate((p.log_odds_hit * spread * hit_weight,
                                 p.log_odds_miss * weight[fr, fc]))
        return out_rows, out_cols, deltas, len(ar)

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
        hits, frees = [], []
        for mount, r in zip(self.mounts, pings.ranges.astype(np.float64), strict=True):
            if math.isnan(r) or r < max(pings.range_min, 0.0):
                self.bad_pings += 1
                continue
            echo = r < pings.range_max
            sx, sy, yaw = sensor_pose(*pose, mount)
            rows, cols, deltas, split = self.cone_cells(sx, sy, yaw, min(r, pings.range_max),
                                                        echo)
            hits.append((rows[:split], cols[:split], deltas[:split]))
            frees.append((rows[split:], cols[split:], deltas[split:]))
        parts = hits + frees
        if parts:
            self.grid.apply(*(np.concatenate(a) for a in zip(*parts, strict=True)))
        self.pings += 1
        return None


class SonarMapperNode(GridMapperNode):
    """Seed node "sonar mapper"."""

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
