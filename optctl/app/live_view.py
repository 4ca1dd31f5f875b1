"""Live view: a Foxglove WebSocket server showing the map, scan, path, pose and footprint.

An observer of the bus (like the recorder), not a node: it converts what it sees into
Foxglove's schemas and logs them on channels; Foxglove (app or web) connects to
``ws://127.0.0.1:PORT``. Maps are throttled to ``map_rate_hz`` so a big grid never stalls
the loop. Binds to 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from optctl.core.bus import Bus
from optctl.core.errors import UserError
from optctl.core.messages import CSpaceGrid, LaserScan, PathList, PoseEstimate
from optctl.core.robot import RobotProfile
from planning.segments import sample


def _quat(fm, yaw: float):
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _time(fm, seconds: float):
    sec = math.floor(seconds)
    return fm.Timestamp(int(sec), int(round((seconds - sec) * 1e9)) % 1_000_000_000)


class FoxgloveView:
    def __init__(self, profile: RobotProfile, host: str = "127.0.0.1", port: int = 8765,
                 map_rate_hz: float = 1.0, path_spacing_m: float = 0.1):
        import foxglove
        import foxglove.messages as fm
        from foxglove.channels import (
            FrameTransformsChannel,
            GridChannel,
            LaserScanChannel,
            PoseInFrameChannel,
            SceneUpdateChannel,
        )

        self.fm = fm
        self.profile = profile
        self.map_period_s = 1.0 / map_rate_hz
        self.path_spacing_m = path_spacing_m
        self._last_map_time: dict[str, float] = {}
        try:
            self.server = foxglove.start_server(name="optctl", host=host, port=port)
        except Exception as problem:  # the SDK raises its own error type for a busy port
            raise UserError(f"Foxglove server cannot listen on {host}:{port}: {problem}") \
                from None
        self.port = self.server.port
        self.url = f"ws://{host}:{self.port}"
        print(f"optctl: Foxglove live view on {self.url}", file=sys.stderr, flush=True)
        self.scan = LaserScanChannel("/scan")
        self.map = GridChannel("/map")
        self.pose = PoseInFrameChannel("/pose")
        self.scene = SceneUpdateChannel("/path")
        self.robot = SceneUpdateChannel("/footprint")
        self.tf = FrameTransformsChannel("/tf")
        self.sent: dict[str, int] = {}

    def attach(self, bus: Bus) -> FoxgloveView:
        bus.tap(self.show)
        return self

    def show(self, topic: str, message: Any) -> None:
        if isinstance(message, LaserScan):
            self._scan(message)
        elif isinstance(message, PoseEstimate):
            self._pose(message)
        elif isinstance(message, PathList):
            self._path(message)
        elif isinstance(message, CSpaceGrid):
            last = self._last_map_time.get(topic, -math.inf)
            if message.stamp - last >= self.map_period_s:
                self._last_map_time[topic] = message.stamp
                self._grid(message)
        else:
            return
        self.sent[topic] = self.sent.get(topic, 0) + 1

    def _scan(self, scan: LaserScan) -> None:
        fm = self.fm
        ranges = np.where(scan.valid(), scan.ranges, np.inf).astype(float)
        self.scan.log(fm.LaserScan(timestamp=_time(fm, scan.stamp), frame_id=scan.frame_id,
                                   pose=fm.Pose(position=fm.Vector3(), orientation=_quat(fm, 0)),
                                   start_angle=scan.angle_min, end_angle=scan.angle_max,
                                   ranges=ranges.tolist()))

    def _pose(self, pose: PoseEstimate) -> None:
        fm = self.fm
        stamp = _time(fm, pose.stamp)
        mount = self.profile.lidar_mount
        self.tf.log(fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=stamp, parent_frame_id="map",
                              child_frame_id="base_link",
                              translation=fm.Vector3(x=pose.x, y=pose.y, z=0.0),
                              rotation=_quat(fm, pose.psi)),
            fm.FrameTransform(timestamp=stamp, parent_frame_id="base_link",
                              child_frame_id="laser",
                              translation=fm.Vector3(x=mount.x, y=mount.y, z=mount.z),
                              rotation=_quat(fm, mount.yaw))]))
        self.pose.log(fm.PoseInFrame(timestamp=stamp, frame_id="map", pose=fm.Pose(
            position=fm.Vector3(x=pose.x, y=pose.y, z=0.0), orientation=_quat(fm, pose.psi))))
        corners = [fm.Point3(x=x, y=y, z=0.0) for x, y in self.profile.footprint]
        self.robot.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp, frame_id="base_link", id="footprint", frame_locked=True,
            lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=0.03,
                                    points=corners, color=fm.Color(r=0.2, g=0.6, b=1.0,
                                                                   a=1.0))])]))

    def _path(self, path: PathList) -> None:
        fm = self.fm
        lines, spheres = [], []
        for seg in path.segments:
            points = sample(seg, self.path_spacing_m)
            if int(seg.seg_type) == 3:  # spins in place: a marker at the pivot
                spheres.append(fm.SpherePrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=seg.ref_x, y=seg.ref_y, z=0.0),
                                 orientation=_quat(fm, 0.0)),
                    size=fm.Vector3(x=0.2, y=0.2, z=0.2), color=fm.Color(r=1, g=0.3, b=0.3,
                                                                         a=1)))
                continue
            # lines green, arcs yellow, reverse lines (backing out) purple
            red, green, blue = {1: (0.1, 0.9, 0.1), 4: (0.6, 0.2, 0.9)}.get(
                int(seg.seg_type), (0.9, 0.8, 0.1))
            color = fm.Color(r=red, g=green, b=blue, a=1)
            lines.append(fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                          thickness=0.05, color=color,
                                          points=[fm.Point3(x=float(x), y=float(y), z=0.0)
                                                  for x, y, _ in points]))
        self.scene.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=_time(fm, path.stamp), frame_id="map", id="path", lines=lines,
            spheres=spheres)]))

    def _grid(self, grid: CSpaceGrid) -> None:
        fm = self.fm
        self.map.log(fm.Grid(
            timestamp=_time(fm, grid.stamp), frame_id="map",
            pose=fm.Pose(position=fm.Vector3(x=grid.origin_x, y=grid.origin_y, z=0.0),
                         orientation=_quat(fm, 0.0)),
            column_count=grid.width,
            cell_size=fm.Vector2(x=grid.resolution_m, y=grid.resolution_m),
            row_stride=grid.width, cell_stride=1,
            fields=[fm.PackedElementField(name="cost", offset=0,
                                          type=fm.PackedElementFieldNumericType.Int8)],
            data=np.ascontiguousarray(grid.cells).tobytes()))

    def close(self) -> None:
        self.server.stop()
