"""Single-image depth metrics and the protocols that decide which pixels they see.

The metrics are Eigen et al.'s (NIPS 2014) as computed by SfMLearner / monodepth2 ``compute_errors``.
Protocols (see docs/evaluation.md for every detail and the ambiguities):

* ``kitti``  Eigen split: prediction resized (bilinear, half-pixel centres) to the gt size; valid
  gt in (min_depth, max_depth) = (1e-3, 80); Garg crop (default) or Eigen crop; per-image median
  scaling (optional); prediction clamped to [min_depth, max_depth]; natural-log RMSE log.
* ``make3d`` Test134, Godard's code (monodepth issue #189 / monodepth2 issue #89): the central 21
  of the 55 gt rows; prediction resized to that with OpenCV's INTER_NEAREST; valid gt in (0, 70)
  (C1); median scaling; prediction capped at 70; RMSE log in log10. The image itself is centre-
  cropped to 2:1 (width:height) before prediction by :func:`make3d_crop_image`.
* ``generic`` prepared-format ``depth/*.npy``: valid gt in (0, max_depth), no crop, median scaling
  optional, clamp like kitti.
"""

from __future__ import annotations

import numpy as np

from mgdepth.errors import MgdepthError

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
# The papers' column names of METRIC_KEYS, and whether lower (errors) or higher (accuracies) is better.
METRIC_LABELS = ("Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³")
METRIC_BETTER = ("low", "low", "low", "low", "high", "high", "high")
PROTOCOLS = ("kitti", "make3d", "generic")
CROPS = ("garg", "eigen", "none")

# Fractions (top, bottom, left, right) of the gt size, truncated with astype(np.int32) as in
# monodepth's evaluate_kitti.py / SfMLearner's eval_depth.py.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)

DEFAULT_MIN_DEPTH = 1e-3
DEFAULT_MAX_DEPTH = {"kitti": 80.0, "make3d": 70.0, "generic": 80.0}
MAKE3D_GT_ROWS = 21  # of Make3D's 55 laser rows, the band that matches a 2:1 image crop


# --------------------------------------------------------------------------- metrics


def compute_depth_errors(gt: np.ndarray, pred: np.ndarray, log10: bool = False) -> dict:
    """Eigen metrics on already-masked 1-D arrays (both > 0). ``log10`` uses log10 for RMSE log
    (the Make3D convention); otherwise the natural log (KITTI)."""
    gt = np.asarray(gt, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred, dtype=np.float64).reshape(-1)
    if gt.shape != pred.shape or gt.size == 0:
        raise MgdepthError(f"depth errors need two equal non-empty arrays, got {gt.shape} and {pred.shape}")
    if (gt <= 0).any() or (pred <= 0).any():
        raise MgdepthError(
            "depth errors need positive depths; mask the ground truth and clamp the prediction first"
        )
    thresh = np.maximum(gt / pred, pred / gt)
    log = np.log10 if log10 else np.log
    return {
        "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
        "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((log(gt) - log(pred)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


# --------------------------------------------------------------------------- crops and resizing


def crop_box(shape: tuple[int, int], crop: str) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) of the Garg or Eigen crop for a gt of ``shape`` = (H, W)."""
    fractions = {"garg": GARG_CROP, "eigen": EIGEN_CROP}.get(crop)
    if fractions is None:
        raise MgdepthError(f"unknown crop {crop!r}; use garg or eigen (or none)")
    h, w = shape
    box = np.array([fractions[0] * h, fractions[1] * h, fractions[2] * w, fractions[3] * w]).astype(np.int32)
    return int(box[0]), int(box[1]), int(box[2]), int(box[3])


def crop_mask(shape: tuple[int, int], crop: str) -> np.ndarray:
    """Boolean mask, True inside the crop (everything for ``none``)."""
    mask = np.zeros(shape, dtype=bool)
    if crop == "none":
        mask[:] = True
        return mask
    top, bottom, left, right = crop_box(shape, crop)
    mask[top:bottom, left:right] = True
    return mask


def _linear_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Half-pixel centres, source coordinate clamped to [0, n_in - 1] (OpenCV INTER_LINEAR, and
    # torch bilinear with align_corners=False).
    x = (np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5
    x = np.clip(x, 0.0, n_in - 1)
    x0 = np.floor(x).astype(np.int64)
    x1 = np.minimum(x0 + 1, n_in - 1)
    return x0, x1, x - x0


def resize_bilinear(array: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a 2-D array, identical to ``cv2.resize(..., INTER_LINEAR)`` (no antialias)."""
    a = np.asarray(array, dtype=np.float64)
    h, w = out_hw
    if a.shape == (h, w):
        return a
    y0, y1, wy = _linear_taps(a.shape[0], h)
    a = a[y0] * (1.0 - wy)[:, None] + a[y1] * wy[:, None]
    x0, x1, wx = _linear_taps(a.shape[1], w)
    return a[:, x0] * (1.0 - wx)[None, :] + a[:, x1] * wx[None, :]


