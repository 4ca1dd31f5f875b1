"""Vision against the simulator's ground truth: rendering, projection, the mapper node."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from optctl.core.bus import Bus
from optctl.core.camera_model import CameraModel, load_intrinsics
from optctl.core.geometry import points_to_world
from optctl.core.messages import CSpaceGrid, Image, PoseEstimate
from optctl.core.robot import MountPose, RobotProfile
from perception.vision.detectors import line_pixels
from perception.vision.mapper import VisionMapper, VisionMapperNode, VisionMapperParams
from robot_io.sim.camera import CameraRenderer
from robot_io.sim.world import world_from_text

#: pitched up a little so the horizon is in the picture
MOUNT = MountPose(x=0.2, z=1.2, pitch=0.25)
ROBOT = RobotProfile(camera_mount=MOUNT)

SCENE = """
name: vision_test
bounds: [-2.0, -6.0, 14.0, 6.0]
circles:
  - {x: 2.6, y: 0.4}
  - {x: 3.8, y: -1.3}
  - {x: 4.9, y: 1.2}
  - {x: 6.5, y: -0.2}
  - {x: 9.0, y: 2.5}
lines:
  - {points: [[0.5, -2.2], [4.0, -2.6], [8.0, -2.3]], width_m: 0.08}
  - {points: [[1.0, 2.4], [5.5, 2.8], [9.0, 3.6]], width_m: 0.08}
