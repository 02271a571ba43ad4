"""Is PoseNet's remaining rotation error the depth's fault? (issue 11)

Refines PoseNet's frame-to-frame poses photometrically (:mod:`mgdepth.inference.pose_refine`, Eq. (4),
``--steps``
Adam steps per pair) once against the model's own depth and once against the true depth of the built-in
world, median-scaled per frame to the model's depth (the true *shape* at the model's scale), and prints
for each of two test drives the trajectory's t_err, the rotation scale and error per frame, the yaw slope
and the correlation of the yaw residual with the error of the step's sideways direction (a turn traded
for a sideways step), for every ``--drive`` (a prepared scene folder with poses and depth).

    cd tools && python refine_depth_probe.py --checkpoint CKPT --drive WORLD/world_test_000 [--drive ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from pose_error_probe import slope, yaw_pitch_deg

from mgdepth.api import load_model
from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.prepared import load_scene
from mgdepth.evaluation.odometry import evaluate_trajectory
from mgdepth.evaluation.pose_breakdown import frame_to_frame, pose_error_breakdown
from mgdepth.geometry import disparity_to_depth
from mgdepth.inference.pose_refine import refine_relative_poses
from mgdepth.io import read_image, read_npy
from mgdepth.poses import rigid_inverse
from mgdepth.poses.trajectory import chain_relative_poses

CHUNK = 32


def true_depth_at_model_scale(scene, model_depth: torch.Tensor) -> torch.Tensor:
    h, w = model_depth.shape[-2:]
    out = []
    for i, path in enumerate(scene.depth_paths):
        d = torch.as_tensor(np.asarray(read_npy(path), dtype=np.float32))[None, None]
        d = torch.nn.functional.interpolate(d, size=(h, w), mode="nearest")[0]
        valid = d > 0
        out.append(torch.where(valid, d * model_depth[i][valid].median() / d[valid].median(), model_depth[i]))
    return torch.stack(out)


def refined(model, images, depth, relative, K, steps) -> np.ndarray:
    out = relative.copy()
    for start in range(0, len(relative), CHUNK):
        pairs = list(range(start, min(start + CHUNK, len(relative))))
        targets = [i + 1 for i in pairs]
        T_init = torch.as_tensor(rigid_inverse(relative[pairs])).float()  # the target is frame i+1
        T = refine_relative_poses(images[targets], images[pairs], depth[targets], T_init, K, steps,
                                  model.config.alpha3, model.config.rotation_mode)
        out[pairs] = rigid_inverse(T.double().numpy())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--drive", action="append", required=True, type=Path, help="scene folder (repeatable)")
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    model = load_model(args.checkpoint, device="cpu")
    for folder in args.drive:
        scene = load_scene(folder, folder.name)
        frames = [read_image(f) for f in scene.frames]
        gt = np.asarray(scene.poses)
        relative = model.predict_relative_poses(frames)
        images = torch.cat([model._image_tensor(f) for f in frames]).float()
        K = resize_intrinsics(scene.intrinsics, frames[0].shape[:2], tuple(images.shape[-2:]))
        K = torch.as_tensor(K, dtype=torch.float32)
        with torch.inference_mode():
            model_depth = torch.cat([disparity_to_depth(model._disparity(images[i : i + 16]))
                                     for i in range(0, len(images), 16)]).float()  # fmt: skip
        for label, depth in (("model depth", model_depth),
                             ("true depth", true_depth_at_model_scale(scene, model_depth))):  # fmt: skip
            pred = chain_relative_poses(refined(model, images, depth, relative, K, args.steps))
            b = pose_error_breakdown(gt, pred)
            t_err = evaluate_trajectory(gt, pred, align_mode="scale")["t_err"]
            rel_p, rel_g = frame_to_frame(pred), frame_to_frame(gt)
            yaw_p, yaw_g = yaw_pitch_deg(rel_p[:, :3, :3])[0], yaw_pitch_deg(rel_g[:, :3, :3])[0]
            side = [r[:, 0, 3] / np.linalg.norm(r[:, :3, 3], axis=1) for r in (rel_p, rel_g)]
            trade = np.corrcoef(yaw_p - yaw_g, side[0] - side[1])[0, 1]
            print(f"{folder} {label:11s} ({args.steps} steps): t_err {t_err:.2f} %, rotation scale "
                  f"{b['rotation_scale']:.2f}, rotation error {b['rotation_error_deg']:.3f} deg/frame, yaw "
                  f"slope {slope(yaw_p, yaw_g):.2f}, yaw residual vs sideways error {trade:.2f}", flush=True)


if __name__ == "__main__":
    main()
