"""The simulated camera: the simulator's world rendered through the calibrated pinhole model.

Every pixel's ray (undistorted through the same calibration the vision mapper uses) is
computed once in ``base_link``, and so is its ground point: a frame moves those to the
robot's true pose and samples a 2 cm ground texture (grass, white painted lines), then
intersects the rays, vectorised, with the barrels (vertical cylinders with a top cap,
orange-and-white striped or plain) and the walls and boxes (vertical prisms, slab test);
what is left is sky. Solids outside the field of view are culled and the others are
intersected only inside the pixel box their projection covers, so a 640x480 frame costs
about 20 ms of CPU. Barrels are exact to the pixel and lines to the texel, which is what
lets the vision mapper be tested against the world's true geometry.
"""

from __future__ import annotations

import math

import numpy as np

from optctl.messages import Image, Status
from optctl.node import Node
from optctl.params import CameraParams, RobotProfile
from perception.vision.camera_model import CameraModel, Intrinsics, intrinsics_for
from robot_io.sim.world import World, rectangle, wall_quad

GRASS_BGR = np.array([45, 125, 55], dtype=np.float32)
LINE_BGR = np.array([235, 235, 235], dtype=np.float32)
ORANGE_BGR = np.array([0, 105, 250], dtype=np.float32)
WHITE_BGR = np.array([240, 240, 240], dtype=np.float32)
GRAY_BGR = np.array([120, 120, 120], dtype=np.float32)
COLORS = {"orange": ORANGE_BGR, "white": WHITE_BGR, "gray": GRAY_BGR}
#: an IGVC barrel, bottom to top: orange, white, orange, white, orange (fractions of height)
STRIPES = (0.0, 0.24, 0.4, 0.6, 0.76, 1.0)
TEXTURE_M = 0.02
MARGIN_M = 10.0


class GroundTexture:
    """The ground as a BGR image, 2 cm per texel: grass in 4 cm patches, painted lines."""

    def __init__(self, world: World, seed: int = 0):
        import cv2

        xmin, ymin, xmax, ymax = world.bounds
        self.x0, self.y0 = xmin - MARGIN_M, ymin - MARGIN_M
        w = int(math.ceil((xmax - xmin + 2 * MARGIN_M) / TEXTURE_M))
        h = int(math.ceil((ymax - ymin + 2 * MARGIN_M) / TEXTURE_M))
        paint = np.zeros((h, w), dtype=np.uint8)
        shift = 4  # sub-texel precision of the drawn outlines
        for line in world.lines:
            pts = (np.asarray(line.points) - (self.x0, self.y0)) / TEXTURE_M
            half = line.width_m / 2 / TEXTURE_M
            for a, b in zip(pts[:-1], pts[1:], strict=True):
                d = b - a
                n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-12) * half
                quad = np.array([a + n, b + n, b - n, a - n]) - 0.5  # texel centres
                cv2.fillPoly(paint, [np.round(quad * (1 << shift)).astype(np.int32)], 1,
                             shift=shift)
            for p in pts - 0.5:  # round joints, as a painted polyline has
                cv2.circle(paint, tuple(np.round(p * (1 << shift)).astype(int)),
                           int(round(half * (1 << shift))), 1, -1, shift=shift)
        rng = np.random.default_rng(seed)
        noise = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h // 2 + 1, w // 2 + 1)).astype(
            np.float32), (0, 0), 1.0) * 12.0
        noise = np.repeat(np.repeat(noise, 2, axis=0), 2, axis=1)[:h, :w]
        image = GRASS_BGR + noise[..., None]
        image[paint > 0] = LINE_BGR
        self.image = np.clip(image, 0, 255).astype(np.uint8)


def _sky(dz: np.ndarray) -> np.ndarray:
    """Sky colour by elevation: pale at the horizon, deeper blue above."""
    a = np.clip(dz, 0.0, 1.0)[:, None]
    return np.array([235, 215, 200], np.float32) * (1 - a) + np.array([200, 140, 90],
                                                                      np.float32) * a