"""


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """A 640x480 camera with real barrel distortion, written as OpenCV YAML."""
    import cv2

    path = tmp_path_factory.mktemp("cam") / "sim_camera.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[520.0, 0, 322.0], [0, 520.0, 238.0], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.12], [0.02], [0.0], [0.0], [0.0]]))
    fs.release()
    return load_intrinsics(path)


@pytest.fixture(scope="module")
def world():
    return world_from_text(SCENE)


@pytest.fixture(scope="module")
def renderer(calibration, world):
    return CameraRenderer(calibration, MOUNT, world)


def _strip_distance(points: np.ndarray, line) -> np.ndarray:
    """Distance from points to a painted strip (0 on the paint)."""
    best = np.full(len(points), np.inf)
    pts = np.asarray(line.points)
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        d = b - a
        t = np.clip(((points - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(points - (a + t[:, None] * d)).T))
    return np.maximum(best - line.width_m / 2, 0.0)


POSES = [(0.0, 0.0, 0.0), (0.5, -0.5, -0.25), (1.0, 0.8, 0.2)]


def test_render_shows_sky_grass_and_barrels(renderer, world):
    frame = renderer.render(*POSES[0])
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    top, bottom = frame[:20].reshape(-1, 3).mean(0), frame[-20:].reshape(-1, 3).mean(0)
    assert top[0] > top[1] > 150  # sky: pale blue (BGR)
    assert bottom[1] > bottom[0] and bottom[1] > bottom[2]  # grass: green
    # the front foot of the nearest barrel projects onto (shaded) orange
    model = renderer.model
    c = world.circles[0]
    uv, front = model.project(np.array([[c.x - c.radius_m, c.y, 0.1 * c.height_m]]))
    u, v = np.round(uv[0]).astype(int)
    b, g, r = frame[v, u].astype(int)
    assert front[0] and r > 150 and r > 1.5 * g and b < 60


def test_projected_barrels_and_lines_land_within_0_1_m(renderer, calibration, world):
    mapper = VisionMapper(VisionMapperParams(), ROBOT, calibration)
    circles = world.barrels_at(0.0)
    worst_barrel, worst_line, barrels_seen, line_points = 0.0, 0.0, 0, 0
    for pose in POSES:
        det = mapper.detect(renderer.render(*pose))
        for obj in det.objects:
            ground = mapper.table[obj.footprint[:, 1], obj.footprint[:, 0]].astype(float)
            ground = ground[np.isfinite(ground[:, 0])]
            if not len(ground):
                continue
            pts = points_to_world(ground, pose)
            near = np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1]) <= 5.0
            if not near.any():
                continue
            # distance of each footprint point to the nearest barrel's surface
            err = np.min([np.abs(np.hypot(pts[near, 0] - c.x, pts[near, 1] - c.y)
                                 - c.radius_m) for c in circles], axis=0)
            worst_barrel = max(worst_barrel, float(err.max()))
            barrels_seen += 1
        uv = np.round(line_pixels(det.line_mask, det.line_scale)).astype(int)
        ground = mapper.table[uv[:, 1], uv[:, 0]].astype(float)
        pts = points_to_world(ground[np.isfinite(ground[:, 0])], pose)
        pts = pts[np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1]) <= 5.0]
        err = np.min([_strip_distance(pts, line) for line in world.lines], axis=0)
        worst_line = max(worst_line, float(err.max()))
        line_points += len(pts)
    assert barrels_seen >= 5  # footprints of barrels within 5 m, over the three views
    assert line_points > 500
    assert worst_barrel <= 0.1, worst_barrel
    assert worst_line <= 0.1, worst_line


def test_nothing_is_projected_from_above_the_horizon(calibration, renderer):
    import cv2

    # orange and white painted into the sky are detected, yet put nothing on the map
    mapper = VisionMapper(VisionMapperParams(), ROBOT, calibration)
    clean = renderer.render(*POSES[0])
    hits_clean = len(mapper.ground_hits(mapper.detect(clean)))
    sky = clean.copy()
    cv2.rectangle(sky, (40, 10), (90, 70), (0, 105, 250), -1)
    cv2.line(sky, (300, 20), (600, 40), (235, 235, 235), 4)
    det = mapper.detect(sky)
    assert len(det.objects) > 3 and any(o.box[1] < 20 for o in det.objects)
    assert len(mapper.ground_hits(det)) == hits_clean

    model = CameraModel(calibration, MOUNT)
    table = model.ground_table()
    rays = model.pixel_rays()
    finite = np.isfinite(table[..., 0])
    above = rays[..., 2] >= 0
    assert above.sum() > 10_000  # the horizon is well inside this picture
    assert not (finite & above).any()
    # every projected point lies in front of the camera, on the ground, where its ray says
    t = -model.position[2] / rays[finite][:, 2]
    hit = model.position[:2] + rays[finite][:, :2] * t[:, None]
    assert np.allclose(hit, table[finite], rtol=1e-5, atol=1e-4)  # float32 table


def _pose(stamp, x, y, psi):
    return PoseEstimate(stamp=stamp, x=x, y=y, psi=psi)


def test_mapper_node_maps_barrels_and_lines(renderer, calibration, world):
    params = VisionMapperParams()
    node = VisionMapperNode(params, ROBOT, calibration).bind(Bus())
    maps = []
    node.bus.on("cspace/vision", maps.append)
    pose = POSES[0]
    for k in range(4):
        t = 0.2 * k
        node.bus.publish("pose_actual", _pose(t, *pose))
        node.bus.publish("camera/image", Image(t, renderer.render(*pose)))
        node.step(t + 0.01)
    assert node.integrated == 4 and not node.rejected
    grid: CSpaceGrid = maps[-1]
    # every barrel within 5 m of the camera is lethal at its front surface
    for c in world.barrels_at(0.0):
        if math.hypot(c.x - pose[0], c.y - pose[1]) > 5.0:
            continue
        front = (c.x - c.radius_m * 0.9, c.y)
        assert grid.cost_at(*front) == 100, (c, grid.cost_at(*front))
    # the painted lines are lethal along their length in view; open grass is free
    occupied = node.grid.occupied()
    ys, xs = np.nonzero(occupied)
    wx, wy = grid.cell_center(xs, ys)
    pts = np.column_stack([wx, wy])
    near_line = np.min([_strip_distance(pts, line) for line in world.lines], axis=0) <= 0.1
    near_barrel = np.min([np.abs(np.hypot(wx - c.x, wy - c.y) - c.radius_m)
                          for c in world.barrels_at(0.0)], axis=0) <= 0.1
    assert (near_line | near_barrel).mean() > 0.98
    assert near_line.sum() > 100
    free_cost = grid.cost_at(2.0, -1.0)  # grass between the barrels and the line
    assert 0 <= free_cost < 100


def test_averaging_keeps_what_persists_and_forgetting_clears(calibration):
    """Strokes at random places each frame fade; the stroke seen every frame stays; all of
    it is forgotten once the camera looks elsewhere."""
    import cv2

    params = dataclasses.replace(VisionMapperParams(), decay_per_s=0.5)
    mapper = VisionMapper(params, ROBOT, calibration)
    rng = np.random.default_rng(3)
    grass = np.zeros((480, 640, 3), np.uint8)
    grass[:] = (45, 125, 55)
    persistent = grass.copy()
    cv2.line(persistent, (200, 470), (330, 300), (235, 235, 235), 6)

    def on_persistent(points):
        a, b = mapper.table[470, 200], mapper.table[300, 330]
        d = b - a
        t = np.clip(((points - a) @ d) / (d @ d), 0, 1)
        return np.hypot(*(points - (a + t[:, None] * d)).T) < 0.15

    def occupied_points():
        rows, cols = np.nonzero(mapper.grid.occupied())
        g = mapper.grid
        return np.column_stack([g.origin_x + (cols + 0.5) * g.resolution_m,
                                g.origin_y + (rows + 0.5) * g.resolution_m])

    for _ in range(8):
        frame = persistent.copy()
        for _ in range(6):
            u, v = int(rng.integers(380, 600)), int(rng.integers(320, 460))
            cv2.line(frame, (u, v), (u + int(rng.integers(-40, 40)), v + 15), (235,) * 3, 3)
        mapper.integrate(Image(0.0, frame), (0.0, 0.0, 0.0))
    # the last frame's random strokes were seen and projected, yet not mapped: they fell
    # on ground seen free in the frames before
    assert (~on_persistent(mapper.last_points)).sum() > 50
    assert on_persistent(occupied_points()).all()
    for _ in range(3):
        mapper.integrate(Image(0.0, persistent), (0.0, 0.0, 0.0))
    pts = occupied_points()
    assert len(pts) > 30
    assert on_persistent(pts).mean() > 0.97  # the random strokes were averaged away
    mapper.grid.decay(params.decay_per_s * 20.0)  # 20 s unseen
    assert mapper.grid.occupied().sum() == 0


def test_bad_input_is_counted_and_skipped(calibration):
    node = VisionMapperNode(VisionMapperParams(), ROBOT, calibration).bind(Bus())
    bus = node.bus
    bus.publish("pose_actual", _pose(0.0, 0.0, 0.0, 0.0))
    bus.publish("camera/image", Image(0.0, np.zeros((100, 100, 3), np.uint8)))
    node.step(0.01)
    bus.publish("camera/image", Image(0.0, np.zeros((480, 640), np.uint8), encoding="mono8"))
    node.step(0.02)
    bus.publish("pose_actual", _pose(0.05, math.nan, 0.0, 0.0))
    node.step(0.06)
    bus.publish("camera/image", Image(-1.0, np.zeros((480, 640, 3), np.uint8)))
    node.step(0.07)
    assert node.rejected == {"image_size": 1, "encoding": 1, "bad_pose": 1,
                             "time_backwards": 1}
    assert node.integrated == 0
    assert not node.grid.known().any()


OCCLUSION = """
name: occlusion
bounds: [-1.0, -4.0, 8.0, 4.0]
walls:
  - {start: [6.0, -2.5], end: [6.0, 2.5], thickness_m: 0.2, height_m: 1.5}
