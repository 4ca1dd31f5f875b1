"""What a run reports, from topics only (never node internals), so the figures are the same
whether the nodes share this process or talk over Zenoh."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from optctl.core.bus import Bus
from optctl.core.messages import (
    CrawlerState,
    GroundTruth,
    PoseEstimate,
    PoseGoal,
    SegType,
    Status,
)


@dataclass
class GoalRecord:
    goal: PoseGoal
    started_s: float
    #: the robot's true pose when the goal became current (None without a simulator)
    start_pose: tuple[float, float, float] | None = None
    reached_s: float | None = None


#: what the monitor listens to, in the order of its handlers (a process that runs the
#: monitor without the nodes that publish these must import them, see ``distributed``)
MONITOR_TOPICS = ("sim/ground_truth", "pose_actual", "crawler_des_state", "pose_goal",
                  "goal_publisher/status", "planner/status", "steering/status")


def _lateral(x: float, y: float, state: CrawlerState) -> float:
    """Signed offset of (x, y) from the desired pose, across the desired heading."""
    return (-(x - state.x_des) * math.sin(state.psi_des)
            + (y - state.y_des) * math.cos(state.psi_des))


@dataclass
class RunMonitor:
    """Figures of a run, from topics: goals, collisions, lateral error, plans, fallbacks."""

    goal_count: int
    goals: dict[int, GoalRecord] = field(default_factory=dict)
    reached: int = 0
    collisions: int = 0
    max_lateral_error_m: float = 0.0
    lateral_samples: int = 0
    planner_state: str = "idle"
    planner_detail: str = ""
    gave_up: bool = False  # the planner reported ``gave_up`` (no way to the goal)
    planner_states: dict[str, int] = field(default_factory=dict)
    replans: int = 0
    plans: int = 0
    fallbacks: int = 0
    #: steering's MPC fallbacks by cause (solver_failed, infeasible, over_budget)
    fallback_reasons: dict[str, int] = field(default_factory=dict)
    #: MPC steps that took longer than the time budget but solved (their command was used)
    late_solves: int = 0
    done: bool = False
    truth: GroundTruth | None = None
    crawler: CrawlerState | None = None
    current_goal: PoseGoal | None = None
    stopped_since_s: float | None = None
    partial_stall_s: float = 8.0
    has_truth: bool = False
    pose: PoseEstimate | None = None
    max_estimate_error_m: float = 0.0  # pose estimate vs. the simulator's truth
    estimate_error_sq_sum: float = 0.0  # of the same, per estimate: for the RMS
    estimates: int = 0
    max_tracking_error_m: float = 0.0  # the estimate's lateral offset: what steering sees

    def attach(self, bus: Bus) -> RunMonitor:
        handlers = dict(zip(MONITOR_TOPICS, (
            self._truth, self._pose, self._crawler, self._goal,
            self._goal_status, self._planner_status, self._steering_status), strict=True))
        for topic, handler in handlers.items():
            bus.on(topic, handler)
        return self

    def _truth(self, truth: GroundTruth) -> None:
        self.has_truth = True
        self._observe(truth)

    def _observe(self, truth: GroundTruth) -> None:
        if truth.collided and not (self.truth is not None and self.truth.collided):
            self.collisions += 1
        self.truth = truth
        moving = abs(truth.speed) > 0.02 or abs(truth.spin) > 0.02
        if moving:
            self.stopped_since_s = None
        elif self.stopped_since_s is None:
            self.stopped_since_s = truth.stamp

    def _pose(self, pose: PoseEstimate) -> None:
        """Without a simulator (replay, hardware) the estimate stands in for the truth."""
        self.pose = pose
        if self.has_truth and pose.is_finite and self.truth is not None:
            error = math.hypot(pose.x - self.truth.x, pose.y - self.truth.y)
            self.max_estimate_error_m = max(self.max_estimate_error_m, error)
            self.estimate_error_sq_sum += error * error
            self.estimates += 1
        if not self.has_truth and pose.is_finite:
            self._observe(GroundTruth(pose.stamp, pose.x, pose.y, pose.psi, pose.speed,
                                      pose.spin))

    @property
    def rms_estimate_error_m(self) -> float:
        return math.sqrt(self.estimate_error_sq_sum / self.estimates) if self.estimates else 0.0

    def _crawler(self, state: CrawlerState) -> None:
        self.crawler = state
        truth = self.truth
        if truth is None or state.seg_type == SegType.SPIN_IN_PLACE:
            return
        self.max_lateral_error_m = max(self.max_lateral_error_m,
                                       abs(_lateral(truth.x, truth.y, state)))
        self.lateral_samples += 1
        pose = self.pose
        if pose is not None and pose.is_finite:
            self.max_tracking_error_m = max(self.max_tracking_error_m,
                                            abs(_lateral(pose.x, pose.y, state)))

    def _goal(self, goal: PoseGoal) -> None:
        self.current_goal = goal
        if goal.goal_id not in self.goals:
            truth = self.truth if self.has_truth else None
            self.goals[goal.goal_id] = GoalRecord(
                goal, goal.stamp, None if truth is None else (truth.x, truth.y, truth.psi))

    def _goal_status(self, status: Status) -> None:
        reached = dict(status.counters).get("reached", self.reached)
        for record in self.goals.values():  # sub-goals 0 .. reached-1 are behind us
            if record.goal.index < reached and record.reached_s is None:
                record.reached_s = status.stamp
        self.reached = reached
        self.done = status.state == "done"

    def _planner_status(self, status: Status) -> None:
        self.planner_state = status.state
        self.planner_detail = status.detail
        self.gave_up |= status.state == "gave_up"
        self.planner_states[status.state] = self.planner_states.get(status.state, 0) + 1
        counters = dict(status.counters)
        self.plans = sum(v for k, v in counters.items() if k.startswith("plans_"))
        self.replans = self.plans - counters.get("plans_goal", 0)

    def _steering_status(self, status: Status) -> None:
        self.fallback_reasons = {k.removeprefix("fallback_"): v for k, v in status.counters
                                 if k.startswith("fallback_") and v}
        self.fallbacks = sum(self.fallback_reasons.values())
        self.late_solves = dict(status.counters).get("late_solves", 0)

    def unreachable(self, now: float) -> bool:
        """The planner reports a partial path and the robot has stood still at its end."""
        return (self.planner_state == "partial" and self.crawler is not None
                and self.crawler.done and self.stopped_since_s is not None
                and now - self.stopped_since_s >= self.partial_stall_s)

    def finished(self, now: float) -> bool:
        return self.done or self.gave_up or self.unreachable(now)

    def result(self, now: float, collisions: int | None) -> tuple[str, str]:
        """(result, reason) of the run so far: ``collision`` (any contact, whatever else
        happened), ``reached`` (every goal), ``unreachable`` (a partial path with the robot
        stopped at its end, or the planner gave up), else ``timeout``."""
        if collisions:
            return "collision", f"{collisions} collision(s) with the world"
        if self.goal_count and self.reached >= self.goal_count:
            return "reached", f"all {self.goal_count} goal(s) reached"
        if self.gave_up or self.unreachable(now):
            why = self.planner_detail or "no path to the goal"
            return "unreachable", f"goal {self.reached + 1}/{self.goal_count}: {why}"
        return "timeout", (f"time limit reached at {now:.1f} s with {self.reached}/"
                           f"{self.goal_count} goal(s) reached")

    def optimal_time_ratio(self, optimal_s: Callable[[GoalRecord], float | None]
                           ) -> float | None:
        """Worst (time to reach a goal from when it became current) / (``optimal_s``: the
        time-optimal traversal of the way to it with the whole world known)."""
        ratios = []
        for record in self.goals.values():
            if record.reached_s is None or record.start_pose is None:
                continue
            optimum = optimal_s(record)
            if optimum is not None and optimum > 0.5:  # a goal reached with (almost) no
                ratios.append((record.reached_s - record.started_s) / optimum)  # motion
        return max(ratios) if ratios else None


