"""Does the depth map show each object as an object? The depth step between an object and its surround.

Pixel metrics pooled per class (:mod:`mgdepth.evaluation.depth_classes`) say how far off object pixels
are, not whether an object stands out of its background at all: a map blurred into the street's shape
can score a fair abs rel on cars. Here every object instance (a connected component of a class group
in the class map) is scored on its own:

* contrast = median depth of the ring of pixels around the object (``ring`` pixels wide, other objects
  of the group and pixels without ground truth left out) / median depth of the object's pixels, for the
  prediction and for the ground truth; scale-free, so no median scaling is needed;
* only instances whose true contrast is at least ``min_true_contrast`` count (the object really is in
  front of what surrounds it), with at least ``min_pixels`` pixels inside and in the ring;
* recovered = log(predicted contrast) / log(true contrast): 1 is the true depth step, 0 none (a constant
  or a layout that does not know the object), below 0 the object is predicted behind its surround;
* an object is *visible* when it recovers at least half the true step in log depth (``visible_at``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from mgdepth.data.classes import CAR, MOVING_CAR, OBJECT
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import DEFAULT_MAX_DEPTH, resize_bilinear

OBJECT_GROUPS: dict[str, tuple[int, ...]] = {
    "parked car": (CAR,),
    "moving car": (MOVING_CAR,),
    "pole/tree/other": (OBJECT,),
}


def object_instances(class_map: np.ndarray, ids: tuple[int, ...], min_pixels: int = 1) -> list[np.ndarray]:
    """Boolean (H,W) masks of the 4-connected components of ``class_map`` in ``ids``, largest first,
    each of at least ``min_pixels`` pixels."""
    labels, n = ndimage.label(np.isin(np.asarray(class_map), ids))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    keep = [i + 1 for i in np.argsort(-sizes, kind="stable") if sizes[i] >= min_pixels]
    return [labels == k for k in keep]


def instance_contrasts(
    pred: np.ndarray,
    gt: np.ndarray,
    class_map: np.ndarray,
    ids: tuple[int, ...],
    ring: int = 3,
    min_pixels: int = 12,
    max_depth: float | None = None,
) -> list[tuple[float, float]]:
    """(true contrast, predicted contrast) of every instance of ``ids`` with enough valid pixels inside
    and in its ring. ``pred`` is resized to the gt size if it differs."""
    max_depth = DEFAULT_MAX_DEPTH["generic"] if max_depth is None else float(max_depth)
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    class_map = np.asarray(class_map)
    if class_map.shape != gt.shape:
        raise MgdepthError(f"class map {class_map.shape} and ground truth {gt.shape} differ in size")
    if pred.shape != gt.shape:
        pred = resize_bilinear(pred, gt.shape)
    valid = (gt > 0) & (gt < max_depth) & np.isfinite(pred) & (pred > 0)
    group = np.isin(class_map, ids)
    out = []
    for inst in object_instances(class_map, ids, min_pixels):
        inside = inst & valid
        around = ndimage.binary_dilation(inst, iterations=ring) & ~group & valid
        if inside.sum() < min_pixels or around.sum() < min_pixels:
            continue
        true_c = np.median(gt[around]) / np.median(gt[inside])
        pred_c = np.median(pred[around]) / np.median(pred[inside])
        out.append((float(true_c), float(pred_c)))
    return out


def evaluate_object_contrast(
    preds: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    class_maps: Sequence[np.ndarray],
    groups: dict[str, tuple[int, ...]] | None = None,
    ring: int = 3,
    min_pixels: int = 12,
    min_true_contrast: float = 1.25,
    visible_at: float = 0.5,
    max_depth: float | None = None,
) -> dict[str, dict[str, float]]:
    """Per object group: ``n_objects`` (instances that count), ``visible`` (fraction recovering at least
    ``visible_at`` of the true log-depth step), ``recovered`` (median of log predicted / log true
    contrast), ``true_contrast`` and ``pred_contrast`` (medians). Groups with no counting instance are
    left out."""
    if not (len(preds) == len(gts) == len(class_maps)):
        counts = f"{len(preds)} predictions, {len(gts)} gts and {len(class_maps)} class maps"
        raise MgdepthError(f"{counts} differ")
    if min_true_contrast <= 1.0:
        raise MgdepthError(f"min_true_contrast must be above 1, got {min_true_contrast}")
    groups = OBJECT_GROUPS if groups is None else groups
    out: dict[str, dict[str, float]] = {}
    for name, ids in groups.items():
        pairs = [
            c
            for pred, gt, cls in zip(preds, gts, class_maps, strict=True)
            for c in instance_contrasts(pred, gt, cls, ids, ring, min_pixels, max_depth)
            if c[0] >= min_true_contrast
        ]
        if not pairs:
            continue
        true_c, pred_c = np.array(pairs).T
        recovered = np.log(pred_c) / np.log(true_c)
        out[name] = {
            "n_objects": int(len(pairs)),
            "visible": float(np.mean(recovered >= visible_at)),
            "recovered": float(np.median(recovered)),
            "true_contrast": float(np.median(true_c)),
            "pred_contrast": float(np.median(pred_c)),
        }
    return out


def format_contrast_table(by_source: dict[str, dict[str, dict[str, float]]]) -> str:
    """Plain-text objects counted, visible fraction and recovered step per group, one column pair per
    source (model, baselines)."""
    sources = list(by_source)
    groups = list(next(iter(by_source.values()), {}))
    width = max([len("object")] + [len(g) for g in groups])
    head = f"{'object':<{width}} {'count':>6} " + " ".join(f"{s[:9]:>9} {'step':>6}" for s in sources)
    lines = [head, "-" * len(head)]
    for g in groups:
        cells = []
        for s in sources:
            m = by_source[s].get(g)
            cells.append(f"{m['visible']:>9.0%} {m['recovered']:>6.2f}" if m else f"{'-':>9} {'-':>6}")
        lines.append(f"{g:<{width}} {by_source[sources[0]][g]['n_objects']:>6} " + " ".join(cells))
    return "\n".join(lines)
