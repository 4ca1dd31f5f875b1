"""Simulated devices behind the interfaces the real drivers have: same topics, same messages.

Each sensor node reads the true robot state from the :class:`DiffDriveModel` and the
:class:`World` directly (it *is* the device) and talks to the rest of the stack only by
publishing: ``scan`` (LIDAR, SICK LMS291-like), ``sonar_pings`` (a ring, nearest echo in each
cone), ``gps/fix`` (white noise, a slow Gauss–Markov bias, outages) and ``odom_raw`` (wheel
encoders and a yaw gyro). Every node draws its noise from its own seeded Generator.
"""

from __future__ import annotations

import math

import numpy as np

from optctl.core.geodesy import enu_to_geodetic
from optctl.core.geometry import sensor_pose
from optctl.core.messages import FixStatus, GpsFix, LaserScan, RawOdometry, SonarPings
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.sim.params import (
    SIM_DATUM,
    SimGpsParams,
    SimLidarParams,
    SimOdometryParams,
    SimSonarParams,
)
from robot_io.sim.robot import DiffDriveModel
from robot_io.sim.world import World


class SimLidar(Node):
    """A planar scanner at ``profile.lidar_mount``: exact ray casting plus Gaussian noise.

    Beams with no surface within ``range_max_m`` read inf ("no return", DESIGN.md §6).
    """

    def __init__(self, params: SimLidarParams, profile: RobotProfile, world: World,
                 model: DiffDriveModel, rng: np.random.Generator, *, topic: str = "scan",
                 name: str = "sim_lidar"):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.mount = profile.lidar_mount
        self.world = world
        self.model = model
        self.rng = rng
        full_circle = math.isclose(params.fov_rad, 2 * math.pi)
        # as sensor_msgs/LaserScan carries them (float32), so a recorded scan replays the
        # very rays the live mapper cast
        self.angle_increment = float(np.float32(params.fov_rad / (
            params.beams if full_circle else params.beams - 1)))
        self.angle_min = float(np.float32(-params.fov_rad / 2))
        self.local_angles = self.angle_min + self.angle_increment * np.arange(params.beams)
        self.out = self.advertise(topic, LaserScan)

    def measure(self, now: float) -> np.ndarray:
        """One scan's noisy ranges (float32) at the robot's current true pose."""
        s = self.model.state_at(now)
        lx, ly, yaw = sensor_pose(s.x, s.y, s.psi, self.mount)
        p = self.params
        ranges = self.world.raycast(lx, ly, self.local_angles + yaw, p.range_max_m, now)
        if p.range_noise_m > 0:
            ranges = ranges + self.rng.standard_normal(ranges.shape) * p.range_noise_m
        ranges = np.where(ranges <= p.range_max_m, np.maximum(ranges, 0.0), np.inf)
        return ranges.astype(np.float32)

    def step(self, now: float) -> None:
        p = self.params
        self.out.publish(LaserScan(stamp=now, angle_min=self.angle_min,
                                   angle_increment=self.angle_increment,
                                   ranges=self.measure(now), range_min=p.range_min_m,
                                   range_max=p.range_max_m))


class SimSonar(Node):
    """A sonar ring (``profile.sonar_mounts``): each reads the nearest echo in its cone.

    ``rays_per_cone`` rays span the beam width; a sonar with nothing within range reads
    ``range_max_m`` (no echo, as :class:`~optctl.messages.SonarPings` defines).
    """

    def __init__(self, params: SimSonarParams, profile: RobotProfile, world: World,
                 model: DiffDriveModel, rng: np.random.Generator, *,
                 topic: str = "sonar_pings", name: str = "sim_sonar"):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.mounts = profile.sonar_mounts
        self.world = world
        self.model = model
        self.rng = rng
        half = params.beam_width_rad / 2
        self.cone = (np.linspace(-half, half, params.rays_per_cone)
                     if params.rays_per_cone > 1 else np.zeros(1))
        self.out = self.advertise(topic, SonarPings)

    def measure(self, now: float) -> np.ndarray:
        s = self.model.state_at(now)
        p = self.params
        out = np.full(len(self.mounts), p.range_max_m)
        for i, mount in enumerate(self.mounts):
            mx, my, yaw = sensor_pose(s.x, s.y, s.psi, mount)
            out[i] = self.world.raycast(mx, my, self.cone + yaw, p.range_max_m, now).min()
        echo = np.isfinite(out) & (out < p.range_max_m)
        noisy = out + self.rng.standard_normal(out.shape) * p.range_noise_m
        return np.where(echo, np.clip(noisy, p.range_min_m, p.range_max_m), p.range_max_m)

    def step(self, now: float) -> None:
        p = self.params
        self.out.publish(SonarPings(stamp=now, ranges=self.measure(now),
                                    range_min=p.range_min_m, range_max=p.range_max_m))


