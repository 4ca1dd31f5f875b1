"""Fault injection for simulated runs (``config.faults``), seeded from the run's seed.

Faults sit around the simulated devices and the topics, never inside the stack's nodes:

- topic faults are bus taps (:meth:`optctl.core.bus.Bus.add_tap`), so every message on
  the topic passes the fault first: LIDAR dropouts, delays (held back and released by the
  injector node past the tap) and NaN bursts on ``scan``; NaN poses on ``pose_actual``;
  dropouts of ``odom_raw``; GPS outages and jumps on ``gps/fix``;
- device faults wrap the simulated hardware: wheel slip (the ground moves less than the
  wheels turn, which odometry cannot see); an MPC solver that fails goes through the
  controller's solve hook (:meth:`optctl.control.mpc.MpcController.set_solve_hook`: the
  solve reports a failure, so steering must fall back to Newman's law and count it);
- ``raise_node`` makes a node's ``step`` raise :class:`InjectedFault` for ``raise_s``;
- map faults tap every mapper's outputs: ``mapper_killed`` drops them all (a crashed
  process), ``map_frozen`` sends each mapper's map of the onset again, freshly stamped, and
  no tiles (a stalled one: the watchdogs see fresh maps); a pop-up of the same run waits for
  the map fault, so only the raw sensors can show it;
- world faults add obstacles to the run's world: a barrel that pops up on the path closer
  than the profiler's look-ahead, at cruise (``popup_*``) and one that crosses the path ahead
  (``crossing_*``); :class:`FaultInjector` reports each with the stop it got and the
  guard's reaction: from the first scan after which the command steering asks for, rolled
  out from the true state by the guard's base model against the true obstacle, would meet
  it, to the guard's first cut of the speed (``reaction_ms``).

Every fault acts in one window whose start is drawn in [onset_min_s, onset_max_s]; world
faults start at the first moment after that when the robot is on a straight stretch with
room. With every fault off nothing is added and a run is bit-identical to one without.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from optctl.control.mpc import MpcController, SolveStatus
from optctl.core.config import param
from optctl.core.errors import UserError
from optctl.core.geodesy import enu_to_geodetic, geodetic_to_enu
from optctl.core.messages import (
    CrawlerState,
    CSpaceGrid,
    GpsFix,
    LaserScan,
    PathList,
    PoseEstimate,
    SegType,
    VelocityCommand,
)
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from planning import segments as geometry
from robot_io.sim.scene import MovingObstacle
from robot_io.sim.world import footprint_polygon


@dataclass(frozen=True)
class FaultParams:
    """Faults injected into a simulated run (``robot_io.sim.faults``); default: none.

    Each fault acts in one window whose start is drawn from the run's seed in
    [onset_min_s, onset_max_s]; a duration (or size) of 0 switches that fault off.
    """

    onset_min_s: float = param(3.0, lo=0.0, hi=1e6)
    onset_max_s: float = param(6.0, lo=0.0, hi=1e6)
    lidar_dropout_s: float = param(0.0, lo=0.0, hi=1e4, doc="no scans for this long")
    lidar_delay_s: float = param(0.0, lo=0.0, hi=10.0, doc="scans arrive this late ...")
    lidar_delay_window_s: float = param(3.0, lo=0.0, hi=1e4, doc="... for this long")
    scan_nan_s: float = param(0.0, lo=0.0, hi=1e4, doc="NaN burst in the scan ranges")
    scan_nan_fraction: float = param(1.0, lo=0.0, hi=1.0, doc="share of beams made NaN")
    pose_nan_s: float = param(0.0, lo=0.0, hi=1e4, doc="pose_actual all NaN this long")
    odom_dropout_s: float = param(0.0, lo=0.0, hi=1e4, doc="no odom_raw this long")
    gps_jump_m: float = param(0.0, lo=0.0, hi=1e4, doc="fixes off by this (random "
                                                        "direction) ...")
    gps_jump_s: float = param(5.0, lo=0.0, hi=1e4, doc="... for this long")
    gps_outage_s: float = param(0.0, lo=0.0, hi=1e4, doc="no fixes this long")
    wheel_slip: float = param(0.0, lo=0.0, hi=0.9, doc="share of the wheels' travel "
                                                        "lost on the ground ...")
    wheel_slip_s: float = param(3.0, lo=0.0, hi=1e4, doc="... for this long")
    mpc_failure_s: float = param(0.0, lo=0.0, hi=1e4, doc="the MPC's solver fails")
    raise_node: str = param("", doc="a node whose step raises (empty: none) ...")
    raise_s: float = param(1.5, lo=0.0, hi=1e4, doc="... for this long")
    popup_speed_mps: float = param(0.0, lo=0.0, hi=20.0,
                                   doc="pop-up obstacle ahead on the path once the robot "
                                       "cruises this fast on a line (0: none)")
    popup_reaction_s: float = param(0.5, lo=0.0, hi=10.0,
                                    doc="gap = speed * this + popup_braking_factor * "
                                        "speed^2 / (2 max_decel) ...")
    popup_braking_factor: float = param(1.2, lo=0.0, hi=100.0,
                                        doc="... (below 1 a contact is unavoidable)")
    popup_gap_m: float = param(0.0, lo=0.0, hi=100.0,
                               doc="a fixed gap instead (0: the formula above)")
    popup_hold_s: float = param(4.0, lo=0.0, hi=1e4, open_lo=True,
                                doc="the pop-up vanishes after this long")
    popup_radius_m: float = param(0.3, lo=0.01, hi=10.0)
    crossing_speed_mps: float = param(0.0, lo=0.0, hi=20.0,
                                      doc="an obstacle crosses the path ahead (0: none)")
    crossing_ahead_m: float = param(4.0, lo=0.0, hi=1000.0,
                                    doc="where it crosses, ahead of the footprint along "
                                        "the path")
    crossing_offset_m: float = param(2.0, lo=0.0, hi=1000.0,
                                     doc="it starts this far to the side")
    mapper_killed_s: float = param(0.0, lo=0.0, hi=1e4,
                                   doc="every mapper publishes nothing for this long")
    map_frozen_s: float = param(0.0, lo=0.0, hi=1e4,
                                doc="every mapper sends the map it had at the onset again, "
                                    "freshly stamped, and no tiles, for this long")

    def __post_init__(self):
        if self.onset_max_s < self.onset_min_s:
            raise ValueError("onset_max_s must not be below onset_min_s")


#: fault kinds, in the order their onsets are drawn (never reorder: it changes every run)
KINDS = ("lidar_dropout", "lidar_delay", "scan_nan", "pose_nan", "odom_dropout", "gps_jump",
         "gps_outage", "wheel_slip", "mpc_failure", "node_raise", "popup", "crossing")
#: kinds added later, drawn after the rest, so the runs of the others stay as they were
LATER_KINDS = ("mapper_killed", "map_frozen")
MAP_FAULTS = LATER_KINDS
#: the nodes whose outputs the map faults tap
MAPPERS = ("lidar_mapper", "sonar_mapper", "vision_mapper")
#: the stream of the run's SeedSequence that faults draw from (the simulator's are 0..4)
SEED_KEY = 0xFA17


class InjectedFault(RuntimeError):
    """Raised on purpose by a ``raise_node`` fault (so failures can be told apart)."""


@dataclass(frozen=True)
class Window:
    start_s: float
    end_s: float

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


def clearance_m(footprint, pose: tuple[float, float, float], cx: float, cy: float,
                radius: float) -> float:
    """Distance from a circle to the footprint polygon at ``pose`` (<= 0: touching)."""
    poly = footprint_polygon(footprint, *pose)
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    t = np.clip(((cx - a[:, 0]) * d[:, 0] + (cy - a[:, 1]) * d[:, 1])
                / np.maximum((d * d).sum(axis=1), 1e-12), 0.0, 1.0)
    near = a + t[:, None] * d
    edge = float(np.min(np.hypot(near[:, 0] - cx, near[:, 1] - cy)))
    # inside the polygon (ray casting): the centre is under the robot
    inside = False
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if (y0 > cy) != (y1 > cy) and cx < x0 + (cy - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return -edge - radius if inside else edge - radius


def outline(obstacle: MovingObstacle, now: float, spacing_m: float = 0.01) -> np.ndarray:
    """A circular obstacle's outline at ``now`` as points ``spacing_m`` apart."""
    cx, cy = obstacle.position(now)
    count = max(8, math.ceil(2 * math.pi * obstacle.radius_m / spacing_m))
    angles = np.linspace(0.0, 2 * math.pi, count, endpoint=False)
    return np.column_stack((cx + obstacle.radius_m * np.cos(angles),
                            cy + obstacle.radius_m * np.sin(angles)))


