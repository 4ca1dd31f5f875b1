"""optctl_msgs from one source: the checked-in .msg files are what the dataclasses generate,
and bags recorded with older definitions still read."""

from __future__ import annotations

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from optctl.core import messages as m
from robot_io import msgdefs, ros
from robot_io.recording import BagRecorder, read_bag


def test_checked_in_msg_files_match_the_dataclasses():
    stale = msgdefs.drift()
    assert not stale, (f"robot_io/msg out of date: {stale}; run "
                       "`python -m robot_io.msgdefs` to regenerate")


def test_drift_is_detected_and_write_repairs_it(tmp_path):
    assert set(msgdefs.write(tmp_path)) == {f"{s.name}.msg" for s in msgdefs.SPECS}
    assert msgdefs.drift(tmp_path) == [] and msgdefs.main(["--check", "--dir",
                                                            str(tmp_path)]) == 0
    path = tmp_path / "SpeedNominal.msg"
    path.write_text(path.read_text().replace("float64 accel\n", ""))
    (tmp_path / "Stray.msg").write_text("int32 x\n")
    assert msgdefs.drift(tmp_path) == ["SpeedNominal.msg", "Stray.msg"]
    assert msgdefs.main(["--check", "--dir", str(tmp_path)]) == 1
    assert msgdefs.write(tmp_path) == ["SpeedNominal.msg"]


def test_layout_follows_the_type_hints():
    text = msgdefs.msg_text(m.CrawlerState)
    assert "std_msgs/Header header\nuint32 path_id\nuint32 seg_index\n" in text
    assert "uint8 REVERSE_LINE=4\nuint8 seg_type\n" in text  # an IntEnum, with constants
    goal = msgdefs.msg_text(m.Goal)
    assert "float64 psi\nbool has_heading\nfloat64 tolerance_m\n" in goal  # X | None
    assert "geometry_msgs/Point ref_point" in msgdefs.msg_text(m.PathSegment)
    assert "optctl_msgs/PathSegment[] segments" in msgdefs.msg_text(m.PathList)
    assert "float32[] ranges\nfloat32 range_min" in msgdefs.msg_text(m.SonarPings)
    assert "float64[] preview" in msgdefs.msg_text(m.SpeedNominal)  # tuple[float, ...]
    assert "map_msgs/OccupancyGridUpdate[] tiles" in msgdefs.msg_text(m.GridTiles)


def test_the_typestore_holds_what_the_dataclasses_generate():
    store = ros.typestore()
    for spec in msgdefs.SPECS:
        generated = get_types_from_msg(msgdefs.msg_text(spec.cls), spec.ros_type)
        assert store.fielddefs[spec.ros_type] == generated[spec.ros_type]


# optctl_msgs as recorded before the definitions came from the dataclasses
_OLD_SPEED = """std_msgs/Header header
uint32 path_id
float64 speed
float64 accel
string stop_reason
"""
_OLD_PATH = """std_msgs/Header header
uint32 path_id
uint32 goal_id
optctl_msgs/PathSegment[] segments
"""
_OLD_SEGMENT = """uint8 LINE=1
uint8 ARC=2
uint8 SPIN_IN_PLACE=3
uint8 seg_type
geometry_msgs/Point ref_point
float64 init_tan_angle
float64 length
float64 curvature
float64 max_speed
float64 max_spin
float64 max_accel
float64 max_decel
"""


def test_a_bag_recorded_with_older_definitions_still_reads(tmp_path):
    old = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in (("PathSegment", _OLD_SEGMENT), ("PathList", _OLD_PATH),
                       ("SpeedNominal", _OLD_SPEED)):
        types.update(get_types_from_msg(text, f"optctl_msgs/msg/{name}"))
    old.register(types)
    t = old.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=2, nanosec=0),
                                      frame_id="map")
    segment = t["optctl_msgs/msg/PathSegment"](
        seg_type=2, ref_point=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
        init_tan_angle=0.3, length=1.5, curvature=0.5, max_speed=1.0, max_spin=1.0,
        max_accel=0.5, max_decel=0.5)
    path = t["optctl_msgs/msg/PathList"](header=header, path_id=3, goal_id=2,
                                         segments=[segment])
    speed = t["optctl_msgs/msg/SpeedNominal"](header=header, path_id=3, speed=0.5, accel=0.1,
                                              stop_reason="obstacle")
    bag = tmp_path / "old"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msg in (("/path_list", path), ("/speed_nominal", speed)):
            connection = writer.add_connection(topic, msg.__msgtype__, typestore=old)
            writer.write(connection, 2_000_000_000, old.serialize_cdr(msg, msg.__msgtype__))
    read = {topic: message for topic, _, message in read_bag(bag)}
    assert read["speed_nominal"] == m.SpeedNominal(2.0, 3, 0.5, 0.1, "obstacle")
    assert read["speed_nominal"].preview == ()  # a field the old definition lacks
    got = read["path_list"]
    assert (got.stamp, got.path_id, got.goal_id) == (2.0, 3, 2)
    assert got.segments == (m.PathSegment(m.SegType.ARC, 1.0, 2.0, 0.3, 1.5, 0.5, 1.0, 1.0,
                                          0.5, 0.5),)


def test_a_bag_recorded_now_reads_back_with_the_preview(tmp_path):
    nominal = m.SpeedNominal(1.0, 4, 0.5, 0.1, "", 0.05, (0.5, 0.505, 0.51))
    with BagRecorder(tmp_path / "new") as recorder:
        recorder.write("speed_nominal", nominal)
    assert [message for _, _, message in read_bag(tmp_path / "new")] == [nominal]
