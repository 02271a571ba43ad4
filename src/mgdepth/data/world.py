"""The built-in synthetic driving world: a procedurally generated street, ray cast with numpy.

Every mgdepth command can run on it with nothing downloaded, and the shipped model is trained on it.
A seed fixes the whole world: a curved road (straights, gentle curves, 90 degree turns) with lane
markings, sidewalks, building facades with window grids, parked cars, trees, street lights and signs,
plus moving cars (oncoming traffic and a lead car ahead). A KITTI-like camera (1.65 m above the road,
fx = 0.58 W) drives along the road at 0.5-1.2 m a frame.

Conventions. Camera frame: x right, y down, z forward. The internal world frame has the same axes
with the road plane at y = 0 (so "up" is -y); written poses are camera-to-world in the KITTI way,
relative to the first camera (pose 0 = identity). Depth is the camera z of the first surface hit
(metres, float32), 0 for sky. Rays are K^-1 [u, v, 1] with z = 1, so the ray parameter *is* the depth.

Appearance obeys brightness constancy: textures are functions of surface coordinates (never of
screen position), prefiltered with mipmaps by the pixel footprint, and shaded with a fixed Lambertian
sun per surface normal; the sky depends on the ray direction only. That is what makes photometric
view reconstruction between frames (Eq. 3) exact up to occlusion and sampling.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d
from scipy.spatial import cKDTree

from mgdepth.data import classes
from mgdepth.data.prepared_format import (
    SPLIT_FILES,
    Frame,
    scene_is_complete,
    write_scene,
    write_split_files,
)
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_write_json
from mgdepth.limits import LIMITS
from mgdepth.safe_paths import MAX_CONFIG_BYTES, read_regular_text

# --------------------------------------------------------------------------- world constants (metres)

CAMERA_HEIGHT = 1.65
FX_OVER_WIDTH = 0.58  # KITTI: 721.5 px / 1242 px
LANE_WIDTH = 3.5  # one driving lane each way, centre line at d = 0
LANES_HALF = LANE_WIDTH  # edge lines at d = +-3.5
PARKING_WIDTH = 2.0
ROAD_HALF = LANES_HALF + PARKING_WIDTH  # kerb at d = +-5.5
KERB_WIDTH = 0.25
PATH_STEP = 0.2  # centre-line sampling
CULL_RADIUS = 150.0  # objects farther than this are not drawn
NEAR = 0.05  # near plane for hits and screen-rectangle clipping
MAX_LEAD_GAP = 40.0

KIND_BOX, KIND_CYLINDER, KIND_ELLIPSOID = 0, 1, 2
SKY_ID, GROUND_ID = -2, -1

# Seeds of scenes: disjoint ranges per split, so test scenes are held out from training ones.
SPLIT_SEED_OFFSET = {"train": 0, "val": 20_000, "test": 50_000}
SEEDS_PER_BASE = 100_000


# --------------------------------------------------------------------------- textures


@dataclass
class TextureAtlas:
    """All mip levels of all textures in one flat (M, 4) float32 array: RGB albedo plus a paint weight.

    A texel's albedo is ``rgb + a * tint`` where ``tint`` is the colour of the object being drawn,
    so one facade or car texture serves objects of any colour. Per-level tables are indexed by
    ``texture * max_levels + level``.
    """

    texels: np.ndarray  # (M, 4) float32
    sizes: np.ndarray  # (T,) level-0 size, a power of two (square textures)
    levels: np.ndarray  # (T,) number of mip levels
    max_levels: int
    level_size: np.ndarray  # (T * L,) int32 side of each level
    level_offset: np.ndarray  # (T * L,) int32 first texel of each level in ``texels``
    level_scale: np.ndarray  # (T * L,) float32 2^-level


def build_atlas(tiles: list[np.ndarray]) -> TextureAtlas:
    sizes = np.array([t.shape[0] for t in tiles], dtype=np.int64)
    max_levels = int(np.log2(sizes.max())) + 1
    level_size = np.ones((len(tiles), max_levels), dtype=np.int32)
    level_offset = np.zeros((len(tiles), max_levels), dtype=np.int32)
    level_scale = np.ones((len(tiles), max_levels), dtype=np.float32)
    levels = np.zeros(len(tiles), dtype=np.int64)
    chunks: list[np.ndarray] = []
    total = 0
    for i, tile in enumerate(tiles):
        if (
            tile.ndim != 3
            or tile.shape[0] != tile.shape[1]
            or tile.shape[0] & (tile.shape[0] - 1)
            or tile.shape[2] != 4
        ):
            raise ValueError(f"texture {i} must be square RGBA with a power-of-two size, got {tile.shape}")
        level = np.asarray(tile, dtype=np.float32)
        n = 0
        while True:
            level_offset[i, n] = total
            level_size[i, n] = level.shape[0]
            level_scale[i, n] = 2.0**-n
            chunks.append(level.reshape(-1, 4))
            total += level.shape[0] * level.shape[1]
            n += 1
            if level.shape[0] == 1:
                break
            level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])
        levels[i] = n
    if total >= 2**31:
        raise ValueError("textures too large for 32-bit texel indices")
    return TextureAtlas(
        np.concatenate(chunks).astype(np.float32),
        sizes,
        levels,
        max_levels,
        level_size.ravel(),
        level_offset.ravel(),
        level_scale.ravel(),
    )


def _bilinear(atlas: TextureAtlas, key: np.ndarray, u: np.ndarray, v: np.ndarray, weight: np.ndarray):
    """Bilinear lookup at one mip level (``key`` = texture * max_levels + level), taps times ``weight``."""
    size = np.take(atlas.level_size, key)
    scale = np.take(atlas.level_scale, key)
    x = u * scale - 0.5
    y = v * scale - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    mask = size - 1
    xi = x0.astype(np.int32)
    yi = y0.astype(np.int32)
    x0i, x1i = xi & mask, (xi + 1) & mask
    base = np.take(atlas.level_offset, key)
    row0 = base + (yi & mask) * size
    row1 = base + ((yi + 1) & mask) * size
    wy1 = fy * weight
    wy0 = weight - wy1
    w01 = fx * wy0
    w11 = fx * wy1
    taps = ((row0 + x0i, wy0 - w01), (row0 + x1i, w01), (row1 + x0i, wy1 - w11), (row1 + x1i, w11))
    out = None
    for index, w in taps:
        term = np.take(atlas.texels, index, axis=0) * w[:, None]  # np.take is much faster than t[index]
        out = term if out is None else out + term
    return out


def sample_atlas(
    atlas: TextureAtlas, tex: np.ndarray, u: np.ndarray, v: np.ndarray, texels_per_pixel: np.ndarray
) -> np.ndarray:
    """Trilinear (mipmapped) lookup; ``u, v`` in level-0 texels (wrapping), returns (N, 4).

    The level of detail is log2 of the pixel footprint in texels, so a texture looks the same from
    every distance (prefiltered) instead of aliasing — frames then agree photometrically.
    """
    size = np.take(atlas.sizes, tex)
    u = np.mod(u, size).astype(np.float32)
    v = np.mod(v, size).astype(np.float32)
    top = np.take(atlas.levels, tex) - 1
    lod = np.minimum(np.log2(np.maximum(texels_per_pixel, 1.0)).astype(np.float32), top.astype(np.float32))
    l0 = lod.astype(np.int32)  # lod >= 0, so truncation is floor
    frac = lod - l0
    key0 = (tex * atlas.max_levels + l0).astype(np.int32)
    key1 = key0 + (l0 < top)
    return _bilinear(atlas, key0, u, v, 1 - frac) + _bilinear(atlas, key1, u, v, frac)


def _noise(rng: np.random.Generator, n: int, lo: float, hi: float, aniso: tuple[float, float] = (1, 1)):
    """Periodic band-limited noise (difference of Gaussians in frequency), zero mean, unit std.

    ``lo``/``hi`` are in cycles per tile; ``aniso`` stretches frequencies (rows, cols) for streaks.
    """
    f = np.fft.fftfreq(n) * n
    r = np.hypot(f[:, None] * aniso[0], f[None, :] * aniso[1])
    band = np.exp(-((r / hi) ** 2)) - np.exp(-((r / max(lo, 1e-3)) ** 2))
    field_ = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * band))
    return (field_ - field_.mean()) / (field_.std() + 1e-12)


def _fractal(rng: np.random.Generator, n: int, octaves: list[tuple[float, float, float]]) -> np.ndarray:
    """Sum of band noises, each given as (lo, hi, amplitude)."""
    return sum(a * _noise(rng, n, lo, hi) for lo, hi, a in octaves)


def _tile(rgb: np.ndarray, paint: np.ndarray | float = 0.0) -> np.ndarray:
    rgb = np.clip(rgb, 0.0, 1.5)
    paint = np.broadcast_to(np.asarray(paint, dtype=np.float64), rgb.shape[:2])
    return np.concatenate([rgb, paint[..., None]], -1).astype(np.float32)


def _grey(value: np.ndarray, colour: tuple[float, float, float]) -> np.ndarray:
    return value[..., None] * np.asarray(colour)


def _grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre coordinates in [0, 1): rows (y, up the surface) and columns (x)."""
    c = (np.arange(n) + 0.5) / n
    return np.meshgrid(c, c, indexing="ij")


