"""Which poses the parallax scale should search with (issue 13; docs/metric.md, "The parallax scale's
poses refined first").

For every test scene of each world (ground truth and poses needed), the translation-length search of the
metric trajectory (the stages of :mod:`mgdepth.inference.metric_trajectory`) over the road pixels and over
every in-view pixel, with three sets of relative poses: PoseNet's, the true rotations with PoseNet's
translations, and PoseNet's refined photometrically for ``--refine-steps`` steps. Each gives a parallax
scale, ``road scale x road factor / image factor`` (the path-length-weighted factors, as the API aggregates
them), whose error is taken against the issue's reference: the median over the frames of median(gt) /
median(pred), 1e-3 < gt < 80 m. Also printed: the road-plane scale's error (the default sequence scale)
and the metric path's length error.

    python tools/parallax_scale_probe.py --checkpoint CKPT --data WORLD [WORLD ...] [--refine-steps 30]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from mgdepth.api import load_model
from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.prepared import load_scene, read_depth, read_split
from mgdepth.inference.metric_trajectory import (
    fit_road_scales,
    frame_depths,
    relative_poses_and_frames,
    search_lengths,
)
from mgdepth.inference.pose_refine import sequence_length_factor
from mgdepth.io import read_image

HEIGHT = 1.65
CHUNK = 16


def scene_errors(model, scene_dir: Path, refine_steps: int) -> dict:
    scene = load_scene(scene_dir)
    if scene.poses is None:
        raise SystemExit(f"{scene_dir} has no poses.txt: the probe needs the true poses")
    frames = [read_image(f) for f in scene.frames]
    posenet, kept = relative_poses_and_frames(model, frames, 8, "average", 0, scene.intrinsics)
    # T_{i->i+1} = inv(P_{i+1}) P_i of the camera-to-world poses (the convention of chain_relative_poses)
    pairs = zip(scene.poses[:-1], scene.poses[1:], strict=True)
    true_rel = np.stack([np.linalg.inv(b) @ a for a, b in pairs])
    true_rotation = posenet.copy()
    true_rotation[:, :3, :3] = true_rel[:, :3, :3]
    variants = {"posenet": posenet, "true_rotation": true_rotation}
    if refine_steps:
        variants["refined"], _ = relative_poses_and_frames(model, frames, 8, "average", refine_steps,
                                                           scene.intrinsics)
    K = resize_intrinsics(scene.intrinsics, kept.frame_hw, (model.height, model.width))
    K_t = torch.as_tensor(K, dtype=torch.float32)
    n = len(kept.images)
    factors = {(v, w): np.full(n - 1, np.nan) for v in variants for w in ("road", "image")}
    true_scale, road_scale = np.full(n, np.nan), np.full(n, np.nan)
    for start in range(0, n, CHUNK):
        index = range(start, min(start + CHUNK, n))
        images, depth = frame_depths(model, kept, index)
        depth_np = depth[:, 0].double().numpy()
        estimates, road = fit_road_scales(depth_np, index, K, HEIGHT, camera_pitch_deg=0.0)
        for k, i in enumerate(index):
            gt = read_depth(scene.depth_paths[i], depth_np.shape[1:])
            valid = (gt > 1e-3) & (gt < 80)
            true_scale[i] = np.median(gt[valid]) / np.median(depth_np[k][valid])
            if estimates[i].ok:
                road_scale[i] = estimates[i].scale
        for name, relative in variants.items():
            # pair i-1 -> i: target frame i, source frame i-1; over the road pixels and every in-view one
            steps, on_road, on_image = search_lengths(
                model, kept, index, images, depth, road, relative, K_t, parallax=True
            )
            factors[(name, "road")][steps] = on_road
            if on_image is not None:
                factors[(name, "image")][steps] = on_image
    truth, scale = np.nanmedian(true_scale), np.nanmedian(road_scale)
    frame_error = np.abs(road_scale / true_scale - 1)
    row = {"road_plane": scale / truth - 1, "frame_median_abs": float(np.nanmedian(frame_error)),
           "refused": int(np.isnan(road_scale).sum())}
    true_length = np.linalg.norm(true_rel[:, :3, 3], axis=1).sum()
    for name, relative in variants.items():
        lengths = np.linalg.norm(relative[:, :3, 3], axis=1)
        road_f = sequence_length_factor(factors[(name, "road")], lengths)
        image_f = sequence_length_factor(factors[(name, "image")], lengths)
        row[name] = scale * road_f / image_f / truth - 1
        row[f"{name}_length"] = scale * road_f * lengths.sum() / true_length - 1
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", type=Path, nargs="+", required=True)
    parser.add_argument("--refine-steps", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_model(args.checkpoint, device="cpu")
    rows = {}
    for world in args.data:
        for name in read_split(world, "test"):
            r = rows[f"{world.name}/{name}"] = scene_errors(model, world / name, args.refine_steps)
            cells = "  ".join(f"{k} {100 * v:+.2f}%" for k, v in r.items() if k not in ("refused",))
            print(f"{world.name}/{name}: {cells}  (refused {r['refused']})", flush=True)
    for key in ("road_plane", "posenet", "true_rotation", "refined"):
        e = np.array([100 * r[key] for r in rows.values() if key in r])
        if e.size:
            print(f"{key}: within 2 % on {(np.abs(e) <= 2).sum()} of {e.size}; mean {e.mean():+.2f} %, "
                  f"mean |e| {np.abs(e).mean():.2f} %, max |e| {np.abs(e).max():.2f} %")


if __name__ == "__main__":
    main()
