"""Textures of the world: procedural tiles (asphalt, sidewalk, facades, cars, trees, signs) packed into
one mipmapped atlas, sampled by surface coordinates and pixel footprint (brightness constancy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


def make_textures(
    rng: np.random.Generator, gains: dict[str, tuple[float, float, float]] | None = None
) -> tuple[TextureAtlas, TextureIds]:
    """The world's tiles; ``gains`` multiplies the albedo of texture families (:mod:`.style`)."""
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
    families = {
        "asphalt": [ids.asphalt], "sidewalk": [ids.sidewalk], "kerb": [ids.kerb], "grass": [ids.grass],
        "facade": ids.facades, "roof": [ids.roof], "bark": [ids.bark], "leaves": [ids.leaves],
    }  # fmt: skip
    for family, gain in (gains or {}).items():
        for t in families[family]:
            tiles[t] = np.concatenate([tiles[t][..., :3] * np.asarray(gain), tiles[t][..., 3:]], axis=-1)
    return build_atlas(tiles), ids


# Texels per metre of the metric ground / building textures (tile size / tile extent).
ASPHALT_DENSITY = 512 / 12.8
SIDEWALK_DENSITY = 256 / 4.0
KERB_DENSITY = 128 / 2.0
GRASS_DENSITY = 256 / 8.0
FACADE_DENSITY = 256 / 6.0
ROOF_DENSITY = 128 / 4.0
