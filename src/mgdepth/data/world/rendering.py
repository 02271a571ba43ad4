"""Ray casting a frame of the world with numpy: screen rectangles of the primitives, ray hits against
boxes, cylinders and ellipsoids and the ground, shading by surface texture and a fixed sun; image,
depth (camera z, 0 for sky), pose and class map of each frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mgdepth.data import classes
from mgdepth.data.world.objects import Primitives, World, moving_primitives
from mgdepth.data.world.road import (
    CULL_RADIUS,
    GROUND_ID,
    KERB_WIDTH,
    KIND_BOX,
    KIND_CYLINDER,
    KIND_ELLIPSOID,
    LANES_HALF,
    NEAR,
    ROAD_HALF,
    SKY_ID,
)
from mgdepth.data.world.textures import (
    ASPHALT_DENSITY,
    GRASS_DENSITY,
    KERB_DENSITY,
    SIDEWALK_DENSITY,
    TextureIds,
    sample_atlas,
)

# --------------------------------------------------------------------------- rendering

BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
BOX_EDGES = np.array(
    [[a, b] for a in range(8) for b in range(a + 1, 8) if np.abs(BOX_CORNERS[a] - BOX_CORNERS[b]).sum() == 2]
)


def screen_rects(
    prims: Primitives, cam_R: np.ndarray, cam_t: np.ndarray, K: np.ndarray, height: int, width: int
):
    """Pixel rectangle (v0, v1, u0, u1) covering each primitive's box, and its nearest corner depth.

    Box edges are clipped at the near plane, so boxes beside or behind the camera get exact bounds.
    """
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    local = BOX_CORNERS[None] * prims.half[:, None]  # (N, 8, 3)
    world = (
        np.stack(
            [
                c[:, None] * local[..., 0] + s[:, None] * local[..., 2],
                local[..., 1],
                -s[:, None] * local[..., 0] + c[:, None] * local[..., 2],
            ],
            -1,
        )
        + prims.centre[:, None]
    )
    cam = (world - cam_t) @ cam_R  # row vectors: R^T (p - t)
    a, b = cam[:, BOX_EDGES[:, 0]], cam[:, BOX_EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za < NEAR) != (zb < NEAR)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crosses, (NEAR - za) / (zb - za), 0.0)
    clipped = a + t[..., None] * (b - a)
    pts = np.concatenate([cam, clipped], 1)
    ok = np.concatenate([cam[..., 2] >= NEAR, crosses], 1)
    z = np.where(ok, pts[..., 2], 1.0)
    u = K[0, 0] * pts[..., 0] / z + K[0, 2]
    v = K[1, 1] * pts[..., 1] / z + K[1, 2]
    umin = np.where(ok, u, np.inf).min(1)
    umax = np.where(ok, u, -np.inf).max(1)
    vmin = np.where(ok, v, np.inf).min(1)
    vmax = np.where(ok, v, -np.inf).max(1)
    visible = ok.any(1) & (umax >= -0.5) & (umin <= width - 0.5) & (vmax >= -0.5) & (vmin <= height - 0.5)
    u0 = np.clip(np.floor(np.where(visible, umin, 0) + 0.5), 0, width).astype(int)
    u1 = np.clip(np.ceil(np.where(visible, umax, 0) + 0.5), 0, width).astype(int)
    v0 = np.clip(np.floor(np.where(visible, vmin, 0) + 0.5), 0, height).astype(int)
    v1 = np.clip(np.ceil(np.where(visible, vmax, 0) + 0.5), 0, height).astype(int)
    visible &= (u1 > u0) & (v1 > v0)
    zmin = np.where(ok, pts[..., 2], np.inf).min(1)
    return visible, np.stack([v0, v1, u0, u1], 1), zmin


def _hit_box(dx, dy, dz, c, cos_y, sin_y, half):
    """Slab test in the box frame; rays start at the camera (origin). Returns entry t (inf = miss)."""
    dlx = dx * cos_y - dz * sin_y
    dlz = dx * sin_y + dz * cos_y
    o = (-(c[0] * cos_y - c[2] * sin_y), -c[1], -(c[0] * sin_y + c[2] * cos_y))
    tn = None
    tf = None
    for dl, oa, h in ((dlx, o[0], half[0]), (dy, o[1], half[1]), (dlz, o[2], half[2])):
        with np.errstate(divide="ignore"):
            inv = 1.0 / dl
        if abs(oa) <= h:  # the camera lies within this slab: it bounds only the exit
            far = np.maximum((h - oa) * inv, (-h - oa) * inv)
            tf = far if tf is None else np.minimum(tf, far)
            continue
        face = -h if oa < -h else h
        other = h if oa < -h else -h
        near = (face - oa) * inv
        far = (other - oa) * inv
        tn = near if tn is None else np.maximum(tn, near)
        tf = far if tf is None else np.minimum(tf, far)
    if tn is None:  # camera inside the box: cannot happen for placed objects
        return np.full(dx.shape, np.inf, np.float32)
    with np.errstate(invalid="ignore"):
        hit = (tn <= tf) & (tn > NEAR)
    return np.where(hit, tn, np.inf)


def _hit_cylinder(dx, dy, dz, c, half):
    a = dx * dx + dz * dz
    b = dx * c[0] + dz * c[2]
    c0 = c[0] ** 2 + c[2] ** 2 - half[0] ** 2
    disc = b * b - a * c0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (b - np.sqrt(disc)) / a
        y = t * dy
        hit = (disc >= 0) & (t > NEAR) & (y >= c[1] - half[1]) & (y <= c[1] + half[1])
    return np.where(hit, t, np.inf)


def _hit_ellipsoid(dx, dy, dz, c, half):
    k = half[0] / half[1]  # squash y so the ellipsoid becomes a sphere of radius half[0]
    dys, cys = dy * k, c[1] * k
    a = dx * dx + dys * dys + dz * dz
    b = dx * c[0] + dys * cys + dz * c[2]
    c0 = c[0] ** 2 + cys**2 + c[2] ** 2 - half[0] ** 2
    disc = b * b - a * c0
    with np.errstate(invalid="ignore"):
        t = (b - np.sqrt(disc)) / a
        hit = (disc >= 0) & (t > NEAR)
    return np.where(hit, t, np.inf)


@dataclass
class RenderedFrame:
    """One rendered view: image, exact depth (0 = sky), camera-to-world pose, moving-object mask."""

    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32
    pose: np.ndarray  # (4, 4) float64, KITTI convention (relative to frame 0)
    moving: np.ndarray  # (H, W) bool: pixels on moving cars
    classes: np.ndarray  # (H, W) uint8 ids of mgdepth.data.classes.CLASS_NAMES


def primitive_classes(prims: Primitives, ids: TextureIds) -> np.ndarray:
    """Class id of each primitive, read off the texture of its first face."""
    face = prims.tex[:, 0]
    cls = np.full(len(prims), classes.OBJECT, np.uint8)
    cls[np.isin(face, [*ids.facades, ids.roof])] = classes.BUILDING
    car_tex = [ids.car_side, ids.car_front, ids.car_back, ids.cabin_side, ids.cabin_end, ids.car_top]
    car = np.isin(face, car_tex)
    cls[car] = np.where(prims.moving[car], classes.MOVING_CAR, classes.CAR)
    return cls


def _coverage(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Fraction of a pixel footprint [x - fp/2, x + fp/2] that lies in [lo, hi] (box-filtered edge)."""
    return np.clip(np.minimum(x + fp / 2, hi) - np.maximum(x - fp / 2, lo), 0.0, None) / fp