def _asphalt(rng: np.random.Generator, n: int = 512) -> np.ndarray:
    g = 0.30 + _fractal(rng, n, [(2, 6, 0.035), (10, 40, 0.035), (60, 180, 0.04)])
    specks = _noise(rng, n, 80, 220)
    g += 0.10 * (specks > 1.8) - 0.06 * (specks < -2.0)
    patches = _noise(rng, n, 1, 4)
    g -= 0.05 * (patches > 1.1)
    return _tile(_grey(g, (0.97, 1.0, 1.04)))


def _sidewalk(rng: np.random.Generator, n: int = 256, slabs: int = 8) -> np.ndarray:
    y, x = _grid(n)
    jitter = rng.uniform(-0.06, 0.06, (slabs, slabs))
    g = 0.56 + jitter[(y * slabs).astype(int), (x * slabs).astype(int)]
    g += _fractal(rng, n, [(20, 60, 0.025), (60, 200, 0.03)])
    fx, fy = (x * slabs) % 1.0, (y * slabs) % 1.0
    joint = (np.minimum(fx, 1 - fx) < 0.03) | (np.minimum(fy, 1 - fy) < 0.03)
    g = np.where(joint, 0.32, g)
    return _tile(_grey(g, (1.0, 0.98, 0.94)))


def _kerb(rng: np.random.Generator, n: int = 128) -> np.ndarray:
    y, x = _grid(n)
    g = 0.66 + _fractal(rng, n, [(8, 30, 0.03), (30, 90, 0.03)])
    g = np.where(np.minimum(x % 0.25, 0.25 - x % 0.25) < 0.006, 0.4, g)  # joints every 0.5 m
    return _tile(_grey(g, (1.0, 1.0, 1.0)))


def _grass(rng: np.random.Generator, n: int = 256) -> np.ndarray:
    a = _fractal(rng, n, [(2, 8, 0.5), (10, 40, 0.6), (50, 160, 0.7)])
    dirt = _noise(rng, n, 2, 10) > 0.8
    green = np.stack([0.22 + 0.05 * a, 0.36 + 0.08 * a, 0.14 + 0.03 * a], -1)
    brown = np.stack([0.38 + 0.05 * a, 0.31 + 0.04 * a, 0.22 + 0.03 * a], -1)
    return _tile(np.where(dirt[..., None], brown, green))


def _windows(x, y, bays: int, floors: int, x0: float, x1: float, y0: float, y1: float):
    """Window mask over a tile of ``bays`` x ``floors`` cells, and the cell index of each texel."""
    cx, cy = x * bays, y * floors
    fx, fy = cx % 1.0, cy % 1.0
    inside = (fx >= x0) & (fx < x1) & (fy >= y0) & (fy < y1)
    frame = (fx >= x0 - 0.03) & (fx < x1 + 0.03) & (fy >= y0 - 0.04) & (fy < y1 + 0.03) & ~inside
    return inside, frame, cx.astype(int), cy.astype(int), fx, fy


def _facade(rng: np.random.Generator, style: int, n: int = 256) -> np.ndarray:
    """A 6 m x 6 m facade tile: 2 bays x 2 floors of 3 m, wall paint-tinted, windows fixed."""
    y, x = _grid(n)
    detail = _fractal(rng, n, [(4, 16, 0.03), (30, 120, 0.04)])
    if style == 0:  # brick: 24 bricks a row (25 cm), 80 rows (7.5 cm), running bond
        row = (y * 80).astype(int)
        bx = x * 24 + 0.5 * (row % 2)
        mortar = (np.minimum(bx % 1, 1 - bx % 1) < 0.06) | (np.minimum((y * 80) % 1, 1 - (y * 80) % 1) < 0.1)
        per_brick = rng.uniform(0.75, 1.05, (80, 25))[row, bx.astype(int) % 25]
        paint = np.where(mortar, 0.0, per_brick + detail)
        rgb = np.where(mortar[..., None], 0.55, 0.0) * np.ones(3)
        win = (0.28, 0.72, 0.25, 0.80)
    elif style == 1:  # plaster with a floor band
        band = np.minimum((y * 2) % 1, 1 - (y * 2) % 1) < 0.025
        paint = 0.95 + 2.0 * detail - 0.25 * band
        rgb = np.zeros((n, n, 3))
        win = (0.3, 0.7, 0.3, 0.78)
    elif style == 2:  # concrete panels 1.5 m x 1.5 m
        fx4, fy4 = (x * 4) % 1, (y * 4) % 1
        seam = (np.minimum(fx4, 1 - fx4) < 0.015) | (np.minimum(fy4, 1 - fy4) < 0.015)
        stains = 0.06 * _noise(rng, n, 2, 12)
        paint = np.where(seam, 0.55, 0.9 + stains + 1.5 * detail)
        rgb = np.zeros((n, n, 3))
        win = (0.22, 0.78, 0.35, 0.75)
    else:  # glass office: wide windows and mullions
        paint = 0.85 + detail
        rgb = np.zeros((n, n, 3))
        win = (0.06, 0.94, 0.12, 0.9)
    inside, frame, cx, cy, fx, fy = _windows(x, y, 2, 2, *win)
    shade = rng.uniform(0.05, 0.28, (2, 2))[cy % 2, cx % 2]  # curtains / lights per window
    glass = shade[..., None] * np.array([0.8, 0.9, 1.05]) + 0.08 * fy[..., None] ** 2
    glass += 0.03 * _noise(rng, n, 10, 60)[..., None]
    if style == 3:
        mullion = np.minimum((fx * 6) % 1, 1 - (fx * 6) % 1) < 0.04
        glass = np.where(mullion[..., None], 0.35, glass)
    rgb = np.where(inside[..., None], glass, np.where(frame[..., None], 0.75, rgb))
    paint = np.where(inside | frame, 0.0, paint)
    return _tile(rgb, paint)


