"""The goal publisher: goals from config, the command line or a YAML file -> ``pose_goal``.

A mission is a sequence of sub-goals; each sub-goal is one pose or a list of equivalent
alternatives (the planner picks the quickest). A sub-goal counts as reached when
``pose_actual`` is within the tolerance of any alternative (and within the heading
tolerance where the goal has a heading); then the next one is published. Goals may be given
in map metres or as GPS latitude/longitude, converted through the datum of the map frame
(the configured one, or else the first GPS fix — the pose estimator's rule).

Text form (config ``goals`` or a CLI argument): ``x,y[,psi]`` per goal, ``|`` between
alternatives, ``;`` between sub-goals, ``gps:lat,lon[,psi]`` for a GPS goal, e.g.
``"5,0;10,5,1.57|10,-5;gps:41.5046,-81.6086"``. YAML file: a list under ``goals:`` whose
items are a mapping (``x``/``y`` or ``latitude_deg``/``longitude_deg``, optional ``psi``
and ``tolerance_m``) or a list of such mappings (alternatives); ``datum:`` optionally.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import yaml

from optctl.core.config import param
from optctl.core.errors import FormatError, UserError
from optctl.core.geodesy import geodetic_to_enu
from optctl.core.messages import Goal, GpsFix, PoseEstimate, PoseGoal, Status
from optctl.core.node import Node


@dataclass(frozen=True)
class GoalPublisherParams:
    rate_hz: float = param(5.0, lo=0.0, hi=100.0, open_lo=True)
    tolerance_m: float = param(0.3, lo=0.0, hi=100.0, open_lo=True)
    heading_tolerance_rad: float = param(0.1, lo=0.0, hi=math.pi, open_lo=True)
    goals: str = param("", doc="'x,y[,psi]' goals, '|' alternatives, ';' sub-goals, "
                               "'gps:lat,lon[,psi]' GPS goals")
    goals_file: str = param("", doc="YAML file of goals (planning.goal_publisher); GPS "
                                    "goals are converted about the config's datum")


@dataclass(frozen=True, slots=True)
class GoalSpec:
    """One goal as given: map metres, or latitude/longitude (``geodetic``)."""

    a: float  # x, or latitude in degrees
    b: float  # y, or longitude in degrees
    psi: float | None = None
    geodetic: bool = False
    tolerance_m: float | None = None


Mission = tuple[tuple[GoalSpec, ...], ...]


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UserError(f"{where}: {text!r} is not finite")
    return value


def parse_goal_text(text: str) -> Mission:
    """``x,y[,psi]`` goals, ``|`` alternatives, ``;`` sub-goals, ``gps:lat,lon[,psi]``."""
    mission = []
    for n, part in enumerate(p for p in text.split(";") if p.strip()):
        alternatives = []
        for alt in part.split("|"):
            alt = alt.strip()
            geodetic = alt.lower().startswith("gps:")
            fields = [f for f in alt[4 if geodetic else 0:].split(",") if f.strip()]
            where = f"goal {n + 1} {alt!r}"
            if len(fields) not in (2, 3):
                raise UserError(f"{where}: expected x,y[,psi] or gps:lat,lon[,psi]")
            values = [_number(f.strip(), where) for f in fields]
            alternatives.append(_checked(GoalSpec(values[0], values[1],
                                                  values[2] if len(values) == 3 else None,
                                                  geodetic), where))
        mission.append(tuple(alternatives))
    return tuple(mission)


def _checked(spec: GoalSpec, where: str) -> GoalSpec:
    if spec.geodetic and not (-90 <= spec.a <= 90 and -180 <= spec.b <= 180):
        raise UserError(f"{where}: latitude/longitude out of range")
    return spec


def _spec_from_mapping(item, where: str) -> GoalSpec:
    if not isinstance(item, dict):
        raise FormatError(f"{where}: a goal must be a mapping, got {item!r}")
    known = {"x", "y", "psi", "latitude_deg", "longitude_deg", "tolerance_m"}
    unknown = set(item) - known
    if unknown:
        raise FormatError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    geodetic = "latitude_deg" in item or "longitude_deg" in item
    keys = ("latitude_deg", "longitude_deg") if geodetic else ("x", "y")
    try:
        a, b = (_number(str(item[k]), where) for k in keys)
        psi = None if item.get("psi") is None else _number(str(item["psi"]), where)
        tol = None if item.get("tolerance_m") is None else _number(str(item["tolerance_m"]),
                                                                  where)
    except KeyError as missing:
        raise FormatError(f"{where}: missing {missing.args[0]!r}") from None
    except UserError as problem:
        raise FormatError(str(problem)) from None
    return _checked(GoalSpec(a, b, psi, geodetic, tol), where)


def parse_goal_data(data, file: str | None = None) -> tuple[Mission, tuple[float, float] | None]:
    """A mission (and optional datum) from loaded YAML."""
    if not isinstance(data, dict) or not isinstance(data.get("goals"), list):
        raise FormatError("expected a mapping with a list under 'goals'", file)
    mission = []
    for i, item in enumerate(data["goals"]):
        where = f"{file or 'goals'}: goals[{i}]"
        items = item if isinstance(item, list) else [item]
        if not items:
            raise FormatError(f"{where}: an empty list of alternatives")
        mission.append(tuple(_spec_from_mapping(it, where) for it in items))
    datum = None
    if data.get("datum") is not None:
        d = data["datum"]
        try:
            datum = (float(d["latitude_deg"]), float(d["longitude_deg"]))
        except (KeyError, TypeError, ValueError):
            raise FormatError("datum needs latitude_deg and longitude_deg", file) from None
    return tuple(mission), datum


def load_goal_file(path: str | Path) -> tuple[Mission, tuple[float, float] | None]:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise FormatError("file not found", str(path)) from None
    except yaml.YAMLError as problem:
        raise FormatError(f"not valid YAML: {problem}", str(path)) from None
    return parse_goal_data(data, str(path))


class GoalPublisher(Node):
    """Publishes the current sub-goal on ``pose_goal`` (latched) and advances on arrival."""

    def __init__(self, params: GoalPublisherParams, profile=None, mission: Mission | None = None,
                 datum: tuple[float, float] | None = None, goal_topic: str = "pose_goal",
                 pose_topic: str = "pose_actual", gps_topic: str = "gps/fix",
                 status_topic: str = "goal_publisher/status", name: str = "goal_publisher"):
        super().__init__(name, params.rate_hz)
        self.params = params
        if mission is None:
            mission = ()
            if params.goals_file:
                mission, file_datum = load_goal_file(params.goals_file)
                datum = file_datum or datum
            if params.goals:
                mission = mission + parse_goal_text(params.goals)
        self.mission: Mission = tuple(mission)
        self.datum = datum
        self.pose_in = self.subscribe(pose_topic, PoseEstimate, 1)
        self.gps_in = self.subscribe(gps_topic, GpsFix, 1)
        self.goal_out = self.advertise(goal_topic, PoseGoal, latched=True)
        self.status_out = self.advertise(status_topic, Status, latched=True)
        self.index = 0
        self.reached = 0
        self.goal_id = 0
        self.current: PoseGoal | None = None
        self.rejected: Counter = Counter()
        self._last_state = ""

    def set_mission(self, mission: Mission) -> None:
        """Replace the goals (e.g. from a CLI); starts again at the first sub-goal."""
        self.mission = tuple(mission)
        self.index = 0
        self.current = None

    def to_goal(self, spec: GoalSpec) -> Goal:
        tol = spec.tolerance_m if spec.tolerance_m is not None else self.params.tolerance_m
        if not spec.geodetic:
            return Goal(spec.a, spec.b, spec.psi, tol)

        east, north, _ = geodetic_to_enu(spec.a, spec.b, *self.datum)
        return Goal(float(east), float(north), spec.psi, tol)

    def _reached(self, pose: PoseEstimate) -> bool:
        for goal in self.current.alternatives:
            close = math.hypot(pose.x - goal.x, pose.y - goal.y) <= goal.tolerance_m
            aligned = goal.psi is None or abs(math.remainder(pose.psi - goal.psi, math.tau)) \
                <= self.params.heading_tolerance_rad
            if close and aligned:
                return True
        return False

    def step(self, now: float) -> None:
        for fix in self.gps_in.take():
            if self.datum is None and isinstance(fix, GpsFix) and fix.status >= 0 and \
                    math.isfinite(fix.latitude_deg) and math.isfinite(fix.longitude_deg):
                self.datum = (fix.latitude_deg, fix.longitude_deg)
        pose = None
        for msg in self.pose_in.take():
            if isinstance(msg, PoseEstimate) and msg.is_finite:
                pose = msg
            else:
                self.rejected["pose_actual"] += 1
        if self.current is not None and pose is not None and self._reached(pose):
            self.reached += 1
            self.index += 1
            self.current = None
        if self.index >= len(self.mission):
            self._status(now, "done" if self.mission else "no_goals")
            return
        if self.current is None:
            specs = self.mission[self.index]
            if any(s.geodetic for s in specs) and self.datum is None:
                self._status(now, "waiting_for_datum", "GPS goal needs a datum or a first fix")
                return
            self.goal_id += 1
            self.current = PoseGoal(now, self.goal_id, tuple(self.to_goal(s) for s in specs),
                                    self.index, len(self.mission))
            self.goal_out.publish(self.current)
            self._status(now, "active", f"sub-goal {self.index + 1} of {len(self.mission)}",
                         force=True)

    def _status(self, now: float, state: str, detail: str = "", force: bool = False) -> None:
        if state == self._last_state and not force:
            return
        self._last_state = state
        counters = (("reached", self.reached), ("index", self.index),
                    ("count", len(self.mission)), ("published", self.goal_id),
                    *((f"rejected_{k}", v) for k, v in sorted(self.rejected.items())))
        self.status_out.publish(Status(now, self.name, state, detail, counters))
