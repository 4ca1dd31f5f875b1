"""The one place optctl messages become ROS 2 messages and back (STYLE.md: formats at the edge).

Standard ROS 2 types where they exist (sensor_msgs/LaserScan, nav_msgs/OccupancyGrid,
nav_msgs/Odometry, geometry_msgs/Twist, sensor_msgs/NavSatFix, sensor_msgs/Image,
map_msgs/OccupancyGridUpdate, diagnostic_msgs/DiagnosticStatus); our own ``optctl_msgs``
package (``robot_io/msg/*.msg``) for the path list, crawler state, speed nominal, goals, raw
odometry and sonar pings. CDR is what rosbag2 stores and what Zenoh carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from optctl.core import messages as m
from optctl.core.errors import FormatError

MSG_DIR = Path(__file__).with_name("msg")
PACKAGE = "optctl_msgs"

# map_msgs is standard ROS 2 but not in rosbags' bundled store; its definition, verbatim.
_MAP_MSGS_UPDATE = """std_msgs/Header header
int32 x
int32 y
uint32 width
uint32 height
int8[] data
"""


@cache
def typestore():
    """ROS 2 Humble types plus map_msgs and optctl_msgs, registered once."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(_MAP_MSGS_UPDATE, "map_msgs/msg/OccupancyGridUpdate"))
    types = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


def _t(name: str):
    return typestore().types[name]


def _stamp(seconds: float):
    ns = int(round(seconds * 1e9))
    return _t("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000,
                                              nanosec=ns % 1_000_000_000)


def _header(seconds: float, frame_id: str):
    return _t("std_msgs/msg/Header")(stamp=_stamp(seconds), frame_id=frame_id)


def _seconds(header) -> float:
    """Stamp in seconds, rounded as the simulated clock rounds its nanoseconds (ns / 1e9),
    so a replayed message carries the very float stamp it was published with."""
    return (header.stamp.sec * 1_000_000_000 + header.stamp.nanosec) / 1e9


def _quaternion(yaw: float):
    return _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2))


def _yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _pose(x: float, y: float, yaw: float):
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0),
        orientation=_quaternion(yaw))


def _vector(x=0.0, y=0.0, z=0.0):
    return _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _twist(speed: float, spin: float):
    return _t("geometry_msgs/msg/Twist")(linear=_vector(speed), angular=_vector(z=spin))


# (x, y, psi, speed, spin) covariance <-> ROS 6x6 pose (x y z roll pitch yaw) + twist
_POSE_INDEX = (0, 1, 5)


def _odometry(stamp, x, y, psi, speed, spin, covariance, child: str):
    pose_cov = np.zeros((6, 6))
    twist_cov = np.zeros((6, 6))
    pose_cov[np.ix_(_POSE_INDEX, _POSE_INDEX)] = covariance[:3, :3]
    twist_cov[0, 0], twist_cov[5, 5] = covariance[3, 3], covariance[4, 4]
    twist_cov[0, 5] = twist_cov[5, 0] = covariance[3, 4]
    return _t("nav_msgs/msg/Odometry")(
        header=_header(stamp, "map"), child_frame_id=child,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(x, y, psi),
                                                         covariance=pose_cov.ravel()),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(twist=_twist(speed, spin),
                                                           covariance=twist_cov.ravel()))


def _from_odometry(msg):
    pose_cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    twist_cov = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)
    cov = np.zeros((5, 5))
    cov[:3, :3] = pose_cov[np.ix_(_POSE_INDEX, _POSE_INDEX)]
    cov[3, 3], cov[4, 4] = twist_cov[0, 0], twist_cov[5, 5]
    cov[3, 4] = cov[4, 3] = twist_cov[0, 5]
    p = msg.pose.pose
    return (_seconds(msg.header), p.position.x, p.position.y, _yaw(p.orientation),
            msg.twist.twist.linear.x, msg.twist.twist.angular.z, cov)


# --------------------------------------------------------------------------- converters