def _roof(rng: np.random.Generator, n: int = 128) -> np.ndarray:
    g = 0.32 + _fractal(rng, n, [(4, 16, 0.04), (30, 64, 0.06)])
    return _tile(_grey(g, (1.0, 0.97, 0.95)))


def _car_body_side(rng: np.random.Generator, n: int = 128) -> np.ndarray:
    """Normalised to the face: x along the car (0 = rear), y up (0 = ground); nominal 4.2 m x 1 m."""
    y, x = _grid(n)
    mx, my = x * 4.2, y * 1.0
    paint = 0.9 + 0.04 * _noise(rng, n, 8, 40)
    rgb = np.zeros((n, n, 3))
    wheel = np.zeros((n, n), dtype=bool)
    rim = np.zeros((n, n), dtype=bool)
    for wx in (0.8, 3.4):
        r = np.hypot(mx - wx, my - 0.33)
        wheel |= r < 0.33
        rim |= r < 0.17
    seam = ((np.abs(mx - 1.55) < 0.012) | (np.abs(mx - 2.75) < 0.012)) & (my > 0.3)
    handle = (np.abs(mx - 1.8) < 0.09) & (np.abs(my - 0.8) < 0.02) | (np.abs(mx - 3.0) < 0.09) & (
        np.abs(my - 0.8) < 0.02
    )
    sill = my < 0.12
    dark = wheel | sill
    rgb = np.where(dark[..., None], 0.06, rgb)
    rgb = np.where(rim[..., None], 0.45, rgb)
    rgb = np.where((seam | handle)[..., None], 0.1, rgb)
    paint = np.where(dark | rim | seam | handle, 0.0, paint)
    return _tile(rgb, paint)


def _car_body_end(rng: np.random.Generator, front: bool, n: int = 64) -> np.ndarray:
    """x across the car (0..1 of 1.8 m), y up (0..1 of 1 m)."""
    y, x = _grid(n)
    paint = 0.88 + 0.04 * _noise(rng, n, 4, 20)
    rgb = np.zeros((n, n, 3))
    lamp = (np.abs(x - 0.14) < 0.09) | (np.abs(x - 0.86) < 0.09)
    lamp &= np.abs(y - 0.72) < 0.07
    lamp_col = np.array([0.95, 0.95, 0.85]) if front else np.array([0.75, 0.08, 0.06])
    plate = (np.abs(x - 0.5) < 0.14) & (np.abs(y - 0.42) < 0.06)
    grille = front & (np.abs(x - 0.5) < 0.25) & (np.abs(y - 0.65) < 0.08)
    bumper = (y > 0.18) & (y < 0.3)
    rgb = np.where(lamp[..., None], lamp_col, rgb)
    rgb = np.where(plate[..., None], 0.9, rgb)
    rgb = np.where((grille | bumper | (y < 0.12))[..., None], 0.08, rgb)
    paint = np.where(lamp | plate | grille | bumper | (y < 0.12), 0.0, paint)
    return _tile(rgb, paint)


def _cabin(rng: np.random.Generator, side: bool, n: int = 64) -> np.ndarray:
    """Glass with painted pillars; ``side`` has three pillars, ends a frame around one pane."""
    y, x = _grid(n)
    paint = 0.88 + 0.03 * _noise(rng, n, 4, 20)
    if side:
        pillar = (x < 0.07) | (np.abs(x - 0.5) < 0.04) | (x > 0.93)
    else:
        pillar = (x < 0.08) | (x > 0.92)
    frame = pillar | (y < 0.12) | (y > 0.9)
    glass = (0.1 + 0.12 * y)[..., None] * np.array([0.85, 0.95, 1.05]) + 0.02 * _noise(rng, n, 4, 24)[
        ..., None
    ]
    rgb = np.where(frame[..., None], 0.0, glass)
    return _tile(rgb, np.where(frame, paint, 0.0))


def _paint(rng: np.random.Generator, n: int = 64) -> np.ndarray:
    return _tile(np.zeros((n, n, 3)), 0.9 + 0.05 * _noise(rng, n, 4, 24))


def _metal(rng: np.random.Generator, n: int = 64) -> np.ndarray:
    g = 0.5 + 0.06 * _noise(rng, n, 2, 20, aniso=(0.2, 1.0)) + 0.03 * _noise(rng, n, 10, 30)
    return _tile(_grey(g, (0.95, 0.97, 1.0)))


def _bark(rng: np.random.Generator, n: int = 128) -> np.ndarray:
    g = 0.32 + 0.10 * _noise(rng, n, 3, 30, aniso=(0.15, 1.0)) + 0.04 * _noise(rng, n, 20, 60)
    return _tile(_grey(g, (1.0, 0.78, 0.58)))


def _leaves(rng: np.random.Generator, n: int = 256) -> np.ndarray:
    a = _noise(rng, n, 10, 40)
    b = _noise(rng, n, 40, 120)
    light = 0.5 + 0.25 * np.tanh(1.5 * a) + 0.12 * b
    hue = _noise(rng, n, 1, 4)
    rgb = np.stack([0.18 + 0.05 * hue, 0.42 + 0.03 * hue, 0.12 + 0.0 * hue], -1) * light[..., None]
    return _tile(rgb)


def _sign(rng: np.random.Generator, n: int = 64) -> np.ndarray:
    y, x = _grid(n)
    r = np.hypot(x - 0.5, y - 0.5)
    kind = rng.integers(0, 2)
    ring = np.array([0.85, 0.1, 0.08]) if kind == 0 else np.array([0.1, 0.3, 0.8])
    rgb = np.where((r < 0.45)[..., None], np.where((r < 0.33)[..., None], 0.92, ring), 0.55)
    bar = (np.abs(y - 0.5) < 0.07) & (np.abs(x - 0.5) < 0.22)
    rgb = np.where(bar[..., None], 0.1 if kind == 0 else 0.92, rgb)
    return _tile(rgb)


@dataclass
class TextureIds:
    asphalt: int
    sidewalk: int
    kerb: int
    grass: int
    facades: list[int]
    roof: int
    car_side: int
    car_front: int
    car_back: int
    cabin_side: int
    cabin_end: int
    car_top: int
    metal: int
    bark: int
    leaves: int
    sign: int