class SimGps(Node):
    """A GPS receiver at ``profile.gps_mount``: fixes in WGS-84 about ``datum`` (the world's
    origin's latitude and longitude).

    Error = white noise (``noise_m`` per axis) + a first-order Gauss–Markov bias
    (``bias_m`` stationary sigma, ``bias_time_constant_s``). With ``dropout_probability``
    per fix an outage of ``dropout_duration_s`` starts, during which nothing is published
    (a real receiver without a fix goes quiet or says NO_FIX; consumers must bear both).
    """

    SATELLITES = 9

    def __init__(self, params: SimGpsParams, profile: RobotProfile, model: DiffDriveModel,
                 rng: np.random.Generator, *, datum: tuple[float, float] = SIM_DATUM,
                 topic: str = "gps/fix", name: str = "sim_gps"):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.datum = datum
        self.mount = profile.gps_mount
        self.model = model
        self.rng = rng
        self.bias = rng.standard_normal(2) * params.bias_m
        self.outage_until = -math.inf
        self.dropouts = 0
        self._last: float | None = None
        self.out = self.advertise(topic, GpsFix)

    def true_position(self, now: float) -> tuple[float, float]:
        s = self.model.state_at(now)
        x, y, _ = sensor_pose(s.x, s.y, s.psi, self.mount)
        return x, y

    def step(self, now: float) -> None:
        p = self.params
        dt = 0.0 if self._last is None else max(0.0, now - self._last)
        self._last = now
        phi = math.exp(-dt / p.bias_time_constant_s)
        self.bias = self.bias * phi + self.rng.standard_normal(2) * (
            p.bias_m * math.sqrt(1.0 - phi * phi))
        noise = self.rng.standard_normal(2) * p.noise_m
        dropout = self.rng.random() < p.dropout_probability
        if now < self.outage_until:
            return
        if dropout:
            self.dropouts += 1
            self.outage_until = now + p.dropout_duration_s
            return
        x, y = self.true_position(now)
        lat, lon, alt = enu_to_geodetic(x + self.bias[0] + noise[0], y + self.bias[1] + noise[1],
                                        *self.datum)
        self.out.publish(GpsFix(stamp=now, latitude_deg=float(lat), longitude_deg=float(lon),
                                altitude_m=float(alt), status=FixStatus.FIX,
                                hdop=1.0, satellites=self.SATELLITES,
                                position_variance_m2=p.noise_m ** 2 + p.bias_m ** 2))


class SimOdometry(Node):
    """Wheel encoders and a yaw gyro, as the base controller (the "cRIO") reports them.

    Encoder travel is the wheels' true rotation (no slip: slip is what odometry cannot
    see) times ``1 + wheel_noise·N(0,1)`` per interval and the wheel's calibration error
    (``scale_error`` on both, ``wheel_difference`` between them: the systematic errors
    that make a real base's dead reckoning drift); the gyro reads the true spin plus
    ``gyro_bias_radps`` plus white noise.
    """

    def __init__(self, params: SimOdometryParams, profile: RobotProfile,
                 model: DiffDriveModel, rng: np.random.Generator, *, topic: str = "odom_raw",
                 name: str = "sim_odometry"):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.model = model
        self.rng = rng
        s = model.state
        self._true = (s.left_distance_m, s.right_distance_m)
        #: each encoder's reading per metre of true travel
        self.left_scale = 1.0 + params.scale_error - params.wheel_difference / 2
        self.right_scale = 1.0 + params.scale_error + params.wheel_difference / 2
        self.left_m = 0.0
        self.right_m = 0.0
        self.out = self.advertise(topic, RawOdometry)

    def step(self, now: float) -> None:
        p = self.params
        s = self.model.state_at(now)
        n = self.rng.standard_normal(5)
        d_left = s.left_distance_m - self._true[0]
        d_right = s.right_distance_m - self._true[1]
        self._true = (s.left_distance_m, s.right_distance_m)
        self.left_m += d_left * self.left_scale * (1.0 + p.wheel_noise * n[0])
        self.right_m += d_right * self.right_scale * (1.0 + p.wheel_noise * n[1])
        self.out.publish(RawOdometry(
            stamp=now, left_distance_m=self.left_m, right_distance_m=self.right_m,
            left_speed_mps=s.left_speed_mps * self.left_scale * (1.0 + p.wheel_noise * n[2]),
            right_speed_mps=s.right_speed_mps * self.right_scale * (1.0 + p.wheel_noise * n[3]),
            gyro_z=s.spin + p.gyro_bias_radps + p.gyro_noise_radps * n[4]))
