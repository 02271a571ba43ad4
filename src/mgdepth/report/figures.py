"""The report's pictures, as inline PNG data URIs: coloured depth, the trajectory's top view (the
paper's Fig. 7) and the loss curves of the run's ``metrics.jsonl``.
"""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from mgdepth.run_folder import METRICS_FILE

TRAIN_CURVES = ("total", "rec", "smooth", "scale", "mask", "gan")
VAL_CURVES = (
    "photometric", "abs_rel", "abs_rel_objects", "objects_visible", "d_acc", "d_acc_no_border", "d_auc",
    "d_auc_no_border",
)


# --------------------------------------------------------------------------- pictures


def png_data_uri(image: np.ndarray) -> str:
    """uint8 (H,W[,3]) or float [0,1] image -> ``data:image/png;base64,...``."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def colour_depth(depth: np.ndarray, top_disparity: float) -> np.ndarray:
    """Inverse depth through the magma map (near bright, far dark); invalid (<= 0) pixels black."""
    d = np.asarray(depth, dtype=np.float64)
    disp = np.where(d > 0, 1.0 / np.maximum(d, 1e-6), 0.0)
    rgb = matplotlib.colormaps["magma"](np.clip(disp / top_disparity, 0.0, 1.0))[..., :3]
    rgb[d <= 0] = 0.0
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def _top_disparity(gt: np.ndarray) -> float:
    valid = gt[(gt > 1e-3) & (gt < 80.0)]
    return float(np.percentile(1.0 / valid, 95)) if valid.size else 1.0


def _figure_png(fig) -> str:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def trajectory_figure(gt: np.ndarray, aligned: dict[str, np.ndarray], title: str) -> str:
    """Top view (x-z plane, as the paper's Fig. 7) of the ground truth, the model and the baseline."""
    fig = Figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(1, 1, 1)
    styles = (
        (gt, "Ground truth", dict(color="#222222", linewidth=2.0)),
        (aligned["model"], "mgdepth PoseNet (Sim(3)-aligned)", dict(color="#d1495b", linewidth=1.6)),
        *(
            [(aligned["refined"], "PoseNet + refinement (Sim(3)-aligned)", dict(color="#2e86ab", lw=1.6))]
            if "refined" in aligned
            else []
        ),
        (
            aligned["straight"],
            "Straight line (Sim(3)-aligned)",
            dict(color="#8d99ae", linewidth=1.2, ls="--"),
        ),
    )
    for poses, label, style in styles:
        ax.plot(poses[:, 0, 3], poses[:, 2, 3], label=label, **style)
    ax.plot(gt[0, 0, 3], gt[0, 2, 3], "o", color="#222222", markersize=6, label="Start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title, fontsize=10)
    return _figure_png(fig)


def read_training_log(run_dir: Path) -> tuple[list[dict], list[dict]]:
    """(train records, val records) of ``RUN_DIR/metrics.jsonl``; unreadable lines are skipped."""
    path = run_dir / METRICS_FILE
    train, val = [], []
    if not path.is_file():
        return train, val
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(record, dict) or "event" in record:
            continue
        if record.get("split") == "train" and isinstance(record.get("losses"), dict):
            train.append(record)
        elif record.get("split") == "val" and isinstance(record.get("metrics"), dict):
            val.append(record)
    return train, val


def _numeric(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else float("nan")


def _running_mean(values: list[float], window: int) -> np.ndarray:
    """Trailing mean over ``window`` points (fewer at the start), NaNs skipped."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    sums = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    counts = np.concatenate([[0], np.cumsum(ok)])
    hi = np.arange(1, len(v) + 1)
    lo = np.maximum(hi - window, 0)
    n = counts[hi] - counts[lo]
    return np.divide(sums[hi] - sums[lo], n, out=np.full(len(v), np.nan), where=n > 0)


def loss_figure(train: list[dict], val: list[dict]) -> str | None:
    """Small multiples: each logged generator term (and the discriminator loss beside L_GAN), then the
    validation photometric error and Abs Rel."""
    panels = []
    steps = [r["step"] for r in train]
    for key in TRAIN_CURVES:
        if any(key in r["losses"] for r in train):
            series = [("train " + key, steps, [_numeric(r["losses"].get(key)) for r in train])]
            if key == "gan" and any("disc" in r["losses"] for r in train):
                series.append(("discriminator", steps, [_numeric(r["losses"].get("disc")) for r in train]))
            panels.append((key, series))
    vsteps = [r["step"] for r in val]
    for key in VAL_CURVES:
        if any(key in r["metrics"] for r in val):
            panels.append(
                (f"val {key}", [("val " + key, vsteps, [_numeric(r["metrics"].get(key)) for r in val])])
            )
    if not panels:
        return None
    cols = min(4, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig = Figure(figsize=(3.2 * cols, 2.5 * rows))
    for i, (title, series) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for (label, x, y), colour in zip(series, ("#2e86ab", "#d1495b"), strict=False):
            if len(x) < 20:
                ax.plot(x, y, marker=".", color=colour, linewidth=1.2, label=label)
                continue
            ax.plot(x, y, color=colour, linewidth=0.8, alpha=0.3)  # raw, behind its running mean
            ax.plot(x, _running_mean(y, max(3, len(y) // 15)), color=colour, linewidth=1.4, label=label)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, linewidth=0.3)
        if len(series) > 1:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return _figure_png(fig)