def make_textures(rng: np.random.Generator) -> tuple[TextureAtlas, TextureIds]:
    tiles: list[np.ndarray] = []

    def add(tile: np.ndarray) -> int:
        tiles.append(tile)
        return len(tiles) - 1

    ids = TextureIds(
        asphalt=add(_asphalt(rng)),
        sidewalk=add(_sidewalk(rng)),
        kerb=add(_kerb(rng)),
        grass=add(_grass(rng)),
        facades=[add(_facade(rng, style)) for style in range(4)],
        roof=add(_roof(rng)),
        car_side=add(_car_body_side(rng)),
        car_front=add(_car_body_end(rng, front=True)),
        car_back=add(_car_body_end(rng, front=False)),
        cabin_side=add(_cabin(rng, side=True)),
        cabin_end=add(_cabin(rng, side=False)),
        car_top=add(_paint(rng)),
        metal=add(_metal(rng)),
        bark=add(_bark(rng)),
        leaves=add(_leaves(rng)),
        sign=add(_sign(rng)),
    )
    return build_atlas(tiles), ids


# Texels per metre of the metric ground / building textures (tile size / tile extent).
ASPHALT_DENSITY = 512 / 12.8
SIDEWALK_DENSITY = 256 / 4.0
KERB_DENSITY = 128 / 2.0
GRASS_DENSITY = 256 / 8.0
FACADE_DENSITY = 256 / 6.0
ROOF_DENSITY = 128 / 4.0


# --------------------------------------------------------------------------- the road


@dataclass
class RoadPath:
    """Dense centre line: arc length s, position (x, z), heading (0 = +z, positive turns right)."""

    s: np.ndarray
    x: np.ndarray
    z: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    tree: cKDTree

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position and heading at arc lengths ``s`` (linear interpolation, clamped to the ends)."""
        return np.interp(s, self.s, self.x), np.interp(s, self.s, self.z), np.interp(s, self.s, self.heading)

    def offset_point(self, s, d):
        """World (x, z) at arc length ``s`` and signed lateral offset ``d`` (positive = right)."""
        x, z, h = self.at(s)
        return x + d * np.cos(h), z - d * np.sin(h), h


def generate_path(rng: np.random.Generator, min_length: float) -> RoadPath:
    """Straights, gentle curves and 90 degree turns, heading kept within +-90 deg of the start.

    Bounding the heading makes z monotonic, so the road never crosses itself.
    """
    kappa: list[np.ndarray] = [np.zeros(int(30 / PATH_STEP))]  # start straight
    heading = 0.0
    total = 30.0
    limit = np.pi / 2
    while total < min_length:
        kind = rng.choice(3, p=[0.45, 0.4, 0.15])
        if kind == 0:
            length, angle = rng.uniform(30, 140), 0.0
        else:
            if kind == 1:
                radius, angle = rng.uniform(60, 250), rng.uniform(np.deg2rad(8), np.deg2rad(40))
            else:
                radius, angle = rng.uniform(15, 24), np.pi / 2
            sign = rng.choice([-1.0, 1.0])
            if abs(heading + sign * angle) > limit + 1e-9:
                sign = -sign  # |heading| <= 90 deg and angle <= 90 deg, so the other way always fits
            angle *= sign
            length = abs(angle) * radius
        n = max(int(length / PATH_STEP), 1)
        kappa.append(np.full(n, angle / (n * PATH_STEP)))
        heading += angle
        total += n * PATH_STEP
    k = np.concatenate(kappa + [np.zeros(int(30 / PATH_STEP))])
    # Ease curvature in and out (clothoid-like) so yaw rate is smooth; preserves each turn's angle.
    win = int(8 / PATH_STEP)
    k = uniform_filter1d(uniform_filter1d(k, win, mode="nearest"), win, mode="nearest")
    theta = np.concatenate([[0.0], np.cumsum(k[:-1] * PATH_STEP)])
    mid = theta + 0.5 * k * PATH_STEP
    x = np.concatenate([[0.0], np.cumsum(np.sin(mid[:-1]) * PATH_STEP)])
    z = np.concatenate([[0.0], np.cumsum(np.cos(mid[:-1]) * PATH_STEP)])
    s = np.arange(len(k)) * PATH_STEP
    return RoadPath(s, x, z, theta, k, cKDTree(np.stack([x, z], 1)))


def road_coordinates(path: RoadPath, px: np.ndarray, pz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) of world ground points: arc length of the nearest centre-line point, signed offset."""
    _, i = path.tree.query(np.stack([px, pz], 1))
    n = len(path.s)
    best_s = np.zeros(len(px))
    best_d = np.zeros(len(px))
    best_e = np.full(len(px), np.inf)
    for j in (np.clip(i - 1, 0, n - 2), np.clip(i, 0, n - 2)):
        ax, az = path.x[j], path.z[j]
        tx, tz = path.x[j + 1] - ax, path.z[j + 1] - az
        seg = np.hypot(tx, tz)
        tx, tz = tx / seg, tz / seg
        wx, wz = px - ax, pz - az
        along = wx * tx + wz * tz
        clipped = np.clip(along, 0.0, seg)
        perp = wx * tz - wz * tx  # right normal is (tz, -tx)
        err = (along - clipped) ** 2 + perp**2
        better = err < best_e
        best_e = np.where(better, err, best_e)
        best_s = np.where(better, path.s[j] + clipped, best_s)
        best_d = np.where(better, perp, best_d)
    return best_s, best_d