class CameraRenderer:
    """Renders ``world`` as the camera on a robot at a given pose sees it.

    The camera is fixed on the robot and the ground is flat, so the ground point and its
    distance under every pixel are fixed in ``base_link``: a frame only moves them to the
    pose and samples the ground texture there (``cv2.remap``).
    """

    def __init__(self, intrinsics: Intrinsics, mount, world: World, seed: int = 0):
        self.model = CameraModel(intrinsics, mount)
        self.world = world
        self.max_distance_m = 200.0
        self.rays = self.model.pixel_rays().reshape(-1, 3)
        v, u = np.mgrid[0:intrinsics.height, 0:intrinsics.width]
        self._norm = self.model.normalized(u, v).astype(np.float32)
        self._norm_limit = np.abs(self._norm).max(axis=0)
        self.texture = GroundTexture(world, seed)
        ground = self.model.ground_points(self.rays)
        far = np.hypot(*(ground - self.model.position[:2]).T) > self.max_distance_m
        ground[far] = np.nan
        self._ground_idx = np.nonzero(np.isfinite(ground[:, 0]))[0]
        self._ground_xy = ground[self._ground_idx].astype(np.float32)
        depth = np.full(len(self.rays), np.inf, dtype=np.float32)
        dz = self.rays[self._ground_idx, 2]
        depth[self._ground_idx] = -self.model.position[2] / dz
        self._ground_depth = depth
        self._sky = np.clip(_sky(self.rays[:, 2]), 0, 255).astype(np.uint8)
        # widest horizontal bearing of any pixel's ray, from the camera's heading
        self._yaw = mount.yaw
        self._half_fov = float(np.max(np.abs(np.arctan2(self.rays[:, 1], self.rays[:, 0])
                                             - mount.yaw)))

    def render(self, x: float, y: float, psi: float, t: float = 0.0) -> np.ndarray:
        """A BGR uint8 frame for the robot at (x, y, psi) at time ``t``."""
        import cv2

        intr = self.model.intrinsics
        c, s = math.cos(psi), math.sin(psi)
        gx, gy = self._ground_xy[:, 0], self._ground_xy[:, 1]
        tex = self.texture
        n = len(gx)
        rows = -(-n // 4096)  # remap wants maps under 32767 wide: fold them into rows
        maps = np.zeros((2, rows * 4096), dtype=np.float32)
        maps[0, :n] = ((x - tex.x0) + c * gx - s * gy) / TEXTURE_M - 0.5
        maps[1, :n] = ((y - tex.y0) + s * gx + c * gy) / TEXTURE_M - 0.5
        colour = self._sky.copy()
        if n:
            sampled = cv2.remap(tex.image, maps[0].reshape(rows, 4096),
                                maps[1].reshape(rows, 4096), cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_REFLECT)
            colour[self._ground_idx] = sampled.reshape(-1, 3)[:n]
        depth = self._ground_depth.copy()
        px, py, pz = self.model.position
        origin = np.array([x + c * px - s * py, y + s * px + c * py, pz])
        for circle in self.world.barrels_at(t):
            self._cylinder(circle, origin, psi, depth, colour)
        for quad, height, bgr in self._prisms(t):
            self._prism(quad, height, bgr, origin, psi, depth, colour)
        return colour.reshape(intr.height, intr.width, 3)

    def _dirs(self, idx: np.ndarray, psi: float) -> np.ndarray:
        """World-frame ray directions of the pixels ``idx``."""
        c, s = math.cos(psi), math.sin(psi)
        r = self.rays[idx]
        return np.column_stack([c * r[:, 0] - s * r[:, 1], s * r[:, 0] + c * r[:, 1], r[:, 2]])

    def _in_view(self, cx: float, cy: float, radius: float, origin, psi: float) -> bool:
        """Cheap cull: a vertical solid within ``radius`` of (cx, cy) may be in the picture."""
        dx, dy = cx - origin[0], cy - origin[1]
        dist = math.hypot(dx, dy)
        if dist > self.max_distance_m + radius:
            return False
        if dist <= radius:
            return True
        bearing = abs(math.remainder(math.atan2(dy, dx) - psi - self._yaw, 2 * math.pi))
        return bearing <= self._half_fov + math.asin(min(1.0, radius / dist))

    def _pixel_box(self, points_world: np.ndarray, origin, psi: float):
        """Indices of the pixels inside the box the points' convex hull projects to.

        Points behind the camera are replaced by where the hull's edges cross a near plane,
        so a solid beside the camera gets the box it really covers, not the whole frame.
        """
        c, s = math.cos(psi), math.sin(psi)
        rel = points_world - origin
        base = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1],
                                rel[:, 2]]) + self.model.position
        cam = (base - self.model.position) @ self.model.rotation
        near = 0.01
        front = cam[:, 2] >= near
        if not front.any():
            return None
        if not front.all():
            i, j = np.nonzero(front[:, None] & ~front[None, :])
            a = ((near - cam[i, 2]) / (cam[j, 2] - cam[i, 2]))[:, None]
            cam = np.vstack([cam[front], cam[i] + a * (cam[j] - cam[i])])
            base = cam @ self.model.rotation.T + self.model.position
        intr = self.model.intrinsics
        norm = cam[:, :2] / cam[:, 2:3]
        if np.any(np.abs(norm) > 1.2 * self._norm_limit):
            # beyond the calibrated field the distortion polynomial may fold back: select
            # the pixels whose undistorted coordinates fall inside the normalized box
            lo, hi = norm.min(axis=0), norm.max(axis=0)
            n = self._norm
            return np.nonzero((n[:, 0] >= lo[0]) & (n[:, 0] <= hi[0]) & (n[:, 1] >= lo[1])
                              & (n[:, 1] <= hi[1]))[0]
        uv, _ = self.model.project(base)
        u0 = max(0, int(math.floor(uv[:, 0].min())) - 2)
        v0 = max(0, int(math.floor(uv[:, 1].min())) - 2)
        u1 = min(intr.width, int(math.ceil(uv[:, 0].max())) + 3)
        v1 = min(intr.height, int(math.ceil(uv[:, 1].max())) + 3)
        if u0 >= u1 or v0 >= v1:
            return None
        vv, uu = np.mgrid[v0:v1, u0:u1]
        return (vv * intr.width + uu).ravel()

    # -- solids ---------------------------------------------------------------------------
    def _prisms(self, t: float):
        for wall in self.world.walls:
            yield wall_quad(wall), wall.height_m, GRAY_BGR
        for box in self.world.boxes:
            yield (rectangle(box.x, box.y, box.size[0], box.size[1], box.yaw), box.height_m,
                   COLORS.get(box.color, GRAY_BGR))
        for m, mx, my in self.world.dynamic_at(t):
            if m.shape == "box":
                yield (rectangle(mx, my, m.size[0], m.size[1], m.yaw), m.height_m,
                       COLORS.get(m.color, GRAY_BGR))

    def _cylinder(self, circle, origin, psi, depth, colour) -> None:
        cx, cy, r, h = circle.x, circle.y, circle.radius_m, circle.height_m
        if not self._in_view(cx, cy, r * 1.05, origin, psi):
            return
        a = np.linspace(0, 2 * math.pi, 24, endpoint=False)
        ring = np.column_stack([cx + r * 1.05 * np.cos(a), cy + r * 1.05 * np.sin(a)])
        corners = np.vstack([np.column_stack([ring, np.zeros(24)]),
                             np.column_stack([ring, np.full(24, h)])])
        idx = self._pixel_box(corners, origin, psi)
        if idx is None:
            return
        d = self._dirs(idx, psi)
        ox, oy = origin[0] - cx, origin[1] - cy
        qa = d[:, 0] ** 2 + d[:, 1] ** 2
        qb = 2 * (ox * d[:, 0] + oy * d[:, 1])
        qc = ox * ox + oy * oy - r * r
        disc = qb * qb - 4 * qa * qc
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = (-qb - np.sqrt(disc)) / (2 * qa)
        z_side = origin[2] + t_side * d[:, 2]
        side = (disc >= 0) & (t_side > 0) & (z_side >= 0) & (z_side <= h)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_cap = (h - origin[2]) / d[:, 2]
        px, py = ox + t_cap * d[:, 0], oy + t_cap * d[:, 1]
        cap = (t_cap > 0) & (px * px + py * py <= r * r) & ~side
        t_hit = np.where(side, t_side, np.where(cap, t_cap, np.inf))
        win = t_hit < depth[idx]
        if not win.any():
            return
        sel = idx[win]
        depth[sel] = t_hit[win]
        base = COLORS.get(circle.color, ORANGE_BGR)
        out = np.broadcast_to(base, (len(sel), 3)).copy()
        if circle.color == "orange":
            band = np.searchsorted(STRIPES, np.clip(z_side[win] / max(h, 1e-9), 0, 1),
                                   side="right") - 1
            white = side[win] & (band % 2 == 1)
            out[white] = WHITE_BGR
        # a little Lambertian shading across the barrel, as the sun gives
        hx, hy = ox + t_hit[win] * d[win, 0], oy + t_hit[win] * d[win, 1]
        shade = np.where(side[win], 0.8 + 0.2 * (hx * 0.6 + hy * 0.8) / r, 1.0)
        colour[sel] = np.clip(out * shade[:, None].astype(np.float32), 0, 255)

    def _prism(self, quad, height, bgr, origin, psi, depth, colour) -> None:
        centre = quad.mean(axis=0)
        reach = float(np.max(np.hypot(*(quad - centre).T)))
        if not self._in_view(centre[0], centre[1], reach, origin, psi):
            return
        corners = np.vstack([np.column_stack([quad, np.zeros(4)]),
                             np.column_stack([quad, np.full(4, height)])])
        idx = self._pixel_box(corners, origin, psi)
        if idx is None:
            return
        d = self._dirs(idx, psi)
        ex = quad[1] - quad[0]
        ey = quad[3] - quad[0]
        lx, ly = np.linalg.norm(ex), np.linalg.norm(ey)
        ux, uy = ex / lx, ey / ly
        o = origin[:2] - centre
        ro = np.array([o @ ux, o @ uy, origin[2] - height / 2])
        rd = np.column_stack([d[:, :2] @ ux, d[:, :2] @ uy, d[:, 2]])
        half = np.array([lx / 2, ly / 2, height / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - ro) / rd
            t2 = (half - ro) / rd
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_near <= t_far) & (t_near > 0)
        t_hit = np.where(hit, t_near, np.inf)
        win = t_hit < depth[idx]
        sel = idx[win]
        depth[sel] = t_hit[win]
        colour[sel] = bgr