def _road_paint(world: World, s: np.ndarray, d: np.ndarray, fp_across: np.ndarray, fp_along: np.ndarray):
    """Coverage of white paint for road points: lane lines and zebra crossings.

    Each marking is box-filtered by the pixel footprint so it does not shimmer at a distance.
    """
    fp_x = np.maximum(fp_across, 1e-3)
    fp_s = np.maximum(fp_along, 1e-3)
    period = world.centre_dash
    dash = np.where(fp_s > period / 3, 1 / 3, _coverage(np.mod(s, period), 0.0, period / 3, fp_s))
    paint = _coverage(d, -0.06, 0.06, fp_x) * dash
    for edge in (LANES_HALF, -LANES_HALF):
        paint = paint + _coverage(d, edge - 0.075, edge + 0.075, fp_x)
    # Zebra crossings: 0.5 m stripes across the driving lanes, 3 m long.
    j = np.clip(np.searchsorted(world.crossings, s) - 1, 0, len(world.crossings) - 1)
    on = _coverage(s - world.crossings[j], 0.0, 3.0, fp_s) * (np.abs(d) < LANES_HALF - 0.3)
    stripe = np.where(fp_x > 0.5, 0.5, _coverage(np.mod(d, 1.0), 0.0, 0.5, fp_x))
    return np.clip(paint + on * stripe, 0.0, 1.0)


