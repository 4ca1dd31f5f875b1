"""The one place optctl messages become ROS 2 messages and back (STYLE.md: formats at the edge).

Standard ROS 2 types where they exist (sensor_msgs/LaserScan, nav_msgs/OccupancyGrid,
nav_msgs/Odometry, geometry_msgs/Twist, sensor_msgs/NavSatFix, sensor_msgs/Image,
map_msgs/OccupancyGridUpdate, diagnostic_msgs/DiagnosticStatus), converted by hand where
the standard layout differs from ours; our own ``optctl_msgs`` package for the path list,
crawler state, speed nominal, goals, raw odometry, sonar pings and grid tiles, whose
definitions and conversions are derived from the message dataclasses
(:mod:`robot_io.msgdefs`; ``robot_io/msg/*.msg`` is written from there). CDR is what
rosbag2 stores and what Zenoh carries. A bag recorded with an older ``optctl_msgs``
definition is read with the definition it carries: fields it lacks take their defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from optctl.core import messages as m
from optctl.core.errors import FormatError
from robot_io import msgdefs

PACKAGE = msgdefs.PACKAGE
MSG_DIR = msgdefs.MSG_DIR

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
    """ROS 2 Humble types plus map_msgs and optctl_msgs (generated from the dataclasses),
    registered once."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(_MAP_MSGS_UPDATE, "map_msgs/msg/OccupancyGridUpdate"))
    types = {}
    for spec in msgdefs.SPECS:
        types.update(get_types_from_msg(msgdefs.msg_text(spec.cls), spec.ros_type))
    store.register(types)
    return store


def msg_type(name: str):
    """The rosbags class of the ROS type ``name`` (``pkg/msg/Name``)."""
    return typestore().types[name]


def ros_time(seconds: float):
    """builtin_interfaces/Time of a stamp in seconds (nanoseconds rounded)."""
    ns = int(round(seconds * 1e9))
    return msg_type("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000,
                                              nanosec=ns % 1_000_000_000)


def ros_header(seconds: float, frame_id: str):
    """std_msgs/Header of a stamp in seconds."""
    return msg_type("std_msgs/msg/Header")(stamp=ros_time(seconds), frame_id=frame_id)


def header_seconds(header) -> float:
    """A header's stamp in seconds, rounded as the simulated clock rounds its nanoseconds
    (ns / 1e9), so a replayed message carries the very float stamp it was published with."""
    return (header.stamp.sec * 1_000_000_000 + header.stamp.nanosec) / 1e9


