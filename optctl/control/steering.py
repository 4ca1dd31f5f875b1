"""The steering node (``pose_actual`` + ``crawler_des_state`` + ``speed_nominal`` ->
``cmd_vel``), with the MPC by default and Newman's law or pure pursuit by choice.

It also reads ``path_list`` so the reference over the horizon sees curvature changes and
spins coming (the crawler state alone only knows the present segment): the reference speed
is the schedule ``speed_nominal`` carries (``preview``: the profiler's speed extrapolated
with its acceleration and capped by its braking curve, so stops at spins and at the end are
seen coming; without one, the speed extrapolated uncapped), the reference spin is the path's
curvature times that speed along the way (the spin rate itself on spins).
A pose with NaN/inf is counted and skipped; with no valid pose for ``pose_timeout_s``, or
no ``speed_nominal`` / crawler state for ``input_timeout_s`` (their producer died), the
node commands a rate-limited stop (the base's deadman covers this node's own death).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from optctl.control.control_laws import (
    Command,
    Controller,
    ControlLimits,
    LinearLaw,
    Pose,
    PurePursuit,
    Reference,
    saturate,
)
from optctl.control.mpc import MpcController, MpcWeights
from optctl.control.speed_plan import extrapolated_speed
from optctl.core.config import param
from optctl.core.geometry import wrap_angle
from optctl.core.messages import (
    CrawlerState,
    PathList,
    PathSegment,
    PoseEstimate,
    SegType,
    SpeedNominal,
    Status,
    VelocityCommand,
)
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from optctl.core.watchdog import Watchdog
from planning import segments as geometry


@dataclass(frozen=True)
class SteeringParams:
    rate_hz: float = param(50.0, lo=1.0, hi=1000.0)
    controller: str = param("mpc", choices=("mpc", "linear", "pure_pursuit"))
    horizon_steps: int = param(20, lo=2, hi=500)
    horizon_dt_s: float = param(0.05, lo=0.001, hi=1.0)
    time_budget_ms: float = param(10.0, lo=0.0, hi=1000.0, open_lo=True,
                                  doc="OSQP's time limit per solve: a solve that runs out "
                                      "falls back to the linear law (on simulated time: "
                                      "SIMULATED_TIME_BUDGET_MS)")
    max_iterations: int = param(400, lo=1, hi=100000)
    weight_following: float = param(20.0, lo=0.0, hi=1e6)
    weight_lateral: float = param(400.0, lo=0.0, hi=1e6)
    weight_heading: float = param(20.0, lo=0.0, hi=1e6)
    weight_terminal_factor: float = param(5.0, lo=0.0, hi=1e6)
    weight_speed: float = param(0.5, lo=0.0, hi=1e6, open_lo=True)
    weight_spin: float = param(0.2, lo=0.0, hi=1e6, open_lo=True)
    weight_speed_rate: float = param(2.0, lo=0.0, hi=1e6)
    weight_spin_rate: float = param(0.5, lo=0.0, hi=1e6)
    reverse_speed_mps: float = param(0.3, lo=0.0, hi=20.0,
                                     doc="fastest reverse allowed to correct overshoot")
    linear_length_m: float = param(0.8, lo=0.05, hi=100.0,
                                   doc="Newman's law: k_d = 1/L^2, k_psi = 2/L")
    following_gain: float = param(1.0, lo=0.0, hi=100.0, doc="1/s, speed per metre ahead")
    spin_gain: float = param(3.0, lo=0.0, hi=100.0, doc="1/s on spins")
    max_heading_correction_rad: float = param(0.8, lo=0.0, hi=1.6, open_lo=True)
    lookahead_m: float = param(0.8, lo=0.05, hi=100.0, doc="pure pursuit's carrot distance")
    pose_timeout_s: float = param(0.1, lo=0.0, hi=10.0, open_lo=True,
                                  doc="no valid pose for this long: command a stop (as "
                                      "the speed profiler's watchdog)")
    input_timeout_s: float = param(0.1, lo=0.0, hi=10.0, open_lo=True,
                                   doc="speed_nominal or crawler state older than this: "
                                       "command a stop")
    status_every: int = param(10, lo=1, hi=100000, doc="publish status every N steps")


class PathReference:
    """Turns a crawler state and nominal speed into a :class:`Reference` on one path.

    The speed over the horizon is the profiler's ``preview`` (capped by the path's braking
    curve, so the horizon sees a stop at a spin or at the end coming before ``speed_nominal``
    starts to fall, and the MPC does not speed up into it); the path gives where that speed
    takes the reference, and so the curvature, spins and rests along the way.
    """

    def __init__(self, segments: Sequence[PathSegment]):
        self.segments = tuple(segments)
        lengths = np.array([s.length for s in self.segments])
        self.starts = np.concatenate([[0.0], np.cumsum(lengths)])
        self.kappa = np.array([s.curvature for s in self.segments])
        self.kind = np.array([geometry.motion_kind(s) for s in self.segments])
        self.is_spin = self.kind == geometry.SPINNING
        self._times: dict[tuple[int, float], np.ndarray] = {}  # dt·k over a horizon

    def build(self, state: CrawlerState, speed: float, accel: float, horizon: int,
              dt_s: float, lookahead_m: float, preview: Sequence[float] = ()) -> Reference:
        """``preview``: the speed schedule over the horizon (``SpeedNominal.preview``, of
        ``horizon`` samples ``dt_s`` apart); without it, ``speed`` extrapolated with
        ``accel``, uncapped."""
        if len(preview) == horizon:
            v = np.array(preview, dtype=float)
        else:
            t = self._times.get((horizon, dt_s))
            if t is None:
                t = self._times[horizon, dt_s] = dt_s * np.arange(horizon)
            v = extrapolated_speed(speed, accel, t, state.done)
        i = state.seg_index
        on_spin = bool(self.is_spin[i])
        travelled = np.zeros(horizon)
        np.cumsum(0.5 * (v[1:] + v[:-1]) * dt_s, out=travelled[1:])
        s = self.starts[i] + state.lseg_des + travelled
        j = np.searchsorted(self.starts, s, side="right") - 1
        j = np.maximum(np.minimum(j, len(self.segments) - 1, out=j), i, out=j)
        # a different kind of segment ahead (spin, forwards, backwards) means rest there
        changed = self.kind[j] != self.kind[i]
        if on_spin:
            speeds = np.zeros(horizon)
            spins = np.where(changed, 0.0, np.sign(self.kappa[i]) * v)
        else:
            speeds = np.where(changed, 0.0, v)
            spins = np.where(self.is_spin[j], 0.0, self.kappa[j]) * speeds
        carrot = None
        if not on_spin:
            carrot = self._carrot(i, state.lseg_des, lookahead_m)
        return Reference(state.x_des, state.y_des, state.psi_des, speeds, spins, on_spin,
                         carrot)

    def _carrot(self, index: int, lseg: float, distance: float) -> tuple[float, float]:
        """The path point ``distance`` ahead, without crossing a rest (a spin, a change of
        direction); past the end of the run it goes on the way the robot was moving, so the
        carrot never collapses onto us."""
        segs = self.segments
        left = distance
        s = lseg
        while True:
            seg = segs[index]
            if seg.length - s >= left:
                x, y, _ = geometry.pose_at(seg, s + left)
                return float(x), float(y)
            left -= seg.length - s
            if index + 1 >= len(segs) or (geometry.motion_kind(segs[index + 1])
                                          != geometry.motion_kind(seg)):
                x, y, psi = geometry.end_pose(seg)
                along = geometry.travel_heading(seg, psi)
                return x + left * math.cos(along), y + left * math.sin(along)
            index += 1
            s = 0.0


#: the MPC's budget on simulated time, which stands still while a node computes: a
#: wall-clock budget would make a run depend on the machine's load (the iteration cap stays)
SIMULATED_TIME_BUDGET_MS = 1000.0


def make_controller(params: SteeringParams, profile: RobotProfile,
                    simulated_time: bool = False) -> Controller:
    """The controller ``params.controller`` names, with its limits and gains; the MPC models
    the robot's ``actuator_lag_s``."""
    limits = ControlLimits.from_robot(profile, 1.0 / params.rate_hz, params.reverse_speed_mps)
    law = LinearLaw(limits, params.linear_length_m, params.following_gain, params.spin_gain,
                    params.max_heading_correction_rad)
    if params.controller == "linear":
        return law
    if params.controller == "pure_pursuit":
        return PurePursuit(limits, params.following_gain)

    weights = MpcWeights(params.weight_following, params.weight_lateral,
                         params.weight_heading, params.weight_terminal_factor,
                         params.weight_speed, params.weight_spin, params.weight_speed_rate,
                         params.weight_spin_rate)
    budget_ms = SIMULATED_TIME_BUDGET_MS if simulated_time else params.time_budget_ms
    return MpcController(limits, params.horizon_steps, params.horizon_dt_s,
                         profile.actuator_lag_s, weights, budget_ms / 1e3,
                         params.max_iterations, law)


