"""Choose each sensor's driver from the config: simulator, log replay or hardware.

``build_drivers(drivers, profile, sim, world, seed)`` returns the driver nodes for an
executor, in a fixed order; ``simulate`` is the one place the simulator is wired. The
``drivers`` section names a backend per topic (``scan``, ``odom_raw``, ``gps/fix``,
``sonar_pings``, ``camera/image``); ``none`` leaves a topic to someone else. Backends of
different kinds are not mixed (a simulated LIDAR beside a real base would map a world the
robot is not in); ``camera`` replay goes with any kind, as the vision mapper needs frames.

- ``sim``: :func:`robot_io.sim.simulation.build_simulation` (needs a world);
- ``replay``: one node for the laser/odometry log (URG-04LX ``.dat`` or CARMEN, from the
  extension or ``replay_format``), one for the NMEA log, one for images or video;
- ``hardware``: :class:`LidarSerialDriver`, :class:`GpsSerialDriver` and a
  :class:`DiffDriveBase` on a RoboClaw; a device that is missing or not permitted stops
  the build with a :class:`UserError` naming the port.
"""

from __future__ import annotations

from pathlib import Path

from optctl.core.errors import UserError
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io import replay
from robot_io.base import DiffDriveBase, RoboclawMotors
from robot_io.driver_params import DriversParams
from robot_io.gps import GpsSerialDriver
from robot_io.lidar_serial import LidarSerialDriver
from robot_io.sim.params import SimParams
from robot_io.sim.simulation import SENSORS, Simulation, build_simulation

CARMEN_SUFFIXES = (".log", ".gz", ".gfs", ".clf", ".carmen")
URG_SUFFIXES = (".dat",)


def laser_log_format(path: str | Path, declared: str = "auto",
                     setting: str = "drivers.replay_format") -> str:
    """``urg04lx`` or ``carmen`` for a laser log, from ``declared`` or the file name; an
    extension it does not know is a UserError telling the user to set ``setting``."""
    if declared != "auto":
        return declared
    suffix = Path(path).suffix.lower()
    if suffix in URG_SUFFIXES:
        return "urg04lx"
    if suffix in CARMEN_SUFFIXES:
        return "carmen"
    raise UserError(f"cannot tell the format of {path} from its extension: set "
                    f"{setting} (urg04lx or carmen)")


def backend_kind(drivers: DriversParams) -> str:
    """``sim``, ``replay``, ``hardware`` or ``none``: the one kind the sensors use."""
    backends = _sensor_backends(drivers)
    kinds = {kind for kind in backends.values() if kind != "none"}
    if len(kinds) > 1:
        chosen = ", ".join(f"{name}={kind}" for name, kind in backends.items())
        raise UserError(f"drivers: backends of different kinds cannot be mixed ({chosen}); "
                        "use one of sim, replay or hardware (or none)")
    return kinds.pop() if kinds else "none"


def _sensor_backends(drivers: DriversParams) -> dict[str, str]:
    return {"lidar": drivers.lidar, "odometry": drivers.odometry, "gps": drivers.gps,
            "sonar": drivers.sonar}


def simulate(drivers: DriversParams, profile: RobotProfile, sim: SimParams, world,
             seed: int = 0, start=None, datum: tuple[float, float] | None = None,
             goals=()) -> Simulation:
    """The simulator with the sensors ``drivers`` sets to ``sim``: the one place it is wired.
    ``datum``: the world origin's (latitude, longitude), None: the simulator's own site;
    ``goals`` (each with ``alternatives`` or x, y, psi) are checked against the world as the
    start is."""
    if world is None:
        raise UserError("the sim backends need a world (give --world)")
    backends = _sensor_backends(drivers)
    sensors = tuple(name for name in SENSORS if backends[name] == "sim")
    return build_simulation(world, profile, sim, seed, start, sensors=sensors, datum=datum,
                            goals=goals)


def build_drivers(drivers: DriversParams, profile: RobotProfile, sim: SimParams | None = None,
                  world=None, seed: int = 0) -> list[Node]:
    """The driver nodes ``drivers`` asks for; ``world`` and ``sim`` are needed by ``sim`` only."""
    kind = backend_kind(drivers)
    nodes: list[Node] = []
    try:
        _build(drivers, profile, sim, kind, world, seed, nodes)
    except UserError:
        for node in nodes:  # release the ports already opened before the one that failed
            node.close()
        raise
    return nodes


def _build(d: DriversParams, profile: RobotProfile, sim: SimParams | None, kind: str, world,
           seed: int, nodes: list[Node]) -> None:
    if kind == "sim":
        nodes += simulate(d, profile, sim or SimParams(), world, seed).nodes
    elif kind == "replay":
        if "replay" in (d.lidar, d.odometry):
            scan_topic = "scan" if d.lidar == "replay" else None
            odom_topic = "odom_raw" if d.odometry == "replay" else None
            node_class = {"urg04lx": replay.UrgReplay, "carmen": replay.CarmenReplay}[
                laser_log_format(d.replay_log, d.replay_format)]
            nodes.append(node_class(d, profile, scan_topic=scan_topic,
                                    odom_topic=odom_topic))
        if d.gps == "replay":
            nodes.append(replay.NmeaReplay(d, profile))
    elif kind == "hardware":
        if d.odometry == "hardware":
            nodes.append(DiffDriveBase(d, profile, RoboclawMotors(d)))
        if d.lidar == "hardware":
            nodes.append(LidarSerialDriver(d, profile))
        if d.gps == "hardware":
            nodes.append(GpsSerialDriver(d, profile))
    if d.camera == "replay":
        nodes.append(replay.ImageReplay(d, profile))
