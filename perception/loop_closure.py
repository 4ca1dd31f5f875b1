"""Loop closure over a localized log (``optctl map LOG --close-loops``): a pose graph
(:mod:`perception.pose_graph`) on top of the scan-to-map localizer, as Karto and
slam_toolbox put one on top of their scan matchers.

The localizer matches each scan against everything mapped before it, so where the robot
comes back to a place its pose snaps onto the old map in one step: the drift of the whole
way round is corrected at one scan, and the map keeps it as a kink (a wall drawn twice
where the loop closed, a corridor bent). The graph spreads it over the loop instead:

- **Nodes.** The scans that go into the map, one every ``node_spacing_m`` of travel or
  ``node_turn_rad`` of turn, at their localized poses (the starting point); the scans
  between follow the node before them.
- **Sequential constraints** say what the scans say locally. Each node is matched against
  the *running map* (the nodes of the last ``local_map_m`` of travel, at most
  ``running_nodes``, drawn at their localized poses) around the pose the odometry
  increment predicts from the node before. The constraint to that node is the localized
  step with the running match's information (the odometry prior included: a corridor that
  says nothing along itself is still held by the wheels there); where the running map puts
  the scan more than ``snap_m`` / ``snap_rad`` away from the localized step, that step was
  a snap onto the old map, and the constraint is the running map's step instead
  (``snaps_undone``), so the loops can spread it.
- **Loop constraints** tie a node to the older map: the nodes at least
  ``min_loop_travel_m`` of travel before it and within ``submap_m`` of it. The search
  window is the localizer's own (the localized poses are already close); a match is a
  loop only if it explains its scan at least ``loop_score_share`` as well as the running
  map does. Its constraint carries the scan's own information (none along what it does
  not observe) to the nearest old node.
- **The solve** is done once, under a Cauchy loss (one wrong loop bends the map little).

Scans held back (``optctl map`` judges a map on scans it never saw) are never nodes: each
keeps its localized pose relative to the node before it and follows that node's
correction.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from optctl.core.config import param
from optctl.core.geometry import compose_poses, relative_pose, travelled_m, wrap_angle
from optctl.core.robot import MountPose, RobotProfile
from perception.lidar_mapper import LidarMapper, LidarMapperParams
from perception.pose_graph import Constraint, optimize
from perception.scan_localizer import survey_params
from perception.scan_matcher import LikelihoodField, MatchResult, ScanMatcher, ScanMatcherParams


@dataclass(frozen=True)
class LoopClosureParams:
    """Defaults: slam_toolbox's running buffer (10 m, a bounded number of scans) and loop
    distances; the snap thresholds (twice the matcher's ``sigma_m``) and the score share
    chosen on five logs together (CSAIL and URG-04LX raw odometry; the Intel, ACES and
    Freiburg corrected logs)."""

    node_spacing_m: float = param(0.3, lo=0.0, hi=100.0,
                                  doc="a scan is a node once this far from the last node "
                                      "(or turned node_turn_rad); the rest follow it")
    node_turn_rad: float = param(0.3, lo=0.0, hi=10.0)
    snap_m: float = param(0.2, lo=0.0, hi=100.0,
                          doc="a localized step further than this (or snap_rad) from where "
                              "the running map puts the scan is a snap onto older map: the "
                              "graph gets the running map's step instead")
    snap_rad: float = param(0.1, lo=0.0, hi=10.0)
    local_map_m: float = param(10.0, lo=0.0, hi=1000.0,
                               doc="the running map: the nodes of this much travel back")
    running_nodes: int = param(20, lo=1, hi=100000, doc="... at most this many")
    min_loop_travel_m: float = param(10.0, lo=0.0, hi=1e6,
                                     doc="a loop joins nodes at least this much travel "
                                         "apart (closer ones are the running map's)")
    submap_m: float = param(5.0, lo=0.0, hi=1000.0, open_lo=True,
                            doc="the older map a loop matches: the old nodes within this "
                                "distance of the node")
    loop_score_share: float = param(0.5, lo=0.0, hi=2.0,
                                    doc="a loop match must explain its scan at least this "
                                        "share as well as the running map does (a scan "
                                        "the old map explains worse is not of that place)")
    loss_scale: float = param(3.0, lo=0.0, hi=1e6, open_lo=True,
                              doc="the Cauchy loss's width, in sigmas of a constraint")


def rotate_information(information: np.ndarray, yaw: float) -> np.ndarray:
    """A world-frame pose information matrix seen in a frame turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> frame
    return rotation @ information @ rotation.T


class LoopCloser:
    """The pose graph of a localized log and its solution (see the module's notes)."""

    def __init__(self, mapper_params: LidarMapperParams,
                 matcher: ScanMatcherParams | None = None,
                 params: LoopClosureParams | None = None):
        self.params = params or LoopClosureParams()
        self.matcher = ScanMatcher(matcher)
        reach = self.matcher.params.max_range_m
        self.mapper_params = survey_params(
            mapper_params, max_range_m=reach,
            grid=dataclasses.replace(mapper_params.grid, initial_size_m=2 * reach + 10.0))
        self.robot = dataclasses.replace(RobotProfile(), lidar_mount=MountPose())
        self.rejected: dict[str, int] = {}
        self.loop_searches = self.loops = self.snaps = 0
        self.match_s = self.map_s = self.graph_s = 0.0
        self.solution = None

    def _field(self, scans, poses: np.ndarray, members: np.ndarray) -> LikelihoodField:
        start = time.perf_counter()
        mapper = LidarMapper(self.mapper_params, self.robot,
                             tuple(poses[members, :2].mean(axis=0)))
        for i in members:
            mapper.integrate(scans[i], tuple(poses[i]))
        field = LikelihoodField(mapper.grid, self.matcher.params.max_distance_m)
        self.map_s += time.perf_counter() - start
        return field

    def _match(self, scan, predicted, field, covariance: np.ndarray) -> MatchResult:
        start = time.perf_counter()
        result = self.matcher.match(self.matcher.points(scan), predicted, field, covariance)
        self.match_s += time.perf_counter() - start
        if not result.accepted:
            self.rejected[result.reason] = self.rejected.get(result.reason, 0) + 1
        return result

    def constraints(self, scans: list, poses: np.ndarray,
                    odometry: np.ndarray) -> list[Constraint]:
        """The graph of the nodes ``scans`` at their localized ``poses`` (N, 3), whose
        logged (odometry) poses are ``odometry`` (N, 3)."""
        p = self.params
        distance = travelled_m(poses)
        constraints = []
        for k in range(1, len(scans)):
            recent = np.arange(max(0, k - p.running_nodes), k)
            recent = recent[distance[recent] >= distance[k - 1] - p.local_map_m]
            increment = relative_pose(tuple(odometry[k - 1]), tuple(odometry[k]))
            result = self._match(scans[k], compose_poses(tuple(poses[k - 1]), increment),
                                 self._field(scans, poses, recent),
                                 self.matcher.prior_covariance(increment))
            local_score = result.score
            information = rotate_information(np.linalg.inv(result.covariance),
                                             poses[k - 1][2])
            step = np.array(relative_pose(tuple(poses[k - 1]), tuple(poses[k])))
            local = np.array(relative_pose(tuple(poses[k - 1]), result.pose))
            off = step - local
            off[2] = wrap_angle(off[2])
            if math.hypot(off[0], off[1]) > p.snap_m or abs(off[2]) > p.snap_rad:
                self.snaps += 1  # the running map disagrees: a snap onto older map
                step = local
            constraints.append(Constraint(k - 1, k, tuple(step), information))
            old = np.nonzero(distance <= distance[k] - p.min_loop_travel_m)[0]
            gap = np.hypot(*(poses[old, :2] - poses[k, :2]).T)
            old, gap = old[gap <= p.submap_m], gap[gap <= p.submap_m]
            if not len(old):
                continue
            self.loop_searches += 1
            result = self._match(scans[k], tuple(poses[k]), self._field(scans, poses, old),
                                 self.matcher.prior_covariance())
            if result.accepted and result.score >= p.loop_score_share * local_score:
                anchor = int(old[np.argmin(gap)])
                self.loops += 1
                constraints.append(Constraint(
                    anchor, k, relative_pose(tuple(poses[anchor]), result.pose),
                    rotate_information(result.information, poses[anchor][2])))
        return constraints

    def close(self, scans: list, poses: np.ndarray, odometry: np.ndarray,
              nodes: np.ndarray) -> np.ndarray:
        """Every scan's pose after the graph is solved: ``scans`` with their localized
        ``poses`` and logged ``odometry`` (N, 3); ``nodes`` (bool, N) are the map's scans,
        the rest follow the node before them (the first scan is always a node: the
        graph's frame)."""
        poses = np.asarray(poses, dtype=np.float64)
        nodes = self._spaced(poses, np.asarray(nodes, dtype=bool))
        index = np.nonzero(nodes)[0]
        graph = self.constraints([scans[i] for i in index], poses[index],
                                 np.asarray(odometry, dtype=np.float64)[index])
        start = time.perf_counter()
        self.solution = optimize(poses[index], graph, self.params.loss_scale)
        self.graph_s += time.perf_counter() - start
        solved = np.empty_like(poses)
        solved[index] = self.solution.poses
        owner = index[np.searchsorted(index, np.arange(len(poses)), side="right") - 1]
        for i in np.nonzero(~nodes)[0]:
            solved[i] = compose_poses(tuple(solved[owner[i]]),
                                      relative_pose(tuple(poses[owner[i]]), tuple(poses[i])))
        return solved

    def _spaced(self, poses: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The candidates that become nodes: the first scan, then each one that moved
        ``node_spacing_m`` or turned ``node_turn_rad`` from the last node."""
        p = self.params
        nodes = np.zeros(len(poses), dtype=bool)
        nodes[0] = True
        last = poses[0]
        for i in np.nonzero(candidates[1:])[0] + 1:
            step = relative_pose(tuple(last), tuple(poses[i]))
            if math.hypot(step[0], step[1]) >= p.node_spacing_m or \
                    abs(step[2]) >= p.node_turn_rad:
                nodes[i], last = True, poses[i]
        return nodes

    def figures(self) -> dict:
        return {"loop_searches": self.loop_searches, "loop_closures": self.loops,
                "snaps_undone": self.snaps,
                "graph_matches_rejected": sum(self.rejected.values()),
                "graph_match_s": self.match_s, "graph_map_s": self.map_s,
                "graph_s": self.graph_s,
                "graph_cost_before_after": [self.solution.initial_cost, self.solution.final_cost]
                if self.solution else None}