GROUND_BANDS = (ROAD_HALF, ROAD_HALF + KERB_WIDTH, ROAD_HALF + 6.0)  # asphalt | kerb | sidewalk | verge


def _ground_surface(world: World, gx, gz, dx, dy, dz, depth, fx: float) -> _Surface:
    """Road, kerb and sidewalk are textured in road coordinates (s, d), the verge in world (x, z)."""
    s, d, _ = world.road_map.lookup(gx, gz)
    ad = np.abs(d)
    band = np.searchsorted(GROUND_BANDS, ad, side="right")
    ids = world.ids
    tex = np.take(np.array([ids.asphalt, ids.kerb, ids.sidewalk, ids.grass]), band)
    density = np.take(np.array([ASPHALT_DENSITY, KERB_DENSITY, SIDEWALK_DENSITY, GRASS_DENSITY]), band)
    density = density * world.style.texture_scale
    verge = band == 3
    u = np.where(verge, gx, d) * density
    v = np.where(verge, gz, s) * density
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    cos_inc = np.maximum(np.abs(dy) / norm, 1e-3)
    across = depth * norm / fx  # metres a pixel spans perpendicular to the ray
    # Footprint in texels: geometric mean of the across and along-the-slope pixel extents.
    texels = across * density / np.sqrt(np.maximum(cos_inc, 0.05))
    paint = np.zeros(len(gx), np.float32)
    road = np.flatnonzero(band == 0)
    if road.size:
        acr = np.take(across, road)
        paint[road] = _road_paint(
            world, np.take(s, road), np.take(d, road), acr, acr / np.take(cos_inc, road)
        )
    shade = np.float32(world.style.ambient + world.style.diffuse * max(-float(world.sun[1]), 0.0))
    return _Surface(
        tex,
        u.astype(np.float32),
        v.astype(np.float32),
        texels.astype(np.float32),
        np.float32(0.0),
        shade,
        paint,
    )


def render_frame(world: World, frame: int, K: np.ndarray, height: int, width: int) -> RenderedFrame:
    """Ray cast one frame: ground plane, then each primitive inside its screen rectangle, then shade."""
    T = world.poses[frame]
    R, t = T[:3, :3], T[:3, 3]
    fx = float(K[0, 0])
    u = np.arange(width, dtype=np.float64)[None, :]
    v = np.arange(height, dtype=np.float64)[:, None]
    Kinv = np.linalg.inv(K)
    # Camera rays K^-1 [u, v, 1] (z = 1) turned into world axes; planar float32 arrays (contiguous).
    cam_x = Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2]
    cam_y = Kinv[1, 0] * u + Kinv[1, 1] * v + Kinv[1, 2]
    dx, dy, dz = (
        np.ascontiguousarray((R[k, 0] * cam_x + R[k, 1] * cam_y + R[k, 2]).astype(np.float32))
        for k in range(3)
    )

    with np.errstate(divide="ignore"):
        zbuf = np.where(dy > 1e-7, np.float32(-t[1]) / dy, np.float32(np.inf)).astype(np.float32)
    ids = np.where(np.isfinite(zbuf), GROUND_ID, SKY_ID).astype(np.int32)

    prims = _primitives_near(world, frame, t)
    visible, rects, zmin = screen_rects(prims, R, t, K, height, width)
    order = np.flatnonzero(visible)
    order = order[np.argsort(zmin[order])]
    rel = prims.centre - t
    for j in order:
        v0, v1, u0, u1 = rects[j]
        zslice = zbuf[v0:v1, u0:u1]
        if zslice.max() <= zmin[j]:  # everything in its rectangle is already nearer: occluded
            continue
        sx, sy, sz = dx[v0:v1, u0:u1], dy[v0:v1, u0:u1], dz[v0:v1, u0:u1]
        c = rel[j].astype(np.float32)
        half = prims.half[j].astype(np.float32)
        if prims.kind[j] == KIND_BOX:
            hit = _hit_box(
                sx, sy, sz, c, np.float32(np.cos(prims.yaw[j])), np.float32(np.sin(prims.yaw[j])), half
            )
        elif prims.kind[j] == KIND_CYLINDER:
            hit = _hit_cylinder(sx, sy, sz, c, half)
        else:
            hit = _hit_ellipsoid(sx, sy, sz, c, half)
        closer = hit < zslice
        zslice[closer] = hit[closer]
        ids[v0:v1, u0:u1][closer] = j

    image = _shade(world, prims, ids, zbuf, (dx, dy, dz), t, fx)
    depth = np.where(ids == SKY_ID, 0.0, zbuf).astype(np.float32)
    moving = np.zeros((height, width), bool)
    obj = ids >= 0
    moving[obj] = prims.moving[ids[obj]]
    cls = np.where(ids == SKY_ID, classes.SKY, classes.GROUND).astype(np.uint8)
    cls[obj] = primitive_classes(prims, world.ids)[ids[obj]]
    pose = np.linalg.inv(world.poses[0]) @ T
    return RenderedFrame(image, depth, pose, moving, cls)


