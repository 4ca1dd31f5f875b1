"""The simulated camera: the simulator's world rendered through the calibrated pinhole model.

Every pixel's ray (undistorted through the same calibration the vision mapper uses) is
computed once in ``base_link``, and so is its ground point. A frame turns them to the
robot's true pose; numba kernels intersect the rays with the barrels (vertical cylinders
with a top cap, orange-and-white striped or plain) and the walls and boxes (vertical
prisms, slab test), keeping the nearest hit, and give every other pixel its texel of a
2 cm ground texture (grass, white painted lines) or sky. The work is cut by 16x16-pixel
tiles: a solid is intersected only in the tiles its outline overlaps (its hull projected
onto the undistorted image plane, so exact under any distortion), nearest solid first,
skipping tiles already filled by something nearer; so a 640x480 frame costs 3-4 ms of
CPU, open course or walls filling the view, most of it the ground texture's memory
traffic. Barrels are exact to the pixel and lines to the texel, which is what lets the
vision mapper be tested against the world's true geometry.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

from optctl.core.camera_model import CameraModel, CameraParams, Intrinsics, intrinsics_for
from optctl.core.messages import Image, Status
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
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
TILE_PX = 16
#: a barrel's outline: the prism over a 24-gon around it, wide enough to contain it
RING_SIDES = 24
RING_SCALE = 1.05
#: solids are clipped to this depth (m, optical axis) in front of the camera
NEAR_M = 0.01
#: slack of a tile's extent on the image plane, far above the rounding of the rays
TILE_SLACK = 1e-6
CYLINDER, PRISM = 0, 1
# a solid is one row of parameters: kind, centre x, y, reach (m, from the centre),
# height, b, g, r, then a barrel's radius and striped flag, or a prism's unit axes
# (ux, uy), (vx, vy) and half extents along them
KIND, CX, CY, REACH, HEIGHT, B, G, R = range(8)
RADIUS, STRIPED = 8, 9
UX, UY, VX, VY, HALF_U, HALF_V = 8, 9, 10, 11, 12, 13
ROW_LEN = 14


class GroundTexture:
    """The ground as a BGR image, 2 cm per texel: grass in 4 cm patches, painted lines."""

    def __init__(self, world: World, seed: int = 0):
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


# -- kernels ----------------------------------------------------------------------------------
# Rays are three float64 arrays (base_link), ``depth`` the float32 distance of the nearest
# hit so far (ground distance or inf before any solid) and ``col`` the packed BGR colour of
# a solid's hit (bit 24 set) or 0. The per-pixel loops are branch-free so that they
# vectorise.

@njit(cache=True, nogil=True)
def _pack(b, g, r, shade):
    """BGR (float32 channels times float32 ``shade``, clipped, truncated) with bit 24 set."""
    lo, hi = np.float32(0.0), np.float32(255.0)
    return (np.uint32(min(max(b * shade, lo), hi))
            | np.uint32(min(max(g * shade, lo), hi)) << np.uint32(8)
            | np.uint32(min(max(r * shade, lo), hi)) << np.uint32(16) | np.uint32(1 << 24))


@njit(cache=True, nogil=True, error_model="numpy")
def _cylinder_tile(rx, ry, rz, c, s, origin, row, width, tile, depth, col):
    """A barrel's side, then its top cap, over the pixels of one tile."""
    ox, oy, oz = origin[0] - row[CX], origin[1] - row[CY], origin[2]
    r, h, striped = row[RADIUS], row[HEIGHT], row[STRIPED] != 0.0
    qc = ox * ox + oy * oy - r * r
    hh = max(h, 1e-9)
    bgr = np.float32(row[B]), np.float32(row[G]), np.float32(row[R])
    white = np.float32(WHITE_BGR[0]), np.float32(WHITE_BGR[1]), np.float32(WHITE_BGR[2])
    plain = _pack(*bgr, np.float32(1.0))
    for v in range(tile[1], tile[3]):
        a, e = v * width + tile[0], v * width + tile[2]
        x_, y_, z_, dep, cl = rx[a:e], ry[a:e], rz[a:e], depth[a:e], col[a:e]
        for k in range(e - a):
            d0 = c * x_[k] - s * y_[k]
            d1 = s * x_[k] + c * y_[k]
            d2 = z_[k]
            qa = d0 * d0 + d1 * d1
            qb = 2 * (ox * d0 + oy * d1)
            disc = qb * qb - 4 * qa * qc
            t_side = (-qb - math.sqrt(max(disc, 0.0))) / (2 * qa)
            z = oz + t_side * d2
            side = (disc >= 0) & (t_side > 0) & (z >= 0) & (z <= h)
            t_cap = (h - oz) / d2
            px, py = ox + t_cap * d0, oy + t_cap * d1
            cap = (t_cap > 0) & (px * px + py * py <= r * r)
            t = t_side if side else (t_cap if cap else math.inf)
            # a little Lambertian shading across the barrel, as the sun gives
            hx, hy = ox + t * d0, oy + t * d1
            shade = np.float32(0.8 + 0.2 * (hx * 0.6 + hy * 0.8) / r)
            f = z / hh  # the stripe: how many of STRIPES[1:] are at or below f
            band = (f >= STRIPES[1]) + (f >= STRIPES[2]) + (f >= STRIPES[3]) \
                + (f >= STRIPES[4]) + (f >= STRIPES[5])
            paint = white if striped & (band % 2 == 1) else bgr
            lit = _pack(paint[0], paint[1], paint[2], shade)
            win = t < dep[k]
            dep[k] = np.float32(t) if win else dep[k]
            cl[k] = (lit if side else plain) if win else cl[k]