def _scan_to(msg: m.LaserScan):
    return _t("sensor_msgs/msg/LaserScan")(
        header=_header(msg.stamp, msg.frame_id), angle_min=msg.angle_min,
        angle_max=msg.angle_max, angle_increment=msg.angle_increment, time_increment=0.0,
        scan_time=0.0, range_min=msg.range_min, range_max=msg.range_max,
        ranges=np.asarray(msg.ranges, dtype=np.float32), intensities=np.zeros(0, np.float32))


def _scan_from(msg) -> m.LaserScan:
    return m.LaserScan(_seconds(msg.header), float(msg.angle_min), float(msg.angle_increment),
                       np.asarray(msg.ranges), float(msg.range_min), float(msg.range_max),
                       msg.header.frame_id)


def _grid_to(msg: m.CSpaceGrid):
    info = _t("nav_msgs/msg/MapMetaData")(
        map_load_time=_stamp(msg.stamp), resolution=msg.resolution_m, width=msg.width,
        height=msg.height, origin=_pose(msg.origin_x, msg.origin_y, 0.0))
    return _t("nav_msgs/msg/OccupancyGrid")(header=_header(msg.stamp, "map"), info=info,
                                             data=np.asarray(msg.cells, np.int8).ravel())


def _grid_from(msg) -> m.CSpaceGrid:
    info = msg.info
    cells = np.asarray(msg.data, dtype=np.int8).reshape(info.height, info.width)
    return m.CSpaceGrid(_seconds(msg.header), float(info.resolution),
                        info.origin.position.x, info.origin.position.y, cells)


def _tile_to(msg: m.CSpaceTile):
    h, w = msg.cells.shape
    return _t("map_msgs/msg/OccupancyGridUpdate")(
        header=_header(msg.stamp, "map"), x=msg.col, y=msg.row, width=w, height=h,
        data=np.asarray(msg.cells, np.int8).ravel())


def _tile_from(msg) -> m.CSpaceTile:
    cells = np.asarray(msg.data, dtype=np.int8).reshape(msg.height, msg.width)
    return m.CSpaceTile(_seconds(msg.header), int(msg.x), int(msg.y), cells)


def _pose_to(msg: m.PoseEstimate):
    return _odometry(msg.stamp, msg.x, msg.y, msg.psi, msg.speed, msg.spin,
                     np.asarray(msg.covariance), "base_link")


def _pose_from(msg) -> m.PoseEstimate:
    stamp, x, y, psi, speed, spin, cov = _from_odometry(msg)
    return m.PoseEstimate(stamp, x, y, psi, speed, spin, cov)


def _truth_to(msg: m.GroundTruth):
    return _odometry(msg.stamp, msg.x, msg.y, msg.psi, msg.speed, msg.spin, np.zeros((5, 5)),
                     "base_link_truth" if not msg.collided else "base_link_truth_collided")


def _truth_from(msg) -> m.GroundTruth:
    stamp, x, y, psi, speed, spin, _ = _from_odometry(msg)
    return m.GroundTruth(stamp, x, y, psi, speed, spin, msg.child_frame_id.endswith("collided"))


def _cmd_to(msg: m.VelocityCommand):
    return _twist(msg.speed, msg.spin)


def _cmd_from(msg, stamp: float) -> m.VelocityCommand:
    return m.VelocityCommand(stamp, float(msg.linear.x), float(msg.angular.z))


def _fix_to(msg: m.GpsFix):
    status = _t("sensor_msgs/msg/NavSatStatus")(status=int(msg.status), service=1)
    cov = np.diag([msg.position_variance_m2, msg.position_variance_m2,
                   4 * msg.position_variance_m2]).ravel()
    return _t("sensor_msgs/msg/NavSatFix")(
        header=_header(msg.stamp, "gps"), status=status, latitude=msg.latitude_deg,
        longitude=msg.longitude_deg, altitude=msg.altitude_m, position_covariance=cov,
        position_covariance_type=2)


def _fix_from(msg) -> m.GpsFix:
    return m.GpsFix(_seconds(msg.header), msg.latitude, msg.longitude, msg.altitude,
                    m.FixStatus(int(msg.status.status)),
                    position_variance_m2=float(msg.position_covariance[0]))