def _quaternion(yaw: float):
    return msg_type("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2))


def _yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _pose(x: float, y: float, yaw: float):
    return msg_type("geometry_msgs/msg/Pose")(
        position=msg_type("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0),
        orientation=_quaternion(yaw))


def _vector(x=0.0, y=0.0, z=0.0):
    return msg_type("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _twist(speed: float, spin: float):
    return msg_type("geometry_msgs/msg/Twist")(linear=_vector(speed), angular=_vector(z=spin))


# (x, y, psi, speed, spin) covariance <-> ROS 6x6 pose (x y z roll pitch yaw) + twist
_POSE_INDEX = (0, 1, 5)


def _odometry(stamp, x, y, psi, speed, spin, covariance, child: str):
    pose_cov = np.zeros((6, 6))
    twist_cov = np.zeros((6, 6))
    pose_cov[np.ix_(_POSE_INDEX, _POSE_INDEX)] = covariance[:3, :3]
    twist_cov[0, 0], twist_cov[5, 5] = covariance[3, 3], covariance[4, 4]
    twist_cov[0, 5] = twist_cov[5, 0] = covariance[3, 4]
    return msg_type("nav_msgs/msg/Odometry")(
        header=ros_header(stamp, "map"), child_frame_id=child,
        pose=msg_type("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(x, y, psi),
                                                         covariance=pose_cov.ravel()),
        twist=msg_type("geometry_msgs/msg/TwistWithCovariance")(twist=_twist(speed, spin),
                                                           covariance=twist_cov.ravel()))


def _from_odometry(msg):
    pose_cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    twist_cov = np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6)
    cov = np.zeros((5, 5))
    cov[:3, :3] = pose_cov[np.ix_(_POSE_INDEX, _POSE_INDEX)]
    cov[3, 3], cov[4, 4] = twist_cov[0, 0], twist_cov[5, 5]
    cov[3, 4] = cov[4, 3] = twist_cov[0, 5]
    p = msg.pose.pose
    return (header_seconds(msg.header), p.position.x, p.position.y, _yaw(p.orientation),
            msg.twist.twist.linear.x, msg.twist.twist.angular.z, cov)


# --------------------------------------------------------------------------- converters


def _scan_to(msg: m.LaserScan):
    return msg_type("sensor_msgs/msg/LaserScan")(
        header=ros_header(msg.stamp, msg.frame_id), angle_min=msg.angle_min,
        angle_max=msg.angle_max, angle_increment=msg.angle_increment, time_increment=0.0,
        scan_time=0.0, range_min=msg.range_min, range_max=msg.range_max,
        ranges=np.asarray(msg.ranges, dtype=np.float32), intensities=np.zeros(0, np.float32))


def _scan_from(msg) -> m.LaserScan:
    return m.LaserScan(header_seconds(msg.header), float(msg.angle_min), float(msg.angle_increment),
                       np.asarray(msg.ranges), float(msg.range_min), float(msg.range_max),
                       msg.header.frame_id)


def _grid_to(msg: m.CSpaceGrid):
    info = msg_type("nav_msgs/msg/MapMetaData")(
        map_load_time=ros_time(msg.stamp), resolution=msg.resolution_m, width=msg.width,
        height=msg.height, origin=_pose(msg.origin_x, msg.origin_y, 0.0))
    return msg_type("nav_msgs/msg/OccupancyGrid")(header=ros_header(msg.stamp, "map"), info=info,
                                             data=np.asarray(msg.cells, np.int8).ravel())


def _grid_from(msg) -> m.CSpaceGrid:
    info = msg.info
    cells = np.asarray(msg.data, dtype=np.int8).reshape(info.height, info.width)
    return m.CSpaceGrid(header_seconds(msg.header), float(info.resolution),
                        info.origin.position.x, info.origin.position.y, cells)


def _tile_to(msg: m.CSpaceTile):
    h, w = msg.cells.shape
    return msg_type("map_msgs/msg/OccupancyGridUpdate")(
        header=ros_header(msg.stamp, "map"), x=msg.col, y=msg.row, width=w, height=h,
        data=np.asarray(msg.cells, np.int8).ravel())


def _tile_from(msg) -> m.CSpaceTile:
    cells = np.asarray(msg.data, dtype=np.int8).reshape(msg.height, msg.width)
    return m.CSpaceTile(header_seconds(msg.header), int(msg.x), int(msg.y), cells)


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
    status = msg_type("sensor_msgs/msg/NavSatStatus")(status=int(msg.status), service=1)
    cov = np.diag([msg.position_variance_m2, msg.position_variance_m2,
                   4 * msg.position_variance_m2]).ravel()
    return msg_type("sensor_msgs/msg/NavSatFix")(
        header=ros_header(msg.stamp, "gps"), status=status, latitude=msg.latitude_deg,
        longitude=msg.longitude_deg, altitude=msg.altitude_m, position_covariance=cov,
        position_covariance_type=2)


def _fix_from(msg) -> m.GpsFix:
    return m.GpsFix(header_seconds(msg.header), msg.latitude, msg.longitude, msg.altitude,
                    m.FixStatus(int(msg.status.status)),
                    position_variance_m2=float(msg.position_covariance[0]))


def _image_to(msg: m.Image):
    data = np.asarray(msg.data, np.uint8)
    channels = 1 if data.ndim == 2 else data.shape[2]
    return msg_type("sensor_msgs/msg/Image")(
        header=ros_header(msg.stamp, msg.frame_id), height=msg.height, width=msg.width,
        encoding=msg.encoding, is_bigendian=0, step=msg.width * channels, data=data.ravel())


def _image_from(msg) -> m.Image:
    channels = msg.step // msg.width if msg.width else 1
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    return m.Image(header_seconds(msg.header), np.asarray(msg.data, np.uint8).reshape(shape),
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
    return msg_type("sensor_msgs/msg/CompressedImage")(
        header=ros_header(msg.stamp, msg.frame_id),
        format=f"{msg.encoding}; {'jpeg' if jpeg else 'png'} compressed",
        data=encoded.ravel())


def _compressed_from(msg) -> m.Image:
    image = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError("compressed image data that OpenCV cannot decode")
    encoding = msg.format.split(";")[0].strip() or ("bgr8" if image.ndim == 3 else "mono8")
    return m.Image(header_seconds(msg.header), image, encoding, msg.header.frame_id)


def _status_to(msg: m.Status):
    key_value = msg_type("diagnostic_msgs/msg/KeyValue")
    values = [key_value(key="state", value=msg.state)]
    values += [key_value(key=k, value=str(v)) for k, v in msg.counters]
    level = b"\x00" if msg.state in ("ok", "running", "idle", "reached") else b"\x01"
    return msg_type("diagnostic_msgs/msg/DiagnosticStatus")(
        level=level[0], name=msg.node, message=msg.detail, hardware_id=f"{msg.stamp:.9f}",
        values=values)


def _status_from(msg) -> m.Status:
    values = {kv.key: kv.value for kv in msg.values}
    state = values.pop("state", "")
    counters = tuple((k, int(v)) for k, v in values.items() if v.lstrip("-").isdigit())
    return m.Status(float(msg.hardware_id or 0.0), msg.name, state, msg.message, counters)


# --------------------------------------------------------------------------- optctl_msgs


def _custom_to(cls: type):
    """optctl message -> ROS message, by the layout :mod:`robot_io.msgdefs` derives."""
    spec = msgdefs.SPEC_OF[cls]
    layout = msgdefs.wire_fields(cls)

    def to_ros(msg):
        kw = {}
        for wf in layout:
            kind, name = wf.kind, wf.ros_name
            if kind == "header":
                kw[name] = ros_header(msg.stamp, spec.frame_id)
                continue
            if kind == "point":
                x, y = (getattr(msg, n) for n in wf.names)
                kw[name] = msg_type("geometry_msgs/msg/Point")(x=x, y=y, z=0.0)
                continue
            value = getattr(msg, name)
            if kind == "optional":
                kw[name] = 0.0 if value is None else value
                kw[wf.flag] = value is not None
            elif kind == "enum":
                kw[name] = int(value)
            elif kind == "array":
                kw[name] = np.asarray(value, wf.item)
            elif kind == "nested":
                kw[name] = CONVERSIONS[wf.item].to_ros(value)
            elif kind == "seq":
                if wf.item is float:
                    kw[name] = np.asarray(value, np.float64)
                else:
                    to = CONVERSIONS[wf.item].to_ros
                    kw[name] = [to(v) for v in value]
            else:
                kw[name] = int(value) if wf.item is int else value
        return msg_type(spec.ros_type)(**kw)

    return to_ros


def _custom_from(cls: type):
    """ROS message -> optctl message; a field the ROS message lacks (a bag recorded with an
    older definition) takes the dataclass's default."""
    layout = msgdefs.wire_fields(cls)

    def from_ros(msg):
        kw = {}
        for wf in layout:
            kind, name = wf.kind, wf.ros_name
            if not hasattr(msg, name):
                continue
            value = getattr(msg, name)
            if kind == "header":
                kw["stamp"] = header_seconds(value)
            elif kind == "point":
                kw[wf.names[0]], kw[wf.names[1]] = value.x, value.y
            elif kind == "optional":
                kw[name] = wf.item(value) if getattr(msg, wf.flag, True) else None
            elif kind == "enum":
                kw[name] = wf.item(value)
            elif kind == "array":
                kw[name] = np.asarray(value)
            elif kind == "nested":
                kw[name] = CONVERSIONS[wf.item].from_ros(value)
            elif kind == "seq":
                if wf.item is float:
                    kw[name] = tuple(float(v) for v in value)
                else:
                    back = CONVERSIONS[wf.item].from_ros
                    kw[name] = tuple(back(v) for v in value)
            else:
                kw[name] = wf.item(value)
        return cls(**kw)

    return from_ros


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
    m.Status: Conversion("diagnostic_msgs/msg/DiagnosticStatus", _status_to, _status_from),
}
CONVERSIONS.update({spec.cls: Conversion(spec.ros_type, _custom_to(spec.cls),
                                         _custom_from(spec.cls)) for spec in msgdefs.SPECS})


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


@cache
def _store_for(ros_type: str, msgdef: str):
    """The typestore that decodes ``ros_type`` as ``msgdef`` (a bag's own definition, with
    its dependencies) defines it: ours when they agree, else ours plus the bag's types."""
    store = typestore()
    try:
        theirs = get_types_from_msg(msgdef, ros_type)
    except Exception:  # an unreadable definition: try ours
        return store
    if all(store.fielddefs.get(name) == fields for name, fields in theirs.items()):
        return store
    legacy = get_typestore(Stores.ROS2_HUMBLE)
    legacy.register({name: fields for name, fields in theirs.items()
                     if name not in legacy.fielddefs})
    return legacy


def deserialize(data: bytes, ros_type: str, kind: type, stamp: float = 0.0,
                msgdef: str | None = None) -> Any:
    """The optctl message of class ``kind`` from CDR ``data`` of ``ros_type``.

    ``msgdef`` is the definition the data was written with (a bag's), when it may differ
    from ours. Malformed bytes raise :class:`FormatError` (never a decoder's internal
    error).
    """
    conversion = CONVERSIONS[kind]
    if kind is m.Image and ros_type == COMPRESSED_IMAGE.ros_type:
        conversion = COMPRESSED_IMAGE
    if conversion.ros_type != ros_type:
        raise FormatError(f"{ros_type} cannot be read as {kind.__name__}")
    try:
        store = typestore() if msgdef is None else _store_for(ros_type, msgdef)
        ros = store.deserialize_cdr(data, ros_type)
        if conversion.needs_stamp:
            return conversion.from_ros(ros, stamp)
        return conversion.from_ros(ros)
    except FormatError:
        raise
    except Exception as problem:  # the CDR decoder raises many kinds on bad bytes
        raise FormatError(f"malformed {ros_type} CDR data: {type(problem).__name__}: "
                          f"{problem}") from None
