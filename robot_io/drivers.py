"""Choose each sensor's driver from the config: simulator, log replay or hardware.

``build_drivers(config, world, seed)`` returns the driver nodes for an executor, in a fixed
order. ``config.drivers`` names a backend per topic (``scan``, ``odom_raw``, ``gps/fix``,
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

from optctl.errors import UserError
from optctl.node import Node
from optctl.params import Config

CARMEN_SUFFIXES = (".log", ".gz", ".gfs", ".clf", ".carmen")
URG_SUFFIXES = (".dat",)


def laser_log_format(path: str | Path, declared: str = "auto") -> str:
    """``urg04lx`` or ``carmen`` for a laser log, from ``declared`` or the file name."""
    if declared != "auto":
        return declared
    suffix = Path(path).suffix.lower()
    if suffix in URG_SUFFIXES:
        return "urg04lx"
    if suffix in CARMEN_SUFFIXES:
        return "carmen"
    raise UserError(f"cannot tell the format of {path} from its extension: set "
                    "drivers.replay_format (urg04lx or carmen)")


def backend_kind(config: Config) -> str:
    """``sim``, ``replay``, ``hardware`` or ``none``: the one kind the sensors use."""
    d = config.drivers
    backends = {"lidar": d.lidar, "odometry": d.odometry, "gps": d.gps, "sonar": d.sonar}
    kinds = {kind for kind in backends.values() if kind != "none"}
    if len(kinds) > 1:
        chosen = ", ".join(f"{name}={kind}" for name, kind in backends.items())
        raise UserError(f"drivers: backends of different kinds cannot be mixed ({chosen}); "
                        "use one of sim, replay or hardware (or none)")
    return kinds.pop() if kinds else "none"


def build_drivers(config: Config, world=None, seed: int = 0) -> list[Node]:
    """The driver nodes ``config.drivers`` asks for; ``world`` is needed by ``sim`` only."""
    kind = backend_kind(config)
    nodes: list[Node] = []
    try:
        _build(config, kind, world, seed, nodes)
    except UserError:
        for node in nodes:  # release the ports already opened before the one that failed
            node.close()
        raise
    return nodes


def _build(config: Config, kind: str, world, seed: int, nodes: list[Node]) -> None:
    d = config.drivers
    profile = config.robot
    backends = {"lidar": d.lidar, "odometry": d.odometry, "gps": d.gps, "sonar": d.sonar}
    if kind == "sim":
        from robot_io.sim.simulation import build_simulation

        if world is None:
            raise UserError("the sim backends need a world (give --world)")
        sensors = tuple(name for name in ("odometry", "lidar", "sonar", "gps")
                        if backends[name] == "sim")
        nodes += build_simulation(world, config, seed, sensors=sensors).nodes
    elif kind == "replay":
        from robot_io import replay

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
            from robot_io.base import DiffDriveBase, RoboclawMotors

            nodes.append(DiffDriveBase(d, profile, RoboclawMotors(d)))
        if d.lidar == "hardware":
            from robot_io.lidar_serial import LidarSerialDriver

            nodes.append(LidarSerialDriver(d, profile))
        if d.gps == "hardware":
            from robot_io.gps import GpsSerialDriver

            nodes.append(GpsSerialDriver(d, profile))
    if d.camera == "replay":
        from robot_io.replay import ImageReplay

        nodes.append(ImageReplay(d, profile))