def _image_to(msg: m.Image):
    data = np.asarray(msg.data, np.uint8)
    channels = 1 if data.ndim == 2 else data.shape[2]
    return _t("sensor_msgs/msg/Image")(
        header=_header(msg.stamp, msg.frame_id), height=msg.height, width=msg.width,
        encoding=msg.encoding, is_bigendian=0, step=msg.width * channels, data=data.ravel())


def _image_from(msg) -> m.Image:
    channels = msg.step // msg.width if msg.width else 1
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    return m.Image(_seconds(msg.header), np.asarray(msg.data, np.uint8).reshape(shape),
                   msg.encoding, msg.header.frame_id)


def _compressed_to(msg: m.Image, quality: int = 90):
    """sensor_msgs/CompressedImage (image_transport's ``compressed``): JPEG for colour,
    PNG (lossless) for anything else."""
    data = np.asarray(msg.data, np.uint8)
    jpeg = msg.encoding == "bgr8" and data.ndim == 3
    ok, encoded = cv2.imencode(".jpg" if jpeg else ".png", data,
                               [cv2.IMWRITE_JPEG_QUALITY, quality] if jpeg else [])
    if not ok:
        raise FormatError(f"cannot compress a {msg.encoding} image of shape {data.shape}")
    return _t("sensor_msgs/msg/CompressedImage")(
        header=_header(msg.stamp, msg.frame_id),
        format=f"{msg.encoding}; {'jpeg' if jpeg else 'png'} compressed",
        data=encoded.ravel())


def _compressed_from(msg) -> m.Image:
    image = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError("compressed image data that OpenCV cannot decode")
    encoding = msg.format.split(";")[0].strip() or ("bgr8" if image.ndim == 3 else "mono8")
    return m.Image(_seconds(msg.header), image, encoding, msg.header.frame_id)


def _segment_to(seg: m.PathSegment):
    return _t(f"{PACKAGE}/msg/PathSegment")(
        seg_type=int(seg.seg_type),
        ref_point=_t("geometry_msgs/msg/Point")(x=seg.ref_x, y=seg.ref_y, z=0.0),
        init_tan_angle=seg.init_tan_angle, length=seg.length, curvature=seg.curvature,
        max_speed=seg.max_speed, max_spin=seg.max_spin, max_accel=seg.max_accel,
        max_decel=seg.max_decel)


def _segment_from(seg) -> m.PathSegment:
    return m.PathSegment(m.SegType(seg.seg_type), seg.ref_point.x, seg.ref_point.y,
                         seg.init_tan_angle, seg.length, seg.curvature, seg.max_speed,
                         seg.max_spin, seg.max_accel, seg.max_decel)


def _path_to(msg: m.PathList):
    return _t(f"{PACKAGE}/msg/PathList")(header=_header(msg.stamp, "map"),
                                          path_id=msg.path_id, goal_id=msg.goal_id,
                                          segments=[_segment_to(s) for s in msg.segments])


def _path_from(msg) -> m.PathList:
    return m.PathList(_seconds(msg.header), int(msg.path_id),
                      tuple(_segment_from(s) for s in msg.segments), int(msg.goal_id))


def _crawler_to(msg: m.CrawlerState):
    return _t(f"{PACKAGE}/msg/CrawlerState")(
        header=_header(msg.stamp, "map"), path_id=msg.path_id, seg_index=msg.seg_index,
        lseg_des=msg.lseg_des, x_des=msg.x_des, y_des=msg.y_des, psi_des=msg.psi_des,
        rho_des=msg.rho_des, seg_type=int(msg.seg_type), speed_des=msg.speed_des,
        done=msg.done, remaining_m=msg.remaining_m)


def _crawler_from(msg) -> m.CrawlerState:
    return m.CrawlerState(_seconds(msg.header), int(msg.path_id), int(msg.seg_index),
                          msg.lseg_des, msg.x_des, msg.y_des, msg.psi_des, msg.rho_des,
                          m.SegType(msg.seg_type), msg.speed_des, bool(msg.done),
                          msg.remaining_m)


