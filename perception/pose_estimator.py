"""PSO, the pose estimator: ``odom_raw`` + ``gps/fix`` + ``scan`` -> ``pose_actual`` (50 Hz).

``PoseEKF`` is an extended Kalman filter over (x, y, psi, speed, spin, gyro bias) in the
``map`` frame, ENU about a datum (x east, y north). The process is constant velocity with
white acceleration; wheel odometry and the gyro are *measurements* of speed and spin
(speed from both wheels' travel, spin from their difference and from the gyro plus its
bias, the gyro's readings at their stamps integrated between two of them). With a gyro,
the wheels' yaw rate is fused only at rest, where it is exactly zero and teaches the gyro
its bias: driving, wheels slip on turns and unequal ones drift steadily, and the gyro
alone turns the estimate. Without one, the wheels' yaw rate is trusted the less the
faster they turn (``wheel_spin_slip_fraction``). A gap in odometry is
crossed by the wheels' cumulative travel over it (:meth:`PoseEKF.bridge`), not by the
constant-velocity model. GPS fixes are converted from latitude/longitude
to ENU about the datum (``optctl.core.geodesy``; the datum is the configured one, config
section ``datum``, or else the first fix) and update the antenna's position
(``RobotProfile.gps_mount``). A fix whose Mahalanobis distance exceeds ``gps_gate_chi2``
is rejected and counted; after ``gate_reset_count`` rejections in a row the filter
concludes that dead reckoning, not the GPS, has drifted, widens its position and heading
covariance and takes the fix (which also recovers a wrong initial heading).

With a LIDAR, scans are matched against a map (``perception.scan_localizer``: the
estimator's own, or the prior map) and fused as pose measurements along the directions
they observe (:meth:`PoseEKF.update_pose`); between two matches the odometry's systematic
error (a scale and a heading drift per metre) widens the covariance, so a drifting base is
pulled back. Without GPS or scans it is dead reckoning, its covariance growing as it
should.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from optctl.core.config import param
from optctl.core.geodesy import geodetic_to_enu
from optctl.core.geometry import compose_poses, relative_pose
from optctl.core.messages import FixStatus, GpsFix, LaserScan, PoseEstimate, RawOdometry, Status
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.scan_localizer import ScanLocalizer
from perception.scan_matcher import ScanMatcherParams


@dataclass(frozen=True)
class PoseEstimatorParams:
    rate_hz: float = param(50.0, lo=0.0, hi=1000.0, open_lo=True)
    gps_gate_chi2: float = param(13.8, lo=0.0, hi=1e6, open_lo=True,
                                 doc="Mahalanobis gate on 2 dof (13.8 = 99.9 %)")
    wheel_speed_sigma_mps: float = param(0.02, lo=0.0, hi=10.0, open_lo=True)
    gyro_sigma_radps: float = param(0.01, lo=0.0, hi=10.0, open_lo=True)
    gyro_bias_walk_radps: float = param(1e-4, lo=0.0, hi=1.0)
    gps_sigma_m: float = param(1.0, lo=0.0, hi=1000.0, open_lo=True,
                               doc="a fix's own noise (its jitter), 1 sigma per axis")
    gps_bias_sigma_m: float = param(0.5, lo=0.0, hi=1000.0,
                                    doc="the receiver's slowly varying error, 1 sigma per "
                                        "axis: estimated as a state, so a biased receiver "
                                        "does not drag the pose (0: not modelled)")
    gps_bias_time_constant_s: float = param(300.0, lo=0.0, hi=1e7, open_lo=True,
                                            doc="how slowly that error changes")
    wheel_spin_sigma_radps: float = param(0.05, lo=0.0, hi=10.0, open_lo=True,
                                          doc="yaw rate from the wheels (slip, scrub), "
                                              "fused while driving only without a gyro")
    wheel_spin_slip_fraction: float = param(0.3, lo=0.0, hi=10.0,
                                            doc="... plus this share of it, 1 sigma (wheels "
                                                "slipping on a turn)")
    accel_sigma_mps2: float = param(1.0, lo=0.0, hi=100.0, open_lo=True,
                                    doc="process noise of speed (constant-velocity model)")
    spin_accel_sigma_radps3: float = param(2.0, lo=0.0, hi=100.0, open_lo=True,
                                           doc="process noise of spin, rad/s per sqrt(s)")
    initial_x_m: float = param(0.0, lo=-1e7, hi=1e7,
                               doc="the filter's first pose; all three zero: the start the "
                                   "run knows (a simulated world's), else the map origin")
    initial_y_m: float = param(0.0, lo=-1e7, hi=1e7)
    initial_psi_rad: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi)
    initial_position_sigma_m: float = param(0.1, lo=0.0, hi=1e4, open_lo=True)
    initial_psi_sigma_rad: float = param(0.05, lo=0.0, hi=10.0, open_lo=True)
    gate_reset_count: int = param(10, lo=1, hi=100000,
                                  doc="after this many gated fixes in a row, accept the "
                                      "next one (GPS was right, dead reckoning drifted)")
    max_odom_gap_s: float = param(5.0, lo=0.0, hi=100.0, open_lo=True,
                                  doc="a gap in odometry up to this long is crossed by the "
                                      "wheels' travel over it (longer: constant velocity)")
    odom_timeout_s: float = param(0.1, lo=0.0, hi=100.0, open_lo=True,
                                  doc="watchdog: no odometry for this long: publish no "
                                      "pose (a dead-reckoned guess must not look fresh)")
    scan_matching: str = param("auto", choices=("auto", "on", "off"),
                               doc="match LIDAR scans against the estimator's own map and "
                                   "fuse the pose beside odometry, gyro and GPS (indoors "
                                   "the only correction of the odometry's drift); auto: "
                                   "on when the run has a LIDAR")
    scan_match_rate_hz: float = param(10.0, lo=0.0, hi=1000.0, open_lo=True,
                                      doc="scans matched per second at most (the others "
                                          "are skipped)")
    scan_sigma_m: float = param(0.01, lo=0.0, hi=10.0,
                                doc="added to a match's position uncertainty, 1 sigma: a "
                                    "floor for a near-degenerate scan (the match's Hessian "
                                    "already takes each return as only scan_matcher."
                                    "sigma_m sure)")
    scan_sigma_rad: float = param(0.003, lo=0.0, hi=1.0,
                                  doc="the same for its heading")
    odom_scale_sigma: float = param(0.02, lo=0.0, hi=1.0,
                                    doc="the wheels' calibration error, a share of the "
                                        "distance: systematic, it adds up between two scan "
                                        "matches where per-reading noise averages out")
    odom_heading_sigma_rad_per_m: float = param(0.01, lo=0.0, hi=1.0,
                                                doc="the heading drift unequal wheels give, "
                                                    "per metre travelled, the same way")
    map_update_m: float = param(0.2, lo=0.0, hi=100.0,
                                doc="the localizer's own map takes a scan once the robot "
                                    "has driven this far since the last one it took ...")
    map_update_rad: float = param(0.9, lo=0.0, hi=10.0,
                                  doc="... or turned this much (Hector SLAM's angle): a scan "
                                      "taken standing or spinning on the spot adds little "
                                      "the map lacks but its pose's error, and a map that "
                                      "takes each scan of a turn turns with the error "
                                      "(intel_8 explored: 0.63 m off after 25 m, 0.30 m so)")
    scan_lost_after_s: float = param(3.0, lo=0.0, hi=3600.0, open_lo=True,
                                     doc="no scan matched for this long: the status says "
                                         "lost (the estimate is dead reckoning, or GPS)")
    relocalize: bool = param(True, doc="with a prior map (static_map.file), once lost, "
                                       "search the whole map for where the scan fits "
                                       "(global relocalization) and restart from there")
    relocalize_confirm_m: float = param(0.5, lo=0.0, hi=100.0,
                                        doc="... and restart only once the scans have fit "
                                            "the pose it found, tracked by the wheels, "
                                            "along this much travel (metres plus radians "
                                            "turned; at rest, 20 scans): one scan may "
                                            "fit a look-alike place")
    relocalize_every_s: float = param(2.0, lo=0.0, hi=3600.0, open_lo=True,
                                      doc="... at most once in this long (a search of a "
                                          "whole building takes a fraction of a second)")
    scan_matcher: ScanMatcherParams = param(default_factory=ScanMatcherParams)


X, Y, PSI, V, W, B, GX, GY = range(8)
N = 8
#: a fix this much older than the filter is applied now (typical receiver latency)
GPS_MAX_LATENCY_S = 0.5
#: a scan direction carrying less than this share of the prediction's information is not
#: fused (see ``without_prior``)
SCAN_INFORMATION_SHARE = 0.01
#: heading doubt added when the gate gives way (see ``gate_reset_count``)
RESET_PSI_SIGMA_RAD = 0.5
#: prediction steps never longer than this (gaps are crossed in several steps)
MAX_PREDICT_STEP_S = 0.05
#: wheel travel over an odometry gap faster than this times the wheel limit is not believed
#: (a counter reset or wrap), and the gap is crossed by the constant-velocity model
GAP_SPEED_FACTOR = 1.5
#: a relocalization a robot at rest confirms with this many scans fitting in a row (one
#: that moves confirms it along relocalize_confirm_m): a stopped robot is not left lost
RELOCALIZE_CONFIRM_SCANS = 20
#: wheels slower than this (m/s) are at rest: the robot is not turning
REST_SPEED_MPS = 1e-3
#: ... and their yaw rate (zero) is this sure (rad/s): where the gyro's bias is learned
REST_SPIN_SIGMA_RADPS = 1e-3
#: how far back the filter's poses are kept, for a scan that arrives after newer odometry
POSE_HISTORY_S = 1.0


def without_prior(pose: tuple[float, float, float], predicted: tuple[float, float, float],
                  information: np.ndarray, prior_covariance: np.ndarray
                  ) -> tuple[tuple[float, float, float], np.ndarray]:
    """What a scan alone says of the pose, and its information, from a match refined with
    the filter's prediction (``predicted``, ``prior_covariance``) as its prior: the match's
    ``pose`` is the posterior (Λp + Λs)⁻¹ (Λp μp + Λs μs), so μs = pose + Λs⁻¹ Λp (pose −
    μp) in the directions the scan observes (``information``: Λs). Fused as it is, the
    posterior would count the prediction twice and lag the scans, and the odometry's drift
    would leak into the estimate (and, through it, into the map it is matched against).
    A direction where the scan knows less than ``SCAN_INFORMATION_SHARE`` of what the
    prediction does is left out: the match kept the prediction there, and undoing that
    would only amplify noise."""
    values, vectors = np.linalg.eigh(0.5 * (information + information.T))
    prior_information = np.linalg.inv(prior_covariance)
    along = np.einsum("ij,ik,kj->j", vectors, prior_information, vectors)
    keep = values > SCAN_INFORMATION_SHARE * along
    basis = vectors[:, keep]
    delta = np.array([pose[0] - predicted[0], pose[1] - predicted[1],
                      math.remainder(pose[2] - predicted[2], 2 * math.pi)])
    step = basis @ ((basis.T @ prior_information @ delta) / values[keep])
    kept = (basis * values[keep]) @ basis.T
    return (pose[0] + float(step[0]), pose[1] + float(step[1]),
            math.remainder(pose[2] + float(step[2]), 2 * math.pi)), kept


class PoseEKF:
    """The filter without the bus; times are seconds on any one clock."""

    def __init__(self, params: PoseEstimatorParams, robot: RobotProfile,
                 start: tuple[float, float, float] | None = None):
        self.params = params
        self.track_m = robot.track_width_m
        self.gps_lever = (robot.gps_mount.x, robot.gps_mount.y)
        self.t: float | None = None
        p = params
        x0, y0, psi0 = p.initial_x_m, p.initial_y_m, p.initial_psi_rad
        if start is not None and (x0, y0, psi0) == (0, 0, 0):  # no initial pose configured
            x0, y0, psi0 = start
        self.x = np.array([x0, y0, psi0, 0.0, 0.0, 0.0, 0.0, 0.0])
        self.P = np.diag([p.initial_position_sigma_m ** 2, p.initial_position_sigma_m ** 2,
                          p.initial_psi_sigma_rad ** 2, 0.1 ** 2, 0.1 ** 2, 0.01 ** 2,
                          p.gps_bias_sigma_m ** 2, p.gps_bias_sigma_m ** 2])
        self.accepted = 0
        self.pose_updates = 0
        self.gated = 0
        self.resets = 0
        self._gated_in_row = 0
        self.rejected: dict[str, int] = {}
        self.last_innovation = (math.nan, math.nan)
        self.last_mahalanobis2 = math.nan

    def reject(self, reason: str) -> str:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    # -- process ----------------------------------------------------------------------------
    @staticmethod
    def _propagate(x: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray):
        psi, v, w = x[PSI], x[V], x[W]
        mid = psi + 0.5 * w * dt
        c, s = math.cos(mid), math.sin(mid)
        x = x.copy()
        x[X] += v * c * dt
        x[Y] += v * s * dt
        x[PSI] = math.remainder(psi + w * dt, 2 * math.pi)
        F = np.eye(N)
        F[X, PSI] = -v * s * dt
        F[X, V] = c * dt
        F[X, W] = -0.5 * v * s * dt * dt
        F[Y, PSI] = v * c * dt
        F[Y, V] = s * dt
        F[Y, W] = 0.5 * v * c * dt * dt
        F[PSI, W] = dt
        P = F @ P @ F.T
        P[V, V] += q[0] * dt
        P[W, W] += q[1] * dt
        P[B, B] += q[2] * dt
        return x, P

    def _q(self) -> np.ndarray:
        p = self.params
        return np.array([p.accel_sigma_mps2 ** 2, p.spin_accel_sigma_radps3 ** 2,
                         p.gyro_bias_walk_radps ** 2])

    def predict(self, t: float) -> bool:
        """Advance the state to ``t``; False (and nothing done) if ``t`` is in the past."""
        if self.t is None:
            self.t = t
            return True
        if not t >= self.t:
            return False
        q = self._q()
        while t - self.t > 1e-12:
            dt = min(MAX_PREDICT_STEP_S, t - self.t)
            self.x, self.P = self._propagate(self.x, self.P, dt, q)
            self._age_gps_bias(dt)
            self.t += dt
        self.t = t
        return True

    def _age_gps_bias(self, dt: float) -> None:
        """The GPS error is first-order Gauss-Markov: it decays toward zero with
        ``gps_bias_time_constant_s`` while new error of the same size comes in."""
        p = self.params
        decay = math.exp(-dt / p.gps_bias_time_constant_s)
        self.x[GX:] *= decay
        self.P[GX:, :] *= decay
        self.P[:, GX:] *= decay
        added = p.gps_bias_sigma_m ** 2 * (1.0 - decay * decay)
        self.P[GX, GX] += added
        self.P[GY, GY] += added

    def bridge(self, t: float, distance_m: float, turn_rad: float) -> bool:
        """Cross an odometry gap to ``t`` by the wheels' travel over it (an arc of
        ``distance_m`` turning ``turn_rad``), not by the constant-velocity model: a robot
        that braked or stopped turning while its odometry was silent is where its wheels
        took it. False (nothing done) if ``t`` is not ahead of the filter."""
        if self.t is None or not t > self.t:
            return False
        dt = t - self.t
        psi = self.x[PSI]
        half = 0.5 * turn_rad
        chord = distance_m * (math.sin(half) / half if abs(half) > 1e-9 else 1.0)
        c, s = math.cos(psi + half), math.sin(psi + half)
        self.x[X] += chord * c
        self.x[Y] += chord * s
        self.x[PSI] = math.remainder(psi + turn_rad, 2 * math.pi)
        F = np.eye(N)
        F[X, PSI] = -chord * s
        F[Y, PSI] = chord * c
        # the travel is as good as the wheel speeds integrated over the gap
        p = self.params
        G = np.zeros((N, 2))
        G[X, 0], G[Y, 0] = c, s
        G[X, 1], G[Y, 1], G[PSI, 1] = -0.5 * chord * s, 0.5 * chord * c, 1.0
        Q = np.diag([(p.wheel_speed_sigma_mps * dt) ** 2, (p.wheel_spin_sigma_radps * dt) ** 2])
        self.P = F @ self.P @ F.T + G @ Q @ G.T
        q = self._q()
        self.P[V, V] += q[0] * dt
        self.P[W, W] += q[1] * dt
        self.P[B, B] += q[2] * dt
        self._age_gps_bias(dt)
        self.t = t
        return True

    def _update(self, z: np.ndarray, h: np.ndarray, H: np.ndarray,
                R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Innovation and its covariance."""
        return z - h, H @ self.P @ H.T + R

    def _apply(self, nu: np.ndarray, S: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ nu
        self.x[PSI] = math.remainder(self.x[PSI], 2 * math.pi)
        IKH = np.eye(N) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric PSD
        self.P = 0.5 * (self.P + self.P.T)

    # -- measurements -----------------------------------------------------------------------
    def update_odometry(self, t: float, speed: float, wheel_spin: float,
                        gyro_z: float | None = None) -> str | None:
        """Wheel speed (m/s), yaw rate from the wheels and, if any, the gyro (rad/s), each
        the mean over the interval from the filter's time to ``t`` (as cumulative travel
        gives them). They are fused first and then carry the filter across the interval:
        predicting first would turn it at the last interval's rate, a heading that lags the
        truth by the interval times the spin (0.01 rad at 1 rad/s and 100 Hz, enough to
        rotate what a scan matcher maps)."""
        values = [t, speed, wheel_spin] + ([] if gyro_z is None else [gyro_z])
        if not all(math.isfinite(v) for v in values):
            return self.reject("bad_odometry")
        if self.t is not None and not t >= self.t:
            return self.reject("odom_time_backwards")
        if self.t is None:
            self.t = t
        p = self.params
        rows = [V, W]
        z = [speed, wheel_spin]
        # the wheels' yaw rate is off by a share of itself where they slip or scrub
        r = [p.wheel_speed_sigma_mps ** 2 / 2,
             p.wheel_spin_sigma_radps ** 2 + (p.wheel_spin_slip_fraction * wheel_spin) ** 2]
        if max(abs(speed), abs(wheel_spin) * self.track_m) <= REST_SPEED_MPS:
            r[1] = REST_SPIN_SIGMA_RADPS ** 2  # wheels at rest: not turning, to the gyro too
        elif gyro_z is not None:
            # driving, the gyro alone decides the heading: the wheels' yaw rate is off by
            # slip and, on unequal wheels, by the same share all along, and fused beside
            # the gyro it would teach the bias that error (the heading then drifts as the
            # wheels do: 0.21 rad in a minute at 0.5 m/s on wheels 0.4 % apart, against
            # 0.001 so); at rest the wheels are exact and teach it the truth
            rows, z, r = rows[:1], z[:1], r[:1]
        if gyro_z is not None:
            rows.append(-1)
            z.append(gyro_z)
            r.append(p.gyro_sigma_radps ** 2)
        H = np.zeros((len(rows), N))
        for i, row in enumerate(rows):
            if row == -1:
                H[i, W] = 1.0
                H[i, B] = 1.0
            else:
                H[i, row] = 1.0
        R = np.diag(r)
        nu, S = self._update(np.array(z), H @ self.x, H, R)
        self._apply(nu, S, H, R)
        self.predict(t)
        return None

    def update_position(self, t: float, east: float, north: float,
                        variance_m2: float | None = None) -> str | None:
        """A GPS position in the map frame; returns "gated" when the gate rejected it."""
        if not all(math.isfinite(v) for v in (t, east, north)):
            return self.reject("bad_fix")
        if self.t is not None and t < self.t:
            if t < self.t - GPS_MAX_LATENCY_S:
                return self.reject("stale_fix")
            t = self.t
        self.predict(t)
        p = self.params
        var = max(p.gps_sigma_m ** 2, variance_m2 or 0.0)
        gx, gy = self.gps_lever
        c, s = math.cos(self.x[PSI]), math.sin(self.x[PSI])
        h = np.array([self.x[X] + c * gx - s * gy + self.x[GX],
                      self.x[Y] + s * gx + c * gy + self.x[GY]])
        H = np.zeros((2, N))
        H[0, X] = H[1, Y] = 1.0
        H[0, GX] = H[1, GY] = 1.0  # the receiver's slowly varying error, a state of its own
        H[0, PSI] = -s * gx - c * gy
        H[1, PSI] = c * gx - s * gy
        R = np.eye(2) * var
        nu, S = self._update(np.array([east, north]), h, H, R)
        d2 = float(nu @ np.linalg.solve(S, nu))
        self.last_innovation = (float(nu[0]), float(nu[1]))
        self.last_mahalanobis2 = d2
        if d2 > p.gps_gate_chi2:
            self._gated_in_row += 1
            if self._gated_in_row < p.gate_reset_count:
                self.gated += 1
                return "gated"
            # dead reckoning drifted (or a long jump is the new truth): re-anchor on GPS,
            # doubting the heading too, the usual reason dead reckoning runs away
            self.resets += 1
            self.P[:2, :2] += np.outer(nu, nu) + R
            self.P[PSI, PSI] += RESET_PSI_SIGMA_RAD ** 2
            # and the receiver's error is learned afresh from here on
            h = h - self.x[GX:]
            self.x[GX:] = 0.0
            self.P[GX:, :] = self.P[:, GX:] = 0.0
            self.P[GX, GX] = self.P[GY, GY] = p.gps_bias_sigma_m ** 2
            nu, S = self._update(np.array([east, north]), h, H, R)
        self._gated_in_row = 0
        self._apply(nu, S, H, R)
        self.accepted += 1
        return None

    def update_pose(self, pose: tuple[float, float, float], information: np.ndarray,
                    floor_covariance: np.ndarray) -> str | None:
        """A pose measurement (x, y, psi) at the filter's time, its information matrix 3x3
        (zero along what it does not observe: only the observed directions are fused),
        each direction's variance raised by ``floor_covariance``'s."""
        if not (all(math.isfinite(v) for v in pose) and np.all(np.isfinite(information))):
            return self.reject("bad_pose_measurement")
        values, vectors = np.linalg.eigh(0.5 * (information + information.T))
        keep = values > 1e-9 * max(float(values.max()), 1e-300)
        if not keep.any():
            return self.reject("pose_unobserved")
        basis = vectors[:, keep]
        nu = basis.T @ np.array([pose[0] - self.x[X], pose[1] - self.x[Y],
                                 math.remainder(pose[2] - self.x[PSI], 2 * math.pi)])
        H = np.zeros((basis.shape[1], N))
        H[:, :3] = basis.T
        R = np.diag(1.0 / values[keep]) + basis.T @ floor_covariance @ basis
        self._apply(nu, H @ self.P @ H.T + R, H, R)
        self.pose_updates += 1
        return None

    def reset_pose(self, pose: tuple[float, float, float], covariance: np.ndarray) -> None:
        """Start the pose again at ``pose`` with ``covariance`` (3x3), uncorrelated with
        the rest of the state (a relocalization: what the filter believed is discarded)."""
        self.x[:3] = pose
        self.P[:3, :] = 0.0
        self.P[:, :3] = 0.0
        self.P[:3, :3] = 0.5 * (covariance + covariance.T)

    def add_odometry_drift(self, distance_m: float) -> None:
        """The systematic odometry error over ``distance_m`` travelled since the last
        absolute measurement (``odom_scale_sigma`` along the heading, and
        ``odom_heading_sigma_rad_per_m``), as a pose graph's odometry edge carries it."""
        p = self.params
        along = np.array([math.cos(self.x[PSI]), math.sin(self.x[PSI])])
        self.P[:2, :2] += (p.odom_scale_sigma * distance_m) ** 2 * np.outer(along, along)
        self.P[PSI, PSI] += (p.odom_heading_sigma_rad_per_m * distance_m) ** 2

    def pose(self, t: float | None = None) -> PoseEstimate:
        """The estimate, predicted to ``t`` without changing the filter."""
        x, P = self.x, self.P
        if t is not None and self.t is not None and t > self.t:
            q = self._q()
            now = self.t
            while t - now > 1e-12:
                dt = min(MAX_PREDICT_STEP_S, t - now)
                x, P = self._propagate(x, P, dt, q)
                now += dt
        stamp = t if t is not None else (self.t or 0.0)
        return PoseEstimate(stamp, float(x[X]), float(x[Y]), float(x[PSI]), float(x[V]),
                            float(x[W]), P[:5, :5])

    @property
    def gyro_bias(self) -> float:
        return float(self.x[B])


class PoseEstimatorNode(Node):
    """Seed node "PSO": fuses the cRIO's wheel odometry and gyro with GPS fixes and, with a
    ``localizer``, the poses of LIDAR scans matched against its map (``scan``)."""

    def __init__(self, params: PoseEstimatorParams, robot: RobotProfile, *,
                 datum: tuple[float, float] | None = None,
                 start: tuple[float, float, float] | None = None,
                 localizer: ScanLocalizer | None = None,
                 odom_topic: str = "odom_raw", gps_topic: str = "gps/fix",
                 scan_topic: str = "scan", pose_topic: str = "pose_actual",
                 status_topic: str = "pose_estimator/status", name: str = "pose_estimator"):
        """``datum``: the map frame's (latitude, longitude), None: the first fix; ``start``:
        the pose the robot is known to start at, used unless ``params`` give one;
        ``localizer``: scan matching against its map (None: no scan matching)."""
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.ekf = PoseEKF(params, robot, start)
        self.wheel_limit_mps = robot.max_wheel_speed_mps
        self.odom_in = self.subscribe(odom_topic, RawOdometry, depth=200)
        self.gps_in = self.subscribe(gps_topic, GpsFix, depth=20)
        self.localizer = localizer
        self.scan_in = self.subscribe(scan_topic, LaserScan, depth=20) if localizer else None
        self.scan_floor = np.diag([params.scan_sigma_m ** 2, params.scan_sigma_m ** 2,
                                   params.scan_sigma_rad ** 2])
        self._last_tried_s = -math.inf  # the last scan matched, accepted or not
        self._travel_since_match_m = 0.0
        self._matched_s: float | None = None  # the last accepted match (first: first scan)
        self._relocalize_tried_s = -math.inf
        self._relocalized_s: float | None = None  # the scan a relocalization restarted at
        self._mapped_at: tuple[float, float, float] | None = None  # the map's last scan's pose
        #: the scan's pose the last relocalization found (None: none yet)
        self.relocalized: tuple[float, float, float] | None = None
        self.relocalizations = self.relocalizations_refused = 0
        #: a relocalization being confirmed: (its pose, the filter's pose then, motion since,
        #: scans fitted since)
        self._hypothesis: tuple | None = None
        self._localization = ""
        self.status_out = self.advertise(status_topic, Status, latched=True) if localizer \
            else None
        #: (time, x, y, psi) of the filter after each odometry update, POSE_HISTORY_S back
        self._history: deque[tuple[float, float, float, float]] = deque()
        self.pose_out = self.advertise(pose_topic, PoseEstimate)
        self.datum: tuple[float, float] | None = None if datum is None else tuple(datum)
        self._last_odom: RawOdometry | None = None

    @property
    def rejected(self) -> dict[str, int]:
        return self.ekf.rejected

    def step(self, now: float) -> None:
        # watchdog: with odometry silent the estimate is a guess; publish nothing, so the
        # consumers see the pose go stale and stop (they resume when odometry is back), and
        # fuse no fix meanwhile (it would be fused against a constant-velocity guess; the
        # wheels' cumulative travel bridges the gap when odometry returns)
        heard = self.odom_in.last_time  # arrival on the executor clock (None: no clock)
        odom_fresh = heard is None or now - heard <= self.params.odom_timeout_s
        events = [(m.stamp, 0, m) for m in self.odom_in.take()]
        fixes = self.gps_in.take()
        if not odom_fresh:
            for _ in fixes:
                self.ekf.reject("fix_without_odometry")
            fixes = []
        events += [(m.stamp, 1, m) for m in fixes]
        if self.scan_in is not None:
            events += [(m.stamp, 2, m) for m in self.scan_in.take() if odom_fresh]
        events.sort(key=lambda e: (e[0] if math.isfinite(e[0]) else -math.inf, e[1]))
        for _, kind, message in events:
            if kind == 0:
                self.on_odometry(message)
            elif kind == 1:
                self.on_fix(message)
            else:
                self.on_scan(message)
        if self.ekf.t is not None and odom_fresh:
            self.pose_out.publish(self.ekf.pose(max(now, self.ekf.t)))
        if self.status_out is not None and self._matched_s is not None:
            self._report_localization(now)

    def _report_localization(self, now: float) -> None:
        """``matching``, or ``lost`` once no scan has matched for ``scan_lost_after_s``;
        published when it changes."""
        unmatched_s = self.ekf.t - self._matched_s
        state = "lost" if unmatched_s > self.params.scan_lost_after_s else "matching"
        if state == self._localization:
            return
        self._localization = state
        figures = self.localizer.figures()
        rejected = figures["matches_rejected_by_reason"]
        detail = "" if state == "matching" else (
            f"no scan matched for {unmatched_s:.1f} s ("
            + ", ".join(f"{k} {v}" for k, v in rejected.items())
            + "): the estimate is the odometry's"
            + (" and GPS's" if self.gps_in.received else ""))
        if state == "matching" and self._matched_s == self._relocalized_s:
            x, y, psi = self.relocalized
            detail = (f"relocalized: the whole map searched, the scans fit at ({x:.2f}, "
                      f"{y:.2f}, {psi:.2f})")
        self.status_out.publish(Status(now, self.name, state, detail, (
            ("matches", figures["matches"]), ("matches_rejected", figures["matches_rejected"]),
            ("pose_updates", self.ekf.pose_updates),
            ("relocalizations", self.relocalizations),
            ("relocalizations_refused", self.relocalizations_refused))))

    def on_odometry(self, m: RawOdometry) -> None:
        prev = self._last_odom
        values = (m.stamp, m.left_distance_m, m.right_distance_m, m.left_speed_mps,
                  m.right_speed_mps)
        if not all(math.isfinite(v) for v in values):
            self.ekf.reject("bad_odometry")
            return
        if prev is not None and m.stamp <= prev.stamp:
            self.ekf.reject("odom_time_backwards")
            return
        dt = None if prev is None else m.stamp - prev.stamp
        left, right = m.left_speed_mps, m.right_speed_mps
        if dt is not None and dt <= self.params.max_odom_gap_s:
            d_left = m.left_distance_m - prev.left_distance_m
            d_right = m.right_distance_m - prev.right_distance_m
            if dt <= self.params.odom_timeout_s:
                # mean speeds over the interval from cumulative travel: robust to drops
                left, right = d_left / dt, d_right / dt
            elif (self.ekf.t == prev.stamp and max(abs(d_left), abs(d_right))
                  <= GAP_SPEED_FACTOR * self.wheel_limit_mps * dt):
                # a gap: the filter follows the wheels across it, then takes the speeds now
                self.ekf.bridge(m.stamp, 0.5 * (d_left + d_right),
                                (d_right - d_left) / self.ekf.track_m)
            elif self.ekf.t == prev.stamp:
                self.ekf.reject("odom_travel_implausible")
        self._last_odom = m
        gyro = m.gyro_z if math.isfinite(m.gyro_z) else None
        if (gyro is not None and dt is not None and dt <= self.params.odom_timeout_s
                and math.isfinite(prev.gyro_z)):
            # a gyro reads the rate at its stamp: the interval's mean is the trapezoid's
            # (the end's rate alone puts a heading error of half the change in spin times
            # the interval into each start and stop of a turn: 0.012 rad per 1.2 rad/s at
            # 50 Hz, which the map then keeps)
            gyro = 0.5 * (gyro + prev.gyro_z)
        self.ekf.update_odometry(m.stamp, 0.5 * (left + right), (right - left) / self.ekf.track_m,
                                 gyro)
        if self.localizer is not None and self.ekf.t is not None:
            if dt is not None:
                self._travel_since_match_m += abs(0.5 * (left + right)) * dt
            self._history.append((self.ekf.t, *map(float, self.ekf.x[:3])))
            while self._history[0][0] < self.ekf.t - POSE_HISTORY_S:
                self._history.popleft()

    def _pose_at(self, t: float) -> tuple[float, float, float] | None:
        """The filter's pose at ``t`` (now, ahead: predicted; back: from the history)."""
        if t >= self.ekf.t:
            self.ekf.predict(t)
            return tuple(map(float, self.ekf.x[:3]))
        k = bisect.bisect_left(self._history, t, key=lambda h: h[0])
        if k == 0 or k == len(self._history):
            return None
        (t0, *a), (t1, *b) = self._history[k - 1], self._history[k]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]),
                a[2] + f * math.remainder(b[2] - a[2], 2 * math.pi))

    def on_scan(self, scan: LaserScan) -> None:
        """Match every scan ``1 / scan_match_rate_hz`` apart against the localizer's map,
        fuse the pose, and integrate the scan at the pose the filter then has. A scan older
        than the filter (it came after newer odometry) moves the filter by its correction
        of the pose back then."""
        if not math.isfinite(scan.stamp):
            self.ekf.reject("bad_scan")
            return
        if self.ekf.t is None or scan.stamp - self._last_tried_s < \
                1.0 / self.params.scan_match_rate_hz - 1e-9:
            return
        then = self._pose_at(scan.stamp)
        if then is None:
            self.ekf.reject("stale_scan")
            return
        self._last_tried_s = scan.stamp
        self.ekf.add_odometry_drift(self._travel_since_match_m)
        self._travel_since_match_m = 0.0
        now = tuple(map(float, self.ekf.x[:3]))
        prior = self.ekf.P[:3, :3].copy()
        result = self.localizer.match(scan, then, prior)
        if result.accepted or self._matched_s is None:
            self._matched_s = scan.stamp
        if result.accepted:
            scan_pose, information = without_prior(result.pose, then, result.information,
                                                   prior)
            self.ekf.update_pose(compose_poses(now, relative_pose(then, scan_pose)),
                                 information, self.scan_floor)
        elif self._hypothesis is not None:
            self._confirm(scan, then, now)
        elif self._should_relocalize(scan.stamp):
            self._relocalize_tried_s = scan.stamp
            found = self.localizer.relocalize(scan)
            if found is not None:  # tracked until confirmed: one scan may fit elsewhere too
                self._hypothesis = (found.pose, then, 0.0, 0)
        # where the scan was taken, as the filter now sees it
        after = compose_poses(tuple(map(float, self.ekf.x[:3])), relative_pose(now, then))
        if self._map_update_due(after):
            self._mapped_at = after
            self.localizer.integrate(scan, after)

    def _map_update_due(self, pose: tuple[float, float, float]) -> bool:
        last = self._mapped_at
        p = self.params
        return (last is None or math.hypot(pose[0] - last[0], pose[1] - last[1])
                >= p.map_update_m
                or abs(math.remainder(pose[2] - last[2], 2 * math.pi)) >= p.map_update_rad)

    def _confirm(self, scan: LaserScan, then, now) -> None:
        """Track the relocalization's pose with the wheels (the filter's motion since it)
        and match each scan there; one that fails drops it, and once the scans have fit
        along ``relocalize_confirm_m`` of travel (or as many radians of turn), or a robot
        at rest has fitted ``RELOCALIZE_CONFIRM_SCANS``, the filter restarts there."""
        pose, filter_pose, moved, fitted = self._hypothesis
        step = relative_pose(filter_pose, then)
        predicted = compose_poses(pose, step)
        result = self.localizer.match(scan, predicted,
                                      self.localizer.matcher.prior_covariance(step))
        if not result.accepted:
            self._hypothesis = None
            self.relocalizations_refused += 1
            return
        moved += math.hypot(step[0], step[1]) + abs(step[2])
        fitted += 1
        if moved < self.params.relocalize_confirm_m and fitted < RELOCALIZE_CONFIRM_SCANS:
            self._hypothesis = (result.pose, then, moved, fitted)
            return
        self._hypothesis = None
        self.ekf.reset_pose(compose_poses(now, relative_pose(then, result.pose)),
                            result.covariance)
        self._matched_s = self._relocalized_s = scan.stamp
        self.relocalized = result.pose
        self.relocalizations += 1

    def _should_relocalize(self, stamp: float) -> bool:
        """Lost in a prior map, and not searched it for ``relocalize_every_s``."""
        p = self.params
        return (p.relocalize and self.localizer.prior
                and stamp - self._matched_s > p.scan_lost_after_s
                and stamp - self._relocalize_tried_s >= p.relocalize_every_s)

    def on_fix(self, fix: GpsFix) -> None:
        if fix.status == FixStatus.NO_FIX:
            self.ekf.reject("no_fix")
            return
        if not (math.isfinite(fix.latitude_deg) and math.isfinite(fix.longitude_deg)
                and abs(fix.latitude_deg) <= 90 and abs(fix.longitude_deg) <= 180):
            self.ekf.reject("bad_fix")
            return
        if self.datum is None:
            self.datum = (fix.latitude_deg, fix.longitude_deg)
        east, north, _ = geodetic_to_enu(fix.latitude_deg, fix.longitude_deg, *self.datum)
        self.ekf.update_position(fix.stamp, float(east), float(north),
                                 fix.position_variance_m2)
