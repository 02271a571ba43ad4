"""Trivial predictors that the model's numbers are read against, under the very same protocols.

* Constant depth: one value everywhere. Median scaling turns any constant into the median of the
  image's ground truth, so this is the best a predictor with no spatial structure can do.
* Average layout: the per-pixel median of the *training* frames' ground-truth depth. A street seen
  from a car has a strong mean layout (road near at the bottom, far at the horizon); beating this
  prior shows the network reads the geometry of each image rather than memorising the layout.
* Straight line: a constant-velocity drive straight along the camera's z axis with as many frames as
  the sequence, aligned to the ground truth like the prediction (scale or Sim(3)).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import (
    DEFAULT_MAX_DEPTH,
    DEFAULT_MIN_DEPTH,
    aggregate,
    evaluate_depth_pair,
    resize_bilinear,
)
from mgdepth.io import resolve_under

DEPTH_BASELINES = ("constant", "layout")
BASELINE_LABELS = {
    "constant": "Constant depth",
    "layout": "Average layout (per-pixel training median)",
    "straight": "Straight line, constant velocity",
}


def constant_depth(shape: tuple[int, int]) -> np.ndarray:
    """A constant depth map (1 m; median scaling makes the value irrelevant)."""
    return np.ones(shape, dtype=np.float32)


def layout_prior(
    depths: Iterable[np.ndarray],
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float = DEFAULT_MAX_DEPTH["generic"],
) -> np.ndarray:
    """Per-pixel median of the valid ground truth of ``depths`` (same size, metres, 0 = invalid).

    A pixel that is never valid (always sky) takes the median of all valid values, so the prior is
    positive everywhere and can be evaluated like any prediction."""
    stack = [np.asarray(d, dtype=np.float32) for d in depths]
    if not stack:
        raise MgdepthError("the average-layout baseline needs training frames with ground-truth depth")
    shapes = {d.shape for d in stack}
    if len(shapes) != 1 or stack[0].ndim != 2:
        raise MgdepthError(f"training depth maps must share one (H,W) size, got {sorted(shapes)}")
    cube = np.stack(stack)
    valid = (cube > min_depth) & (cube < max_depth)
    if not valid.any():
        raise MgdepthError("no training frame has a valid ground-truth pixel; the layout prior is undefined")
    masked = np.where(valid, cube, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns are filled just below
        prior = np.nanmedian(masked, axis=0)
    return np.where(np.isfinite(prior), prior, float(np.median(cube[valid]))).astype(np.float32)


def training_layout_prior(data: Path, max_depth: float) -> np.ndarray | None:
    """The layout prior of a prepared folder's training split (about ten frames a scene with depth);
    None when the folder has no usable training split or its depth maps differ in size."""
    try:
        train = read_split(data, "train") if (data / "train.txt").is_file() else []
        depths = []
        for name in train:
            scene = load_scene(resolve_under(data, name), name)
            paths = [(f, d) for f, d in zip(scene.frames, scene.depth_paths, strict=True) if d is not None]
            depths += [read_depth(d, image_size(f)) for f, d in paths[:: max(1, len(paths) // 10)]]
        if depths and len({d.shape for d in depths}) == 1:
            return layout_prior(depths, max_depth=max_depth)
    except MgdepthError:
        pass  # no usable training split: the layout column is left out
    return None


def fit_prior(prior: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The layout prior at another image size (bilinear)."""
    return _fit(prior, shape)


def _fit(prior: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    return prior if prior.shape == shape else resize_bilinear(prior, shape).astype(np.float32)


def evaluate_depth_baselines(
    gts: Sequence[np.ndarray], prior: np.ndarray | None, **protocol
) -> dict[str, dict[str, float]]:
    """Mean metrics of each depth baseline over ``gts`` (``protocol`` passed to evaluate_depth_pair,
    generic by default); the layout baseline only when ``prior`` is given."""
    protocol = {"protocol": "generic", **protocol}
    results = {
        "constant": aggregate([evaluate_depth_pair(constant_depth(g.shape), g, **protocol) for g in gts])
    }
    if prior is not None:
        results["layout"] = aggregate([evaluate_depth_pair(_fit(prior, g.shape), g, **protocol) for g in gts])
    return results


def straight_line_trajectory(num_frames: int, step: float = 1.0) -> np.ndarray:
    """(N,4,4) camera-to-world poses moving ``step`` metres a frame along +z with no rotation."""
    if num_frames < 2:
        raise MgdepthError(f"a straight-line trajectory needs at least 2 frames, got {num_frames}")
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    poses[:, 2, 3] = step * np.arange(num_frames)
    return poses


__all__ = [
    "BASELINE_LABELS",
    "DEPTH_BASELINES",
    "constant_depth",
    "evaluate_depth_baselines",
    "layout_prior",
    "straight_line_trajectory",
    "training_layout_prior",
]