def point_ahead(segments, index: int, s: float, distance: float):
    """Pose (x, y, psi) ``distance`` metres of travel ahead of (segment, s) on a path
    (spins skipped), or None past its end."""
    left = distance
    while index < len(segments):
        seg = segments[index]
        if seg.seg_type != SegType.SPIN_IN_PLACE:
            if seg.length - s >= left:
                x, y, psi = geometry.pose_at(seg, s + left)
                return float(x), float(y), float(psi)
            left -= max(seg.length - s, 0.0)
        index, s = index + 1, 0.0
    return None


class FaultInjector(Node):
    """The faults of one simulated run; steps at 100 Hz (releases delayed scans, places
    world faults, follows them) and keeps ``injected`` counts and ``events`` reports."""

    def __init__(self, params: FaultParams, robot: RobotProfile,
                 gps_datum: tuple[float, float], simulation, seed: int, *,
                 state_topic: str = "crawler_des_state", path_topic: str = "path_list",
                 name: str = "fault_injector"):
        super().__init__(name, rate_hz=100.0)
        self.params = params
        self.profile = robot
        self.gps_datum = gps_datum
        self.simulation = simulation
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, SEED_KEY]))
        p = params
        onsets = {k: float(self.rng.uniform(p.onset_min_s, p.onset_max_s)) for k in KINDS}
        lengths = {"lidar_dropout": p.lidar_dropout_s,
                   "lidar_delay": p.lidar_delay_window_s if p.lidar_delay_s > 0 else 0.0,
                   "scan_nan": p.scan_nan_s, "pose_nan": p.pose_nan_s,
                   "odom_dropout": p.odom_dropout_s,
                   "gps_jump": p.gps_jump_s if p.gps_jump_m > 0 else 0.0,
                   "gps_outage": p.gps_outage_s,
                   "wheel_slip": p.wheel_slip_s if p.wheel_slip > 0 else 0.0,
                   "mpc_failure": p.mpc_failure_s,
                   "node_raise": p.raise_s if p.raise_node else 0.0,
                   "popup": math.inf if p.popup_speed_mps > 0 else 0.0,
                   "crossing": math.inf if p.crossing_speed_mps > 0 else 0.0,
                   "mapper_killed": p.mapper_killed_s, "map_frozen": p.map_frozen_s}
        angle = float(self.rng.uniform(-math.pi, math.pi))
        onsets.update({k: float(self.rng.uniform(p.onset_min_s, p.onset_max_s))
                       for k in LATER_KINDS})
        self.windows = {k: Window(onsets[k], onsets[k] + lengths[k])
                        for k in KINDS + LATER_KINDS if lengths[k] > 0}
        self.gps_offset = (p.gps_jump_m * math.cos(angle), p.gps_jump_m * math.sin(angle))
        self.injected = {k: 0 for k in self.windows}
        self.events: list[dict] = []
        self.state_in = self.subscribe(state_topic, CrawlerState)
        self.path_in = self.subscribe(path_topic, PathList, depth=8)
        self.paths: dict[int, tuple] = {}
        self.delayed: list[tuple[float, str, object]] = []
        self._map_topics: set[str] = set()
        self._frozen: dict[str, CSpaceGrid] = {}  # topic -> the map of the onset
        self.guard = None  # the collision guard, whose base model judges the reaction
        self._asked: VelocityCommand | None = None  # the last command steering asked for
        self._world_dynamic = simulation.world.dynamic
        self._followed: list[dict] = []
        self._speed: tuple[float, float] | None = None  # (time, true speed) last step
        self.accel = 0.0  # true acceleration, from the last two steps
        self.clock = lambda: 0.0

    def count(self, kind: str) -> None:
        self.injected[kind] += 1

    def active(self, kind: str, now: float) -> bool:
        window = self.windows.get(kind)
        return window is not None and window.active(now)

    # -- wiring -------------------------------------------------------------------------
    def attach(self, executor, nodes: dict[str, Node]) -> FaultInjector:
        """Tap the topics, wrap the devices and nodes the enabled faults need."""
        sim = self.simulation
        bus = executor.bus
        self.clock = bus.clock
        taps = []
        if {"lidar_dropout", "lidar_delay", "scan_nan"} & set(self.windows) and sim.lidar:
            taps.append((sim.lidar, "scan"))
        if "pose_nan" in self.windows and "pose_estimator" in nodes:
            taps.append((nodes["pose_estimator"], "pose_actual"))
        if "odom_dropout" in self.windows and sim.odometry:
            taps.append((sim.odometry, "odom_raw"))
        if {"gps_jump", "gps_outage"} & set(self.windows) and sim.gps:
            taps.append((sim.gps, "gps/fix"))
        if set(MAP_FAULTS) & set(self.windows):
            taps += [(nodes[name], output) for name in MAPPERS if name in nodes
                     for output in nodes[name].outputs]
        for node, topic in taps:
            topic = node.outputs[topic].topic
            if node.name in MAPPERS:
                self._map_topics.add(topic)
            bus.add_tap(topic, lambda message, topic=topic: self.tamper(topic, message))
        if {"popup", "crossing"} & set(self.windows):
            self.guard = nodes.get("collision_guard")
            bus.on(sim.lidar.outputs["scan"].topic if sim.lidar else "scan", self._saw)
            bus.on("cmd_vel/steering", self._asking)
            bus.on("cmd_vel", self._commanded)
        if "wheel_slip" in self.windows:
            self._wrap_slip(sim.robot)
        if "mpc_failure" in self.windows:
            controller = getattr(nodes.get("steering"), "controller", None)
            if not isinstance(controller, MpcController):
                raise UserError("faults.mpc_failure_s needs the MPC steering controller")
            controller.set_solve_hook(self._mpc_failure)
        if "node_raise" in self.windows:
            every = {n.name: n for n in executor.nodes}
            node = every.get(self.params.raise_node)
            if node is None:
                raise UserError(f"faults.raise_node {self.params.raise_node!r} is not a node "
                                f"of this run ({', '.join(sorted(every))})")
            self._wrap_raise(node)
        executor.add(self)
        return self

    def _mpc_failure(self) -> SolveStatus | None:
        """The MPC's solve hook: inside the window the solve fails (iteration limit)."""
        if self.active("mpc_failure", self.clock()):
            self.count("mpc_failure")
            return SolveStatus.FAILED
        return None

    def _wrap_slip(self, model) -> None:
        propose, keep = model.propose, 1.0 - self.params.wheel_slip

        def slipping(dt, speed_cmd, spin_cmd):
            start = model.state
            out = propose(dt, speed_cmd, spin_cmd)
            if not self.active("wheel_slip", self.clock()):
                return out
            self.count("wheel_slip")
            speed, spin = model.last_motion
            model.last_motion = (keep * speed, keep * spin)
            return replace(out, x=start.x + keep * (out.x - start.x),
                           y=start.y + keep * (out.y - start.y),
                           psi=math.remainder(start.psi + keep * math.remainder(
                               out.psi - start.psi, 2 * math.pi), 2 * math.pi),
                           speed=keep * out.speed, spin=keep * out.spin)

        model.propose = slipping

    def _wrap_raise(self, node: Node) -> None:
        step = node.step

        def raising(now):
            if self.active("node_raise", now):
                self.count("node_raise")
                raise InjectedFault(f"injected failure of {node.name}")
            return step(now)

        node.step = raising

    # -- topic faults -------------------------------------------------------------------
    def tamper(self, topic: str, message):
        """The message as the fault lets it through (None: dropped or held back)."""
        now = self.clock()
        if topic in self._map_topics:
            return self._map(topic, message, now)
        if topic == "scan":
            return self._scan(message, now)
        if topic == "pose_actual" and self.active("pose_nan", now):
            self.count("pose_nan")
            nan = math.nan
            return PoseEstimate(message.stamp, nan, nan, nan, nan, nan)
        if topic == "odom_raw" and self.active("odom_dropout", now):
            self.count("odom_dropout")
            return None
        if topic == "gps/fix":
            return self._fix(message, now)
        return message

    def _scan(self, scan: LaserScan, now: float):
        if self.active("lidar_dropout", now):
            self.count("lidar_dropout")
            return None
        if self.active("scan_nan", now):
            self.count("scan_nan")
            ranges = np.array(scan.ranges)
            ranges[self.rng.random(ranges.shape) < self.params.scan_nan_fraction] = np.nan
            scan = replace(scan, ranges=ranges)
        if self.active("lidar_delay", now):
            self.count("lidar_delay")
            self.delayed.append((now + self.params.lidar_delay_s, "scan", scan))
            return None
        return scan

    def _map(self, topic: str, message, now: float):
        if self.active("mapper_killed", now):
            self.count("mapper_killed")
            return None
        if not self.active("map_frozen", now):
            if isinstance(message, CSpaceGrid):
                self._frozen[topic] = message
            return message
        self.count("map_frozen")
        frozen = self._frozen.get(topic)
        if not isinstance(message, CSpaceGrid) or frozen is None:
            return None  # no tiles, no status: the mapper is stuck
        return replace(frozen, stamp=message.stamp)

    def _fix(self, fix: GpsFix, now: float):
        if self.active("gps_outage", now):
            self.count("gps_outage")
            return None
        if self.active("gps_jump", now):
            self.count("gps_jump")
            east, north, _ = geodetic_to_enu(fix.latitude_deg, fix.longitude_deg,
                                             *self.gps_datum)
            lat, lon, _ = enu_to_geodetic(float(east) + self.gps_offset[0],
                                          float(north) + self.gps_offset[1], *self.gps_datum)
            return replace(fix, latitude_deg=float(lat), longitude_deg=float(lon))
        return fix

    # -- the node -----------------------------------------------------------------------
    def step(self, now: float) -> None:
        if self.delayed:
            due = [d for d in self.delayed if d[0] <= now]
            self.delayed = [d for d in self.delayed if d[0] > now]
            for _, topic, message in due:
                self.bus.publish(topic, message, taps=False)  # past the tap that held it
        for path in self.path_in.take():
            self.paths = {path.path_id: tuple(path.segments)}
        speed = self.simulation.robot.state.speed
        if self._speed is not None and now > self._speed[0]:
            self.accel = (speed - self._speed[1]) / (now - self._speed[0])
        self._speed = (now, speed)
        for kind in ("popup", "crossing"):
            window = self.windows.get(kind)
            if window is not None and window.active(now) and self._place(kind, now):
                self.windows[kind] = Window(window.start_s, now)  # once per run
        self._follow(now)

    def _straight_ahead(self, need_m: float):
        """(point on the path beside the robot, unit tangent) on a line with ``need_m``
        of it left ahead of the footprint's front; None when not so placed."""
        state = self.state_in.latest()
        segments = self.paths.get(getattr(state, "path_id", None))
        if state is None or state.done or segments is None or state.seg_type != SegType.LINE \
                or not 0 <= state.seg_index < len(segments):
            return None
        truth = self.simulation.robot.state
        ux, uy = math.cos(state.psi_des), math.sin(state.psi_des)
        dx, dy = truth.x - state.x_des, truth.y - state.y_des
        along, lateral = dx * ux + dy * uy, -dx * uy + dy * ux
        heading = abs(math.remainder(truth.psi - state.psi_des, 2 * math.pi))
        left = segments[state.seg_index].length - state.lseg_des - along - self._front
        if abs(lateral) > 0.15 or heading > 0.15 or left < need_m:
            return None
        return (state.x_des + along * ux, state.y_des + along * uy), (ux, uy)

    @property
    def _front(self) -> float:
        return max(x for x, _ in self.profile.footprint)

    def _place(self, kind: str, now: float) -> bool:
        p = self.params
        truth = self.simulation.robot.state
        speed = truth.speed
        map_faults = [k for k in MAP_FAULTS if k in self.windows]
        if map_faults and not any(self.active(k, now) for k in map_faults):
            return False  # the map fault first: then only the raw sensors show it
        if kind == "popup":
            # at cruise: braking from an acceleration would first need a jerk-limited ramp
            if speed < p.popup_speed_mps or abs(self.accel) > 0.05:
                return False
            braking = speed * speed / (2 * self.profile.max_decel_mps2)
            gap = p.popup_gap_m or speed * p.popup_reaction_s + p.popup_braking_factor * braking
            r = p.popup_radius_m
            placed = self._straight_ahead(gap + 2 * r + 0.5)
            if placed is None:
                return False
            (bx, by), (ux, uy) = placed
            ahead = self._front + gap + r
            obstacle = MovingObstacle(x=bx + ahead * ux, y=by + ahead * uy, radius_m=r,
                                      appear_s=now, disappear_s=now + p.popup_hold_s)
            event = {"kind": "popup", "t_s": round(now, 3), "speed_mps": speed,
                     "gap_m": gap, "braking_m": braking}
        else:
            state = self.state_in.latest()
            segments = self.paths.get(getattr(state, "path_id", None))
            if speed < 0.3 or segments is None or state.done:
                return False
            ahead = self._front + p.crossing_ahead_m
            crossing = point_ahead(segments, state.seg_index, state.lseg_des, ahead)
            if crossing is None or point_ahead(segments, state.seg_index, state.lseg_des,
                                               ahead + 1.0) is None:
                return False
            cx, cy, psi = crossing
            r = p.popup_radius_m
            side = 1.0 if self.rng.random() < 0.5 else -1.0
            nx, ny = -math.sin(psi) * side, math.cos(psi) * side
            v = p.crossing_speed_mps
            obstacle = MovingObstacle(
                x=cx + p.crossing_offset_m * nx, y=cy + p.crossing_offset_m * ny, radius_m=r,
                velocity=(-v * nx, -v * ny), move_start_s=now, appear_s=now,
                disappear_s=now + 2 * p.crossing_offset_m / v)
            event = {"kind": "crossing", "t_s": round(now, 3), "speed_mps": speed,
                     "ahead_m": p.crossing_ahead_m}
        world = self.simulation.world
        world.dynamic = world.dynamic + (obstacle,)
        self.count(kind)
        event.update(min_clearance_m=math.inf, contact=False, contact_speed_mps=0.0,
                     stop_m=None, needed_s=None, reaction_ms=None, _guard_s=None,
                     _start=(truth.x, truth.y), _obstacle=obstacle)
        self.events.append(event)
        self._followed.append(event)
        return True

    def _saw(self, scan: LaserScan) -> None:
        """After each scan: would the command steering asks for, rolled out from the true
        state by the guard's base model, meet a world fault's obstacle? The first such scan
        is the one the guard must brake at (``needed_s``)."""
        if self.guard is None or self._asked is None:
            return
        now = self.clock()
        t = self.simulation.robot.state
        truth = PoseEstimate(now, t.x, t.y, t.psi, t.speed, t.spin)
        command = (self._asked.speed, self._asked.spin)
        for event in self._followed:
            obstacle: MovingObstacle = event["_obstacle"]
            if event["needed_s"] is None and obstacle.present(now) and math.isfinite(
                    self.guard.first_hit(None, truth, command, outline(obstacle, now))):
                event["needed_s"] = now
                self._react(event)

    def _asking(self, command: VelocityCommand) -> None:
        self._asked = command

    def _commanded(self, command: VelocityCommand) -> None:
        """The guard's first cut of the speed steering asked for, after a world fault."""
        if self._asked is None or command.speed == self._asked.speed:
            return
        for event in self._followed:
            if event["_guard_s"] is None:
                event["_guard_s"] = self.clock()
                self._react(event)

    @staticmethod
    def _react(event: dict) -> None:
        """``reaction_ms``: from the scan the guard had to brake at to its first cut (<= 0:
        it cut a scan early, its points a little closer than the true outline)."""
        if event["needed_s"] is not None and event["_guard_s"] is not None:
            event["reaction_ms"] = 1000.0 * (event["_guard_s"] - event["needed_s"])

    def _follow(self, now: float) -> None:
        """Clearance, contact and stop distance of each world fault while it lasts."""
        truth = self.simulation.robot.state
        contact = self.simulation.robot_node.in_contact
        for event in list(self._followed):
            obstacle: MovingObstacle = event["_obstacle"]
            if not obstacle.present(now):
                self._followed.remove(event)
                continue
            cx, cy = obstacle.position(now)
            gap = clearance_m(self.profile.footprint, (truth.x, truth.y, truth.psi), cx, cy,
                              obstacle.radius_m)
            event["min_clearance_m"] = min(event["min_clearance_m"], gap)
            if contact and gap < 0.05 and not event["contact"]:
                event["contact"] = True
                event["contact_speed_mps"] = truth.speed
            if event["stop_m"] is None and abs(truth.speed) < 0.01:
                sx, sy = event["_start"]
                event["stop_m"] = math.hypot(truth.x - sx, truth.y - sy)

    def report(self) -> list[dict]:
        """The world faults' events without their internals (JSON-ready)."""
        return [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in e.items()
                 if not k.startswith("_")} for e in self.events]

    def close(self) -> None:
        """Give the world back as it was (a world may serve several runs)."""
        self.simulation.world.dynamic = self._world_dynamic
