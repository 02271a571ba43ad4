"""Pinhole intrinsics in numpy, following every resize, crop and flip of an image (pixel centres at
integer coordinates: resizing maps ``u' = (u + 0.5) s - 0.5``, see :mod:`mgdepth.geometry`). Torch-free,
so the data layer and the command line use it without torch start-up."""

from __future__ import annotations

import numpy as np

from mgdepth.limits import check_intrinsics


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics after resizing an image by factors (sx, sy) (new_size / old_size)."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def resize_intrinsics(K: np.ndarray, old_hw: tuple[int, int], new_hw: tuple[int, int]) -> np.ndarray:
    """Intrinsics after resizing from ``old_hw`` = (H, W) to ``new_hw``."""
    return scale_intrinsics(K, new_hw[1] / old_hw[1], new_hw[0] / old_hw[0])


def resize_checked(K: np.ndarray, old_hw: tuple[int, int], new_hw: tuple[int, int], where: str) -> np.ndarray:
    """:func:`resize_intrinsics`, the result checked against the ranges a real camera has
    (mgdepth.limits.RANGES): a derivation may not turn a valid camera into an impossible one."""
    out = resize_intrinsics(K, old_hw, new_hw)
    check_intrinsics(
        out, new_hw, f"{where} rescaled from {old_hw[1]}x{old_hw[0]} to the network's {new_hw[1]}x{new_hw[0]}"
    )
    return out


def crop_intrinsics(K: np.ndarray, top: int, left: int) -> np.ndarray:
    """Intrinsics after cropping the image so that pixel (left, top) becomes (0, 0)."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[0, 2] -= left
    K[1, 2] -= top
    return K


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """Intrinsics after a horizontal flip of an image ``width`` pixels wide (u -> W - 1 - u)."""
    K = np.array(K, dtype=np.float64, copy=True)
    K[0, 2] = width - 1 - K[0, 2]
    K[0, 1] = -K[0, 1]
    return K


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Pinhole intrinsics with square pixels from a horizontal field of view in degrees."""
    f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=np.float64)
