"""The files ``predict-depth`` writes for one frame (docs/inference.md): ``<name>_depth.png`` (uint16,
depth * 256, like KITTI's depth PNGs; 0 never occurs), ``<name>_depth.npy`` (float32) and
``<name>_colour.png`` (inverse depth, magma)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mgdepth.io import atomic_save_image, atomic_save_npy

PNG16_SCALE = 256.0  # uint16 value = depth * 256 (KITTI depth PNG convention)
CHUNK_PIXELS = 1 << 22  # per step of the per-pixel conversions: bounded temporaries for 100 Mpixel maps


def output_paths(base: Path, fmt: str, colour: bool) -> dict[str, Path]:
    """What is written for one frame whose outputs are named ``base`` (a path without suffix)."""
    out: dict[str, Path] = {}
    if fmt in ("png16", "both"):
        out["png16"] = base.with_name(base.name + "_depth.png")
    if fmt in ("npy", "both"):
        out["npy"] = base.with_name(base.name + "_depth.npy")
    if colour:
        out["colour"] = base.with_name(base.name + "_colour.png")
    return out


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """uint16 depth * 256, clipped to 1..65535 (0 stays free for 'invalid', as in KITTI)."""
    depth = np.asarray(depth)
    out = np.empty(depth.shape, np.uint16)
    for rows in _row_chunks(depth.shape):
        out[rows] = np.clip(np.round(depth[rows].astype(np.float64) * PNG16_SCALE), 1, 65535)
    return out


def _row_chunks(shape: tuple[int, ...]) -> Iterator[slice]:
    step = max(1, CHUNK_PIXELS // max(int(np.prod(shape[1:])), 1))
    return (slice(r, r + step) for r in range(0, shape[0], step))


def colourise(depth: np.ndarray, cmap: str = "magma") -> np.ndarray:
    """uint8 RGB of the inverse depth, from its minimum to its 95th percentile (monodepth2's display).
    The colour map is applied through its own lookup table, row chunk by row chunk, with matplotlib's
    rule for float inputs (index floor(x * N), N - 1 at 1): the same colours as colormaps[cmap](x)
    without its float64 RGBA copy of the whole map (3.2 GB at 100 Mpixels)."""
    from matplotlib import colormaps

    colours = colormaps[cmap]
    lut = (colours(np.arange(colours.N))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    disp = np.reciprocal(np.maximum(np.asarray(depth, np.float32), np.float32(1e-6)))
    lo, hi = float(disp.min()), float(np.percentile(disp, 95))
    out = np.empty(disp.shape + (3,), np.uint8)
    for rows in _row_chunks(disp.shape):
        scaled = np.clip((disp[rows].astype(np.float64) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
        out[rows] = lut[np.minimum((scaled * colours.N).astype(np.int64), colours.N - 1)]
    return out


def write_outputs(paths: dict[str, Path], depth: np.ndarray) -> None:
    """Write ``depth`` to each of ``paths`` (:func:`output_paths`), atomically."""
    if "png16" in paths:
        atomic_save_image(paths["png16"], depth_to_png16(depth))
    if "npy" in paths:
        atomic_save_npy(paths["npy"], depth.astype(np.float32))
    if "colour" in paths:
        atomic_save_image(paths["colour"], colourise(depth))
