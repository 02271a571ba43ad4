"""Where a camera-height scale's error comes from: the road fit, or the model's road against the rest
of its depth (issue 13; the figures of docs/metric.md, "The mounting pitch known").

For every ``--every``-th frame of a world's test scenes (ground truth and class maps needed), with
``true`` = median(gt) / median(pred) over 1e-3 < gt < 80 m (the issue's reference):

* the free road fit's scale and the level fit's (``camera_pitch_deg=0``), against ``true``;
* the road's own ratio, the median of gt / pred over the road pixels of the lower half, against
  ``true`` (the model: is its road at the scale of the rest of its depth?) and against the fits;
* the free fit on the road pixels alone (is the plane fit, or the road's shape, to blame?);
* the road's ratio per band of rows (a curved road shows as a trend), and the free fit's pitch;
* the same two fits on the exact depth (the method's own error on this world).

The camera height is each scene's own where the world drew it (``styles.json``), else the default 1.65 m.

    python tools/camera_height_probe.py --checkpoint CKPT --data WORLD [--every 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mgdepth.api import load_model
from mgdepth.data.classes import GROUND, read_class_map
from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
from mgdepth.data.world.road import CAMERA_HEIGHT
from mgdepth.data.world.sequences import read_scene_styles
from mgdepth.io import read_image
from mgdepth.metric.road_plane import estimate_scale

BANDS = 4  # bands of rows in the lower half, bottom first


def frame_record(
    pred: np.ndarray, gt: np.ndarray, classes: np.ndarray, K: np.ndarray, height: float = CAMERA_HEIGHT
) -> dict:
    valid = (gt > 1e-3) & (gt < 80)
    true = np.median(gt[valid]) / np.median(pred[valid])
    h = gt.shape[0]
    lower = np.zeros_like(valid)
    lower[h // 2 :] = True
    road = valid & lower & (classes == GROUND)
    free = estimate_scale(pred, K, height)
    level = estimate_scale(pred, K, height, camera_pitch_deg=0.0)
    road_only = estimate_scale(np.where(road, pred, 0.0), K, height)
    exact = np.where(valid, gt, 0.0)
    edges = np.linspace(h, h // 2, BANDS + 1).round().astype(int)
    bands = []
    for bottom, top in zip(edges[:-1], edges[1:], strict=True):
        m = road.copy()
        m[:top] = False
        m[bottom:] = False
        bands.append(np.median(gt[m] / pred[m]) / true if m.any() else np.nan)

    def ratio(est) -> float:
        return est.scale / true if est.ok else np.nan

    road_ratio = np.median(gt[road] / pred[road]) / true if road.any() else np.nan
    return {
        "free / true": ratio(free),
        "level / true": ratio(level),
        "road's own / true": road_ratio,
        "free / road's own": ratio(free) / road_ratio,
        "level / road's own": ratio(level) / road_ratio,
        "free on road pixels / road's own": ratio(road_only) / road_ratio,
        "free fit pitch (deg)": free.plane.pitch_deg if free.ok else np.nan,
        "exact depth, free": estimate_scale(exact, K, height).scale or np.nan,
        "exact depth, level": estimate_scale(exact, K, height, camera_pitch_deg=0.0).scale or np.nan,
        **{f"road ratio / true, rows {edges[i + 1]}-{edges[i]}": b for i, b in enumerate(bands)},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="a rendered world with test scenes")
    p.add_argument("--every", type=int, default=8)
    args = p.parse_args()
    model = load_model(args.checkpoint, device="cpu")
    records = []
    styles = read_scene_styles(args.data)
    for name in read_split(args.data, "test"):
        height = float(styles[name]["camera_height"]) if name in styles else CAMERA_HEIGHT
        scene = load_scene(args.data / name)
        picked = list(zip(scene.frames, scene.depth_paths, strict=True))[:: args.every]
        preds = model.predict_depth([read_image(frame) for frame, _ in picked])
        for (frame, depth_path), pred in zip(picked, preds, strict=True):
            hw = image_size(frame)
            classes = read_class_map(frame.parent / "classes" / f"{frame.stem}.png", hw)
            gt = read_depth(depth_path, hw)
            records.append(frame_record(pred, gt, classes, scene.intrinsics, height))
    print(f"{len(records)} frames of {args.data} (every {args.every}th test frame), {args.checkpoint}")
    print(f"{'quantity':44s} {'median':>8s} {'mean':>8s} {'median |x-1|':>13s} {'n':>5s}")
    for key in records[0]:
        x = np.array([r[key] for r in records], dtype=np.float64)
        x = x[np.isfinite(x)]
        dev = f"{np.median(np.abs(x - 1)):13.4f}" if "deg" not in key else f"{'':13s}"
        print(f"{key:44s} {np.median(x):8.4f} {np.mean(x):8.4f} {dev} {len(x):5d}")


if __name__ == "__main__":
    main()