class Steering(Node):
    """The steering node at ``rate_hz``; publishes ``cmd_vel`` and ``steering/status``.

    ``simulated_time``: the node runs on the simulated clock (see
    ``SIMULATED_TIME_BUDGET_MS``)."""

    def __init__(self, params: SteeringParams, profile: RobotProfile, *,
                 pose_topic: str = "pose_actual", state_topic: str = "crawler_des_state",
                 speed_topic: str = "speed_nominal", path_topic: str = "path_list",
                 cmd_topic: str = "cmd_vel", status_topic: str = "steering/status",
                 name: str = "steering", controller: Controller | None = None,
                 simulated_time: bool = False):
        super().__init__(name, params.rate_hz)
        self.params = params
        self.profile = profile
        self.pose_in = self.subscribe(pose_topic, PoseEstimate, depth=4)
        self.state_in = self.subscribe(state_topic, CrawlerState)
        self.speed_in = self.subscribe(speed_topic, SpeedNominal)
        self.path_in = self.subscribe(path_topic, PathList, depth=4)
        self.cmd_out = self.advertise(cmd_topic, VelocityCommand)
        self.status_out = self.advertise(status_topic, Status)
        self.controller = controller or make_controller(params, profile, simulated_time)
        self.limits = ControlLimits.from_robot(profile, 1.0 / params.rate_hz,
                                               params.reverse_speed_mps)
        self.reference: PathReference | None = None
        self.path_id = -1
        self.pose: PoseEstimate | None = None
        self.last = (0.0, 0.0)
        self.last_command: Command | None = None
        self.rejected = {"pose": 0, "path": 0, "empty_path": 0}
        self.stale_stops = 0
        self.unpreviewed = 0  # horizons built without the profiler's speed schedule
        self._steps = 0
        self.watchdog = Watchdog()
        self.watchdog.watch("speed", self.speed_in, params.input_timeout_s)
        self.watchdog.watch("state", self.state_in, params.input_timeout_s)

    def step(self, now: float) -> None:
        for message in self.path_in.take():
            self._new_path(message)
        for pose in self.pose_in.take():
            if pose.is_finite:
                self.pose = pose
            else:
                self.rejected["pose"] += 1
        state: CrawlerState | None = self.state_in.latest()
        if self.reference is None or state is None or state.path_id != self.path_id:
            return
        fresh = self.pose is not None and now - self.pose.stamp <= self.params.pose_timeout_s
        stale_input = self.watchdog.stale(now)
        if not fresh or stale_input:
            self.stale_stops += 1
            speed, spin = saturate(0.0, 0.0, self.last, self.limits)
            command = Command(speed, spin, "stale_pose" if not fresh
                              else f"stale_{stale_input}")
        else:
            nominal: SpeedNominal | None = self.speed_in.latest()
            v, a = (nominal.speed, nominal.accel) if nominal is not None else (0.0, 0.0)
            preview = ()
            if not (math.isfinite(v) and math.isfinite(a)):
                v, a = 0.0, 0.0
            elif nominal is not None and nominal.path_id == state.path_id and \
                    nominal.preview_dt_s == self.params.horizon_dt_s:
                preview = nominal.preview
            if len(preview) != self.params.horizon_steps:
                self.unpreviewed += 1
            ref = self.reference.build(state, v, a, self.params.horizon_steps,
                                       self.params.horizon_dt_s, self.params.lookahead_m,
                                       preview)
            command = self._command(state, ref)
        self.last = (command.speed, command.spin)
        self.last_command = command
        self.cmd_out.publish(VelocityCommand(now, command.speed, command.spin))
        self._steps += 1
        if self._steps % self.params.status_every == 0:
            self._publish_status(now)

    def _command(self, state: CrawlerState, ref: Reference) -> Command:
        """The controller's command; on a reverse line the robot turned about (its heading
        and speed the opposite way), so the controller follows a line driven forwards
        (the same error dynamics) and its speed is then driven backwards, at most the
        segment's."""
        p = self.pose
        if state.seg_type != SegType.REVERSE_LINE:
            return self.controller.command(Pose(p.x, p.y, p.psi, p.speed, p.spin), ref,
                                           self.last)
        turned = replace(ref, psi=wrap_angle(ref.psi + math.pi))
        command = self.controller.command(
            Pose(p.x, p.y, wrap_angle(p.psi + math.pi), -p.speed, p.spin), turned,
            (-self.last[0], self.last[1]))
        # the segment's speed is a hard cap backwards (what the robot cannot see well):
        # catching up a following error must not take it faster
        cap = self.reference.segments[state.seg_index].max_speed
        return replace(command, speed=-min(command.speed, cap))

    def _new_path(self, message: PathList) -> None:
        segments, reason, _ = geometry.accept(message)
        if segments is None:
            self.rejected[reason] += 1
            return
        self.reference = PathReference(segments)
        self.path_id = message.path_id
        self.controller.reset()

    @property
    def fallbacks(self) -> dict[str, int]:
        return dict(getattr(self.controller, "fallbacks", {}))

    def _publish_status(self, now: float) -> None:
        c = self.last_command
        detail = f"{self.controller.name}: {c.source}, {c.solve_ms:.3f} ms" if c else ""
        counters = tuple(sorted(self.rejected.items())) + tuple(
            (f"fallback_{k}", v) for k, v in sorted(self.fallbacks.items())) + (
            ("stale_stops", self.stale_stops), ("unpreviewed", self.unpreviewed),
            ("solves", getattr(self.controller, "solves", 0)),
            ("late_solves", getattr(self.controller, "late_solves", 0)))
        self.status_out.publish(Status(now, self.name, c.source if c else "idle", detail,
                                       counters))
