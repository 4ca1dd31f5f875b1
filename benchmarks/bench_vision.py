"""Vision benchmark: frames per second of the vision mapper (detect + project + accumulate).

Frames are the real IGVC camera frames (``../shared/data/igvc``, 1024x768, and the same
resized to 640x480) when the data is present, and simulated frames of the default IGVC-like
world at both sizes. The pipeline is :meth:`VisionMapper.integrate`: orange objects and
white lines, ground projection through the per-pixel table, log-odds accumulation. Its
peer is the same pipeline projecting with ``cv2.undistortPoints`` on every frame instead of
the table computed once, and the same pipeline looking for lines at full resolution
instead of on a 320-pixel-wide copy. The time to render simulated frames is not counted;
it is reported apart, for the IGVC world and for a rooms world of ``bench_stack`` (walls
near the camera, the stack's default camera), against the simulator's per-frame budget.

    python -m benchmarks.bench_vision [--json] [--frames 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import cv2
import numpy as np

from benchmarks.data import DATA as SHARED
from optctl.app.registry import Config
from optctl.core.camera_model import Intrinsics, intrinsics_for
from optctl.core.geometry import points_to_world
from optctl.core.messages import Image
from optctl.core.output import emit, table
from optctl.core.robot import MountPose, RobotProfile
from perception.vision.mapper import VisionMapper, VisionMapperParams
from robot_io.sim.camera import CameraRenderer
from robot_io.sim.world import default_world

DATA = SHARED / "igvc" / "images"
IGVC_1024 = Intrinsics(621.0, 621.0, 511.5, 383.5, 1024, 768)
ROBOT = RobotProfile(camera_mount=MountPose(x=0.2, z=1.2, pitch=0.35))
#: a simulated 640x480 frame (ms): at 2 Hz the camera must stay well under 10 ms a frame
#: for the whole stack to run at 5x real time
RENDER_BAR_MS = 8.0


def real_frames(width: int, height: int) -> list[np.ndarray]:
    frames = [cv2.imread(str(p)) for p in sorted(DATA.glob("*.jpg"))]
    return [f if f.shape[1] == width else cv2.resize(f, (width, height),
                                                      interpolation=cv2.INTER_AREA)
            for f in frames if f is not None]


def sim_frames(intr: Intrinsics, count: int) -> tuple[list[tuple[np.ndarray, tuple]], float]:
    """Frames along a drive through the default world, and the median render time (ms)."""
    world = default_world()
    renderer = CameraRenderer(intr, ROBOT.camera_mount, world)
    s = world.start
    poses = [(s.x + 0.15 * k, s.y + 0.3 * math.sin(k / 8), s.psi + 0.2 * math.sin(k / 11))
             for k in range(count)]
    frames, times = [], []
    for p in poses:
        t0 = time.perf_counter()
        frames.append((renderer.render(*p), p))
        times.append(time.perf_counter() - t0)
    return frames, 1000 * float(np.median(times))


def rooms_render_ms(count: int) -> float:
    """Median render time (ms) of the stack's default camera turning through the rooms
    world ``rooms_0`` of ``bench_stack``, where near walls fill most of the frame."""
    from benchmarks.bench_stack import rooms

    config = Config()
    world = rooms(0).world
    renderer = CameraRenderer(intrinsics_for(config.camera), config.robot.camera_mount, world)
    times = []
    for k in range(count):
        pose = (1.0 + 16.0 * k / count, 3.5 + 2.5 * math.sin(k / 5), 0.9 * k)
        t0 = time.perf_counter()
        renderer.render(*pose)
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


class UndistortEveryFrame(VisionMapper):
    """The peer: the ground point of each detection by undistorting it on every frame."""

    def ground_hits(self, det):
        from perception.vision.detectors import line_pixels

        pix = [o.footprint for o in det.objects + det.colour_objects]
        if det.line_mask.any():
            pix.append(line_pixels(det.line_mask, det.line_scale))
        if not pix:
            return np.zeros((0, 2))
        uv = np.vstack(pix).astype(np.float64)
        rays = self.camera.rays(uv[:, 0], uv[:, 1])
        pts = self.camera.ground_points(rays, self.params.max_range_m)
        return pts[np.isfinite(pts[:, 0])]


def fps(mapper: VisionMapper, frames: list[tuple[np.ndarray, tuple]],
        repeat: int) -> tuple[float, float]:
    """Best of ``repeat`` passes over the frames: wall-clock and CPU-time frames per second.

    CPU time (all the process's threads) is what the pipeline costs; wall-clock is what a
    loaded machine delivers. Both are reported.
    """
    wall = cpu = math.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for k, (frame, pose) in enumerate(frames):
            mapper.integrate(Image(0.1 * k, frame), pose)
        wall = min(wall, (time.perf_counter() - t0) / len(frames))
        cpu = min(cpu, (time.process_time() - c0) / len(frames))
    return 1.0 / wall, 1.0 / cpu


def stage_ms(mapper: VisionMapper, frames) -> dict[str, float]:
    """Median time of each stage of one frame, ms."""
    detect, project, accumulate = [], [], []
    for frame, pose in frames:
        t0 = time.perf_counter()
        det = mapper.detect(frame)
        t1 = time.perf_counter()
        hits = points_to_world(mapper.ground_hits(det), pose)
        t2 = time.perf_counter()
        seen = points_to_world(mapper.view_points, pose)
        mapper._accumulate(seen, hits, pose)
        t3 = time.perf_counter()
        detect.append(t1 - t0)
        project.append(t2 - t1)
        accumulate.append(t3 - t2)
    return {k: 1000 * float(np.median(v)) for k, v in
            (("detect", detect), ("project", project), ("accumulate", accumulate))}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--frames", type=int, default=60, help="simulated frames per size")
    args = parser.parse_args(argv)
    params = VisionMapperParams()
    rows: dict[str, float | int | str] = {}
    figures: dict[str, float | int | None] = {}
    sizes = {"640x480": IGVC_1024.scaled(640, 480), "1024x768": IGVC_1024}
    for name, intr in sizes.items():
        sim, render_ms = sim_frames(intr, args.frames)
        figures[f"render_ms_{name}"] = render_ms
        rows[f"{name}: simulated camera render ms (median)"] = render_ms
        sim_rate, sim_cpu = fps(VisionMapper(params, ROBOT, intr), sim, 2)
        peer_rate, peer_cpu = fps(UndistortEveryFrame(params, ROBOT, intr), sim, 2)
        full = dataclasses.replace(params, line_work_width_px=intr.width)
        full_rate, full_cpu = fps(VisionMapper(full, ROBOT, intr), sim, 1)
        stages = stage_ms(VisionMapper(params, ROBOT, intr), sim[:20])
        real = real_frames(intr.width, intr.height) if DATA.is_dir() else []
        pose = (0.0, 0.0, 0.0)
        real_rate, real_cpu = fps(VisionMapper(params, ROBOT, intr),
                                  [(f, pose) for f in real], 3) if real else (None, None)
        figures[f"fps_{name}"] = min(r for r in (sim_rate, real_rate) if r is not None)
        figures[f"cpu_fps_{name}"] = min(r for r in (sim_cpu, real_cpu) if r is not None)
        figures[f"sim_fps_{name}"] = sim_rate
        figures[f"real_fps_{name}"] = real_rate
        figures[f"undistort_peer_fps_{name}"] = peer_rate
        figures[f"undistort_peer_cpu_fps_{name}"] = peer_cpu
        rows[f"{name}: fps, wall clock (worst of sim / real)"] = figures[f"fps_{name}"]
        rows[f"{name}: fps, CPU time (worst of sim / real)"] = figures[f"cpu_fps_{name}"]
        rows[f"{name}: simulated frames, fps wall / CPU"] = f"{sim_rate:.1f} / {sim_cpu:.1f}"
        rows[f"{name}: real IGVC frames, fps wall / CPU"] = (
            f"{real_rate:.1f} / {real_cpu:.1f}" if real else "no data")
        rows[f"{name}: peer (undistort per frame), fps wall / CPU"] = (
            f"{peer_rate:.1f} / {peer_cpu:.1f}")
        figures[f"full_res_lines_peer_fps_{name}"] = full_rate
        rows[f"{name}: peer (lines at full resolution), fps wall / CPU"] = (
            f"{full_rate:.1f} / {full_cpu:.1f}")
        for stage, ms in stages.items():
            figures[f"{stage}_ms_{name}"] = ms
            rows[f"{name}: {stage} ms (median)"] = ms
    figures["render_ms_rooms_640x480"] = rooms_render_ms(args.frames)
    rows["640x480: simulated camera render ms, rooms world (median)"] = figures[
        "render_ms_rooms_640x480"]
    figures["fps_bar_640x480"] = 30.0
    rows["bar: fps_640x480 >="] = 30.0
    figures["render_ms_bar_640x480"] = RENDER_BAR_MS
    rows["bar: render_ms_640x480 (IGVC, rooms) <="] = RENDER_BAR_MS
    emit(figures, args.json, text=table(rows, "vision mapper: detect + project + accumulate"))
    return figures


if __name__ == "__main__":
    main()
