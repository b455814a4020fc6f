"""Numba ray caster for the eNavi world: radiance images for the event sensor and the RGB camera.

The world is 2.5-D: a flat floor and ceiling, full-height walls (line segments), and upright
prisms standing on the floor or floating above it: furniture (oriented boxes), the person's body
parts (vertical cylinders) and head (a sphere). A camera at height ``camera_z_m`` looks
horizontally (no pitch, no roll), so every image column is one horizontal ray direction. The
render is two passes:

1. per column: intersect the column's ray with every wall (the nearest one ends the ray) and every
   prism (entry and exit depth, texture coordinate, shading at the entry face);
2. per column again, painting: the ceiling above the wall's top edge, the wall, the floor below
   its bottom edge, then each prism's side and visible cap far to near (the depth intervals of
   disjoint convex prisms along one ray do not overlap, so the painter's order is exact), then
   the head sphere and calibration boards pixel by pixel with a depth test. Every surface is
   shaded and textured bilinearly on the mip level that matches the pixel's footprint.

Depth ``t`` is measured along the optical axis (the ray direction is unnormalised with unit
forward component), so the pinhole projection is exact. Pixel centres sit at integer coordinates
(OpenCV's convention); column ``u`` looks along ``(1, (cx - u) / fx)`` in the camera frame (x
forward, y left) and row ``v`` rises with slope ``(cy - v) / fy``.

Real cameras with roll, other intrinsics or a principal point elsewhere are exact homographies of
such an ideal image when they share its optical centre (the beam splitter): see
:mod:`enavi_sim.rig`.

Output values are linear radiance in units of "albedo times irradiance": a white surface facing
the light is about 1. The camera models scale them by the scene illumination.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import numpy.typing as npt

from enavi_sim.textures import MIP_LEVELS, TEXTURE_SIZE, TextureAtlas

__all__ = [
    "BOARD_FIELDS",
    "PRISM_BOX",
    "PRISM_CYLINDER",
    "PRISM_FIELDS",
    "SPHERE_FIELDS",
    "WALL_FIELDS",
    "CameraView",
    "RenderScratch",
    "SceneArrays",
    "render",
]

WALL_FIELDS = 8
"""Wall rows: x0, y0, x1, y1, texture id, shade, texture u offset (m), unused."""
PRISM_FIELDS = 12
"""Prism rows: kind, cx, cy, half-length or radius, half-width, cos yaw, sin yaw, z0, z1,
side texture id, cap texture id, u reference angle (cylinders: the body's heading)."""
SPHERE_FIELDS = 6
"""Sphere rows: cx, cy, cz, radius, texture id, u reference angle."""
BOARD_FIELDS = 14
"""Board rows: origin xyz, u axis xyz (unit), v axis xyz (unit), squares along u, squares along v,
square size m, lit (1) or dark (0), margin m."""
PRISM_BOX = 0.0
PRISM_CYLINDER = 1.0
MAX_CANDIDATES = 16
"""Prisms considered per column (nearest first); more are ignored."""

AMBIENT = 0.55
DIFFUSE = 0.45
_LIGHT = np.array([0.4, 0.3, 0.87]) / np.linalg.norm([0.4, 0.3, 0.87])
LIGHT_DIRECTION = (float(_LIGHT[0]), float(_LIGHT[1]), float(_LIGHT[2]))
"""Unit vector towards the (distant) room light; with AMBIENT + DIFFUSE * max(0, n.l) shading."""

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]


def surface_shade(normal_x: float, normal_y: float, normal_z: float) -> float:
    """Relative irradiance of a surface with this unit normal (the renderer's shading law)."""
    lit = normal_x * LIGHT_DIRECTION[0] + normal_y * LIGHT_DIRECTION[1] + normal_z * LIGHT_DIRECTION[2]
    return AMBIENT + DIFFUSE * max(0.0, lit)