@njit(cache=True, nogil=True, error_model="numpy")
def _prism_tile(rx, ry, rz, c, s, origin, row, width, tile, depth, col):
    """A wall or box over the pixels of one tile: slab test in the prism's own axes; a slab
    whose bounds are NaN (the ray in its plane) is skipped."""
    ox, oy = origin[0] - row[CX], origin[1] - row[CY]
    ux, uy, vx, vy = row[UX], row[UY], row[VX], row[VY]
    ro0, ro1 = ox * ux + oy * uy, ox * vx + oy * vy
    ro2, half2 = origin[2] - row[HEIGHT] / 2, row[HEIGHT] / 2
    lo0, hi0 = -row[HALF_U] - ro0, row[HALF_U] - ro0
    lo1, hi1 = -row[HALF_V] - ro1, row[HALF_V] - ro1
    lo2, hi2 = -half2 - ro2, half2 - ro2
    packed = _pack(np.float32(row[B]), np.float32(row[G]), np.float32(row[R]),
                   np.float32(1.0))
    for v in range(tile[1], tile[3]):
        a, e = v * width + tile[0], v * width + tile[2]
        x_, y_, z_, dep, cl = rx[a:e], ry[a:e], rz[a:e], depth[a:e], col[a:e]
        for k in range(e - a):
            d0 = c * x_[k] - s * y_[k]
            d1 = s * x_[k] + c * y_[k]
            t_near, t_far = -math.inf, math.inf
            for lo, hi, rd in ((lo2, hi2, z_[k]), (lo0, hi0, d0 * ux + d1 * uy),
                               (lo1, hi1, d0 * vx + d1 * vy)):
                t1, t2 = lo / rd, hi / rd
                ok = (t1 == t1) & (t2 == t2)
                t_near = max(t_near, min(t1, t2)) if ok else t_near
                t_far = min(t_far, max(t1, t2)) if ok else t_far
            win = (t_near <= t_far) & (t_near > 0) & (t_near < dep[k])
            dep[k] = np.float32(t_near) if win else dep[k]
            cl[k] = packed if win else cl[k]