@dataclass
class RoadMap:
    """(s, d) road coordinates precomputed on a sparse 1 m lattice within ``ROADMAP_BAND`` of the road.

    Rendering looks a ground point up by its cell and interpolates bilinearly: a fixed function of the
    world position (so frames agree exactly), far cheaper per pixel than a nearest-point search.
    """

    origin: np.ndarray  # (x0, z0) of lattice index (0, 0)
    stride: int  # key = ix * stride + iz
    keys: np.ndarray  # (C,) int64, sorted cell keys
    s: np.ndarray  # (C, 4) arc length at the corners (00, 10, 01, 11) = (ix, iz) + (0|1, 0|1)
    d: np.ndarray  # (C, 4) signed lateral offset at the corners

    def lookup(self, px: np.ndarray, pz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, d, found) for world ground points; ``found`` is False farther than the band."""
        fx = px - self.origin[0]
        fz = pz - self.origin[1]
        ix = np.floor(fx)
        iz = np.floor(fz)
        inside = (ix >= 0) & (ix < self.stride - 1) & (iz >= 0) & (iz < self.stride - 1)
        key = np.where(inside, ix * self.stride + iz, -1).astype(np.int64)
        pos = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        found = np.take(self.keys, pos) == key
        wx = (fx - ix)[:, None]
        wz = (fz - iz)[:, None]
        w = np.concatenate([(1 - wx) * (1 - wz), wx * (1 - wz), (1 - wx) * wz, wx * wz], 1)
        s = np.einsum("nk,nk->n", np.take(self.s, pos, axis=0), w)
        d = np.einsum("nk,nk->n", np.take(self.d, pos, axis=0), w)
        return s, np.where(found, d, np.inf), found


ROADMAP_BAND = 15.0  # metres either side of the centre line; beyond it the ground is verge


def build_road_map(path: RoadPath) -> RoadMap:
    x0, z0 = path.x.min() - ROADMAP_BAND - 2, path.z.min() - ROADMAP_BAND - 2
    stride = int(max(path.x.max() - x0, path.z.max() - z0) + ROADMAP_BAND + 4)
    step = max(int(1.0 / PATH_STEP), 1)
    cx = np.floor(path.x[::step] - x0).astype(np.int64)
    cz = np.floor(path.z[::step] - z0).astype(np.int64)
    r = int(ROADMAP_BAND) + 2
    off = np.arange(-r, r + 1)
    ox, oz = np.meshgrid(off, off, indexing="ij")
    # Lattice corners near the centre line, in chunks so long roads do not need a huge temporary.
    chunks = [
        np.unique(
            ((cx[i : i + 256, None] + ox.ravel()) * stride + (cz[i : i + 256, None] + oz.ravel())).ravel()
        )
        for i in range(0, len(cx), 256)
    ]
    corner_keys = np.unique(np.concatenate(chunks))
    kx, kz = corner_keys // stride, corner_keys % stride
    s, d = road_coordinates(path, kx + x0, kz + z0)
    keep = np.abs(d) <= ROADMAP_BAND + 2
    corner_keys, s, d = corner_keys[keep], s[keep], d[keep]
    # A cell is usable when all four corners are known.
    deltas = np.array([0, stride, 1, stride + 1])
    idx = np.searchsorted(corner_keys, corner_keys[:, None] + deltas)
    idx = np.minimum(idx, len(corner_keys) - 1)
    ok = (corner_keys[idx] == corner_keys[:, None] + deltas).all(1)
    cells = corner_keys[ok]
    return RoadMap(np.array([x0, z0]), stride, cells, s[idx[ok]], d[idx[ok]])


# --------------------------------------------------------------------------- objects


@dataclass
class Primitives:
    """Boxes, vertical cylinders and vertical-axis ellipsoids, as parallel arrays.

    ``centre``/``yaw``/``half`` give each one's oriented bounding box (yaw about the vertical axis;
    local x = right, z = forward). Textures per face class: +x, -x, +z, -z, top, bottom (cylinders and
    ellipsoids use column 0), with texels per metre along the two surface axes.
    """

    kind: np.ndarray  # (N,) int8
    centre: np.ndarray  # (N, 3) float64, internal world
    yaw: np.ndarray  # (N,)
    half: np.ndarray  # (N, 3)
    tex: np.ndarray  # (N, 6) int64
    du: np.ndarray  # (N, 6) texels per metre along the face's first axis
    dv: np.ndarray  # (N, 6)
    tint: np.ndarray  # (N, 3)
    moving: np.ndarray  # (N,) bool

    @staticmethod
    def empty() -> Primitives:
        return Primitives(
            np.zeros(0, np.int8),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 6), np.int64),
            np.zeros((0, 6)),
            np.zeros((0, 6)),
            np.zeros((0, 3)),
            np.zeros(0, bool),
        )

    def __len__(self) -> int:
        return len(self.kind)

    def take(self, idx: np.ndarray) -> Primitives:
        return Primitives(*(getattr(self, f)[idx] for f in PRIMITIVE_FIELDS))

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)] or [Primitives.empty()]
        return Primitives(*(np.concatenate([getattr(p, f) for p in parts]) for f in PRIMITIVE_FIELDS))


PRIMITIVE_FIELDS = ("kind", "centre", "yaw", "half", "tex", "du", "dv", "tint", "moving")


class PrimitiveList:
    """Collects primitives one at a time while a world is generated."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, kind, centre, yaw, half, tex, du, dv, tint, moving=False) -> None:
        self.rows.append((kind, centre, yaw, half, tex, du, dv, tint, moving))

    def build(self) -> Primitives:
        if not self.rows:
            return Primitives.empty()
        cols = list(zip(*self.rows, strict=True))
        return Primitives(
            np.array(cols[0], np.int8),
            np.array(cols[1], float).reshape(-1, 3),
            np.array(cols[2], float),
            np.array(cols[3], float).reshape(-1, 3),
            np.array(cols[4], np.int64).reshape(-1, 6),
            np.array(cols[5], float).reshape(-1, 6),
            np.array(cols[6], float).reshape(-1, 6),
            np.array(cols[7], float).reshape(-1, 3),
            np.array(cols[8], bool),
        )


CAR_COLOURS = np.array(
    [
        [0.9, 0.9, 0.88],
        [0.6, 0.62, 0.64],
        [0.12, 0.12, 0.13],
        [0.7, 0.1, 0.08],
        [0.12, 0.25, 0.6],
        [0.25, 0.4, 0.3],
        [0.8, 0.7, 0.45],
        [0.35, 0.35, 0.4],
        [0.85, 0.45, 0.1],
    ]
)
WALL_COLOURS = np.array(
    [
        [0.62, 0.3, 0.22],
        [0.72, 0.6, 0.45],
        [0.8, 0.78, 0.72],
        [0.55, 0.55, 0.58],
        [0.75, 0.68, 0.55],
        [0.6, 0.45, 0.35],
        [0.85, 0.82, 0.7],
        [0.5, 0.56, 0.62],
    ]
)


@dataclass
class CarShape:
    length: float
    width: float
    colour: np.ndarray


def random_car(rng: np.random.Generator) -> CarShape:
    colour = CAR_COLOURS[rng.integers(len(CAR_COLOURS))] * rng.uniform(0.9, 1.05)
    return CarShape(rng.uniform(3.8, 4.8), rng.uniform(1.68, 1.9), colour)


def add_car(out: PrimitiveList, ids: TextureIds, car: CarShape, x, z, yaw, moving: bool) -> None:
    """A car as two boxes: body (0-1.0 m, wheels painted on) and a narrower cabin (1.0-1.45 m)."""
    L, W = car.length, car.width
    fwd = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    base = np.array([x, 0.0, z])
    body_tex = [ids.car_side, ids.car_side, ids.car_front, ids.car_back, ids.car_top, ids.car_top]
    out.add(
        KIND_BOX,
        base + [0, -0.5, 0],
        yaw,
        (W / 2, 0.5, L / 2),
        body_tex,
        [128 / L, 128 / L, 64 / W, 64 / W, 64 / W, 64 / W],
        [128.0, 128.0, 64.0, 64.0, 64 / L, 64 / L],
        car.colour,
        moving,
    )
    cl, cw = 0.55 * L, 0.86 * W
    cabin_tex = [ids.cabin_side, ids.cabin_side, ids.cabin_end, ids.cabin_end, ids.car_top, ids.car_top]
    out.add(
        KIND_BOX,
        base - 0.08 * L * fwd + [0, -1.225, 0],
        yaw,
        (cw / 2, 0.225, cl / 2),
        cabin_tex,
        [64 / cl, 64 / cl, 64 / cw, 64 / cw, 64 / cw, 64 / cw],
        [64 / 0.45, 64 / 0.45, 64 / 0.45, 64 / 0.45, 64 / cl, 64 / cl],
        car.colour,
        moving,
    )


def _clear_of_road(path: RoadPath, xs: np.ndarray, zs: np.ndarray, clearance: float) -> bool:
    dist, _ = path.tree.query(np.stack([xs, zs], 1))
    return bool(dist.min() >= clearance)