@dataclasses.dataclass(frozen=True)
class SceneArrays:
    """The static part of a scene, packed for the kernels.

    Attributes:
        walls: (Nw, WALL_FIELDS) float64.
        prisms: (Np, PRISM_FIELDS) float64 static prisms (furniture).
        floor_texture: texture id of the floor.
        ceiling_texture: texture id of the ceiling.
        ceiling_m: ceiling height, m.
        atlas: the textures the ids refer to.
    """

    walls: FloatArray
    prisms: FloatArray
    floor_texture: int
    ceiling_texture: int
    ceiling_m: float
    atlas: TextureAtlas


@dataclasses.dataclass(frozen=True)
class CameraView:
    """An ideal (no pitch, no roll) pinhole camera placed in the world.

    Attributes:
        x_m: optical centre x in the map frame, m.
        y_m: optical centre y, m.
        yaw_rad: viewing direction, counter-clockwise from the map x axis.
        z_m: optical centre height above the floor, m.
        fx: focal length in pixels (columns).
        fy: focal length in pixels (rows).
        cx: principal point column (pixel centres at integers).
        cy: principal point row.
        width: image width, pixels.
        height: image height, pixels.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    z_m: float
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class RenderScratch:
    """Per-camera buffers reused between renders (column hits), to avoid reallocating them.

    Args:
        width: image width the buffers serve.
    """

    def __init__(self, width: int) -> None:
        self.width = width
        self.wall = np.zeros((width, 4), np.float64)  # t, u (m), texture id, shade
        self.count = np.zeros(width, np.int64)
        # per candidate: t_in, t_out, u (m), shade, prism index
        self.candidates = np.zeros((width, MAX_CANDIDATES, 5), np.float64)
        self.sphere_flags = np.zeros((width, 4), np.uint8)


def render(
    view: CameraView,
    scene: SceneArrays,
    dynamic_prisms: FloatArray,
    spheres: FloatArray,
    boards: FloatArray,
    out: Float32Array,
    scratch: RenderScratch,
) -> Float32Array:
    """Render one image into ``out``.

    Args:
        view: the camera.
        scene: walls, furniture, floor and ceiling.
        dynamic_prisms: (N, PRISM_FIELDS) prisms that move (the person's limbs and body).
        spheres: (M, SPHERE_FIELDS) spheres (the person's head), at most 4.
        boards: (K, BOARD_FIELDS) planar checkerboards (calibration episodes), else (0, 14).
        out: (width, height, C) float32, column-major (``out[u, v]`` is column u, row v: the
            renderer paints column by column); C = 1 renders luminance, C = 3 linear RGB.
        scratch: buffers for ``view.width`` columns.

    Returns:
        ``out``, filled.
    """
    if out.shape[0] != view.width or out.shape[1] != view.height or out.shape[2] not in (1, 3):
        msg = f"output buffer {out.shape} does not fit a {view.width}x{view.height} view"
        raise ValueError(msg)
    if scratch.width != view.width:
        msg = f"scratch for {scratch.width} columns used for a view {view.width} wide"
        raise ValueError(msg)
    prisms = scene.prisms if len(dynamic_prisms) == 0 else np.concatenate([scene.prisms, dynamic_prisms])
    atlas = scene.atlas
    _columns(
        view.x_m,
        view.y_m,
        view.yaw_rad,
        view.fx,
        view.cx,
        view.width,
        scene.walls,
        prisms,
        spheres,
        scratch.wall,
        scratch.count,
        scratch.candidates,
        scratch.sphere_flags,
    )
    _paint(
        view.x_m,
        view.y_m,
        view.yaw_rad,
        view.z_m,
        view.fx,
        view.fy,
        view.cx,
        view.cy,
        scene.ceiling_m,
        scene.floor_texture,
        scene.ceiling_texture,
        prisms,
        spheres,
        boards,
        scratch.wall,
        scratch.count,
        scratch.candidates,
        scratch.sphere_flags,
        atlas.texels,
        atlas.luma,
        atlas.offsets,
        atlas.texels_per_m,
        out,
    )
    return out


@numba.njit(cache=True, parallel=True, fastmath=True)
def _columns(  # noqa: PLR0915 - one fused kernel
    px: float,
    py: float,
    yaw: float,
    fx: float,
    cx: float,
    width: int,
    walls: FloatArray,
    prisms: FloatArray,
    spheres: FloatArray,
    wall_out: FloatArray,
    count_out: npt.NDArray[np.int64],
    cand_out: FloatArray,
    sphere_flags: npt.NDArray[np.uint8],
) -> None:
    cos_yaw = math.cos(yaw)
    sin_yaw = math.sin(yaw)
    light_x = LIGHT_DIRECTION[0]
    light_y = LIGHT_DIRECTION[1]
    for u in numba.prange(width):
        k = (cx - u) / fx
        dx = cos_yaw - k * sin_yaw
        dy = sin_yaw + k * cos_yaw
        # nearest wall
        t_wall = 1e9
        u_wall = 0.0
        tex_wall = 0.0
        shade_wall = 1.0
        for i in range(walls.shape[0]):
            ax = walls[i, 0]
            ay = walls[i, 1]
            ex = walls[i, 2] - ax
            ey = walls[i, 3] - ay
            denom = dx * ey - dy * ex
            if abs(denom) < 1e-12:
                continue
            wx = ax - px
            wy = ay - py
            t = (wx * ey - wy * ex) / denom
            s = (wx * dy - wy * dx) / denom
            if t > 1e-6 and s >= 0.0 and s <= 1.0 and t < t_wall:
                t_wall = t
                length = math.sqrt(ex * ex + ey * ey)
                u_wall = walls[i, 6] + s * length
                tex_wall = walls[i, 4]
                shade_wall = walls[i, 5]
        wall_out[u, 0] = t_wall
        wall_out[u, 1] = u_wall
        wall_out[u, 2] = tex_wall
        wall_out[u, 3] = shade_wall
        # prisms in front of the wall
        n = 0
        for i in range(prisms.shape[0]):
            ox = px - prisms[i, 1]
            oy = py - prisms[i, 2]
            t_in = -1.0
            t_out = -1.0
            u_hit = 0.0
            shade = 1.0
            if prisms[i, 0] == PRISM_BOX:
                c = prisms[i, 5]
                s = prisms[i, 6]
                lx = c * ox + s * oy
                ly = -s * ox + c * oy
                ldx = c * dx + s * dy
                ldy = -s * dx + c * dy
                half_a = prisms[i, 3]
                half_b = prisms[i, 4]
                t0 = -1e18
                t1 = 1e18
                axis = 0
                sign = 1.0
                if abs(ldx) < 1e-12:
                    if abs(lx) > half_a:
                        continue
                else:
                    ta = (-half_a - lx) / ldx
                    tb = (half_a - lx) / ldx
                    if ta > tb:
                        ta, tb = tb, ta
                    if ta > t0:
                        t0 = ta
                        axis = 0
                        sign = -1.0 if ldx > 0 else 1.0
                    t1 = min(t1, tb)
                if abs(ldy) < 1e-12:
                    if abs(ly) > half_b:
                        continue
                else:
                    ta = (-half_b - ly) / ldy
                    tb = (half_b - ly) / ldy
                    if ta > tb:
                        ta, tb = tb, ta
                    if ta > t0:
                        t0 = ta
                        axis = 1
                        sign = -1.0 if ldy > 0 else 1.0
                    t1 = min(t1, tb)
                if t1 <= t0 or t0 <= 1e-6:
                    continue
                t_in = t0
                t_out = t1
                if axis == 0:
                    u_hit = ly + t0 * ldy + half_b
                    nlx = sign
                    nly = 0.0
                else:
                    u_hit = lx + t0 * ldx + half_a
                    nlx = 0.0
                    nly = sign
                nx = c * nlx - s * nly
                ny = s * nlx + c * nly
                lit = nx * light_x + ny * light_y
                shade = AMBIENT + DIFFUSE * (lit if lit > 0.0 else 0.0)
            else:
                radius = prisms[i, 3]
                a2 = dx * dx + dy * dy
                b2 = 2.0 * (dx * ox + dy * oy)
                c2 = ox * ox + oy * oy - radius * radius
                disc = b2 * b2 - 4.0 * a2 * c2
                if disc <= 0.0:
                    continue
                root = math.sqrt(disc)
                t0 = (-b2 - root) / (2.0 * a2)
                t1 = (-b2 + root) / (2.0 * a2)
                if t0 <= 1e-6:
                    continue
                t_in = t0
                t_out = t1
                nx = (ox + t0 * dx) / radius
                ny = (oy + t0 * dy) / radius
                angle = math.atan2(ny, nx) - prisms[i, 11]
                u_hit = radius * angle
                lit = nx * light_x + ny * light_y
                shade = AMBIENT + DIFFUSE * (lit if lit > 0.0 else 0.0)
            if t_in >= t_wall or n >= MAX_CANDIDATES:
                continue
            cand_out[u, n, 0] = t_in
            cand_out[u, n, 1] = t_out
            cand_out[u, n, 2] = u_hit
            cand_out[u, n, 3] = shade
            cand_out[u, n, 4] = i
            n += 1
        count_out[u] = n
        for j in range(spheres.shape[0]):
            sphere_flags[u, j] = 0
            ox = spheres[j, 0] - px
            oy = spheres[j, 1] - py
            along = (ox * dx + oy * dy) / (dx * dx + dy * dy)
            qx = ox - along * dx
            qy = oy - along * dy
            if along > 0.0 and qx * qx + qy * qy < spheres[j, 3] * spheres[j, 3]:
                sphere_flags[u, j] = 1


@numba.njit(cache=True, inline="always")
def _level(footprint_texels: float) -> int:
    level = 0
    f = footprint_texels
    while f > 1.5 and level < MIP_LEVELS - 1:
        f *= 0.5
        level += 1
    return level


@numba.njit(cache=True, inline="always")
def _sample(
    texels: Float32Array,
    offsets: npt.NDArray[np.int64],
    tex: int,
    level: int,
    u_texels: float,
    v_texels: float,
    channel: int,
) -> float:
    size = TEXTURE_SIZE >> level
    mask = size - 1
    scale = 1.0 / (1 << level)
    uu = u_texels * scale - 0.5
    vv = v_texels * scale - 0.5
    iu = math.floor(uu)
    iv = math.floor(vv)
    fu = uu - iu
    fv = vv - iv
    u0 = int(iu) & mask
    v0 = int(iv) & mask
    u1 = (u0 + 1) & mask
    v1 = (v0 + 1) & mask
    base = offsets[tex, level]
    a = texels[base + (v0 * size + u0) * 4 + channel]
    b = texels[base + (v0 * size + u1) * 4 + channel]
    c = texels[base + (v1 * size + u0) * 4 + channel]
    d = texels[base + (v1 * size + u1) * 4 + channel]
    return (a * (1.0 - fu) + b * fu) * (1.0 - fv) + (c * (1.0 - fu) + d * fu) * fv


_COORD_BIAS = float(1 << 22)
"""Added to texel coordinates so that truncation is floor (a multiple of every level's size)."""


@numba.njit(cache=True, inline="always")
def _sample_luma(luma: Float32Array, offsets: npt.NDArray[np.int64], tex: int, level: int, u_texels: float, v_texels: float) -> float:
    size = TEXTURE_SIZE >> level
    mask = size - 1
    scale = 1.0 / (1 << level)
    uu = u_texels * scale + (_COORD_BIAS - 0.5)
    vv = v_texels * scale + (_COORD_BIAS - 0.5)
    iu = int(uu)
    iv = int(vv)
    fu = uu - iu
    fv = vv - iv
    u0 = iu & mask
    u1 = (iu + 1) & mask
    base = offsets[tex, level] >> 2
    row0 = base + (iv & mask) * size
    row1 = base + ((iv + 1) & mask) * size
    a = luma[row0 + u0]
    b = luma[row0 + u1]
    c = luma[row1 + u0]
    d = luma[row1 + u1]
    top = a + (b - a) * fu
    return top + ((c + (d - c) * fu) - top) * fv


@numba.njit(cache=True, inline="always")
def _put(
    out: Float32Array,
    v: int,
    u: int,
    texels: Float32Array,
    luma: Float32Array,
    offsets: npt.NDArray[np.int64],
    tex: int,
    level: int,
    tu: float,
    tv: float,
    shade: float,
) -> None:
    channels = out.shape[2]
    if channels == 1:
        out[u, v, 0] = shade * _sample_luma(luma, offsets, tex, level, tu, tv)
    else:
        for ch in range(channels):
            out[u, v, ch] = shade * _sample(texels, offsets, tex, level, tu, tv, ch)


@numba.njit(cache=True, parallel=True, fastmath=True)
def _paint(  # noqa: PLR0915, PLR0912, C901 - one fused kernel
    px: float,
    py: float,
    yaw: float,
    pz: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    ceiling: float,
    floor_tex: int,
    ceiling_tex: int,
    prisms: FloatArray,
    spheres: FloatArray,
    boards: FloatArray,
    wall_in: FloatArray,
    count_in: npt.NDArray[np.int64],
    cand_in: FloatArray,
    sphere_flags: npt.NDArray[np.uint8],
    texels: Float32Array,
    luma: Float32Array,
    offsets: npt.NDArray[np.int64],
    texels_per_m: FloatArray,
    out: Float32Array,
) -> None:
    """Paint every column: ceiling, wall, floor, then the prisms far to near, then spheres/boards."""
    width = out.shape[0]
    height = out.shape[1]
    channels = out.shape[2]
    cos_yaw = math.cos(yaw)
    sin_yaw = math.sin(yaw)
    light_x = LIGHT_DIRECTION[0]
    light_y = LIGHT_DIRECTION[1]
    light_z = LIGHT_DIRECTION[2]
    floor_shade = AMBIENT + DIFFUSE * light_z
    ceiling_shade = AMBIENT
    inv_fy = 1.0 / fy
    ceiling_tpm = texels_per_m[ceiling_tex]
    floor_tpm = texels_per_m[floor_tex]
    # depth and mip level of the floor / ceiling are the same along a whole row
    row_t = np.empty(height)
    row_level = np.empty(height, np.int64)
    for v in range(height):
        m = (cy - v) * inv_fy
        if m < -1e-9:
            t = pz / -m
            row_t[v] = t
            row_level[v] = _level(t / fx * floor_tpm * max(1.0, t / pz))
        elif m > 1e-9:
            t = (ceiling - pz) / m
            row_t[v] = t
            row_level[v] = _level(t / fx * ceiling_tpm * max(1.0, t / (ceiling - pz)))
        else:
            row_t[v] = 1e9
            row_level[v] = MIP_LEVELS - 1
    for u in numba.prange(width):
        k = (cx - u) / fx
        dx = cos_yaw - k * sin_yaw
        dy = sin_yaw + k * cos_yaw
        ray_len = math.sqrt(1.0 + k * k)
        pixel_m = ray_len / fx  # metres per pixel per metre of depth
        # --- background: ceiling above the wall, the wall, the floor below it
        t_wall = wall_in[u, 0]
        wall_tex = int(wall_in[u, 2])
        wall_tpm = texels_per_m[wall_tex]
        wall_tu = wall_in[u, 1] * wall_tpm
        wall_shade = wall_in[u, 3]
        wall_level = _level(t_wall * pixel_m * wall_tpm)
        v_wall_top = cy - fy * (ceiling - pz) / t_wall
        v_wall_bottom = cy + fy * pz / t_wall
        # wall texture row: (ceiling - z) * tpm, linear in the image row
        wall_tv0 = (ceiling - pz - t_wall * cy * inv_fy) * wall_tpm
        wall_dtv = t_wall * inv_fy * wall_tpm
        cdx = dx * ceiling_tpm
        cdy = dy * ceiling_tpm
        fdx = dx * floor_tpm
        fdy = dy * floor_tpm
        for v in range(height):
            if v < v_wall_top:
                t = row_t[v]
                _put(
                    out,
                    v,
                    u,
                    texels,
                    luma,
                    offsets,
                    ceiling_tex,
                    row_level[v],
                    px * ceiling_tpm + t * cdx,
                    -(py * ceiling_tpm + t * cdy),
                    ceiling_shade,
                )
            elif v <= v_wall_bottom:
                _put(
                    out,
                    v,
                    u,
                    texels,
                    luma,
                    offsets,
                    wall_tex,
                    wall_level,
                    wall_tu,
                    wall_tv0 + v * wall_dtv,
                    wall_shade,
                )
            else:
                t = row_t[v]
                _put(
                    out,
                    v,
                    u,
                    texels,
                    luma,
                    offsets,
                    floor_tex,
                    row_level[v],
                    px * floor_tpm + t * fdx,
                    -(py * floor_tpm + t * fdy),
                    floor_shade,
                )
        # --- prisms, far to near (their depth intervals along one ray do not overlap)
        n = count_in[u]
        order = np.empty(n, np.int64)
        for j in range(n):
            order[j] = j
        for a in range(1, n):  # insertion sort by entry depth, descending
            key = order[a]
            b = a - 1
            while b >= 0 and cand_in[u, order[b], 0] < cand_in[u, key, 0]:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = key
        for jj in range(n):
            j = order[jj]
            t_in = cand_in[u, j, 0]
            t_out = cand_in[u, j, 1]
            i = int(cand_in[u, j, 4])
            z0 = prisms[i, 7]
            z1 = prisms[i, 8]
            side_tex = int(prisms[i, 9])
            side_tpm = texels_per_m[side_tex]
            tu = cand_in[u, j, 2] * side_tpm
            shade = cand_in[u, j, 3]
            level = _level(t_in * pixel_m * side_tpm)
            v_top = cy - fy * (z1 - pz) / t_in
            v_bottom = cy - fy * (z0 - pz) / t_in
            first = max(int(math.ceil(v_top)), 0)
            last = min(int(math.floor(v_bottom)), height - 1)
            for v in range(first, last + 1):
                z = pz + t_in * (cy - v) * inv_fy
                _put(out, v, u, texels, luma, offsets, side_tex, level, tu, (z1 - z) * side_tpm, shade)
            cap_tex = int(prisms[i, 10])
            cap_tpm = texels_per_m[cap_tex]
            if z1 < pz:
                # top cap seen from above: between the far and the near top edges
                v_far = cy - fy * (z1 - pz) / t_out
                first = max(int(math.ceil(v_far)), 0)
                last = min(int(math.ceil(v_top)) - 1, height - 1)
                cap_shade = floor_shade
                cap_z = z1
            elif z0 > pz:
                # bottom cap seen from below
                v_far = cy - fy * (z0 - pz) / t_out
                first = max(int(math.floor(v_bottom)) + 1, 0)
                last = min(int(math.floor(v_far)), height - 1)
                cap_shade = ceiling_shade * 0.8
                cap_z = z0
            else:
                continue
            for v in range(first, last + 1):
                m = (cy - v) * inv_fy
                if abs(m) < 1e-9:
                    continue
                t = (cap_z - pz) / m
                if t < t_in or t > t_out:
                    continue
                level = _level(t * pixel_m * cap_tpm * 2.0)
                _put(
                    out,
                    v,
                    u,
                    texels,
                    luma,
                    offsets,
                    cap_tex,
                    level,
                    (px + t * dx) * cap_tpm,
                    -(py + t * dy) * cap_tpm,
                    cap_shade,
                )
        # --- spheres (the head), pixel by pixel where the column's ray passes near one
        for s_index in range(spheres.shape[0]):
            if sphere_flags[u, s_index] == 0:
                continue
            ox = px - spheres[s_index, 0]
            oy = py - spheres[s_index, 1]
            oz = pz - spheres[s_index, 2]
            r = spheres[s_index, 3]
            tex = int(spheres[s_index, 4])
            tpm = texels_per_m[tex]
            horizontal = dx * dx + dy * dy
            along = -(dx * ox + dy * oy) / horizontal
            near_t = max(along - r, 1e-3)
            first = max(int(math.floor(cy - fy * (spheres[s_index, 2] + r - pz) / near_t)) - 1, 0)
            last = min(int(math.ceil(cy - fy * (spheres[s_index, 2] - r - pz) / near_t)) + 1, height - 1)
            for v in range(first, last + 1):
                m = (cy - v) * inv_fy
                a2 = horizontal + m * m
                b2 = 2.0 * (dx * ox + dy * oy + m * oz)
                c2 = ox * ox + oy * oy + oz * oz - r * r
                disc = b2 * b2 - 4.0 * a2 * c2
                if disc <= 0.0:
                    continue
                t_hit = (-b2 - math.sqrt(disc)) / (2.0 * a2)
                if t_hit <= 1e-6 or t_hit >= _depth_at(
                    u, v, m, pz, ceiling, wall_in, count_in, cand_in, prisms
                ):
                    continue
                nx = (ox + t_hit * dx) / r
                ny = (oy + t_hit * dy) / r
                nz = (oz + t_hit * m) / r
                angle = math.atan2(ny, nx) - spheres[s_index, 5]
                lit = nx * light_x + ny * light_y + nz * light_z
                shade = AMBIENT + DIFFUSE * (lit if lit > 0.0 else 0.0)
                level = _level(t_hit * pixel_m * tpm)
                _put(
                    out, v, u, texels, luma, offsets, tex, level, r * angle * tpm, r * (1.0 - nz) * tpm, shade
                )
        # --- calibration boards (planar, any pose)
        for b in range(boards.shape[0]):
            ux = boards[b, 3]
            uy = boards[b, 4]
            uz = boards[b, 5]
            vx = boards[b, 6]
            vy = boards[b, 7]
            vz = boards[b, 8]
            nx = uy * vz - uz * vy
            ny = uz * vx - ux * vz
            nz = ux * vy - uy * vx
            square = boards[b, 11]
            margin = boards[b, 13]
            wide = boards[b, 9] * square
            tall = boards[b, 10] * square
            lit_board = boards[b, 12] > 0.5
            for v in range(height):
                m = (cy - v) * inv_fy
                denom = nx * dx + ny * dy + nz * m
                if abs(denom) < 1e-9:
                    continue
                t_hit = (
                    nx * (boards[b, 0] - px) + ny * (boards[b, 1] - py) + nz * (boards[b, 2] - pz)
                ) / denom
                if t_hit <= 1e-6 or t_hit >= t_wall:
                    continue
                hx = px + t_hit * dx - boards[b, 0]
                hy = py + t_hit * dy - boards[b, 1]
                hz = pz + t_hit * m - boards[b, 2]
                a = hx * ux + hy * uy + hz * uz
                c = hx * vx + hy * vy + hz * vz
                if a < -margin or c < -margin or a > wide + margin or c > tall + margin:
                    continue
                inside = a >= 0.0 and c >= 0.0 and a < wide and c < tall
                white = inside and (int(math.floor(a / square)) + int(math.floor(c / square))) % 2 == 0
                value = 0.92 if (white and lit_board) else (0.9 if not inside else 0.04)
                for ch in range(channels):
                    out[u, v, ch] = value


@numba.njit(cache=True, inline="always")
def _depth_at(
    u: int,
    v: int,
    m: float,
    pz: float,
    ceiling: float,
    wall_in: FloatArray,
    count_in: npt.NDArray[np.int64],
    cand_in: FloatArray,
    prisms: FloatArray,
) -> float:
    """Depth of the nearest wall, floor, ceiling or prism side along pixel (u, v)."""
    t_best = wall_in[u, 0]
    if m < -1e-9:
        t_best = min(t_best, pz / -m)
    elif m > 1e-9:
        t_best = min(t_best, (ceiling - pz) / m)
    for j in range(count_in[u]):
        t_in = cand_in[u, j, 0]
        if t_in >= t_best:
            continue
        i = int(cand_in[u, j, 4])
        z = pz + t_in * m
        if prisms[i, 7] <= z <= prisms[i, 8]:
            t_best = t_in
    return t_best
