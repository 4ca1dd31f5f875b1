"""WGS-84 latitude/longitude <-> a local east-north-up tangent plane, both directions.

The ``map`` frame is ENU about a datum (x east, y north, REP-103/105), so the simulated GPS
converts its true position to latitude/longitude with :func:`enu_to_geodetic` and the pose
estimator turns fixes back into map metres with :func:`geodetic_to_enu`. The conversion goes
through Earth-centred coordinates (exact, not a flat-earth approximation), vectorised over
numpy arrays; a round trip is exact to well below a millimetre. The datum is one config
section (:class:`Datum`) that the estimator, the goal publisher and the simulated GPS read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from optctl.core.config import param

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


@dataclass(frozen=True)
class Datum:
    """The ``map`` frame's origin on the earth (config section ``datum``): the pose
    estimator's ENU frame, GPS goals and the simulated GPS's fixes all refer to it.

    Not given (null): a real robot takes its first GPS fix; a simulated world is placed at
    the simulator's own site (``robot_io.sim.params.SIM_DATUM``), which the run then uses.
    """

    latitude_deg: float | None = param(None, lo=-90.0, hi=90.0,
                                       doc="map-frame origin; null: the first GPS fix (a "
                                           "simulated world: the simulator's site)")
    longitude_deg: float | None = param(None, lo=-180.0, hi=180.0)

    def __post_init__(self):
        if (self.latitude_deg is None) != (self.longitude_deg is None):
            raise ValueError("datum: give both latitude_deg and longitude_deg, or neither "
                             "(the first fix)")

    @property
    def point(self) -> tuple[float, float] | None:
        """(latitude_deg, longitude_deg), or None when not given."""
        if self.latitude_deg is None or self.longitude_deg is None:
            return None
        return self.latitude_deg, self.longitude_deg


def geodetic_to_ecef(lat_deg, lon_deg, alt_m=0.0):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sin_lat = np.sin(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    return ((n + alt_m) * np.cos(lat) * np.cos(lon), (n + alt_m) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - WGS84_E2) + alt_m) * sin_lat)


def ecef_to_geodetic(x, y, z):
    """(lat_deg, lon_deg, alt_m); Bowring's iteration, converged to ~1e-12 rad."""
    x, y, z = np.asarray(x, float), np.asarray(y, float), np.asarray(z, float)
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(6):
        sin_lat = np.sin(lat)
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
        alt = p * np.cos(lat) + z * sin_lat - WGS84_A * np.sqrt(1.0 - WGS84_E2 * sin_lat ** 2)
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    sin_lat = np.sin(lat)
    alt = p * np.cos(lat) + z * sin_lat - WGS84_A * np.sqrt(1.0 - WGS84_E2 * sin_lat ** 2)
    return np.degrees(lat), np.degrees(lon), alt


def _rotation(lat0_deg, lon0_deg) -> np.ndarray:
    """Rows: the east, north and up unit vectors at the datum, in ECEF."""
    lat, lon = np.radians(lat0_deg), np.radians(lon0_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def geodetic_to_enu(lat_deg, lon_deg, lat0_deg: float, lon0_deg: float, alt_m=0.0,
                    alt0_m: float = 0.0):
    """(east_m, north_m, up_m) of WGS-84 points in the tangent plane at the datum."""
    x, y, z = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
    x0, y0, z0 = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    d = np.stack(np.broadcast_arrays(x - x0, y - y0, z - z0))
    e, n, u = np.tensordot(_rotation(lat0_deg, lon0_deg), d, axes=1)
    return e, n, u


def enu_to_geodetic(east_m, north_m, lat0_deg: float, lon0_deg: float, up_m=0.0,
                    alt0_m: float = 0.0):
    """(lat_deg, lon_deg, alt_m) of points given in the tangent plane at the datum."""
    d = np.stack(np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float),
                                     np.asarray(up_m, float)))
    dx, dy, dz = np.tensordot(_rotation(lat0_deg, lon0_deg).T, d, axes=1)
    x0, y0, z0 = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    return ecef_to_geodetic(x0 + dx, y0 + dy, z0 + dz)