def _primitives_near(world: World, frame: int, cam_t: np.ndarray) -> Primitives:
    """Static objects whose footprint comes within the cull radius, plus the moving cars near by."""
    st = world.static
    reach = np.hypot(st.half[:, 0], st.half[:, 2])
    dist = np.hypot(st.centre[:, 0] - cam_t[0], st.centre[:, 2] - cam_t[2]) - reach
    movers = moving_primitives(world.cars, world.path, world.ids, frame, near=cam_t[[0, 2]])
    return Primitives.concat([st.take(np.flatnonzero(dist < CULL_RADIUS)), movers])


def _shade(world: World, prims: Primitives, ids: np.ndarray, zbuf: np.ndarray, dirs, cam_t, fx: float):
    """Colour every pixel: sky by direction; surfaces by mipmapped texture, tint and Lambert shading."""
    H, W = ids.shape
    flat_ids = ids.ravel()
    dx, dy, dz = (a.ravel() for a in dirs)
    z = zbuf.ravel()
    out = np.empty((H * W, 3), np.float32)

    sky = np.flatnonzero(flat_ids == SKY_ID)
    if sky.size:
        sdx, sdy, sdz = np.take(dx, sky), np.take(dy, sky), np.take(dz, sky)
        elev = np.clip(-sdy / np.sqrt(sdx * sdx + sdy * sdy + sdz * sdz), 0.0, 1.0)
        w = (np.minimum(elev * 2.5, 1.0) ** 0.7)[:, None]
        out[sky] = (1 - w) * np.array([0.80, 0.85, 0.90], np.float32) + w * np.array(
            [0.38, 0.56, 0.86], np.float32
        )
        if world.style.sky_gain != (1.0, 1.0, 1.0):
            out[sky] *= np.asarray(world.style.sky_gain, np.float32)

    ground = np.flatnonzero(flat_ids == GROUND_ID)
    objects = np.flatnonzero(flat_ids >= 0)
    pid = np.take(flat_ids, objects)
    kind = np.take(prims.kind, pid)
    is_box = kind == KIND_BOX
    groups = [(ground, None, None), (objects[is_box], pid[is_box], _box_surface)]
    groups.append((objects[~is_box], pid[~is_box], _round_surface))
    groups = [g for g in groups if g[0].size]
    parts = []
    for pixels, gid, surface_fn in groups:
        gdx, gdy, gdz, gz = np.take(dx, pixels), np.take(dy, pixels), np.take(dz, pixels), np.take(z, pixels)
        if surface_fn is None:
            parts.append(
                _ground_surface(world, gdx * gz + cam_t[0], gdz * gz + cam_t[2], gdx, gdy, gdz, gz, fx)
            )
            continue
        centre = np.take(prims.centre - cam_t, gid, axis=0)
        qx, qy, qz = gdx * gz - centre[:, 0], gdy * gz - centre[:, 1], gdz * gz - centre[:, 2]
        surf = surface_fn(prims, gid, qx, qy, qz)
        parts.append(_finish_surface(surf, prims, gid, gdx, gdy, gdz, gz, fx, world))
    if not parts:
        return _to_uint8(out, H, W, world.style.exposure)
    order = np.concatenate([g[0] for g in groups])
    tex = np.concatenate([p.tex for p in parts])
    u = np.concatenate([p.u for p in parts])
    v = np.concatenate([p.v for p in parts])
    texels = np.concatenate([p.texels for p in parts])
    colour = sample_atlas(world.atlas, tex, u, v, texels)
    start = 0
    for part in parts:
        n = part.tex.size
        c = colour[start : start + n]
        albedo = c[:, :3] + c[:, 3:4] * part.tint
        if part.paint is not None:  # road paint over the asphalt
            albedo = albedo + (0.85 - albedo) * part.paint[:, None]
        colour_rgb = albedo * part.shade[:, None] if np.ndim(part.shade) else albedo * part.shade
        out[order[start : start + n]] = colour_rgb
        start += n
    return _to_uint8(out, H, W, world.style.exposure)