def resize_nearest_cv2(array: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Nearest resize exactly as ``cv2.resize(..., INTER_NEAREST)``: source index
    ``min(floor(i * (1 / (out / in))), in - 1)`` (not centred: OpenCV's legacy nearest)."""
    a = np.asarray(array)
    h, w = out_hw
    if a.shape == (h, w):
        return a
    rows = np.minimum(np.floor(np.arange(h) * (1.0 / (h / a.shape[0]))).astype(np.int64), a.shape[0] - 1)
    cols = np.minimum(np.floor(np.arange(w) * (1.0 / (w / a.shape[1]))).astype(np.int64), a.shape[1] - 1)
    return a[rows][:, cols]


def make3d_crop_image(image: np.ndarray) -> np.ndarray:
    """Centre crop of a Make3D image to width:height = 2:1 (Godard: rows (2272-852)/2 .. (2272+852)/2
    of the 1704-wide, 2272-tall portrait image). Idempotent: an image already 2:1 is returned as is."""
    h, w = image.shape[:2]
    new_h = w // 2
    if h == new_h:
        return image
    if h < w:
        # The gt's 55 rows span the image height: a landscape image means a rotated decode.
        raise MgdepthError(
            f"Make3D image is {w} wide and {h} tall; Test134 images are portrait (1704 x 2272), the "
            "orientation the protocol's crop assumes. Check the file's EXIF rotation."
        )
    top = (h - new_h) // 2
    return image[top : top + new_h]


def make3d_crop_gt(gt: np.ndarray) -> np.ndarray:
    """The central 21 rows of a Make3D gt depth (rows 17..37 of the 55x305 Position3DGrid[:, :, 3])."""
    h = gt.shape[0]
    if h < MAKE3D_GT_ROWS:
        raise MgdepthError(f"Make3D gt has {h} rows, fewer than the {MAKE3D_GT_ROWS} the protocol keeps")
    top = (h - MAKE3D_GT_ROWS) // 2
    return gt[top : top + MAKE3D_GT_ROWS]


# --------------------------------------------------------------------------- one image


def _as_2d(array: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(array)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2 or a.size == 0:
        raise MgdepthError(f"{what} depth must be a 2-D (H,W) array, got shape {np.shape(array)}")
    return a.astype(np.float64, copy=False)


def evaluate_depth_pair(
    pred: np.ndarray,
    gt: np.ndarray,
    protocol: str = "kitti",
    crop: str = "garg",
    median_scaling: bool = True,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float | None = None,
    resize: str = "depth",
) -> dict:
    """Metrics of one prediction against its gt under ``protocol``, plus ``scale`` (the median
    ratio applied, 1.0 without median scaling) and ``n_pixels`` (valid gt pixels used).

    ``max_depth`` None takes the protocol's cap (80 m; 70 m for make3d). ``resize`` chooses how a
    prediction of another size is interpolated for kitti/generic: ``depth`` (SfMLearner) or
    ``inverse`` (bilinear on 1/depth, as SC-SfMLearner and monodepth2 resize disparities)."""
    _check_options(protocol, crop, resize)
    max_depth = DEFAULT_MAX_DEPTH[protocol] if max_depth is None else float(max_depth)
    pred = _as_2d(pred, "predicted")
    gt = _as_2d(gt, "ground-truth")
    if not np.isfinite(pred).all():
        raise MgdepthError("the predicted depth contains NaN or Inf; the model output is broken")
    gt_v, pred_v = _valid_pixels(pred, gt, protocol, crop, min_depth, max_depth, resize)
    scale = _median_scale(gt_v, pred_v) if median_scaling else 1.0
    if median_scaling:
        pred_v = pred_v * scale
    # KITTI code clamps to [1e-3, 80]. Godard's Make3D code only caps at 70; the extra 1e-3 floor
    # changes nothing for predictions above 1 mm and keeps log10 finite.
    pred_v = np.clip(pred_v, min_depth, max_depth)
    metrics = compute_depth_errors(gt_v, pred_v, log10=protocol == "make3d")
    metrics["scale"] = scale
    metrics["n_pixels"] = int(gt_v.size)
    return metrics


def _check_options(protocol: str, crop: str, resize: str) -> None:
    if protocol not in PROTOCOLS:
        raise MgdepthError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
    if crop not in CROPS:
        raise MgdepthError(f"unknown crop {crop!r}; use one of {', '.join(CROPS)}")
    if resize not in ("depth", "inverse"):
        raise MgdepthError(f"unknown resize mode {resize!r}; use depth or inverse")


def _valid_pixels(
    pred: np.ndarray, gt: np.ndarray, protocol: str, crop: str, min_depth: float, max_depth: float,
    resize: str,
) -> tuple[np.ndarray, np.ndarray]:
    """(gt, prediction) at the protocol's valid gt pixels, the prediction brought to the gt's size."""
    if protocol == "make3d":
        gt = make3d_crop_gt(gt)
        pred = resize_nearest_cv2(pred, gt.shape)
        mask = (gt > 0) & (gt < max_depth)
    else:
        if pred.shape != gt.shape:
            pred = _resize_to_gt(pred, gt.shape, resize)
        lower = min_depth if protocol == "kitti" else 0.0
        mask = (gt > lower) & (gt < max_depth)
        if protocol == "kitti":
            mask &= crop_mask(gt.shape, crop)
    if not mask.any():
        raise MgdepthError(
            f"no valid ground-truth pixel (protocol {protocol}, depth range ({min_depth:g}, {max_depth:g}) "
            f"m, crop {crop}); is the gt in metres and at the image size?"
        )
    return gt[mask], pred[mask]


def _resize_to_gt(pred: np.ndarray, hw: tuple[int, int], resize: str) -> np.ndarray:
    """Bilinear in depth, or (``inverse``) in 1/depth."""
    if resize != "inverse":
        return resize_bilinear(pred, hw)
    if (pred <= 0).any():
        raise MgdepthError("resizing in inverse depth needs a strictly positive prediction")
    return 1.0 / resize_bilinear(1.0 / pred, hw)


def _median_scale(gt_v: np.ndarray, pred_v: np.ndarray) -> float:
    """median(gt) / median(prediction) over the valid pixels."""
    med_pred = float(np.median(pred_v))
    if med_pred <= 0:
        raise MgdepthError(
            "the median predicted depth over the valid pixels is not positive; cannot median-scale"
        )
    return float(np.median(gt_v)) / med_pred


def sc_sfmlearner_resize(pred: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """SC-SfMLearner's eval_depth.py resizing: ``1 / (resize(1 / (depth + 1e-6)) + 1e-6)``."""
    pred = np.asarray(pred, dtype=np.float64)
    if pred.shape == tuple(hw):
        return pred
    return 1.0 / (resize_bilinear(1.0 / (pred + 1e-6), hw) + 1e-6)


# --------------------------------------------------------------------------- many images


def aggregate(per_image: list[dict]) -> dict:
    """Mean of each metric over images (each image weighs the same, as every reference code)."""
    if not per_image:
        raise MgdepthError("no images were evaluated")
    return {
        k: float(np.mean([m[k] for m in per_image])) for k in METRIC_KEYS if all(k in m for m in per_image)
    }


def scale_statistics(scales: list[float]) -> dict:
    """monodepth2's summary of the per-image median ratios: median and std(ratios / median)."""
    s = np.asarray(scales, dtype=np.float64)
    med = float(np.median(s))
    return {
        "median": med,
        "std_over_median": float(np.std(s / med)),
        "mean": float(s.mean()),
        "std": float(s.std()),
    }


def format_depth_table(metrics: dict, name: str = "mgdepth") -> str:
    """The papers' table layout: Abs Rel | Sq Rel | RMSE | RMSE log | d<1.25 | d<1.25^2 | d<1.25^3."""
    headers = ["Method", *METRIC_LABELS]
    values = [name] + [f"{metrics[k]:.3f}" if k in metrics else "-" for k in METRIC_KEYS]
    widths = [max(len(h), len(v)) for h, v in zip(headers, values, strict=True)]
    line = " | ".join(h.rjust(wd) for h, wd in zip(headers, widths, strict=True))
    row = " | ".join(v.rjust(wd) for v, wd in zip(values, widths, strict=True))
    return f"{line}\n{'-' * len(line)}\n{row}"
