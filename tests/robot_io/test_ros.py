"""ROS 2 conversion at the edge: every topic's message survives CDR unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from optctl.core import messages as m
from optctl.core.errors import FormatError
from robot_io.ros import CONVERSIONS, deserialize, kind_for, serialize, typestore

SAMPLES = [
    m.LaserScan(1.5, -1.5707, 0.0174533, np.linspace(0.1, 30, 181), 0.05, 80.0),
    m.CSpaceGrid(2.0, 0.05, -10.0, -5.0, np.arange(-1, 11).reshape(3, 4)),
    m.CSpaceTile(2.0, 3, 4, np.full((2, 3), 100)),
    m.PoseEstimate(3.0, 1.0, 2.0, 0.5, 0.3, 0.1, np.diag([1.0, 2.0, 3.0, 4.0, 5.0])),
    m.GroundTruth(3.0, 1.0, 2.0, -2.5, 0.3, 0.1, True),
    m.VelocityCommand(4.0, 0.5, -0.2),
    m.Image(6.0, np.arange(4 * 5 * 3).reshape(4, 5, 3)),
    m.PathList(7.0, 3, (m.PathSegment(m.SegType.ARC, 1, 2, 0.3, 1.5, 0.5, 1, 1, 0.5, 0.5),
                        m.PathSegment(m.SegType.SPIN_IN_PLACE, 1, 2, 0.3, 1.5, -1, 1, 1, 1,
                                      1)), 2),
    m.CrawlerState(8.0, 3, 1, 0.1, 1.0, 2.0, 0.3, 0.0, m.SegType.LINE, 0.5, False, 3.0),
    m.SpeedNominal(9.0, 3, 0.5, 0.1, "obstacle"),
    m.SpeedNominal(9.0, 3, 0.5, 0.1, "", 0.05, (0.5, 0.505, 0.51)),
    m.GridTiles(9.5, 0.05, -1.0, 2.0, 4, 3, False, (m.CSpaceTile(9.5, 1, 2, np.ones((2, 2))),)),
    m.PoseGoal(10.0, 1, (m.Goal(1, 2, None, 0.3), m.Goal(3, 4, 1.0, 0.2)), 1, 3),
    m.RawOdometry(11.0, 1.0, 2.0, 0.1, 0.2, 0.01),
    m.SonarPings(12.0, np.arange(8) * 0.5, 0.1, 5.0),
    m.Status(13.0, "planner", "partial", "no path", (("plans", 3), ("replans", 2))),
]


def _equal(a, b) -> bool:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, tuple) and x and hasattr(x[0], "__dataclass_fields__"):
            if len(x) != len(y) or not all(_equal(p, q) for p, q in zip(x, y, strict=True)):
                return False
        elif isinstance(x, np.ndarray):
            if not np.allclose(x, y, atol=1e-6):
                return False
        elif isinstance(x, float):
            if abs(x - y) > 1e-6:
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("message", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip(message):
    ros_type, data = serialize(message)
    assert ros_type == CONVERSIONS[type(message)].ros_type
    back = deserialize(data, ros_type, type(message), stamp=message.stamp)
    assert _equal(message, back)


def test_gps_fix_keeps_position_and_status():
    fix = m.GpsFix(5.0, 41.5, -81.6, 200.0, m.FixStatus.SBAS_FIX, 1.0, 8, 2.0)
    back = deserialize(serialize(fix)[1], "sensor_msgs/msg/NavSatFix", m.GpsFix)
    assert (back.latitude_deg, back.longitude_deg, back.altitude_m) == (41.5, -81.6, 200.0)
    assert back.status == m.FixStatus.SBAS_FIX and back.position_variance_m2 == 2.0


def test_standard_types_are_used_where_they_exist():
    names = {kind.__name__: c.ros_type for kind, c in CONVERSIONS.items()}
    assert names["LaserScan"] == "sensor_msgs/msg/LaserScan"
    assert names["CSpaceGrid"] == "nav_msgs/msg/OccupancyGrid"
    assert names["PoseEstimate"] == "nav_msgs/msg/Odometry"
    assert names["VelocityCommand"] == "geometry_msgs/msg/Twist"
    assert names["PathList"] == "optctl_msgs/msg/PathList"
    assert kind_for("/sim/ground_truth", "nav_msgs/msg/Odometry") is m.GroundTruth
    assert kind_for("/pose_actual", "nav_msgs/msg/Odometry") is m.PoseEstimate


def test_occupancy_grid_layout_is_row_major_from_origin():
    cells = np.arange(12).reshape(3, 4)
    ros = typestore().deserialize_cdr(serialize(m.CSpaceGrid(0.0, 0.1, 1.0, 2.0, cells))[1],
                                      "nav_msgs/msg/OccupancyGrid")
    assert (ros.info.width, ros.info.height) == (4, 3)
    assert list(ros.data[:5]) == [0, 1, 2, 3, 4]
    assert ros.info.origin.position.x == 1.0


@pytest.mark.parametrize("junk", [b"", b"\x00\x01\x00\x00", b"\xff" * 7, bytes(range(64))])
def test_malformed_cdr_raises_format_error(junk):
    with pytest.raises(FormatError):
        deserialize(junk, "optctl_msgs/msg/PathList", m.PathList)


def test_images_are_stored_compressed_and_read_back():
    from robot_io.ros import COMPRESSED_IMAGE, serialize_compressed

    rng = np.random.default_rng(0)
    mono = m.Image(1.0, rng.integers(0, 255, (48, 64)), "mono8", "cam")
    ros_type, data = serialize_compressed(mono)
    back = deserialize(data, ros_type, m.Image)
    assert ros_type == COMPRESSED_IMAGE.ros_type and back.encoding == "mono8"
    assert np.array_equal(back.data, mono.data)  # PNG: lossless
    smooth = np.zeros((48, 64, 3), np.uint8)
    smooth[:, :, 1] = np.linspace(0, 200, 64).astype(np.uint8)
    colour = m.Image(2.0, smooth)
    ros_type, data = serialize_compressed(colour)
    back = deserialize(data, ros_type, m.Image)
    assert back.data.shape == smooth.shape and back.stamp == 2.0
    assert np.abs(back.data.astype(int) - smooth).mean() < 2.0  # JPEG, quality 90
    assert len(data) < smooth.nbytes / 4