@njit(cache=True, nogil=True)
def _outline(base, n, height, origin, c, s, rotation, hull):
    """The image-plane outline of the vertical prism over ``base[:n]`` (world x, y) from
    z = 0 to ``height``: its convex hull, clipped NEAR_M in front of the camera, in
    undistorted normalized coordinates, counter-clockwise into ``hull``; returns its
    vertex count (0: all behind the camera)."""
    cam = np.empty((2 * n, 3))
    for k in range(2 * n):
        rel = (base[k % n, 0] - origin[0], base[k % n, 1] - origin[1],
               (height if k >= n else 0.0) - origin[2])
        b = (c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])
        for j in range(3):  # optical <- base_link
            cam[k, j] = b[0] * rotation[0, j] + b[1] * rotation[1, j] + b[2] * rotation[2, j]
    pts = np.empty((5 * n, 2))
    m = 0
    for k in range(2 * n):
        if cam[k, 2] >= NEAR_M:
            pts[m, 0], pts[m, 1] = cam[k, 0] / cam[k, 2], cam[k, 1] / cam[k, 2]
            m += 1
    for k in range(3 * n):  # the edges: bottom ring, top ring, uprights
        i = k % n + (n if n <= k < 2 * n else 0)
        j = (k + 1) % n + (n if n <= k < 2 * n else 0) if k < 2 * n else k % n + n
        if (cam[i, 2] >= NEAR_M) != (cam[j, 2] >= NEAR_M):
            a = (NEAR_M - cam[i, 2]) / (cam[j, 2] - cam[i, 2])
            pts[m, 0] = (cam[i, 0] + a * (cam[j, 0] - cam[i, 0])) / NEAR_M
            pts[m, 1] = (cam[i, 1] + a * (cam[j, 1] - cam[i, 1])) / NEAR_M
            m += 1
    if m == 0:
        return 0
    # Andrew's monotone chain over the points sorted by x, then y (insertion sort: few)
    for k in range(1, m):
        x, y = pts[k, 0], pts[k, 1]
        j = k
        while j > 0 and (pts[j - 1, 0] > x or (pts[j - 1, 0] == x and pts[j - 1, 1] > y)):
            pts[j, 0], pts[j, 1] = pts[j - 1, 0], pts[j - 1, 1]
            j -= 1
        pts[j, 0], pts[j, 1] = x, y
    size = 0
    lower = 2
    for q in range(2 * m - 1):  # the lower chain left to right, then the upper one back
        if q == m:
            lower = size + 1
        x, y = pts[min(q, 2 * m - 2 - q), 0], pts[min(q, 2 * m - 2 - q), 1]
        while size >= lower and ((hull[size - 1, 0] - hull[size - 2, 0])
                                 * (y - hull[size - 2, 1])
                                 - (hull[size - 1, 1] - hull[size - 2, 1])
                                 * (x - hull[size - 2, 0])) <= 0:
            size -= 1  # not a left turn
        hull[size, 0], hull[size, 1] = x, y
        size += 1
    return max(size - 1, 1)


@njit(cache=True, nogil=True)
def _overlaps(hull, m, lo_x, lo_y, hi_x, hi_y, box):
    """Whether the image-plane box (x0, y0, x1, y1) meets the convex outline ``hull[:m]``
    (bounding box ``lo``-``hi``): no axis of either separates them."""
    if box[2] < lo_x or box[0] > hi_x or box[3] < lo_y or box[1] > hi_y:
        return False
    for e in range(m if m >= 3 else 0):
        ax, ay = hull[e, 0], hull[e, 1]
        nx, ny = hull[(e + 1) % m, 1] - ay, ax - hull[(e + 1) % m, 0]  # outward normal
        qx = box[0] if nx > 0 else box[2]
        qy = box[1] if ny > 0 else box[3]
        if nx * (qx - ax) + ny * (qy - ay) > 0:
            return False
    return True


@njit(cache=True, nogil=True)
def _nearest(row, origin):
    """A lower bound on the distance from the camera to any point of the solid."""
    ox, oy = origin[0] - row[CX], origin[1] - row[CY]
    if row[KIND] == CYLINDER:
        flat = max(math.hypot(ox, oy) - row[RADIUS], 0.0)
    else:
        flat = math.hypot(max(abs(ox * row[UX] + oy * row[UY]) - row[HALF_U], 0.0),
                          max(abs(ox * row[VX] + oy * row[VY]) - row[HALF_V], 0.0))
    return math.hypot(flat, max(origin[2] - row[HEIGHT], 0.0)) * (1 - 1e-9)