def _speed_to(msg: m.SpeedNominal):
    return _t(f"{PACKAGE}/msg/SpeedNominal")(header=_header(msg.stamp, "map"),
                                              path_id=msg.path_id, speed=msg.speed,
                                              accel=msg.accel, stop_reason=msg.stop_reason)


def _speed_from(msg) -> m.SpeedNominal:
    return m.SpeedNominal(_seconds(msg.header), int(msg.path_id), msg.speed, msg.accel,
                          msg.stop_reason)


def _goal_to(msg: m.PoseGoal):
    goal_t = _t(f"{PACKAGE}/msg/Goal")
    alternatives = [goal_t(x=g.x, y=g.y, psi=0.0 if g.psi is None else g.psi,
                           has_heading=g.psi is not None, tolerance_m=g.tolerance_m)
                    for g in msg.alternatives]
    return _t(f"{PACKAGE}/msg/PoseGoal")(header=_header(msg.stamp, "map"),
                                          goal_id=msg.goal_id, alternatives=alternatives,
                                          index=msg.index, count=msg.count)


def _goal_from(msg) -> m.PoseGoal:
    goals = tuple(m.Goal(g.x, g.y, g.psi if g.has_heading else None, g.tolerance_m)
                  for g in msg.alternatives)
    return m.PoseGoal(_seconds(msg.header), int(msg.goal_id), goals, int(msg.index),
                      int(msg.count))


def _odom_raw_to(msg: m.RawOdometry):
    return _t(f"{PACKAGE}/msg/RawOdometry")(
        header=_header(msg.stamp, "base_link"), left_distance_m=msg.left_distance_m,
        right_distance_m=msg.right_distance_m, left_speed_mps=msg.left_speed_mps,
        right_speed_mps=msg.right_speed_mps, gyro_z=msg.gyro_z)


def _odom_raw_from(msg) -> m.RawOdometry:
    return m.RawOdometry(_seconds(msg.header), msg.left_distance_m, msg.right_distance_m,
                         msg.left_speed_mps, msg.right_speed_mps, msg.gyro_z)


def _sonar_to(msg: m.SonarPings):
    return _t(f"{PACKAGE}/msg/SonarPings")(header=_header(msg.stamp, "base_link"),
                                            ranges=np.asarray(msg.ranges, np.float32),
                                            range_min=msg.range_min, range_max=msg.range_max)


def _sonar_from(msg) -> m.SonarPings:
    return m.SonarPings(_seconds(msg.header), np.asarray(msg.ranges), float(msg.range_min),
                        float(msg.range_max))


def _status_to(msg: m.Status):
    key_value = _t("diagnostic_msgs/msg/KeyValue")
    values = [key_value(key="state", value=msg.state)]
    values += [key_value(key=k, value=str(v)) for k, v in msg.counters]
    level = b"\x00" if msg.state in ("ok", "running", "idle", "reached") else b"\x01"
    return _t("diagnostic_msgs/msg/DiagnosticStatus")(
        level=level[0], name=msg.node, message=msg.detail, hardware_id=f"{msg.stamp:.9f}",
        values=values)


def _status_from(msg) -> m.Status:
    values = {kv.key: kv.value for kv in msg.values}
    state = values.pop("state", "")
    counters = tuple((k, int(v)) for k, v in values.items() if v.lstrip("-").isdigit())
    return m.Status(float(msg.hardware_id or 0.0), msg.name, state, msg.message, counters)


@dataclass(frozen=True)
class Conversion:
    ros_type: str
    to_ros: Any
    from_ros: Any
    needs_stamp: bool = False  # the ROS type has no header (geometry_msgs/Twist)


