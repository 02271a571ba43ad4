"""Depth metrics broken down by semantic class (built-in world; any data with class maps).

Protocol: each image is median-scaled and clamped exactly as by
:func:`mgdepth.evaluation.depth.evaluate_depth_pair` (generic protocol, scale from all its valid
pixels), then its valid pixels are split by class group and the errors of a group are pooled over all
images (every pixel weighs the same; a group that covers a few pixels of one image cannot dominate).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mgdepth import baselines
from mgdepth.data.classes import CLASS_GROUPS
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import (
    DEFAULT_MAX_DEPTH,
    DEFAULT_MIN_DEPTH,
    compute_depth_errors,
    evaluate_depth_pair,
    resize_bilinear,
)


def scaled_prediction(
    pred: np.ndarray, gt: np.ndarray, min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(prediction at the gt size, median-scaled and clamped; valid-gt mask) of the generic protocol."""
    max_depth = DEFAULT_MAX_DEPTH["generic"] if max_depth is None else float(max_depth)
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    scale = evaluate_depth_pair(pred, gt, protocol="generic", min_depth=min_depth, max_depth=max_depth)[
        "scale"
    ]
    if pred.shape != gt.shape:
        pred = resize_bilinear(pred, gt.shape)
    valid = (gt > 0) & (gt < max_depth)
    return np.clip(pred * scale, min_depth, max_depth), valid


def evaluate_depth_by_class(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray],
    groups: dict[str, tuple[int, ...]] | None = None,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float | None = None,
) -> dict[str, dict[str, float]]:
    """Seven metrics and ``n_pixels`` per class group, over every image; groups with no valid pixel
    are left out. ``class_maps`` are (H,W) class ids at the gt size."""
    groups = CLASS_GROUPS if groups is None else groups
    if not (len(preds) == len(gts) == len(class_maps)):
        raise MgdepthError(
            f"{len(preds)} predictions, {len(gts)} gts and {len(class_maps)} class maps differ"
        )
    pooled: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {g: ([], []) for g in groups}
    for pred, gt, cls in zip(preds, gts, class_maps, strict=True):
        cls = np.asarray(cls)
        if cls.shape != np.shape(gt):
            raise MgdepthError(f"class map {cls.shape} and ground truth {np.shape(gt)} differ in size")
        scaled, valid = scaled_prediction(pred, gt, min_depth, max_depth)
        for name, ids in groups.items():
            sel = valid & np.isin(cls, ids)
            if sel.any():
                pooled[name][0].append(np.asarray(gt, dtype=np.float64)[sel])
                pooled[name][1].append(scaled[sel])
    out: dict[str, dict[str, float]] = {}
    for name, (g, p) in pooled.items():
        if g:
            gt_v, pred_v = np.concatenate(g), np.concatenate(p)
            out[name] = {**compute_depth_errors(gt_v, pred_v), "n_pixels": int(gt_v.size)}
    return out


def depth_by_class_with_baselines(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray],
    prior: np.ndarray | None = None,
    max_depth: float | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """Per class group: the predictions ("model") and, on the same pixels, a constant depth and (given
    the average-layout ``prior``, :func:`mgdepth.baselines.layout_prior`) the layout baseline."""
    def score(predictions):
        return evaluate_depth_by_class(predictions, gts, class_maps, max_depth=max_depth)

    out = {"model": score(preds), "constant": score([baselines.constant_depth(g.shape) for g in gts])}
    if prior is not None:
        out["layout"] = score([baselines.fit_prior(prior, g.shape) for g in gts])
    return out


def format_class_table(by_source: dict[str, dict[str, dict[str, float]]]) -> str:
    """Plain-text abs rel / δ<1.25 per class group, one column pair per source (model, baselines)."""
    sources = list(by_source)
    groups = list(next(iter(by_source.values()), {}))
    width = max([len("class")] + [len(g) for g in groups])
    head = f"{'class':<{width}} {'pixels':>8} " + " ".join(f"{s[:16]:>16} {'δ<1.25':>7}" for s in sources)
    lines = [head, "-" * len(head)]
    for g in groups:
        n = by_source[sources[0]][g]["n_pixels"]
        cells = []
        for s in sources:
            m = by_source[s].get(g)
            cells.append(f"{m['abs_rel']:>16.3f} {m['a1']:>7.3f}" if m else f"{'-':>16} {'-':>7}")
        lines.append(f"{g:<{width}} {n:>8} " + " ".join(cells))
    return "\n".join(lines)