@njit(cache=True, nogil=True)
def _reflect(p, n):
    """``cv2.BORDER_REFLECT`` of index ``p`` into [0, n)."""
    if 0 <= p < n:
        return p
    q = p % (2 * n)
    return q if q < n else 2 * n - 1 - q


@njit(cache=True, nogil=True, error_model="numpy")
def _solids(rx, ry, rz, c, s, origin, rotation, max_distance, rows, bases, sides, width,
            tiles, tile_box, tile_far, ground_depth):
    """The packed colour of the nearest solid under each pixel (0: none), solids taken
    nearest first, each in the tiles it may win.

    A tile is skipped when the solid's outline misses it or when everything in it is
    already nearer than the solid can be (``tile_far``, the tile's farthest depth).
    """
    far = tile_far.copy()
    touched = np.zeros(len(tiles), np.bool_)
    depth = np.empty_like(ground_depth)  # set from the ground's in the tiles touched
    col = np.zeros(len(ground_depth), np.uint32)
    near = np.empty(len(rows))
    order = np.arange(len(rows))
    for k in range(len(rows)):  # insertion sort, nearest first; ties keep their order
        near[k] = _nearest(rows[k], origin)
        j = k
        while j > 0 and near[order[j - 1]] > near[k]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    hull = np.empty((10 * bases.shape[1] + 2, 2))
    for k in order:
        row = rows[k]
        if math.hypot(row[CX] - origin[0], row[CY] - origin[1]) > max_distance + row[REACH]:
            continue
        m = _outline(bases[k], sides[k], row[HEIGHT], origin, c, s, rotation, hull)
        if m == 0:
            continue
        lo_x, lo_y, hi_x, hi_y = hull[0, 0], hull[0, 1], hull[0, 0], hull[0, 1]
        for q in range(1, m):
            lo_x, hi_x = min(lo_x, hull[q, 0]), max(hi_x, hull[q, 0])
            lo_y, hi_y = min(lo_y, hull[q, 1]), max(hi_y, hull[q, 1])
        for t in range(len(tiles)):
            if far[t] <= near[k] or not _overlaps(hull, m, lo_x, lo_y, hi_x, hi_y,
                                                  tile_box[t]):
                continue
            tile = tiles[t]
            if not touched[t]:
                touched[t] = True
                for v in range(tile[1], tile[3]):
                    for i in range(v * width + tile[0], v * width + tile[2]):
                        depth[i] = ground_depth[i]
            if row[KIND] == CYLINDER:
                _cylinder_tile(rx, ry, rz, c, s, origin, row, width, tile, depth, col)
            else:
                _prism_tile(rx, ry, rz, c, s, origin, row, width, tile, depth, col)
            top = np.float32(0.0)
            for v in range(tile[1], tile[3]):
                for i in range(v * width + tile[0], v * width + tile[2]):
                    top = max(top, depth[i])
            far[t] = top
    return col


@njit(cache=True, nogil=True, error_model="numpy")
def _compose(col, ground, ground_xy, sky, texture, c, s, tx, ty, out):
    """Solid colour where a solid won, else the ground texel, else sky, into ``out``.

    The texel is the one ``cv2.remap`` picks from float32 maps (nearest, border reflected):
    the same float32 arithmetic, rounded half to even; ``tx``, ``ty`` is the robot's
    position from the texture's corner (m).
    """
    cf, sf, step, half = np.float32(c), np.float32(s), np.float32(TEXTURE_M), np.float32(0.5)
    txf, tyf = np.float32(tx), np.float32(ty)
    texel = np.empty((2, len(col)), np.int32)
    for i in range(len(col)):  # branch-free: vectorises
        gx, gy = ground_xy[0, i], ground_xy[1, i]
        texel[0, i] = np.int32(np.rint((txf + cf * gx - sf * gy) / step - half))
        texel[1, i] = np.int32(np.rint((tyf + sf * gx + cf * gy) / step - half))
    th, tw = texture.shape[0], texture.shape[1]
    for i in range(len(col)):
        if col[i]:
            out[i, 0] = col[i] & 255
            out[i, 1] = (col[i] >> 8) & 255
            out[i, 2] = (col[i] >> 16) & 255
        elif ground[i]:
            u, v = _reflect(texel[0, i], tw), _reflect(texel[1, i], th)
            out[i, 0], out[i, 1], out[i, 2] = texture[v, u, 0], texture[v, u, 1], \
                texture[v, u, 2]
        else:
            out[i, 0], out[i, 1], out[i, 2] = sky[i, 0], sky[i, 1], sky[i, 2]