circles:
  - {x: 3.0, y: 0.4}
  - {x: 7.0, y: 3.0}
"""


@pytest.fixture(scope="module")
def occlusion(calibration):
    world = world_from_text(OCCLUSION)
    return world, CameraRenderer(calibration, MOUNT, world)


def _nearest_solid(origin, d, circles, wall=True) -> np.ndarray:
    """Analytic scene classes of rays ``d`` from ``origin``: 0 sky or ground, 1 one of the
    barrels ``circles``, 2 (if ``wall``) the wall's face towards the camera (x = 5.9,
    |y| <= 2.5, 0 <= z <= 1.5)."""
    ox, oy, oz = origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -oz / d[:, 2], np.inf)
        t_wall = (5.9 - ox) / d[:, 0]
        y, z = oy + t_wall * d[:, 1], oz + t_wall * d[:, 2]
        t_wall = np.where(wall & (t_wall > 0) & (np.abs(y) <= 2.5) & (z >= 0) & (z <= 1.5),
                          t_wall, np.inf)
        t_barrel = np.full(len(d), np.inf)
        for c in circles:
            px, py = ox - c.x, oy - c.y
            a = d[:, 0] ** 2 + d[:, 1] ** 2
            b = px * d[:, 0] + py * d[:, 1]
            t = (-b - np.sqrt(b * b - a * (px * px + py * py - c.radius_m ** 2))) / a
            side = (t > 0) & (oz + t * d[:, 2] >= 0) & (oz + t * d[:, 2] <= c.height_m)
            t_cap = (c.height_m - oz) / d[:, 2]
            cap = (t_cap > 0) & ((px + t_cap * d[:, 0]) ** 2 + (py + t_cap * d[:, 1]) ** 2
                                 <= c.radius_m ** 2)
            t_barrel = np.minimum(t_barrel, np.where(side, t, np.where(cap, t_cap, np.inf)))
    t = np.column_stack([np.minimum(t_ground, 300.0), t_barrel, t_wall])
    return np.argmin(t, axis=1)


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.3, 0.2, 0.42)])
def test_barrel_occludes_wall_and_silhouettes_match_geometry(occlusion, pose):
    """Under real distortion, the barrel in front of the wall hides part of it, the wall
    hides about half of the barrel behind its end, and every pixel off a silhouette edge
    shows what the exact ray hits."""
    world, renderer = occlusion
    frame = renderer.render(*pose).astype(int)
    b, g, r = frame[..., 0], frame[..., 1], frame[..., 2]
    barrel = ((b == 0) & (r >= 140)) | ((b == g) & (g == r) & (b >= 140))  # orange, white
    wall = (b == 120) & (g == 120) & (r == 120)
    seen = np.where(barrel, 1, np.where(wall, 2, 0))

    x, y, psi = pose
    c, s = math.cos(psi), math.sin(psi)
    rays = renderer.model.pixel_rays().reshape(-1, 3)
    d = np.column_stack([c * rays[:, 0] - s * rays[:, 1], s * rays[:, 0] + c * rays[:, 1],
                         rays[:, 2]])
    px, py, pz = renderer.model.position
    origin = (x + c * px - s * py, y + s * px + c * py, pz)
    truth = _nearest_solid(origin, d, world.circles).reshape(seen.shape)
    # silhouette edges: pixels whose class differs from a 4-neighbour's
    edge = np.zeros_like(truth, dtype=bool)
    for axis in (0, 1):
        step = np.diff(truth, axis=axis) != 0
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        edge[tuple(lo)] |= step
        edge[tuple(hi)] |= step
    assert edge.mean() < 0.02
    assert (truth[~edge] == 1).sum() > 3000 and (truth[~edge] == 2).sum() > 20_000
    assert np.array_equal(seen[~edge], truth[~edge])
    # the near barrel stands in front of part of the wall: there it is the barrel that shows
    behind = (_nearest_solid(origin, d, ()).reshape(seen.shape) == 2) & (truth == 1) & ~edge
    assert behind.sum() > 500 and seen[behind].min() == 1
    # and the wall hides part of the far barrel: what is left of it is what shows
    far = _nearest_solid(origin, d, world.circles[1:]).reshape(seen.shape) == 1
    alone = _nearest_solid(origin, d, world.circles[1:], wall=False) == 1
    assert 0.2 * alone.sum() < far.sum() < 0.7 * alone.sum()
    assert barrel[far & ~edge].all()