@dataclass
class _Surface:
    """Per-pixel surface attributes of one group of hits (ground, boxes or round objects)."""

    tex: np.ndarray
    u: np.ndarray  # texture coordinates, level-0 texels
    v: np.ndarray
    texels: np.ndarray  # footprint of the pixel in level-0 texels
    tint: np.ndarray | float
    shade: np.ndarray | float
    paint: np.ndarray | None = None


def _box_surface(prims: Primitives, pid, qx, qy, qz):
    """Face, face coordinates (texels) and world normal of hits on boxes; q relative to the centre."""
    yaw = np.take(prims.yaw, pid)
    c, s = np.cos(yaw), np.sin(yaw)
    lx = qx * c - qz * s
    ly = qy
    lz = qx * s + qz * c
    h = np.take(prims.half, pid, axis=0)
    hx, hy, hz = h[:, 0], h[:, 1], h[:, 2]
    ax, ay, az = np.abs(lx) / hx, np.abs(ly) / hy, np.abs(lz) / hz
    is_x = (ax >= ay) & (ax >= az)
    is_y = ~is_x & (ay >= az)
    # face classes: +x 0, -x 1, +z 2, -z 3, top (-y) 4, bottom (+y) 5
    face = np.where(
        is_x, np.where(lx > 0, 0, 1), np.where(is_y, np.where(ly > 0, 5, 4), np.where(lz > 0, 2, 3))
    )
    a = np.where(is_x, lz + hz, lx + hx)  # side faces run along the length (local z)
    b = np.where(is_y, lz + hz, hy - ly)  # otherwise: height above the box bottom
    key = pid * 6 + face
    du, dv = np.take(prims.du, key), np.take(prims.dv, key)
    sign = np.where((face & 1) == 0, 1.0, -1.0)
    sign = np.where(face == 4, -1.0, np.where(face == 5, 1.0, sign))
    nx = np.where(is_x, c, np.where(is_y, 0.0, s)) * sign
    ny = np.where(is_y, sign, 0.0)
    nz = np.where(is_x, -s, np.where(is_y, 0.0, c)) * sign
    return np.take(prims.tex, key), a * du, b * dv, np.sqrt(du * dv), nx, ny, nz


def _round_surface(prims: Primitives, pid, qx, qy, qz):
    """Cylinders and ellipsoids: angle around the vertical axis and height give the coordinates."""
    h = np.take(prims.half, pid, axis=0)
    key = pid * 6
    du, dv = np.take(prims.du, key), np.take(prims.dv, key)
    angle = np.arctan2(qx, qz)
    ell = np.take(prims.kind, pid) == KIND_ELLIPSOID
    ny = np.where(ell, qy * (h[:, 0] / h[:, 1]) ** 2, 0.0)
    norm = np.maximum(np.sqrt(qx * qx + ny * ny + qz * qz), 1e-9)
    return (
        np.take(prims.tex, key),
        angle * h[:, 0] * du,
        (h[:, 1] - qy) * dv,
        np.sqrt(du * dv),
        qx / norm,
        ny / norm,
        qz / norm,
    )


def _finish_surface(surf, prims: Primitives, pid, dx, dy, dz, depth, fx: float, world: World) -> _Surface:
    tex, u, v, density, nx, ny, nz = surf
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    cos_inc = np.abs(nx * dx + ny * dy + nz * dz) / norm
    texels = depth * norm / fx * density / np.sqrt(np.maximum(cos_inc, 0.05))
    sun, style = world.sun, world.style
    shade = style.ambient + style.diffuse * np.maximum(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
    return _Surface(
        tex,
        u.astype(np.float32),
        v.astype(np.float32),
        texels.astype(np.float32),
        np.take(prims.tint, pid, axis=0).astype(np.float32),
        shade.astype(np.float32),
    )


def _to_uint8(colour: np.ndarray, H: int, W: int, exposure: float = 1.0) -> np.ndarray:
    """8-bit sRGB-like values; ``exposure`` scales the whole frame (one gain a scene: constancy holds)."""
    scale = 255.0 * exposure
    return np.clip(colour * scale + 0.5, 0, 255).astype(np.uint8).reshape(H, W, 3)