class SimCamera(Node):
    """Simulated camera driver: renders the true robot pose (``model.state``) at its rate.

    Same output as :class:`robot_io.camera.CameraDriver`: ``Image`` on ``topic`` stamped
    with the simulated clock, and a latched status on ``topic + "/status"``.
    """

    def __init__(self, params: CameraParams, profile: RobotProfile, world: World, model, *,
                 topic: str = "camera/image", name: str = "sim_camera", seed: int = 0,
                 intrinsics: Intrinsics | None = None):
        super().__init__(name, rate_hz=params.rate_hz)
        self.params = params
        self.model = model
        intrinsics = intrinsics or intrinsics_for(params)
        self.renderer = CameraRenderer(intrinsics, profile.camera_mount, world, seed)
        self.frame_id = name
        self.out = self.advertise(topic)
        self.status_out = self.advertise(topic + "/status", latched=True)
        self.frames = 0

    def step(self, now: float) -> None:
        s = self.model.state
        frame = self.renderer.render(s.x, s.y, s.psi, now)
        self.out.publish(Image(stamp=now, data=frame, frame_id=self.frame_id))
        self.frames += 1
        if self.frames == 1:
            self.status_out.publish(Status(now, self.name, "streaming", "simulated",
                                           (("frames", self.frames),)))