def _stack(solids: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solids as the kernel takes them: parameter rows, outline bases, corner counts."""
    if not solids:
        return np.zeros((0, ROW_LEN)), np.zeros((0, RING_SIDES, 2)), np.zeros(0, np.int64)
    rows, bases, sides = zip(*solids, strict=True)
    return np.array(rows), np.array(bases), np.array(sides, np.int64)


class CameraRenderer:
    """Renders ``world`` as the camera on a robot at a given pose sees it.

    The camera is fixed on the robot and the ground is flat, so the ray, ground point and
    ground distance under every pixel are fixed in ``base_link``, and so is each tile's
    extent on the image plane: a frame only turns them to the pose. The kernels release
    the GIL, so the other nodes of a threaded executor run meanwhile.
    """

    def __init__(self, intrinsics: Intrinsics, mount, world: World, seed: int = 0):
        self.model = CameraModel(intrinsics, mount)
        self.world = world
        self.max_distance_m = 200.0
        self.rays = self.model.pixel_rays().reshape(-1, 3)
        self._rx, self._ry, self._rz = (np.ascontiguousarray(self.rays[:, k]) for k in range(3))
        self.texture = GroundTexture(world, seed)
        ground = self.model.ground_points(self.rays)
        far = np.hypot(*(ground - self.model.position[:2]).T) > self.max_distance_m
        ground[far] = np.nan
        below = np.isfinite(ground[:, 0])
        ground[~below] = 0.0
        self._ground = below
        self._ground_xy = np.ascontiguousarray(ground.T, dtype=np.float32)
        depth = np.full(len(self.rays), np.inf, dtype=np.float32)
        depth[below] = -self.model.position[2] / self.rays[below, 2]
        self._ground_depth = depth
        self._sky = np.clip(_sky(self.rays[:, 2]), 0, 255).astype(np.uint8)
        self._tiles, self._tile_box, self._tile_far = self._tiling(intrinsics)
        a = np.linspace(0, 2 * math.pi, RING_SIDES, endpoint=False)
        self._ring = RING_SCALE * np.column_stack([np.cos(a), np.sin(a)])
        static = [self._barrel(c.x, c.y, c.radius_m, c.height_m, c.color)
                  for c in world.circles]
        static += [self._prism(wall_quad(w), w.height_m, GRAY_BGR) for w in world.walls]
        static += [self._prism(rectangle(b.x, b.y, b.size[0], b.size[1], b.yaw), b.height_m,
                               COLORS.get(b.color, GRAY_BGR)) for b in world.boxes]
        self._static = _stack(static)

    def _tiling(self, intr: Intrinsics):
        """Tiles (u0, v0, u1, v1), their extents on the undistorted image plane (x0, y0,
        x1, y1, with slack) and the farthest ground distance in each (inf: sky in it)."""
        cam = self.rays @ self.model.rotation  # optical frame: the rays' image-plane points
        norm = (cam[:, :2] / cam[:, 2:]).reshape(intr.height, intr.width, 2)
        depth = self._ground_depth.reshape(intr.height, intr.width)
        tiles, boxes, far = [], [], []
        for v0 in range(0, intr.height, TILE_PX):
            for u0 in range(0, intr.width, TILE_PX):
                v1, u1 = min(v0 + TILE_PX, intr.height), min(u0 + TILE_PX, intr.width)
                n = norm[v0:v1, u0:u1].reshape(-1, 2)
                tiles.append((u0, v0, u1, v1))
                boxes.append((*(n.min(axis=0) - TILE_SLACK), *(n.max(axis=0) + TILE_SLACK)))
                far.append(depth[v0:v1, u0:u1].max())
        return (np.array(tiles, np.int64), np.array(boxes, np.float64),
                np.array(far, np.float32))

    def render(self, x: float, y: float, psi: float, t: float = 0.0) -> np.ndarray:
        """A BGR uint8 frame for the robot at (x, y, psi) at time ``t``."""
        intr = self.model.intrinsics
        c, s = math.cos(psi), math.sin(psi)
        px, py, pz = self.model.position
        origin = np.array([x + c * px - s * py, y + s * px + c * py, pz])
        moving = self._moving(t)
        rows, bases, sides = (self._static if not moving else
                              (np.concatenate([a, b]) for a, b in zip(
                                  self._static, _stack(moving), strict=True)))
        col = _solids(self._rx, self._ry, self._rz, c, s, origin, self.model.rotation,
                      self.max_distance_m, rows, bases, sides, intr.width, self._tiles,
                      self._tile_box, self._tile_far, self._ground_depth)
        out = np.empty((len(self.rays), 3), np.uint8)
        tex = self.texture
        _compose(col, self._ground, self._ground_xy, self._sky, tex.image, c, s,
                 x - tex.x0, y - tex.y0, out)
        return out.reshape(intr.height, intr.width, 3)

    # -- solids: (parameter row, outline base padded to RING_SIDES corners, corner count) ---
    def _barrel(self, x, y, radius, height, color):
        row = np.zeros(ROW_LEN)
        row[[CX, CY, REACH, HEIGHT, RADIUS, STRIPED]] = (x, y, RING_SCALE * radius, height,
                                                         radius, color == "orange")
        row[[B, G, R]] = COLORS.get(color, ORANGE_BGR)
        row[KIND] = CYLINDER
        return row, (x, y) + radius * self._ring, RING_SIDES

    @staticmethod
    def _prism(quad, height, bgr):
        centre = quad.mean(axis=0)
        ex, ey = quad[1] - quad[0], quad[3] - quad[0]
        lx, ly = np.linalg.norm(ex), np.linalg.norm(ey)
        # a side of no length (a wall of no thickness) still gets its axis, so that its slab
        # is a plane rather than no bound at all
        ux = (ex / lx if lx > 0 else np.array([ey[1], -ey[0]]) / ly if ly > 0
              else np.array([1.0, 0.0]))
        uy = ey / ly if ly > 0 else np.array([-ux[1], ux[0]])
        row = np.zeros(ROW_LEN)
        row[[KIND, CX, CY, REACH, HEIGHT]] = (PRISM, *centre,
                                              np.max(np.hypot(*(quad - centre).T)), height)
        row[[B, G, R]] = bgr
        row[[UX, UY]], row[[VX, VY]] = ux, uy
        row[[HALF_U, HALF_V]] = lx / 2, ly / 2
        base = np.zeros((RING_SIDES, 2))
        base[:4] = quad
        return row, base, 4

    def _moving(self, t: float):
        out = []
        for m, mx, my in self.world.dynamic_at(t):
            if m.shape == "circle":
                out.append(self._barrel(mx, my, m.radius_m, m.height_m, m.color))
            elif m.shape == "box":
                out.append(self._prism(rectangle(mx, my, m.size[0], m.size[1], m.yaw),
                                       m.height_m, COLORS.get(m.color, GRAY_BGR)))
        return out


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
        self.out = self.advertise(topic, Image)
        self.status_out = self.advertise(topic + "/status", Status, latched=True)
        self.frames = 0

    def step(self, now: float) -> None:
        s = self.model.state_at(now)
        frame = self.renderer.render(s.x, s.y, s.psi, now)
        self.out.publish(Image(stamp=now, data=frame, frame_id=self.frame_id))
        self.frames += 1
        if self.frames == 1:
            self.status_out.publish(Status(now, self.name, "streaming", "simulated",
                                           (("frames", self.frames),)))
