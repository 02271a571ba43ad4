"""Depth metrics broken down by semantic class (built-in world; any data with class maps) and by true
distance (any data with ground truth).

Protocol: each image is median-scaled and clamped exactly as by
:func:`mgdepth.evaluation.depth.evaluate_depth_pair` (generic protocol, scale from all its valid
pixels), then its valid pixels are split by class group (or by the ground truth's distance) and the
errors of a group are pooled over all images (every pixel weighs the same; a group that covers a few
pixels of one image cannot dominate). Each group also has ``median_ratio``, the median of scaled
prediction / ground truth: above 1 the group is predicted too far relative to the rest of its image,
which a median-scaled abs rel alone does not say.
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
    return _pooled_metrics(pooled)


DISTANCE_EDGES_M = (0.0, 5.0, 10.0, 20.0, 40.0, 80.0)


def distance_group(low: float, high: float) -> str:
    """The name of a distance group, e.g. ``"5-10 m"``."""
    return f"{low:g}-{high:g} m"


def evaluate_depth_by_distance(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    edges: Sequence[float] = DISTANCE_EDGES_M,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float | None = None,
) -> dict[str, dict[str, float]]:
    """Seven metrics, ``n_pixels`` and ``median_ratio`` per band ``edges[i] <= gt < edges[i+1]`` of
    true distance (metres), over every image; empty bands are left out."""
    edges = [float(e) for e in edges]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
        raise MgdepthError(f"distance edges must rise and be at least two, got {edges}")
    if len(preds) != len(gts):
        raise MgdepthError(f"{len(preds)} predictions and {len(gts)} gts differ")
    names = [distance_group(a, b) for a, b in zip(edges, edges[1:], strict=False)]
    pooled: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {n: ([], []) for n in names}
    for pred, gt in zip(preds, gts, strict=True):
        scaled, valid = scaled_prediction(pred, gt, min_depth, max_depth)
        gt = np.asarray(gt, dtype=np.float64)
        for name, low, high in zip(names, edges, edges[1:], strict=False):
            sel = valid & (gt >= low) & (gt < high)
            if sel.any():
                pooled[name][0].append(gt[sel])
                pooled[name][1].append(scaled[sel])
    return _pooled_metrics(pooled)


Pooled = dict[str, tuple[list[np.ndarray], list[np.ndarray]]]  # group -> (gt pixels, scaled pred pixels)


def _pooled_metrics(pooled: Pooled) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name, (g, p) in pooled.items():
        if g:
            gt_v, pred_v = np.concatenate(g), np.concatenate(p)
            out[name] = {
                **compute_depth_errors(gt_v, pred_v),
                "median_ratio": float(np.median(pred_v / gt_v)),
                "n_pixels": int(gt_v.size),
            }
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

    return _with_baselines(score, preds, gts, prior)


def depth_by_distance_with_baselines(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    prior: np.ndarray | None = None,
    max_depth: float | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """Per distance band (:data:`DISTANCE_EDGES_M`): the predictions ("model") and the baselines on the
    same pixels, as :func:`depth_by_class_with_baselines`."""
    def score(predictions):
        return evaluate_depth_by_distance(predictions, gts, max_depth=max_depth)

    return _with_baselines(score, preds, gts, prior)


def _with_baselines(score, preds, gts, prior) -> dict[str, dict[str, dict[str, float]]]:
    out = {"model": score(preds), "constant": score([baselines.constant_depth(g.shape) for g in gts])}
    if prior is not None:
        out["layout"] = score([baselines.fit_prior(prior, g.shape) for g in gts])
    return out


def format_class_table(by_source: dict[str, dict[str, dict[str, float]]], label: str = "class") -> str:
    """Plain-text abs rel / δ<1.25 per group (class or distance band), one column pair per source
    (model, baselines), and the first source's median prediction / gt ratio."""
    sources = list(by_source)
    groups = list(next(iter(by_source.values()), {}))
    width = max([len(label)] + [len(g) for g in groups])
    head = (
        f"{label:<{width}} {'pixels':>8} {'pred/gt':>7} "
        + " ".join(f"{s[:16]:>16} {'δ<1.25':>7}" for s in sources)
    )
    lines = [head, "-" * len(head)]
    for g in groups:
        first = by_source[sources[0]][g]
        cells = []
        for s in sources:
            m = by_source[s].get(g)
            cells.append(f"{m['abs_rel']:>16.3f} {m['a1']:>7.3f}" if m else f"{'-':>16} {'-':>7}")
        lines.append(f"{g:<{width}} {first['n_pixels']:>8} {first['median_ratio']:>7.3f} " + " ".join(cells))
    return "\n".join(lines)
