"""The simulated robot and world's parameters (``robot_io.sim``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from optctl.core.config import param

#: where a simulated world lies on the earth when the config gives no ``datum`` (Case
#: Western's quad); the simulated GPS's fixes are about it, and the run's map frame with them
SIM_DATUM = (41.5045, -81.6087)


@dataclass(frozen=True)
class SimLidarParams:
    rate_hz: float = param(75.0, lo=0.0, hi=1000.0, open_lo=True)
    beams: int = param(181, lo=2, hi=10000)
    fov_rad: float = param(math.pi, lo=0.0, hi=2 * math.pi, open_lo=True)
    range_min_m: float = param(0.05, lo=0.0, hi=10.0)
    range_max_m: float = param(80.0, lo=0.1, hi=1000.0)
    range_noise_m: float = param(0.01, lo=0.0, hi=1.0)


@dataclass(frozen=True)
class SimSonarParams:
    rate_hz: float = param(10.0, lo=0.0, hi=100.0, open_lo=True)
    beam_width_rad: float = param(0.4, lo=0.0, hi=math.pi, open_lo=True)
    range_min_m: float = param(0.1, lo=0.0, hi=5.0)
    range_max_m: float = param(5.0, lo=0.1, hi=50.0)
    range_noise_m: float = param(0.02, lo=0.0, hi=1.0)
    rays_per_cone: int = param(7, lo=1, hi=101, doc="rays cast across each sonar's cone")


@dataclass(frozen=True)
class SimGpsParams:
    enabled: bool = param(True, doc="false: no receiver (indoors; as drivers.gps: none)")
    rate_hz: float = param(1.0, lo=0.0, hi=20.0, open_lo=True)
    noise_m: float = param(0.5, lo=0.0, hi=100.0,
                           doc="white noise per axis, 1 sigma (the fix-to-fix jitter)")
    bias_m: float = param(0.5, lo=0.0, hi=100.0,
                          doc="slowly varying error per axis, 1 sigma (a receiver's error "
                              "is mostly this: atmosphere, multipath)")
    bias_time_constant_s: float = param(300.0, lo=0.0, hi=1e6, open_lo=True)
    dropout_probability: float = param(0.0, lo=0.0, hi=1.0,
                                       doc="chance per fix that an outage starts")
    dropout_duration_s: float = param(3.0, lo=0.0, hi=1e4, doc="no fixes for this long")


@dataclass(frozen=True)
class SimOdometryParams:
    rate_hz: float = param(50.0, lo=0.0, hi=1000.0, open_lo=True)
    wheel_noise: float = param(0.01, lo=0.0, hi=1.0, doc="relative wheel-speed noise")
    gyro_noise_radps: float = param(0.005, lo=0.0, hi=1.0)
    gyro_bias_radps: float = param(0.002, lo=-1.0, hi=1.0)
    scale_error: float = param(0.0, lo=-0.5, hi=0.5,
                               doc="both encoders read this share more travel than the "
                                   "wheels made (a worn tyre, a wrong wheel radius): an "
                                   "error that grows with the distance driven")
    wheel_difference: float = param(0.0, lo=-0.5, hi=0.5,
                                    doc="the right encoder reads this share more than the "
                                        "left (unequal wheel diameters): a heading drift "
                                        "of wheel_difference / track rad per metre")


@dataclass(frozen=True)
class SimParams:
    """The simulated robot and world (``robot_io.sim``); the wheels' lag is the robot's
    (``robot.actuator_lag_s``), the GPS's datum the config's (``datum``)."""

    physics_rate_hz: float = param(100.0, lo=1.0, hi=10000.0)
    camera_rate_hz: float = param(2.0, lo=0.0, hi=240.0, open_lo=True,
                                  doc="simulated camera frames per second (rendering is "
                                      "the costliest part of a simulated run)")
    wheel_slip_noise: float = param(0.005, lo=0.0, hi=1.0,
                                    doc="relative noise of true wheel speed")
    map_unknown_solid: bool = param(True, doc="a ROS map world's unknown cells are solid "
                                              "(space nobody has seen); false: free")
    lidar: SimLidarParams = param(default_factory=SimLidarParams)
    sonar: SimSonarParams = param(default_factory=SimSonarParams)
    gps: SimGpsParams = param(default_factory=SimGpsParams)
    odometry: SimOdometryParams = param(default_factory=SimOdometryParams)