def _footprint(x, z, yaw, half_x, half_z, step=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points over a yawed rectangle (edges included)."""
    a = np.linspace(-half_x, half_x, max(int(2 * half_x / step), 1) + 1)
    b = np.linspace(-half_z, half_z, max(int(2 * half_z / step), 1) + 1)
    A, B = np.meshgrid(a, b)
    return x + A * np.cos(yaw) + B * np.sin(yaw), z - A * np.sin(yaw) + B * np.cos(yaw)


def place_static(rng: np.random.Generator, path: RoadPath, ids: TextureIds) -> Primitives:
    """Buildings, parked cars, trees, street lights and signs along both sides of the road."""
    out = PrimitiveList()
    end = path.length - 5.0
    for side in (1.0, -1.0):
        _place_buildings(rng, path, ids, side, end, out)
        _place_parked_cars(rng, path, ids, side, end, out)
        _place_trees_and_poles(rng, path, ids, side, end, out)
    return out.build()


def _place_buildings(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList):
    s = rng.uniform(-5, 10)
    sidewalk = rng.uniform(2.5, 4.0)
    while s < end:
        length = rng.uniform(8, 30)
        depth = rng.uniform(8, 16)
        height = rng.choice(
            [rng.uniform(6, 10), rng.uniform(10, 16), rng.uniform(15, 22)], p=[0.4, 0.45, 0.15]
        )
        front = ROAD_HALF + sidewalk + rng.uniform(0.0, 2.5)
        sc = s + length / 2
        for extra in (0.0, 3.0, 8.0):  # on the inside of bends, push the block back until clear
            d = side * (front + extra + depth / 2)
            x, z, yaw = path.offset_point(sc, d)
            fx, fz = _footprint(x, z, yaw, depth / 2, length / 2)
            if _clear_of_road(path, fx.ravel(), fz.ravel(), ROAD_HALF + sidewalk - 0.3):
                style = int(rng.integers(4))
                tint = WALL_COLOURS[rng.integers(len(WALL_COLOURS))] * rng.uniform(0.85, 1.1)
                tex = [ids.facades[style]] * 4 + [ids.roof, ids.roof]
                out.add(
                    KIND_BOX,
                    (x, -height / 2, z),
                    yaw,
                    (depth / 2, height / 2, length / 2),
                    tex,
                    [FACADE_DENSITY] * 4 + [ROOF_DENSITY] * 2,
                    [FACADE_DENSITY] * 4 + [ROOF_DENSITY] * 2,
                    tint,
                )
                break
        s += length + (0.0 if rng.random() < 0.45 else rng.uniform(2, 12))


def _place_parked_cars(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList):
    s = rng.uniform(0, 8)
    density = rng.uniform(0.3, 0.8)
    while s < end:
        slot = rng.uniform(5.5, 7.5)
        if rng.random() < density:
            car = random_car(rng)
            d = side * (LANES_HALF + PARKING_WIDTH / 2 + rng.uniform(-0.15, 0.15))
            x, z, yaw = path.offset_point(s + slot / 2, d)
            yaw = yaw + rng.uniform(-0.04, 0.04) + (0.0 if side > 0 else np.pi)
            fx, fz = _footprint(x, z, yaw, car.width / 2, car.length / 2, step=0.5)
            if _clear_of_road(path, fx.ravel(), fz.ravel(), LANES_HALF + 0.05):
                add_car(out, ids, car, x, z, yaw, moving=False)
        s += slot


def _place_trees_and_poles(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList):
    s = rng.uniform(0, 10)
    tree_prob = rng.uniform(0.3, 0.8)
    while s < end:
        if rng.random() < tree_prob:
            x, z, _ = path.offset_point(s, side * (ROAD_HALF + KERB_WIDTH + rng.uniform(0.6, 1.0)))
            if _clear_of_road(path, np.array([x]), np.array([z]), ROAD_HALF + 0.4):
                r = rng.uniform(0.12, 0.22)
                trunk = rng.uniform(2.8, 4.0)
                rxz, ry = rng.uniform(1.3, 2.2), rng.uniform(1.2, 2.0)
                circ = 2 * np.pi * r
                out.add(
                    KIND_CYLINDER,
                    (x, -trunk / 2, z),
                    0.0,
                    (r, trunk / 2, r),
                    [ids.bark] * 6,
                    [128 / circ] * 6,
                    [64.0] * 6,
                    (1.0, 1.0, 1.0),
                )
                out.add(
                    KIND_ELLIPSOID,
                    (x, -(trunk + 0.5 * ry), z),
                    0.0,
                    (rxz, ry, rxz),
                    [ids.leaves] * 6,
                    [256 / (2 * np.pi * rxz)] * 6,
                    [256 / (2 * ry)] * 6,
                    (1.0, 1.0, 1.0),
                )
        s += rng.uniform(7, 15)
    s = rng.uniform(0, 20)
    while s < end:
        x, z, yaw = path.offset_point(s, side * (ROAD_HALF + KERB_WIDTH + 0.35))
        if _clear_of_road(path, np.array([x]), np.array([z]), ROAD_HALF + 0.2):
            if rng.random() < 0.6:
                _add_street_light(rng, ids, x, z, yaw, side, out)
            else:
                _add_sign(rng, ids, x, z, yaw, side, out)
        s += rng.uniform(18, 40)


def _add_street_light(rng, ids: TextureIds, x, z, yaw, side, out: PrimitiveList):
    r = rng.uniform(0.07, 0.1)
    h = rng.uniform(6.0, 8.5)
    circ = 2 * np.pi * r
    out.add(
        KIND_CYLINDER,
        (x, -h / 2, z),
        0.0,
        (r, h / 2, r),
        [ids.metal] * 6,
        [64 / circ] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )
    arm = 1.6
    # the arm reaches over the road: local -x on the right side, +x on the left
    ax, az = x - side * (arm / 2) * np.cos(yaw), z + side * (arm / 2) * np.sin(yaw)
    out.add(
        KIND_BOX,
        (ax, -(h - 0.1), az),
        yaw,
        (arm / 2 + r, 0.08, 0.12),
        [ids.metal] * 6,
        [64.0] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )


def _add_sign(rng, ids: TextureIds, x, z, yaw, side, out: PrimitiveList):
    r = 0.045
    h = rng.uniform(2.2, 2.8)
    circ = 2 * np.pi * r
    out.add(
        KIND_CYLINDER,
        (x, -h / 2, z),
        0.0,
        (r, h / 2, r),
        [ids.metal] * 6,
        [64 / circ] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )
    size = rng.uniform(0.6, 0.8)
    # Right-side signs face oncoming camera traffic (the -z face looks back along the road).
    face_yaw = yaw if side > 0 else yaw + np.pi
    tex = [ids.metal, ids.metal, ids.metal, ids.sign, ids.metal, ids.metal]
    out.add(
        KIND_BOX,
        (x, -(h + size / 2), z),
        face_yaw,
        (size / 2, size / 2, 0.03),
        tex,
        [64 / size] * 6,
        [64 / size] * 6,
        (1.0, 1.0, 1.0),
    )


# --------------------------------------------------------------------------- moving cars and camera


@dataclass
class MovingCars:
    """Cars driving along the road, by arc length: oncoming ones at ``s0 + velocity * frame`` and at
    most one lead car at ``lead_s[frame]`` (a varying gap ahead of the camera)."""

    s0: np.ndarray  # (n,)
    velocity: np.ndarray  # (n,) metres per frame along s (negative: oncoming)
    d: np.ndarray  # (n,) lane offset
    shapes: list[CarShape]
    lead_s: np.ndarray | None  # (num_frames,) arc length of the lead car, or None
    lead_shape: CarShape | None

    def positions(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[CarShape]]:
        """Arc length, lane offset, direction (+1 with us, -1 oncoming) and shape of every car."""
        s = self.s0 + self.velocity * frame
        d, direction, shapes = self.d, np.where(self.velocity < 0, -1.0, 1.0), list(self.shapes)
        if self.lead_s is not None:
            s = np.append(s, self.lead_s[frame])
            d = np.append(d, LANE_WIDTH / 2)
            direction = np.append(direction, 1.0)
            shapes.append(self.lead_shape)
        return s, d, direction, shapes


def plan_moving_cars(rng: np.random.Generator, path: RoadPath, cam_s: np.ndarray) -> MovingCars:
    num_frames = len(cam_s)
    speed = rng.uniform(0.6, 1.3)  # one speed for all oncoming cars, so they never overlap
    s0, ds, shapes = [], [], []
    s = cam_s[0] + rng.uniform(10, 60)
    while s < path.length + speed * num_frames:
        shapes.append(random_car(rng))
        s0.append(s)
        ds.append(-LANE_WIDTH / 2 + rng.uniform(-0.2, 0.2))
        s += rng.uniform(15, 120)
    lead_s, lead_shape = None, None
    if rng.random() < 0.7:  # a lead car in our lane, always 10-40 m ahead
        f = np.arange(num_frames)
        p1, p2 = rng.uniform(80, 250), rng.uniform(30, 70)
        a1, a2 = rng.uniform(0, 2 * np.pi, 2)
        gap = 22 + 10 * np.sin(2 * np.pi * f / p1 + a1) + 5 * np.sin(2 * np.pi * f / p2 + a2)
        lead_s, lead_shape = cam_s + np.clip(gap, 10, MAX_LEAD_GAP), random_car(rng)
    return MovingCars(np.array(s0), np.full(len(s0), -speed), np.array(ds), shapes, lead_s, lead_shape)


def moving_primitives(
    cars: MovingCars, path: RoadPath, ids: TextureIds, frame: int, near: np.ndarray | None = None
) -> Primitives:
    """The moving cars' boxes at ``frame``; with ``near`` = (x, z), only cars within the cull radius."""
    s, d, direction, shapes = cars.positions(frame)
    x, z, yaw = path.offset_point(s, d)
    keep = (s > 2.5) & (s < path.length - 2.5)
    if near is not None:
        keep &= np.hypot(x - near[0], z - near[1]) < CULL_RADIUS + 5.0
    out = PrimitiveList()
    for i in np.flatnonzero(keep):
        add_car(out, ids, shapes[i], x[i], z[i], yaw[i] + (0.0 if direction[i] > 0 else np.pi), moving=True)
    return out.build()


def plan_camera(rng: np.random.Generator, path: RoadPath, num_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world poses (num_frames, 4, 4) in the internal frame, and the arc length of each."""
    f = np.arange(num_frames, dtype=np.float64)

    def wave(amplitude: float, periods: tuple[float, float]) -> np.ndarray:
        p = rng.uniform(*periods)
        return amplitude * np.sin(2 * np.pi * f / p + rng.uniform(0, 2 * np.pi))

    speed = np.clip(0.85 + wave(0.25, (150, 400)) + wave(0.1, (40, 90)), 0.5, 1.2)
    # Slow down for bends: lateral acceleration <= 0.035 m/frame^2 (3.5 m/s^2 at 10 fps).
    k = maximum_filter1d(np.abs(path.curvature), int(30 / PATH_STEP))
    k = uniform_filter1d(k, int(20 / PATH_STEP))
    vmax = np.clip(np.sqrt(0.035 / np.maximum(k, 1e-6)), 0.5, 1.2)
    s = np.empty(num_frames)
    s[0] = 8.0
    for i in range(1, num_frames):
        s[i] = s[i - 1] + min(speed[i - 1], float(np.interp(s[i - 1], path.s, vmax)))
    lateral = LANE_WIDTH / 2 + wave(0.15, (60, 200))
    x, z, heading = path.offset_point(s, lateral)
    yaw = heading + wave(np.deg2rad(0.6), (30, 90))
    pitch = wave(np.deg2rad(0.4), (15, 40))
    roll = wave(np.deg2rad(0.3), (20, 50))
    height = CAMERA_HEIGHT + wave(0.01, (10, 30))
    poses = np.zeros((num_frames, 4, 4))
    for i in range(num_frames):
        poses[i, :3, :3] = _rot_y(yaw[i]) @ _rot_x(pitch[i]) @ _rot_z(roll[i])
        poses[i, :3, 3] = (x[i], -height[i], z[i])
        poses[i, 3, 3] = 1.0
    return poses, s


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# --------------------------------------------------------------------------- the world


@dataclass
class World:
    path: RoadPath
    road_map: RoadMap
    atlas: TextureAtlas
    ids: TextureIds
    static: Primitives
    cars: MovingCars
    poses: np.ndarray  # (F, 4, 4) internal camera-to-world
    sun: np.ndarray  # unit vector towards the sun (internal frame, y down)
    crossings: np.ndarray  # arc lengths where zebra crossings start
    centre_dash: float  # period of the dashed centre line (m)


def build_world(seed: int, num_frames: int) -> World:
    root = np.random.SeedSequence(seed)
    r_tex, r_path, r_static, r_cam, r_cars, r_misc = (np.random.default_rng(s) for s in root.spawn(6))
    atlas, ids = make_textures(r_tex)
    path = generate_path(r_path, 8.0 + 1.2 * num_frames + CULL_RADIUS + 60.0)
    static = place_static(r_static, path, ids)
    poses, cam_s = plan_camera(r_cam, path, num_frames)
    cars = plan_moving_cars(r_cars, path, cam_s)
    elevation, azimuth = r_misc.uniform(np.deg2rad(30), np.deg2rad(60)), r_misc.uniform(0, 2 * np.pi)
    sun = np.array(
        [np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)]
    )
    n_cross = max(int(path.length / 150), 1)
    crossings = np.sort(r_misc.uniform(20, path.length, n_cross))
    return World(
        path,
        build_road_map(path),
        atlas,
        ids,
        static,
        cars,
        poses,
        sun,
        crossings,
        float(r_misc.choice([9.0, 12.0])),
    )


# --------------------------------------------------------------------------- rendering

BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
BOX_EDGES = np.array(
    [[a, b] for a in range(8) for b in range(a + 1, 8) if np.abs(BOX_CORNERS[a] - BOX_CORNERS[b]).sum() == 2]
)
AMBIENT, DIFFUSE = 0.5, 0.6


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
    shade = np.float32(AMBIENT + DIFFUSE * max(-float(world.sun[1]), 0.0))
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
        parts.append(_finish_surface(surf, prims, gid, gdx, gdy, gdz, gz, fx, world.sun))
    if not parts:
        return _to_uint8(out, H, W)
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
    return _to_uint8(out, H, W)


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


def _finish_surface(surf, prims: Primitives, pid, dx, dy, dz, depth, fx: float, sun: np.ndarray) -> _Surface:
    tex, u, v, density, nx, ny, nz = surf
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    cos_inc = np.abs(nx * dx + ny * dy + nz * dz) / norm
    texels = depth * norm / fx * density / np.sqrt(np.maximum(cos_inc, 0.05))
    shade = AMBIENT + DIFFUSE * np.maximum(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
    return _Surface(
        tex,
        u.astype(np.float32),
        v.astype(np.float32),
        texels.astype(np.float32),
        np.take(prims.tint, pid, axis=0).astype(np.float32),
        shade.astype(np.float32),
    )


def _to_uint8(colour: np.ndarray, H: int, W: int) -> np.ndarray:
    return np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(H, W, 3)


# --------------------------------------------------------------------------- public API


def world_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI-like pinhole intrinsics: square pixels, fx = 0.58 W, principal point at the centre."""
    f = FX_OVER_WIDTH * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass
class WorldSequence:
    """A lazily rendered drive through one generated world."""

    intrinsics: np.ndarray
    num_frames: int
    height: int
    width: int
    world: World = field(repr=False)

    def render(self, index: int) -> RenderedFrame:
        if not 0 <= index < self.num_frames:
            raise MgdepthError(f"frame index {index} is outside 0..{self.num_frames - 1}")
        return render_frame(self.world, index, self.intrinsics, self.height, self.width)

    def frames(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            r = self.render(i)
            yield Frame(image=r.image, depth=r.depth, pose=r.pose, classes=r.classes)


def render_sequence(seed: int, num_frames: int, height: int, width: int) -> WorldSequence:
    """Generate the world of ``seed`` and a drive of ``num_frames`` frames; frames render on demand."""
    if int(seed) < 0:
        raise MgdepthError(f"seed must be >= 0, got {seed}")
    if num_frames < 1:
        raise MgdepthError(f"num_frames must be >= 1, got {num_frames}")
    if height < 8 or width < 8:
        raise MgdepthError(f"image size {height}x{width} is too small; use at least 8x8 (default 128x416)")
    world = build_world(int(seed), int(num_frames))
    return WorldSequence(world_intrinsics(height, width), int(num_frames), int(height), int(width), world)


def scene_seed(seed: int, split: str, index: int) -> int:
    """Seed of scene ``index`` of ``split``: disjoint ranges per split, so test worlds are held out."""
    return int(seed) * SEEDS_PER_BASE + SPLIT_SEED_OFFSET[split] + index


WORLD_VERSION = 1  # bump when the generator changes, so stale folders are not silently mixed in
SETTINGS_FILE = "world.json"


def _check_or_write_settings(out: Path, settings: dict) -> None:
    """Refuse to resume a folder rendered with other settings (its complete scenes would be kept)."""
    path = out / SETTINGS_FILE
    if path.is_file():
        try:
            previous = json.loads(read_regular_text(path, "world settings", MAX_CONFIG_BYTES))
        except (OSError, ValueError, RecursionError) as err:
            raise MgdepthError(f"{path} is unreadable ({err}); delete it or choose another --out") from err
        if not isinstance(previous, dict):
            raise MgdepthError(f"{path} is not a settings mapping; delete it or choose another --out")
        changed = {k: (previous.get(k), v) for k, v in settings.items() if previous.get(k) != v}
        if changed:
            listed = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items())
            raise MgdepthError(
                f"{out} holds a world rendered with other settings ({listed}); use another --out, "
                "rerun with the same settings to resume, or delete the folder"
            )
    else:
        others = [name for name in SPLIT_FILES if (out / name).exists()]
        if others:  # its split lists would be replaced and its scenes dropped from them
            raise MgdepthError(
                f"{out} already holds a prepared dataset ({', '.join(others)}) that is not a built-in world "
                f"(no {SETTINGS_FILE}); nothing was written. Choose an empty or new --out."
            )
        atomic_write_json(path, settings)


def render_world_dataset(
    out_dir: str | Path,
    height: int = 128,
    width: int = 416,
    train_scenes: int = 8,
    val_scenes: int = 2,
    test_scenes: int = 2,
    frames_per_scene: int = 200,
    seed: int = 0,
    progress: bool = True,
) -> Path:
    """Write the world dataset in the prepared format; complete scenes are skipped on a rerun."""
    from tqdm import tqdm

    counts = {"train": train_scenes, "val": val_scenes, "test": test_scenes}
    for split, n in counts.items():
        if n < 0 or n > SPLIT_SEED_OFFSET["test"] - SPLIT_SEED_OFFSET["val"]:
            raise MgdepthError(f"--{split}-scenes must be between 0 and 20000, got {n}")
    if frames_per_scene < 3:
        raise MgdepthError(
            f"--frames-per-scene must be at least 3 (training uses 3-frame snippets), got {frames_per_scene}"
        )
    if seed < 0:
        raise MgdepthError(f"--seed must be >= 0, got {seed}")
    if height < 8 or width < 8:
        raise MgdepthError(
            f"--height/--width {height}x{width} is too small; use at least 8 (default 128x416)"
        )
    if height > LIMITS["height"] or width > LIMITS["width"]:
        raise MgdepthError(
            f"--height/--width {height}x{width} is above the {LIMITS['height']}x{LIMITS['width']} limit"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MgdepthError(f"--out {out} exists and is not a folder; choose another path")
    out.mkdir(parents=True, exist_ok=True)
    _check_or_write_settings(
        out,
        {
            "height": height,
            "width": width,
            "frames_per_scene": frames_per_scene,
            "seed": seed,
            "world_version": WORLD_VERSION,
        },
    )
    splits = {split: [f"world_{split}_{i:03d}" for i in range(n)] for split, n in counts.items()}
    total = sum(counts.values()) * frames_per_scene
    with tqdm(total=total, unit="frame", disable=not progress, desc="world") as bar:
        for split, names in splits.items():
            for i, name in enumerate(names):
                if scene_is_complete(out / name):  # resume: skip without building the world
                    bar.update(frames_per_scene)
                    continue
                seq = render_sequence(scene_seed(seed, split, i), frames_per_scene, height, width)

                def counted(seq=seq):
                    for frame in seq.frames():
                        yield frame
                        bar.update(1)

                write_scene(out, name, counted(), seq.intrinsics)
    write_split_files(out, splits)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)")
    parser.add_argument("--height", type=int, default=128, help="image height (default 128)")
    parser.add_argument("--width", type=int, default=416, help="image width (default 416)")
    parser.add_argument("--train-scenes", type=int, default=8, help="training scenes (default 8)")
    parser.add_argument("--val-scenes", type=int, default=2, help="validation scenes (default 2)")
    parser.add_argument("--test-scenes", type=int, default=2, help="held-out test scenes (default 2)")
    parser.add_argument("--frames-per-scene", type=int, default=200, help="frames per scene (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    out = render_world_dataset(
        args.out,
        height=args.height,
        width=args.width,
        train_scenes=args.train_scenes,
        val_scenes=args.val_scenes,
        test_scenes=args.test_scenes,
        frames_per_scene=args.frames_per_scene,
        seed=args.seed,
        progress=not args.no_progress,
    )
    scenes = args.train_scenes + args.val_scenes + args.test_scenes
    print(
        f"wrote the built-in world to {out}: {scenes} scenes x {args.frames_per_scene} frames = "
        f"{scenes * args.frames_per_scene} frames at {args.width}x{args.height} "
        f"(train {args.train_scenes}, val {args.val_scenes}, test {args.test_scenes})"
    )
    return 0


PREPARERS = [
    ("world", "render the built-in synthetic driving world (no download needed)", add_arguments, run),
]
