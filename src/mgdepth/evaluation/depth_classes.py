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

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mgdepth.data.classes import CLASS_GROUPS
from mgdepth.errors import MgdepthError
from mgdepth.evaluation import baselines
from mgdepth.evaluation.depth import (
    DEFAULT_MAX_DEPTH,
    DEFAULT_MIN_DEPTH,
    compute_depth_errors,
    evaluate_depth_pair,
    resize_bilinear,
)
from mgdepth.evaluation.object_contrast import evaluate_object_contrast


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


Pooled = dict[str, tuple[list[np.ndarray], list[np.ndarray]]]  # group -> (gt pixels, scaled pred pixels)
Selector = Callable[[int, np.ndarray], dict[str, np.ndarray]]  # (image index, gt) -> group -> pixel mask


def evaluate_depth_by_class(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray],
    groups: dict[str, tuple[int, ...]] | None = None,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float | None = None,
) -> dict[str, dict[str, float]]:
    """Seven metrics, ``n_pixels`` and ``median_ratio`` per class group, over every image; groups with
    no valid pixel are left out. ``class_maps`` are (H,W) class ids at the gt size."""
    groups = CLASS_GROUPS if groups is None else groups
    select = _class_selector(class_maps, groups, len(preds), len(gts))
    return _score_groups(preds, gts, list(groups), select, min_depth, max_depth)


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
    if len(preds) != len(gts):
        raise MgdepthError(f"{len(preds)} predictions and {len(gts)} gts differ")
    names, select = _distance_selector(edges)
    return _score_groups(preds, gts, names, select, min_depth, max_depth)


def depth_breakdowns_with_baselines(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray] | None = None,
    prior: np.ndarray | None = None,
    max_depth: float | None = None,
) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """``{"by_class": ..., "by_distance": ..., "object_contrast": ...}``, each ``source -> group ->
    metrics`` for the predictions ("model"), a constant depth and (given the average-layout ``prior``,
    :func:`mgdepth.evaluation.baselines.layout_prior`) the layout baseline, all on the same
    pixels. ``by_class`` and
    ``object_contrast`` (:mod:`mgdepth.evaluation.object_contrast`) are empty without class maps. Each
    source's images are median-scaled once for both pixel breakdowns."""
    band_names, by_band = _distance_selector(DISTANCE_EDGES_M)
    class_names: list[str] = []
    by_class_map: Selector | None = None
    if class_maps is not None:
        class_names = list(CLASS_GROUPS)
        by_class_map = _class_selector(class_maps, CLASS_GROUPS, len(preds), len(gts))

    def select(i: int, gt: np.ndarray) -> dict[str, np.ndarray]:
        return {**(by_class_map(i, gt) if by_class_map else {}), **by_band(i, gt)}

    sources = {"model": preds, "constant": [baselines.constant_depth(g.shape) for g in gts]}
    if prior is not None:
        sources["layout"] = [baselines.fit_prior(prior, g.shape) for g in gts]
    out: dict[str, dict[str, dict[str, dict[str, float]]]] = {
        "by_class": {},
        "by_distance": {},
        "object_contrast": {},
    }
    for source, predictions in sources.items():
        scores = _score_groups(predictions, gts, class_names + band_names, select, max_depth=max_depth)
        if class_maps is not None:
            out["by_class"][source] = {g: m for g, m in scores.items() if g in class_names}
            out["object_contrast"][source] = evaluate_object_contrast(
                predictions, gts, class_maps, max_depth=max_depth
            )
        out["by_distance"][source] = {g: m for g, m in scores.items() if g in band_names}
    return out


def folder_depth_breakdowns(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray] | None,
    data: Path,
    max_depth: float,
) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """:func:`depth_breakdowns_with_baselines` for a prepared folder ``data``: the layout baseline's
    prior from its training split when it has one with depth
    (:func:`mgdepth.evaluation.baselines.training_layout_prior`), else no layout column."""
    prior = baselines.training_layout_prior(data, max_depth)
    return depth_breakdowns_with_baselines(preds, gts, class_maps, prior=prior, max_depth=max_depth)


def _class_selector(class_maps, groups: dict[str, tuple[int, ...]], n_preds: int, n_gts: int) -> Selector:
    if not (n_preds == n_gts == len(class_maps)):
        raise MgdepthError(f"{n_preds} predictions, {n_gts} gts and {len(class_maps)} class maps differ")

    def select(i: int, gt: np.ndarray) -> dict[str, np.ndarray]:
        cls = np.asarray(class_maps[i])
        if cls.shape != gt.shape:
            raise MgdepthError(f"class map {cls.shape} and ground truth {gt.shape} differ in size")
        return {name: np.isin(cls, ids) for name, ids in groups.items()}

    return select


def _distance_selector(edges: Sequence[float]) -> tuple[list[str], Selector]:
    edges = [float(e) for e in edges]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
        raise MgdepthError(f"distance edges must rise and be at least two, got {edges}")
    bands = list(zip(edges, edges[1:], strict=False))
    names = [distance_group(a, b) for a, b in bands]

    def select(i: int, gt: np.ndarray) -> dict[str, np.ndarray]:
        return {name: (gt >= low) & (gt < high) for name, (low, high) in zip(names, bands, strict=True)}

    return names, select


def _score_groups(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    names: list[str],
    select: Selector,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float | None = None,
) -> dict[str, dict[str, float]]:
    """Median-scale each image once, pool the valid pixels of every selected group over all images."""
    pooled: Pooled = {name: ([], []) for name in names}
    for i, (pred, gt) in enumerate(zip(preds, gts, strict=True)):
        scaled, valid = scaled_prediction(pred, gt, min_depth, max_depth)
        gt = np.asarray(gt, dtype=np.float64)
        for name, pixels in select(i, gt).items():
            sel = valid & pixels
            if sel.any():
                pooled[name][0].append(gt[sel])
                pooled[name][1].append(scaled[sel])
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
