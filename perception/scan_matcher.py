"""Scan-to-map matching: where a scan fits the map built so far, and how sure that is.

Indoors there is no GPS and wheel odometry drifts, so the laser itself must say where it
is. :class:`LikelihoodField` holds, for every cell of a :class:`~perception.grid.LogOddsGrid`,
the distance to the nearest occupied cell (truncated at ``max_distance_m``); a return
``d`` metres from a wall has the likelihood ``exp(-d² / 2σ²)`` (Thrun's likelihood field).
:class:`ScanMatcher` finds the pose of a scan around a predicted pose in three steps:

1. a correlative search (Olson 2009) over a coarse lattice of the whole window (yaw steps
   of ``coarse_step_rad``, translation steps of ``coarse_step_m``) scored with a wide
   likelihood (``coarse_sigma_m``), so a prediction off by half a metre and 25° is found;
   each lattice pose is weighed by its score (``score_scale``) and by the prediction's
   prior, and the most probable one is kept;
2. the same search on a fine lattice (one cell, ``fine_step_rad``) around it;
3. Levenberg–Marquardt on the returns' distances (bilinear in the field, Cauchy-weighted),
   the prediction entering as a prior: the caller's covariance of the prediction, or
   :meth:`ScanMatcher.prior_covariance` of the odometry increment (an odometry error that
   grows with the motion, as GMapping's ``srr``/``stt`` model it).

The coarse lattice also says what the scan observes: its covariance weighted by the scores
alone (prior left out, so the test does not depend on how sure the odometry claims to be),
against the covariance of the whole window. A direction in which the scores leave most of
the window's spread (``flat_ratio``: the axis of a featureless corridor) is not observed:
there the pose keeps the prediction and the covariance is the prior's, instead of a jump
to wherever the map's texture happened to score best. In
the observed directions the pose and covariance are the refinement's (the inverse of its
normal matrix). A match with too few returns, on an empty map, explaining too little of
the scan (``min_score``), leaving the window or further from the prediction than the prior
allows (``gate_chi2``: on the CSAIL log, a weak match (score 0.35) turned the pose
28° where the odometry was right) is rejected with its reason; its pose is
then the prediction and its covariance the prior: whoever integrates scans (the mapper)
writes them at ``MatchResult.pose`` whether accepted or not, never at a jumped pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.linalg
from numba import njit

from optctl.core.config import param
from optctl.core.geometry import points_to_world, wrap_angle
from optctl.core.messages import LaserScan
from perception.grid import LogOddsGrid

#: the correlative search reads distances quantised to this many levels (uint8) from 0 to
#: ``max_distance_m``: one cache line holds 64 cells, and no float is converted per look-up
LEVELS = 256


@dataclass(frozen=True)
class ScanMatcherParams:
    """The defaults were chosen on five logs together (CSAIL raw odometry, URG-04LX encoder
    odometry, the Intel, ACES and Freiburg corrected logs), none tuned to one."""

    window_m: float = param(0.5, lo=0.0, hi=10.0,
                            doc="half-width of the searched square around the predicted "
                                "position (raw odometry: 0.43 m worst step error on CSAIL)")
    window_rad: float = param(0.5, lo=0.0, hi=math.pi,
                              doc="half-width of the searched yaw interval (0.41 rad worst "
                                  "step error on CSAIL)")
    coarse_step_m: float = param(0.1, lo=0.0, hi=5.0, open_lo=True,
                                 doc="translation step of the coarse search (a whole "
                                     "number of cells)")
    coarse_step_rad: float = param(0.02, lo=0.0, hi=1.0, open_lo=True)
    fine_step_rad: float = param(0.005, lo=0.0, hi=1.0, open_lo=True)
    coarse_sigma_m: float = param(0.15, lo=0.0, hi=5.0, open_lo=True,
                                  doc="likelihood width of the coarse search: wide enough "
                                      "that a return between two lattice poses still scores")
    sigma_m: float = param(0.1, lo=0.0, hi=5.0, open_lo=True,
                           doc="a return's distance noise: range noise, map blur and the "
                               "scan's own skew while the robot turns (0.05 m, one cell, "
                               "let CSAIL and ACES drift further)")
    max_distance_m: float = param(0.5, lo=0.0, hi=10.0, open_lo=True,
                                  doc="distances are computed up to this (a return further "
                                      "from any wall is an outlier either way)")
    point_spacing_m: float = param(0.05, lo=0.0, hi=5.0,
                                   doc="one return per square this wide is used (a map "
                                       "cell): the near wall does not outweigh the rest of "
                                       "the room")
    max_range_m: float = param(30.0, lo=0.1, hi=1000.0,
                               doc="returns further away are not matched: a 0.5° yaw error "
                                   "puts a 30 m return 0.26 m off")
    min_points: int = param(20, lo=3, hi=100000, doc="fewer returns: rejected")
    min_score: float = param(0.3, lo=0.0, hi=1.0,
                             doc="mean likelihood of the returns at the match below which "
                                 "it is rejected (the map does not explain the scan)")
    gate_chi2: float = param(16.3, lo=0.0, hi=1e6, open_lo=True,
                             doc="a match further from the prediction than this squared "
                                 "Mahalanobis distance (in the prior) is rejected: 99.9 % "
                                 "of 3 dof (odometry is not that wrong, a map is ambiguous)")
    score_scale: float = param(0.01, lo=0.0, hi=1.0, open_lo=True,
                               doc="a lattice pose whose correlative score is this much below "
                                   "the best is 1/e as likely: scores closer are hardly told "
                                   "apart (a corridor's length, a room's texture)")
    flat_ratio: float = param(0.35, lo=0.0, hi=1.0, open_lo=True,
                              doc="a direction in which the scores leave more than this share "
                                  "of the window's variance is not observed: the pose keeps "
                                  "the prediction there (a synthetic corridor's length: "
                                  "0.95, a room's directions: 0.02 at most; 0.5 let "
                                  "ACES's corridors drift by chance)")
    prior_sigma_m: float = param(0.05, lo=0.0, hi=100.0, open_lo=True,
                                 doc="the prediction's uncertainty per axis at rest: with "
                                     "the next two, all that informs a direction the scan "
                                     "cannot see")
    prior_sigma_per_m: float = param(0.2, lo=0.0, hi=100.0,
                                     doc="... plus this share of the distance travelled")
    prior_sigma_rad: float = param(0.05, lo=0.0, hi=10.0, open_lo=True,
                                   doc="the prediction's yaw uncertainty at rest")
    prior_sigma_rad_per_rad: float = param(0.3, lo=0.0, hi=100.0,
                                           doc="... plus this share of the turn")
    max_iterations: int = param(10, lo=1, hi=1000)


@dataclass(frozen=True)
class MatchResult:
    """The pose of a scan (the prediction when rejected) and its 3x3 covariance over (x, y,
    yaw) in m² and rad²; ``score`` is the mean likelihood of the returns at that pose.

    ``covariance`` is the posterior's, the prediction's prior included; ``information``
    is what the scan alone says (its 3x3 information matrix, zero along the directions it
    does not observe; None when rejected), for a filter that brings its own prior."""

    pose: tuple[float, float, float]
    covariance: np.ndarray
    score: float
    accepted: bool
    reason: str | None = None  # why it was rejected
    information: np.ndarray | None = None


class LikelihoodField:
    """Distance in metres from each cell of ``grid`` to its nearest occupied cell, at most
    ``max_distance_m``; kept up to date box by box as scans are integrated.

    The array has the grid's shape and origin; when the grid grows, the next
    :meth:`update` rebuilds the whole field (rare: growth pads whole tiles with room).
    """

    def __init__(self, grid: LogOddsGrid, max_distance_m: float = 0.5):
        self.grid = grid
        self.max_distance_m = float(max_distance_m)
        self.margin_cells = int(math.ceil(max_distance_m / grid.resolution_m)) + 1
        self.level_m = self.max_distance_m / (LEVELS - 1)
        self.has_walls = False
        self.rebuild()

    def _geometry(self) -> tuple:
        g = self.grid
        return g.origin_x, g.origin_y, g.shape

    def rebuild(self) -> None:
        """The whole field from the grid (a cv2 distance transform of what was seen)."""
        self.geometry = self._geometry()
        self.distance = np.full(self.grid.shape, self.max_distance_m, dtype=np.float32)
        self.levels = np.full(self.grid.shape, LEVELS - 1, dtype=np.uint8)
        e = self.grid.extent
        if e[0] < e[1]:
            self._recompute(int(e[0]), int(e[1]), int(e[2]), int(e[3]))

    def update(self, x_min: float, y_min: float, x_max: float, y_max: float) -> None:
        """Recompute the distances in the world box (after integrating a scan inside it)."""
        if self._geometry() != self.geometry:
            self.rebuild()
            return
        (c0, c1), (r0, r1) = (np.floor(v).astype(np.int64) for v in
                              self.grid.to_cells((x_min, x_max), (y_min, y_max)))
        h, w = self.grid.shape
        r0, c0 = max(int(r0), 0), max(int(c0), 0)
        r1, c1 = min(int(r1) + 1, h), min(int(c1) + 1, w)
        if r0 < r1 and c0 < c1:
            self._recompute(r0, r1, c0, c1)

    def _recompute(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """Distances of rows r0..r1, cols c0..c1 (half-open), exact up to max_distance_m:
        the transform runs over the box widened by that much."""
        h, w = self.grid.shape
        m = self.margin_cells
        a0, a1, b0, b1 = max(r0 - m, 0), min(r1 + m, h), max(c0 - m, 0), min(c1 + m, w)
        occupied = self.grid.logodds[a0:a1, b0:b1] > self.grid.model.occupied_above
        if occupied.any():
            self.has_walls = True
            cells = cv2.distanceTransform(np.where(occupied, 0, 255).astype(np.uint8),
                                          cv2.DIST_L2, 5)
            block = np.minimum(cells * np.float32(self.grid.resolution_m),
                               np.float32(self.max_distance_m))
            self.distance[r0:r1, c0:c1] = block[r0 - a0:r1 - a0, c0 - b0:c1 - b0]
        else:
            self.distance[r0:r1, c0:c1] = self.max_distance_m
        self.levels[r0:r1, c0:c1] = np.rint(self.distance[r0:r1, c0:c1] / self.level_m)

    def sample(self, x: np.ndarray, y: np.ndarray):
        """Distances (m) at world points, bilinear between cell centres, and their gradient
        (dd/dx, dd/dy); points off the grid are ``max_distance_m`` away, gradient 0."""
        g = self.grid
        col, row = g.to_cells(x, y)
        u, v = col - 0.5, row - 0.5
        i, j = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        fu, fv = u - i, v - j
        h, w = self.distance.shape
        inside = (i >= 0) & (i < w - 1) & (j >= 0) & (j < h - 1)
        i, j = np.where(inside, i, 0), np.where(inside, j, 0)
        d = self.distance
        d00, d01, d10, d11 = d[j, i], d[j, i + 1], d[j + 1, i], d[j + 1, i + 1]
        du0, du1 = d01 - d00, d11 - d10
        dist = d00 + fu * du0 + fv * (d10 - d00 + fu * (du1 - du0))
        inv = 1.0 / g.resolution_m
        grad_x = ((1 - fv) * du0 + fv * du1) * inv
        grad_y = ((1 - fu) * (d10 - d00) + fu * (d11 - d01)) * inv
        return (np.where(inside, dist, self.max_distance_m), np.where(inside, grad_x, 0.0),
                np.where(inside, grad_y, 0.0))


def scan_points(scan: LaserScan, max_range_m: float = math.inf,
                spacing_m: float = 0.0) -> np.ndarray:
    """The returns (N, 2) in the sensor's frame, up to ``max_range_m``; with ``spacing_m``,
    the first return in each square of that size only."""
    r = scan.ranges.astype(np.float64)
    keep = scan.valid() & (r <= max_range_m)
    a = scan.angles()[keep]
    return thin_points(np.column_stack([r[keep] * np.cos(a), r[keep] * np.sin(a)]),
                       spacing_m)


def thin_points(points: np.ndarray, spacing_m: float) -> np.ndarray:
    """The first of ``points`` (N, 2) in each square ``spacing_m`` wide (all if 0)."""
    if spacing_m <= 0 or not len(points):
        return points
    keys = np.floor(points / spacing_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


@njit(cache=True, nogil=True)
def correlate(levels, inv_res, px, py, x0, y0, yaws, offsets, lut, out):
    """``out[k, j, i]``: mean likelihood of the points (px, py) turned by ``yaws[k]`` and put
    at (x0 + offsets[i], y0 + offsets[j]) (x0, y0 metres from the grid's corner, offsets in
    cells); ``lut`` maps a cell's quantised distance (``levels``) to a likelihood, off the
    grid 0."""
    h, w = levels.shape
    n = px.shape[0]
    m = offsets.shape[0]
    out[:] = 0.0
    for k in range(yaws.shape[0]):
        c = math.cos(yaws[k])
        s = math.sin(yaws[k])
        for p in range(n):
            col = int(math.floor((x0 + c * px[p] - s * py[p]) * inv_res))
            row = int(math.floor((y0 + s * px[p] + c * py[p]) * inv_res))
            for j in range(m):
                r = row + offsets[j]
                if r < 0 or r >= h:
                    continue
                for i in range(m):
                    cc = col + offsets[i]
                    if 0 <= cc < w:
                        out[k, j, i] += lut[levels[r, cc]]
    out /= max(n, 1)


@njit(cache=True, nogil=True)
def score_poses(levels, free, inv_res, px, py, qx, qy, xs, ys, yaws, lut, out):
    """``out[k, n]``: mean likelihood of the returns (px, py) turned by ``yaws[k]`` and put
    at (xs[n], ys[n]) (metres from the grid's corner), a return counting only where the
    point (qx, qy) a little short of it on its beam is in a ``free`` cell: a beam reaches
    its wall through free space, so a scan put where the map has solid or unknown before
    its walls does not explain itself. The global search's kernel, as :func:`correlate` is
    the windowed one's."""
    h, w = levels.shape
    count = px.shape[0]
    for k in range(yaws.shape[0]):
        c = math.cos(yaws[k])
        s = math.sin(yaws[k])
        for n in range(xs.shape[0]):
            total = 0.0
            for p in range(count):
                row = int(math.floor((ys[n] + s * qx[p] + c * qy[p]) * inv_res))
                col = int(math.floor((xs[n] + c * qx[p] - s * qy[p]) * inv_res))
                if not (0 <= row < h and 0 <= col < w) or not free[row, col]:
                    continue
                row = int(math.floor((ys[n] + s * px[p] + c * py[p]) * inv_res))
                col = int(math.floor((xs[n] + c * px[p] - s * py[p]) * inv_res))
                if 0 <= row < h and 0 <= col < w:
                    total += lut[levels[row, col]]
            out[k, n] = total / max(count, 1)


def weighted_covariance(coordinates, weights: np.ndarray) -> np.ndarray:
    """The covariance of points whose coordinates are the arrays ``coordinates`` (one per
    axis, all of the shape of ``weights``), weighted by ``weights``."""
    w = weights / weights.sum()
    centred = [c - np.sum(w * c) for c in coordinates]
    return np.array([[np.sum(w * a * b) for b in centred] for a in centred])


class ScanMatcher:
    """Scan-to-map matching around a predicted pose (see the module's notes)."""

    def __init__(self, params: ScanMatcherParams | None = None):
        self.params = params or ScanMatcherParams()

    def prior_covariance(self, increment=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The covariance of a pose predicted by an odometry ``increment`` (dx, dy, dyaw)."""
        p = self.params
        sigma_m = p.prior_sigma_m + p.prior_sigma_per_m * math.hypot(increment[0],
                                                                     increment[1])
        sigma_rad = p.prior_sigma_rad + p.prior_sigma_rad_per_rad * abs(increment[2])
        return np.diag([sigma_m ** 2, sigma_m ** 2, sigma_rad ** 2])

    def _search(self, field, points, predicted, information, centre, half_cells, step_cells,
                yaw_half, yaw_step, sigma_m):
        """One correlative level on a lattice around ``centre``: its most probable pose
        (score and prior together), and the covariances (x, y, yaw) of the lattice
        weighted by the score alone and of the whole lattice (what the scan says, without
        the prior, against knowing nothing over the window)."""
        g = field.grid
        p = self.params
        res = g.resolution_m
        k = int(round(half_cells / step_cells))
        offsets = np.arange(-k, k + 1, dtype=np.int64) * step_cells
        turns = round(yaw_half / yaw_step)
        yaws = centre[2] + yaw_step * np.arange(-turns, turns + 1)
        lut = np.exp(-0.5 * (np.arange(LEVELS) * field.level_m / sigma_m) ** 2)
        scores = np.empty((len(yaws), len(offsets), len(offsets)))
        correlate(field.levels, 1.0 / res, points[:, 0], points[:, 1], centre[0] - g.origin_x,
                  centre[1] - g.origin_y, yaws, offsets, lut, scores)
        axes = (centre[0] + offsets * res - predicted[0],  # along i: x, j: y, k: yaw
                centre[1] + offsets * res - predicted[1], wrap_angle(yaws - predicted[2]))
        lattice = np.broadcast_arrays(axes[0][None, None, :], axes[1][None, :, None],
                                      axes[2][:, None, None])
        prior = -0.5 * sum(information[a, b] * lattice[a] * lattice[b]
                           for a in range(3) for b in range(3))
        posterior = prior + (scores - scores.max()) / p.score_scale
        kk, jj, ii = np.unravel_index(np.argmax(posterior), scores.shape)
        best = (centre[0] + offsets[ii] * res, centre[1] + offsets[jj] * res, float(yaws[kk]))
        quantisation = np.diag([(step_cells * res) ** 2, (step_cells * res) ** 2,
                                yaw_step ** 2]) / 12
        return best, *(weighted_covariance(lattice, weights) + quantisation for weights in
                       (np.exp((scores - scores.max()) / p.score_scale),
                        np.ones_like(scores)))

    def _refine(self, field, points, start, predicted, prior):
        """Levenberg–Marquardt on the returns' distances with the prediction as a prior;
        returns the pose and the final normal matrix (the inverse covariance)."""
        p = self.params
        inv_var = 1.0 / p.sigma_m ** 2

        def linearise(pose):
            world = points_to_world(points, pose)
            d, gx, gy = field.sample(world[:, 0], world[:, 1])
            weight = inv_var / (1.0 + (d / (2.0 * p.sigma_m)) ** 2)  # Cauchy
            jac = np.column_stack([gx, gy, -gx * (world[:, 1] - pose[1])
                                   + gy * (world[:, 0] - pose[0])])
            off = np.array([pose[0] - predicted[0], pose[1] - predicted[1],
                            wrap_angle(pose[2] - predicted[2])])
            cost = float(np.sum(weight * d * d) + off @ prior @ off)
            normal = jac.T @ (weight[:, None] * jac) + prior
            gradient = jac.T @ (weight * d) + prior @ off
            return cost, normal, gradient

        pose = start
        cost, normal, gradient = linearise(pose)
        damping = 1e-3
        for _ in range(p.max_iterations):
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), -gradient)
            if abs(step[0]) + abs(step[1]) < 1e-3 and abs(step[2]) < 1e-4:  # sub-mm
                break
            trial = (pose[0] + step[0], pose[1] + step[1], pose[2] + step[2])
            trial_cost, trial_normal, trial_gradient = linearise(trial)
            if trial_cost < cost:
                pose, cost, normal, gradient = trial, trial_cost, trial_normal, trial_gradient
                damping = max(damping / 10, 1e-7)
            else:
                damping *= 10
        return pose, normal

    def points(self, scan: LaserScan) -> np.ndarray:
        """The returns of ``scan`` this matcher uses (range and spacing from its params)."""
        return scan_points(scan, self.params.max_range_m, self.params.point_spacing_m)

    def match(self, points: np.ndarray, predicted: tuple[float, float, float],
              field: LikelihoodField, prior_covariance: np.ndarray | None = None) -> MatchResult:
        """The pose of the scan whose returns are ``points`` (N, 2, sensor frame: see
        :meth:`points`), searched around the sensor's ``predicted`` world pose, whose
        covariance is ``prior_covariance`` (default: :meth:`prior_covariance` at rest)."""
        p = self.params
        predicted = tuple(float(v) for v in predicted)
        prior_covariance = self.prior_covariance() if prior_covariance is None else \
            np.asarray(prior_covariance, dtype=np.float64)
        information = np.linalg.inv(prior_covariance)
        res = field.grid.resolution_m
        if not all(math.isfinite(v) for v in predicted):
            return MatchResult(predicted, prior_covariance, 0.0, False, "bad_pose")
        if len(points) < p.min_points:
            return MatchResult(predicted, prior_covariance, 0.0, False, "too_few_returns")
        if not field.has_walls:
            return MatchResult(predicted, prior_covariance, 0.0, False, "no_map")
        step = max(1, int(round(p.coarse_step_m / res)))
        # the coarse level scores with a likelihood coarse_sigma_m wide: returns closer
        # together than that say the same, one of them is enough
        coarse, seen, unseen = self._search(
            field, thin_points(points, p.coarse_sigma_m), predicted, information, predicted,
            int(round(p.window_m / res)), step, p.window_rad, p.coarse_step_rad,
            p.coarse_sigma_m)
        fine, _, _ = self._search(field, points, predicted, information, coarse, step, 1,
                                  p.coarse_step_rad, p.fine_step_rad, p.sigma_m)
        refined, normal = self._refine(field, points, fine, predicted, information)
        # directions in which the scores leave most of the window's spread (seen v >=
        # flat_ratio * unseen v) are not observed: they keep the prediction
        ratio, basis = scipy.linalg.eigh(seen, unseen)
        flat = basis[:, ratio >= p.flat_ratio]
        keep = flat @ flat.T @ unseen  # the projector onto them (basis is unseen-orthonormal)
        change = np.array(refined) - predicted
        change[2] = wrap_angle(float(change[2]))
        change -= keep @ change
        pose = (predicted[0] + float(change[0]), predicted[1] + float(change[1]),
                wrap_angle(predicted[2] + float(change[2])))
        rest = np.eye(3) - keep
        covariance = rest @ np.linalg.inv(normal) @ rest.T + keep @ prior_covariance @ keep.T
        observed = rest.T @ (normal - information) @ rest  # the returns' share, seen only
        world = points_to_world(points, pose)
        d, _, _ = field.sample(world[:, 0], world[:, 1])
        score = float(np.mean(np.exp(-0.5 * (d / p.sigma_m) ** 2)))
        reach = p.window_m + step * res
        if max(abs(pose[0] - predicted[0]), abs(pose[1] - predicted[1])) > reach or \
                abs(wrap_angle(pose[2] - predicted[2])) > p.window_rad + p.coarse_step_rad:
            return MatchResult(predicted, prior_covariance, score, False, "left_window")
        if score < p.min_score:
            return MatchResult(predicted, prior_covariance, score, False, "weak_match")
        if float(change @ information @ change) > p.gate_chi2:
            return MatchResult(predicted, prior_covariance, score, False, "gated")
        return MatchResult(pose, covariance, score, True,
                           information=0.5 * (observed + observed.T))
