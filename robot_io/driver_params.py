"""The ``drivers`` section: which backend feeds each sensor topic, and the devices' settings."""

from __future__ import annotations

from dataclasses import dataclass

from optctl.core.config import param


@dataclass(frozen=True)
class DriversParams:
    """Which backend feeds each sensor topic (``robot_io.drivers``), and the devices' settings.

    ``sim`` uses the simulator, ``replay`` a recorded log, ``hardware`` a serial device,
    ``none`` leaves the topic to someone else (another process, a bag player).
    """

    lidar: str = param("sim", choices=("sim", "replay", "hardware", "none"))
    gps: str = param("sim", choices=("sim", "replay", "hardware", "none"))
    odometry: str = param("sim", choices=("sim", "replay", "hardware", "none"))
    sonar: str = param("sim", choices=("sim", "none"))
    camera: str = param("sim", choices=("sim", "replay", "none"),
                        doc="sim: the simulator's camera, in a simulated run; none: no "
                            "camera frames from this process (a robot without a camera)")
    replay_log: str = param("", doc="laser/odometry log for replay (URG-04LX .dat, CARMEN)")
    replay_format: str = param("auto", choices=("auto", "urg04lx", "carmen"),
                               doc="auto: from the file extension")
    gps_log: str = param("", doc="NMEA-0183 text log for the gps replay backend")
    camera_log: str = param("", doc="a folder of images (played in name order) or a video")
    camera_fps: float = param(10.0, lo=0.0, hi=1000.0, open_lo=True,
                              doc="frame rate of an image folder (a video has its own)")
    replay_rate_hz: float = param(100.0, lo=0.0, hi=10000.0, open_lo=True,
                                  doc="replay nodes step at this rate and publish every "
                                      "record whose stamp is due")
    lidar_model: str = param("LDROBOT-LD06", choices=("LDROBOT-LD06", "LDROBOT-LD19",
                                                      "LDROBOT-LD14P", "LDROBOT-STL19P",
                                                      "RPLIDAR-A1", "RPLIDAR-C1"))
    lidar_port: str = param("/dev/ttyUSB0")
    lidar_baud: int = param(0, lo=0, hi=4000000, doc="0: the model's own (LD 230400, "
                                                      "RPLIDAR A1 115200, C1 460800)")
    lidar_range_min_m: float = param(0.02, lo=0.0, hi=10.0)
    lidar_range_max_m: float = param(12.0, lo=0.1, hi=1000.0)
    lidar_beams: int = param(360, lo=16, hi=10000, doc="bins per revolution in the scan")
    gps_port: str = param("/dev/ttyACM0")
    gps_baud: int = param(9600, lo=1200, hi=4000000)
    gps_uere_m: float = param(3.0, lo=0.0, hi=100.0, open_lo=True,
                              doc="user equivalent range error; variance = (HDOP * UERE)^2")
    base_port: str = param("/dev/ttyACM1", doc="RoboClaw (Basicmicro packet serial)")
    base_baud: int = param(38400, lo=1200, hi=4000000)
    base_address: int = param(128, lo=128, hi=135)
    base_counts_per_m: float = param(4000.0, lo=1.0, hi=1e9,
                                     doc="encoder counts per metre of wheel travel")
    base_rate_hz: float = param(50.0, lo=1.0, hi=1000.0)
    deadman_s: float = param(0.25, lo=0.0, hi=10.0, open_lo=True,
                             doc="no cmd_vel for this long: wheels stop")
    read_timeout_s: float = param(0.05, lo=0.0, hi=5.0, open_lo=True)
    reconnect_interval_s: float = param(1.0, lo=0.01, hi=60.0)

