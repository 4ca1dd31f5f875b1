"""Control benchmark: MPC step time vs the same QP in cvxpy, profile optimality and speed,
ruckig step time, closed-loop tracking of MPC vs Newman's law vs pure pursuit, and seeded
obstacle-stop trials.

The closed loop runs the real nodes (crawler, speed profiler, steering) on a bus with the
simulator's :class:`~robot_io.sim.robot.DiffDriveModel` (0.1 s actuator lag, wheel slip
noise); the pose fed to the stack is ground truth plus Gaussian noise, so control is
measured alone. Lateral error is the distance from the true pose to the nearest path point.

    python -m benchmarks.bench_control [--json] [--trials 100]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from optctl.app.registry import Config
from optctl.control.crawler import PathCrawler
from optctl.control.speed_plan import Limits, braking_distance, grid_time_s, plan
from optctl.control.speed_profiler import SpeedProfiler
from optctl.control.steering import Steering
from optctl.core.bus import Bus
from optctl.core.messages import CSpaceGrid, PathList, PoseEstimate, SegType
from optctl.core.output import emit, table
from optctl.core.robot import RobotProfile
from perception.inflation import CostModel, inflate
from planning import segments as geometry
from planning.footprint import footprint_samples

DT = 0.02
MAP_TOPIC = "cspace/test"


# --------------------------------------------------------------------------- paths


def random_path(rng: np.random.Generator, n: int, limits: geometry.SegmentLimits | None = None,
                spins: bool = True):
    """``n`` random segments: lines 0.2–3 m, arcs of radius 1–5 m, spins up to ±3 rad."""
    x = y = psi = 0.0
    out = []
    for _ in range(n):
        lim = limits or geometry.SegmentLimits(rng.uniform(0.4, 1.0), rng.uniform(0.6, 1.2),
                                               rng.uniform(0.2, 0.5), rng.uniform(0.2, 0.5))
        r = rng.random()
        if r < 0.45 or (out and out[-1].seg_type == SegType.SPIN_IN_PLACE):
            seg = geometry.line(x, y, psi, rng.uniform(0.2, 3.0), lim)
        elif r < 0.85 or not spins:
            radius = rng.uniform(1.0, 5.0) * rng.choice([-1.0, 1.0])
            seg = geometry.arc(x, y, psi, 1.0 / radius, rng.uniform(0.3, 4.0), lim)
        else:
            seg = geometry.spin(x, y, psi, rng.uniform(-3.0, 3.0), lim)
        out.append(seg)
        x, y, psi = geometry.end_pose(seg)
    return tuple(out)


def tracking_paths(robot) -> list[tuple[str, tuple]]:
    """Lines, arcs of radius 1–5 m and spins, up to 1 m/s."""
    lim = geometry.SegmentLimits(1.0, robot.max_spin_radps, robot.max_accel_mps2,
                                 robot.max_decel_mps2)
    paths = []

    def chain(name, parts):
        x = y = psi = 0.0
        segs = []
        for kind, a, b in parts:
            if kind == "line":
                seg = geometry.line(x, y, psi, a, lim)
            elif kind == "arc":
                seg = geometry.arc(x, y, psi, a, b, lim)
            else:
                seg = geometry.spin(x, y, psi, a, lim)
            segs.append(seg)
            x, y, psi = geometry.end_pose(seg)
        paths.append((name, tuple(segs)))

    chain("line_arc1_spin", [("line", 3.0, 0), ("arc", 1.0, 1.6), ("line", 2.0, 0),
                             ("spin", -1.5, 0), ("line", 2.0, 0)])
    chain("s_curve_r2_r5", [("line", 2.0, 0), ("arc", 0.5, 3.0), ("arc", -0.2, 4.0),
                            ("line", 2.0, 0)])
    chain("arc_r3_spin_back", [("line", 1.5, 0), ("arc", -1 / 3, 4.0), ("spin", 3.0, 0),
                               ("line", 2.5, 0), ("arc", 1.0, 1.0)])
    return paths


# --------------------------------------------------------------------------- closed loop


@dataclass
class LoopResult:
    """What one closed-loop run measured."""

    lateral_m: np.ndarray
    final_position_m: float
    final_heading_rad: float
    limit_ratios: dict[str, float]
    step_ms: list[float] = field(default_factory=list)
    fallbacks: dict[str, int] = field(default_factory=dict)
    contact: bool = False
    stopped_before: bool = False
    resumed: bool = False
    time_s: float = 0.0


class ClosedLoop:
    """The three control nodes and the plant, stepped at 50 Hz (plant at 100 Hz)."""

    def __init__(self, segments, controller: str = "mpc", seed: int = 0,
                 config: Config | None = None, pose_noise_m: float = 0.003,
                 heading_noise_rad: float = 0.002, wheel_noise: float = 0.005):
        from robot_io.sim.robot import DiffDriveModel

        config = config or Config()
        self.robot = config.robot
        self.bus = Bus()
        self.crawler = PathCrawler(config.crawler, self.robot).bind(self.bus)
        self.profiler = SpeedProfiler(config.speed_profiler, self.robot,
                                      cspace_topics=(MAP_TOPIC,)).bind(self.bus)
        self.steering = Steering(replace(config.steering, controller=controller),
                                 self.robot).bind(self.bus)
        self.rng = np.random.default_rng(seed)
        self.model = DiffDriveModel(self.robot, wheel_noise=wheel_noise,
                                    rng=np.random.default_rng(seed + 1000))
        self.segments = tuple(segments)
        x, y, psi = geometry.start_pose(self.segments[0])
        self.model.reset(x, y, psi)
        self.noise = (pose_noise_m, heading_noise_rad)
        self.now = 0.0
        self.step_ms: list[float] = []  # wall time of each controller step
        self.step_cpu_ms: list[float] = []  # its CPU time (what other processes cannot add)
        self.commands: list[tuple[float, float]] = []
        self.nominal: list[tuple[float, float, int, float]] = []
        self.bus.on("cmd_vel", lambda c: self.commands.append((c.speed, c.spin)))
        self.bus.on("speed_nominal", self._on_speed)
        self.bus.publish("path_list", PathList(0.0, 1, self.segments))

    def _on_speed(self, message):
        state = self.crawler.core
        self.nominal.append((message.speed, message.accel, state.seg_index, state.lseg))

    def tick(self) -> None:
        s = self.model.state
        nx, npsi = self.noise
        self.bus.publish("pose_actual", PoseEstimate(
            self.now, s.x + nx * self.rng.standard_normal(),
            s.y + nx * self.rng.standard_normal(),
            s.psi + npsi * self.rng.standard_normal(), s.speed, s.spin))
        self.crawler.step(self.now)
        self.profiler.step(self.now)
        self.steering.step(self.now)
        cmd = self.commands[-1] if self.commands else (0.0, 0.0)
        self.model.step(DT / 2, *cmd)
        self.model.step(DT / 2, *cmd)
        self.now += DT

    def lateral_error(self, state_index: int) -> float | None:
        """Cross-track error: the true pose's offset across the path at its nearest point
        near the crawler (None on spins). Past a stop (a spin's pivot, the end) the overshoot
        along the path is following error, not lateral."""
        s = self.model.state
        lo, hi = max(state_index - 1, 0), min(state_index + 2, len(self.segments))
        window = self.segments[lo:hi]
        j, t = geometry.nearest_location(window, s.x, s.y, s.psi)
        seg = window[j]
        if seg.seg_type == SegType.SPIN_IN_PLACE:
            return None
        x, y, psi = (float(v) for v in geometry.pose_at(seg, t))
        return abs(-math.sin(psi) * (s.x - x) + math.cos(psi) * (s.y - y))

    def limit_ratios(self) -> dict[str, float]:
        """Worst value / limit of commands (speed, spin, wheel, accel) and of the profile
        (accel, jerk, lateral acceleration)."""
        r = self.robot
        cmd = np.array(self.commands)
        v, w = cmd[:, 0], cmd[:, 1]
        wheel = np.abs(v) + np.abs(w) * r.track_width_m / 2
        dv, dw = np.diff(v) / DT, np.diff(w) / DT
        nom = np.array(self.nominal)
        accel = nom[:, 1]
        jerk = np.diff(accel) / DT
        kappa = np.array([abs(self.segments[int(i)].curvature)
                          if self.segments[int(i)].seg_type == SegType.ARC else 0.0
                          for i in nom[:, 2]])
        spin_seg = np.array([self.segments[int(i)].seg_type == SegType.SPIN_IN_PLACE
                             for i in nom[:, 2]])
        travel = ~spin_seg
        accel_limit = np.where(spin_seg, r.max_spin_accel_radps2, r.max_accel_mps2)
        jerk_limit = np.where(spin_seg[1:], Limits.from_robot(r).spin_jerk_radps3,
                              r.max_jerk_mps3)
        same_kind = spin_seg[1:] == spin_seg[:-1]  # m/s² vs rad/s² steps are no jerk
        jerk = jerk[same_kind]
        jerk_limit = jerk_limit[same_kind]
        return {
            "speed": float(np.max(np.abs(v)) / r.max_speed_mps),
            "spin": float(np.max(np.abs(w)) / r.max_spin_radps),
            "wheel_speed": float(np.max(wheel) / r.max_wheel_speed_mps),
            "cmd_accel": float(max(np.max(dv) / r.max_accel_mps2,
                                   -np.min(dv) / r.max_decel_mps2)),
            "cmd_spin_accel": float(np.max(np.abs(dw)) / r.max_spin_accel_radps2),
            "profile_accel": float(np.max(np.abs(accel) / accel_limit)),
            "profile_jerk": float(np.max(np.abs(jerk) / jerk_limit)) if len(jerk) else 0.0,
            "profile_lateral_accel": float(np.max(kappa[travel] * nom[travel, 0] ** 2)
                                           / r.max_lateral_accel_mps2),
        }

    def run(self, settle_s: float = 2.0, max_time_s: float = 120.0) -> LoopResult:
        lateral = []
        done_at = None
        while self.now < max_time_s:
            self.tick()
            core = self.crawler.core
            e = self.lateral_error(core.seg_index)
            if e is not None:
                lateral.append(e)
            if core.done and done_at is None:
                done_at = self.now
            if done_at is not None and self.now - done_at >= settle_s:
                break
        s = self.model.state
        x, y, psi = geometry.end_pose(self.segments[-1])
        return LoopResult(np.array(lateral), math.hypot(s.x - x, s.y - y),
                          abs(math.remainder(s.psi - psi, 2 * math.pi)), self.limit_ratios(),
                          self.step_ms, self.steering.fallbacks, time_s=done_at or self.now)

    def instrument(self, every: int = 0, peer=None) -> None:
        """Record each controller step's wall time; every ``every`` steps also call
        ``peer(controller)`` (the cvxpy comparison) right after it."""
        controller = self.steering.controller
        original = controller.command

        def timed(pose, ref, last):
            start, cpu = time.perf_counter(), time.thread_time()
            out = original(pose, ref, last)
            self.step_ms.append((time.perf_counter() - start) * 1e3)
            self.step_cpu_ms.append((time.thread_time() - cpu) * 1e3)
            if every and len(self.step_ms) % every == 0 and out.source == controller.name:
                peer(controller)
            return out

        controller.command = timed


# --------------------------------------------------------------------------- obstacle trials


def obstacle_trial(seed: int, controller: str = "mpc", config: Config | None = None
                   ) -> LoopResult:
    """A disc appears on a straight path at >= braking distance + margin ahead of the
    footprint; the robot must stop without contact, then resume when it is removed."""
    config = config or Config()
    robot = config.robot
    rng = np.random.default_rng(seed)
    lim = geometry.SegmentLimits.from_profile(robot)
    path = (geometry.line(0.0, 0.0, 0.0, 14.0, lim),)
    loop = ClosedLoop(path, controller, seed, config)
    appear_s = rng.uniform(2.0, 4.0)
    while loop.now < appear_s:
        loop.tick()
    f = loop.profiler.follower
    front = max(x for x, _ in robot.footprint)
    radius = 0.2
    brake = braking_distance(f.speed, f.accel, robot.max_decel_mps2, robot.max_jerk_mps3)
    gap = brake + config.speed_profiler.obstacle_margin_m + rng.uniform(0.0, 1.0)
    centre_x = loop.crawler.core.lseg + front + radius + gap
    centre_y = rng.uniform(-0.2, 0.2)
    grid = _disc_grid(centre_x, centre_y, radius)
    loop.bus.publish(MAP_TOPIC, grid)
    samples = footprint_samples(robot.footprint, 0.02)
    contact = False
    recent: list[float] = []
    stopped = False
    limit = loop.now + 20.0
    while loop.now < limit:
        loop.tick()
        s = loop.model.state
        # contact with the disc itself (the map the robot sees is inflated C-space)
        c, sn = math.cos(s.psi), math.sin(s.psi)
        px = s.x + c * samples[:, 0] - sn * samples[:, 1]
        py = s.y + sn * samples[:, 0] + c * samples[:, 1]
        contact |= bool(np.min(np.hypot(px - centre_x, py - centre_y)) <= radius)
        recent = (recent + [s.x])[-int(round(0.5 / DT)):]
        # at rest: the profile says 0 and the robot moved under 1 cm in 0.5 s (pose noise
        # keeps the wheels dithering by millimetres)
        if (loop.profiler.follower.speed == 0.0 and len(recent) * DT >= 0.5
                and max(recent) - min(recent) < 0.01):
            stopped = True
            break
    stopped = stopped and not contact
    stop_x = loop.model.state.x
    loop.bus.publish(MAP_TOPIC, _disc_grid(-100.0, -100.0, radius))
    limit = loop.now + 6.0
    while loop.now < limit and loop.model.state.x < stop_x + 1.0:
        loop.tick()
    return LoopResult(np.zeros(0), 0.0, 0.0, {}, contact=contact, stopped_before=stopped,
                      resumed=loop.model.state.x >= stop_x + 1.0)


def _disc_grid(cx: float, cy: float, radius: float, res: float = 0.05) -> CSpaceGrid:
    origin_x, origin_y = -2.0, -4.0
    cols, rows = int(24 / res), int(8 / res)
    xs = origin_x + (np.arange(cols) + 0.5) * res
    ys = origin_y + (np.arange(rows) + 0.5) * res
    inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= (radius + res / 2) ** 2
    # published as a mapper would: the C-space, inflated by the robot's inscribed radius
    model = CostModel(res, RobotProfile().inscribed_radius_m, 0.3, 10.0)
    return CSpaceGrid(0.0, res, origin_x, origin_y,
                      inflate(inside, np.ones_like(inside), model), source="bench")


# --------------------------------------------------------------------------- cvxpy peer


def cvxpy_step_ms(mpc, repeats: int = 1) -> tuple[float, float]:
    """The last MPC step's QP written in cvxpy the usual way (states and inputs as
    variables, dynamics as constraints, rebuilt per step), solved with OSQP.

    Returns (wall ms, |first input - the MPC's first input|).
    """
    import cvxpy as cp

    a, b, c = mpc.stages()
    xi0, u_ref, last = mpc.last_stage
    n, lim, w = mpc.horizon, mpc.limits, mpc.weights
    q = np.array([w.following, w.lateral, w.heading, 0.0, 0.0])
    half = lim.track_width_m / 2
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        x = cp.Variable((5, n + 1))
        u = cp.Variable((2, n))
        cost = 0
        constraints = [x[:, 0] == xi0]
        for k in range(n):
            scale = w.terminal_factor if k == n - 1 else 1.0
            cost += 0.5 * scale * cp.sum(cp.multiply(q, cp.square(x[:, k + 1])))
            cost += 0.5 * (w.speed * cp.square(u[0, k] - u_ref[k, 0])
                           + w.spin * cp.square(u[1, k] - u_ref[k, 1]))
            prev = last if k == 0 else u[:, k - 1]
            cost += 0.5 * (w.speed_rate * cp.square(u[0, k] - prev[0])
                           + w.spin_rate * cp.square(u[1, k] - prev[1]))
            step = lim.dt_s if k == 0 else mpc.dt_s
            constraints += [
                x[:, k + 1] == a[k] @ x[:, k] + b[k] @ u[:, k] + c[k],
                u[0, k] >= lim.min_speed_mps, u[0, k] <= lim.max_speed_mps,
                cp.abs(u[1, k]) <= lim.max_spin_radps,
                u[0, k] - prev[0] >= -lim.max_decel_mps2 * step,
                u[0, k] - prev[0] <= lim.max_accel_mps2 * step,
                cp.abs(u[1, k] - prev[1]) <= lim.max_spin_accel_radps2 * step,
                cp.abs(u[0, k] + half * u[1, k]) <= lim.max_wheel_speed_mps,
                cp.abs(u[0, k] - half * u[1, k]) <= lim.max_wheel_speed_mps,
            ]
        problem = cp.Problem(cp.Minimize(cost), constraints)
        problem.solve(solver=cp.OSQP, eps_abs=1e-3, eps_rel=1e-3, polishing=False)
        best = min(best, (time.perf_counter() - start) * 1e3)
    ours = mpc._u_bar[0] if mpc._u_bar is not None else np.zeros(2)
    return best, float(np.max(np.abs(u.value[:, 0] - ours)))


# --------------------------------------------------------------------------- figures


def profile_figures(config: Config, lists: int = 50) -> dict:
    limits = Limits.from_robot(config.robot)
    rng = np.random.default_rng(5)
    ratios = []
    for _ in range(lists):
        path = random_path(rng, int(rng.integers(5, 30)))
        ratios.append(plan(path, limits).time_s() / grid_time_s(path, limits, 1e-3))
    path50 = random_path(np.random.default_rng(50), 50)
    times = []
    for _ in range(30):
        start = time.perf_counter()
        plan(path50, limits).time_s()
        times.append((time.perf_counter() - start) * 1e3)
    return {"profile_50seg_ms": float(np.median(times)),
            "profile_time_ratio_max": float(max(ratios)),
            "profile_time_ratio_min": float(min(ratios))}


def ruckig_figure(config: Config) -> float:
    """Median µs of the profiler's ruckig step along a 50-segment path."""
    from optctl.control.speed_profiler import SpeedFollower

    limits = Limits.from_robot(config.robot)
    path = random_path(np.random.default_rng(7), 50, spins=False)
    follower = SpeedFollower(limits, DT)
    follower.set_path(path)
    m = follower.plan.motions[0]
    position, times = 0.0, []
    while position < m.length - 1e-3 and len(times) < 20000:
        start = time.perf_counter()
        speed, _ = follower.step(0, position)
        times.append((time.perf_counter() - start) * 1e6)
        position += speed * DT
    return float(np.median(times))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--trials", type=int, default=100, help="obstacle-stop trials")
    args = parser.parse_args(argv)
    config = Config()
    figures: dict = {}
    figures.update(profile_figures(config))
    figures["ruckig_step_us"] = ruckig_figure(config)
    rms = {}
    worst_lateral, final_pos, final_psi, ratios = 0.0, 0.0, 0.0, {}
    mpc_ms, mpc_cpu_ms, cvx_ms, cvx_diff, fallbacks = [], [], [], [], {}

    def peer(mpc):
        ms, diff = cvxpy_step_ms(mpc)
        cvx_ms.append(ms)
        cvx_diff.append(diff)

    for controller in ("mpc", "linear", "pure_pursuit"):
        errors = []
        for seed, (_, path) in enumerate(tracking_paths(config.robot)):
            loop = ClosedLoop(path, controller, seed, config)
            if controller == "mpc":
                loop.instrument(every=100, peer=peer)
            result = loop.run()
            errors.append(result.lateral_m)
            if controller == "mpc":
                mpc_ms += loop.step_ms
                mpc_cpu_ms += loop.step_cpu_ms
                worst_lateral = max(worst_lateral, float(result.lateral_m.max()))
                final_pos = max(final_pos, result.final_position_m)
                final_psi = max(final_psi, result.final_heading_rad)
                for k, v in result.limit_ratios.items():
                    ratios[k] = max(ratios.get(k, 0.0), v)
                for k, v in result.fallbacks.items():
                    fallbacks[k] = fallbacks.get(k, 0) + v
        rms[controller] = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
    figures["mpc_median_ms"] = float(np.median(mpc_ms))
    figures["mpc_p99_ms"] = float(np.percentile(mpc_ms, 99))
    figures["mpc_median_cpu_ms"] = float(np.median(mpc_cpu_ms))
    figures["mpc_p99_cpu_ms"] = float(np.percentile(mpc_cpu_ms, 99))
    figures["cvxpy_median_ms"] = float(np.median(cvx_ms))
    figures["speedup_vs_cvxpy"] = figures["cvxpy_median_ms"] / figures["mpc_median_ms"]
    figures["cvxpy_max_input_diff"] = float(max(cvx_diff))
    figures["mpc_rms_lateral_m"] = rms["mpc"]
    figures["linear_rms_lateral_m"] = rms["linear"]
    figures["pure_pursuit_rms_lateral_m"] = rms["pure_pursuit"]
    figures["max_lateral_m"] = worst_lateral
    figures["final_position_error_m"] = final_pos
    figures["final_heading_error_rad"] = final_psi
    figures["limit_ratio_max"] = max(ratios.values())
    figures["limit_ratios"] = ratios
    figures["mpc_fallbacks"] = fallbacks
    if args.trials:
        trials = [obstacle_trial(seed) for seed in range(args.trials)]
        figures["obstacle_trials"] = args.trials
        figures["obstacle_stops_without_contact"] = sum(t.stopped_before and not t.contact
                                                        for t in trials)
        figures["obstacle_resumed"] = sum(t.resumed for t in trials)
    rows = {k: v for k, v in figures.items() if not isinstance(v, dict)}
    text = table(rows, "control: MPC vs cvxpy, profile vs 1 mm grid, MPC vs baselines")
    emit(figures, args.json, text=text)
    return figures


if __name__ == "__main__":
    main()
