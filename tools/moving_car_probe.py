"""Which moving cars does a model get wrong: near or far, beside the camera or ahead of it?

For every test frame of a rendered world (ground truth and class maps needed), each connected blob of
moving-car pixels (at least ``--min-pixels``) gets the median of pred / gt over its pixels, after the
frame's median scaling over 1e-3 < gt < 80 m (eval-depth's generic protocol). The blobs are grouped by
where their centre lies across the image and by their true distance; a group's pixel-weighted mean shows
where most of the error sits (a near car passing fills many pixels).

    python tools/moving_car_probe.py --checkpoint CKPT --data WORLD [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import ndimage

from mgdepth.api import load_model
from mgdepth.data.classes import MOVING_CAR, read_class_map
from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
from mgdepth.io import read_image

COLUMNS = ((0.0, 1 / 3), (1 / 3, 0.5), (0.5, 2 / 3), (2 / 3, 1.0))  # share of the width, left to right
DISTANCES_M = ((0, 8), (8, 15), (15, 30), (30, 80))


def car_blobs(pred: np.ndarray, gt: np.ndarray, classes: np.ndarray, min_pixels: int) -> list[dict]:
    """One record per moving-car blob: centre column (0-1), pixels, true median depth, pred / gt."""
    valid = (gt > 1e-3) & (gt < 80)
    pred = pred * np.median(gt[valid]) / np.median(pred[valid])
    labels, count = ndimage.label(classes == MOVING_CAR)
    blobs = []
    for i in range(1, count + 1):
        pixels = (labels == i) & valid
        if pixels.sum() < min_pixels:
            continue
        blobs.append({
            "column": float(np.nonzero(pixels)[1].mean() / gt.shape[1]),
            "pixels": int(pixels.sum()),
            "gt_m": float(np.median(gt[pixels])),
            "ratio": float(np.median(pred[pixels] / gt[pixels])),
        })  # fmt: skip
    return blobs


def summarise(blobs: list[dict], key: str, bins) -> list[dict]:
    rows = []
    for lo, hi in bins:
        group = [b for b in blobs if lo <= b[key] < hi]
        if group:
            ratios = np.array([b["ratio"] for b in group])
            weights = np.array([b["pixels"] for b in group])
            rows.append({
                key: [lo, hi], "blobs": len(group), "pixels": int(weights.sum()),
                "gt_m_median": float(np.median([b["gt_m"] for b in group])),
                "ratio_median": float(np.median(ratios)),
                "ratio_pixel_mean": float(np.average(ratios, weights=weights)),
            })  # fmt: skip
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="a rendered world with test scenes")
    p.add_argument("--min-pixels", type=int, default=15)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    model = load_model(args.checkpoint, device="cpu")
    blobs = []
    for name in read_split(args.data, "test"):
        scene = load_scene(args.data / name)
        preds = model.predict_depth([read_image(frame) for frame in scene.frames])
        for frame, depth_path, pred in zip(scene.frames, scene.depth_paths, preds, strict=True):
            hw = image_size(frame)
            classes = read_class_map(frame.parent / "classes" / f"{frame.stem}.png", hw)
            blobs += car_blobs(pred, read_depth(depth_path, hw), classes, args.min_pixels)
    total = sum(b["pixels"] for b in blobs)
    print(f"{len(blobs)} moving-car blobs, {total} pixels, {args.data}, {args.checkpoint}")
    tables = {"column": summarise(blobs, "column", COLUMNS), "gt_m": summarise(blobs, "gt_m", DISTANCES_M)}
    for key, rows in tables.items():
        print(f"{'by ' + key:16s}  blobs  pixels  share   gt m  pred/gt  px-mean")
        for r in rows:
            lo, hi = r[key]
            counts = f"{r['blobs']:6d} {r['pixels']:7d} {r['pixels'] / total:6.2f}"
            ratios = f"{r['gt_m_median']:6.1f} {r['ratio_median']:8.2f} {r['ratio_pixel_mean']:8.2f}"
            print(f"{lo:6.2f}-{hi:<9.2f} {counts} {ratios}")
    if args.json:
        record = {"checkpoint": str(args.checkpoint), "data": str(args.data), **tables}
        args.json.write_text(json.dumps(record))


if __name__ == "__main__":
    main()
