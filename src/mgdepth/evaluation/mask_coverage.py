"""What MaskNet masks, measured against the exact geometry of a world with ground truth.

From the true depth of the target and of a source and their true relative pose, every target pixel
is one of: *out of view* (its point projects outside the source image or behind the camera),
*occluded* (in view, but something nearer covers it in the source), *moving* (on a moving car: the
static-scene warp is wrong there), or *visible static* (none of these). Sky (no depth) is none of them.
A MaskNet that does its job gives M <= theta on the first three and M > theta on the last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mgdepth.geometry import source_coordinates

CATEGORIES = ("out_of_view", "occluded", "moving", "visible_static")


@dataclass
class PixelCategories:
    """Boolean (H,W) maps of one target/source pair; see the module docstring."""

    out_of_view: np.ndarray
    occluded: np.ndarray
    moving: np.ndarray
    visible_static: np.ndarray


def pixel_categories(
    depth_t: np.ndarray,
    depth_s: np.ndarray,
    T_t2s: np.ndarray,
    K: np.ndarray,
    moving_t: np.ndarray | None = None,
    occlusion_tolerance: float = 0.05,
) -> PixelCategories:
    """Categories of the target pixels for the source seen through ``T_t2s`` (4x4, target -> source).

    ``depth_t``/``depth_s``: (H,W) metres, 0 = sky/invalid. A target point is occluded when its depth
    in the source camera exceeds the source's true depth at the nearest pixel it lands on by more than
    ``occlusion_tolerance`` (relative)."""
    d_t = torch.as_tensor(np.asarray(depth_t, dtype=np.float64))[None, None]
    d_s = torch.as_tensor(np.asarray(depth_s, dtype=np.float64))[None, None]
    H, W = d_t.shape[-2:]
    has_depth = d_t[0, 0] > 0
    T = torch.as_tensor(np.asarray(T_t2s, dtype=np.float64))[None]
    Km = torch.as_tensor(np.asarray(K, dtype=np.float64))[None]
    # Sky has no depth; give it a far one so the projection is defined, then leave it out.
    grid, z_in_s, inside = source_coordinates(torch.where(d_t > 0, d_t, torch.full_like(d_t, 1e4)), T, Km)
    # Nearest-pixel lookup of the source depth: bilinear would blend across depth edges.
    near = F.grid_sample(d_s, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    inside = (inside[0, 0] > 0.5).numpy()
    z, src = z_in_s[0, 0].numpy(), near[0, 0].numpy()
    moving = np.zeros((H, W), bool) if moving_t is None else np.asarray(moving_t, bool)
    static = has_depth.numpy() & ~moving
    out_of_view = static & ~inside
    occluded = static & inside & (src > 0) & (z > src * (1 + occlusion_tolerance))
    visible = static & ~out_of_view & ~occluded
    return PixelCategories(out_of_view, occluded, has_depth.numpy() & moving, visible)


def mask_coverage(
    masks: list[np.ndarray], categories: list[PixelCategories], theta: float
) -> dict[str, dict[str, float]]:
    """Pooled over pairs: per category, its pixel count and the fraction with M <= theta ("masked");
    for visible static pixels also the fraction with M > theta ("kept")."""
    if len(masks) != len(categories):
        raise ValueError(f"{len(masks)} masks for {len(categories)} category maps")
    out: dict[str, dict[str, float]] = {}
    for name in CATEGORIES:
        sel = [np.asarray(m)[getattr(c, name)] for m, c in zip(masks, categories, strict=True)]
        values = np.concatenate(sel) if sel else np.zeros(0)
        n = int(values.size)
        masked = float((values <= theta).mean()) if n else float("nan")
        out[name] = {"n_pixels": n, "masked": masked}
        if name == "visible_static":
            out[name]["kept"] = float((values > theta).mean()) if n else float("nan")
    return out