CONVERSIONS: dict[type, Conversion] = {
    m.LaserScan: Conversion("sensor_msgs/msg/LaserScan", _scan_to, _scan_from),
    m.CSpaceGrid: Conversion("nav_msgs/msg/OccupancyGrid", _grid_to, _grid_from),
    m.CSpaceTile: Conversion("map_msgs/msg/OccupancyGridUpdate", _tile_to, _tile_from),
    m.PoseEstimate: Conversion("nav_msgs/msg/Odometry", _pose_to, _pose_from),
    m.GroundTruth: Conversion("nav_msgs/msg/Odometry", _truth_to, _truth_from),
    m.VelocityCommand: Conversion("geometry_msgs/msg/Twist", _cmd_to, _cmd_from, True),
    m.GpsFix: Conversion("sensor_msgs/msg/NavSatFix", _fix_to, _fix_from),
    m.Image: Conversion("sensor_msgs/msg/Image", _image_to, _image_from),
    m.PathList: Conversion(f"{PACKAGE}/msg/PathList", _path_to, _path_from),
    m.CrawlerState: Conversion(f"{PACKAGE}/msg/CrawlerState", _crawler_to, _crawler_from),
    m.SpeedNominal: Conversion(f"{PACKAGE}/msg/SpeedNominal", _speed_to, _speed_from),
    m.PoseGoal: Conversion(f"{PACKAGE}/msg/PoseGoal", _goal_to, _goal_from),
    m.RawOdometry: Conversion(f"{PACKAGE}/msg/RawOdometry", _odom_raw_to, _odom_raw_from),
    m.SonarPings: Conversion(f"{PACKAGE}/msg/SonarPings", _sonar_to, _sonar_from),
    m.Status: Conversion("diagnostic_msgs/msg/DiagnosticStatus", _status_to, _status_from),
}


#: how a bag stores images (``<topic>/compressed``, as image_transport does)
COMPRESSED_IMAGE = Conversion("sensor_msgs/msg/CompressedImage", _compressed_to,
                              _compressed_from)
COMPRESSED_SUFFIX = "/compressed"


def serialize_compressed(image: m.Image) -> tuple[str, bytes]:
    ros_msg = COMPRESSED_IMAGE.to_ros(image)
    return COMPRESSED_IMAGE.ros_type, bytes(typestore().serialize_cdr(
        ros_msg, COMPRESSED_IMAGE.ros_type))


# The optctl class to rebuild from a ROS type; nav_msgs/Odometry is both the pose estimate
# and the simulator's ground truth, told apart by topic.
_KIND_BY_TYPE = {c.ros_type: kind for kind, c in CONVERSIONS.items()
                 if kind is not m.GroundTruth}
_KIND_BY_TYPE[COMPRESSED_IMAGE.ros_type] = m.Image
_KIND_BY_TOPIC = {"sim/ground_truth": m.GroundTruth}


def kind_for(topic: str, ros_type: str) -> type | None:
    """The optctl message class for ``ros_type`` on ``topic`` (None if we have none)."""
    return _KIND_BY_TOPIC.get(topic.lstrip("/")) or _KIND_BY_TYPE.get(ros_type)


def ros_type_of(message: Any) -> str:
    try:
        return CONVERSIONS[type(message)].ros_type
    except KeyError:
        raise TypeError(f"no ROS 2 type for {type(message).__name__}") from None


def serialize(message: Any) -> tuple[str, bytes]:
    """(ROS type name, CDR bytes) of an optctl message."""
    conversion = CONVERSIONS[type(message)]
    ros = conversion.to_ros(message)
    return conversion.ros_type, bytes(typestore().serialize_cdr(ros, conversion.ros_type))


def deserialize(data: bytes, ros_type: str, kind: type, stamp: float = 0.0) -> Any:
    """The optctl message of class ``kind`` from CDR ``data`` of ``ros_type``.

    Malformed bytes raise :class:`FormatError` (never a decoder's internal error).
    """
    conversion = CONVERSIONS[kind]
    if kind is m.Image and ros_type == COMPRESSED_IMAGE.ros_type:
        conversion = COMPRESSED_IMAGE
    if conversion.ros_type != ros_type:
        raise FormatError(f"{ros_type} cannot be read as {kind.__name__}")
    try:
        ros = typestore().deserialize_cdr(data, ros_type)
        if conversion.needs_stamp:
            return conversion.from_ros(ros, stamp)
        return conversion.from_ros(ros)
    except FormatError:
        raise
    except Exception as problem:  # the CDR decoder raises many kinds on bad bytes
        raise FormatError(f"malformed {ros_type} CDR data: {type(problem).__name__}: "
                          f"{problem}") from None
