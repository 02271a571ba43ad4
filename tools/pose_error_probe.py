"""Where PoseNet's trajectory error comes from (issue 11's "PoseNet alone: t_err <= 0.5x the line's").

For every test scene of a prepared folder with ``poses.txt`` (the built-in world), PoseNet's chained
trajectory (what `mgdepth report` evaluates) is split by :func:`mgdepth.evaluation.pose_breakdown.
pose_error_breakdown` into its rotations' and its translations' part, and, world-specific, its yaw
(steering, about the camera's y axis) and pitch per frame are regressed on the true ones (slope 1 =
the right size), and the yaw's residual is described: its mean, its autocorrelation (a slow,
scene-dependent error does not average out along the chain) and its correlation with the error of the
step's sideways direction (a turn traded for a sideways step). ``--strides 1 2 4`` also runs PoseNet on
every k-th frame (pairs k frames apart, more motion per pair: does its error shrink with the baseline?).
``--refine-steps N`` first refines the poses photometrically against the model's depth (where the
photometric objective's minimum lies).

    python tools/pose_error_probe.py --checkpoint CKPT --data WORLD [--strides 1 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mgdepth.api import load_model
from mgdepth.data.prepared import load_scene, read_split
from mgdepth.evaluation.baselines import straight_line_trajectory
from mgdepth.evaluation.odometry import evaluate_trajectory
from mgdepth.evaluation.pose_breakdown import frame_to_frame, pose_error_breakdown
from mgdepth.io import read_image


def yaw_pitch_deg(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Yaw about the camera's y axis and pitch about its x axis (x right, y down, z forward)."""
    return np.degrees(np.arctan2(R[:, 0, 2], R[:, 2, 2])), np.degrees(np.arctan2(-R[:, 1, 2], R[:, 2, 2]))


def slope(pred: np.ndarray, true: np.ndarray) -> float:
    return float(np.sum(pred * true) / np.sum(true * true))


def autocorrelation(x: np.ndarray, lag: int) -> float:
    return float(np.corrcoef(x[:-lag], x[lag:])[0, 1]) if len(x) > lag + 2 else float("nan")


def scene_record(model, scene, stride: int, refine_steps: int) -> dict:
    frames = [read_image(f) for f in scene.frames[::stride]]
    gt = np.asarray(scene.poses, dtype=np.float64)[::stride]
    pred = model.predict_trajectory(frames, refine_steps=refine_steps, intrinsics=scene.intrinsics)
    rel_p, rel_g = frame_to_frame(pred), frame_to_frame(gt)
    yaw_p, pitch_p = yaw_pitch_deg(rel_p[:, :3, :3])
    yaw_g, pitch_g = yaw_pitch_deg(rel_g[:, :3, :3])
    yaw_residual = yaw_p - yaw_g
    # sideways share of each step's direction: a turn traded for a sideways step shows as anti-correlation
    sideways = [rel[:, 0, 3] / np.maximum(np.linalg.norm(rel[:, :3, 3], axis=1), 1e-12)
                for rel in (rel_p, rel_g)]
    scaled = evaluate_trajectory(gt, pred, align_mode="scale")
    line = evaluate_trajectory(gt, straight_line_trajectory(len(gt)), align_mode="scale")
    return {
        "scene": scene.name,
        "stride": stride,
        "path_m": float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()),
        "t_err": scaled["t_err"],
        "r_err": scaled["r_err"],
        "line_t_err": line["t_err"],
        "line_r_err": line["r_err"],
        "yaw_slope": slope(yaw_p, yaw_g),
        "yaw_correlation": float(np.corrcoef(yaw_p, yaw_g)[0, 1]),
        "pitch_slope": slope(pitch_p, pitch_g),
        "yaw_residual_mean": float(yaw_residual.mean()),
        "yaw_residual_autocorr": {lag: autocorrelation(yaw_residual, lag) for lag in (1, 5, 10, 20)},
        "yaw_sideways_corr": float(np.corrcoef(yaw_residual, sideways[0] - sideways[1])[0, 1]),
        **pose_error_breakdown(gt, pred),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--strides", type=int, nargs="+", default=[1])
    ap.add_argument("--refine-steps", type=int, default=0, help="refine the poses photometrically first")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    model = load_model(args.checkpoint, device="cpu")
    records = []
    for name in read_split(args.data, "test"):
        scene = load_scene(args.data / name, name)
        for stride in args.strides:
            r = scene_record(model, scene, stride, args.refine_steps)
            records.append(r)
            print(
                f"{name} stride {stride} ({r['path_m']:.0f} m): t_err {r['t_err']:.2f} % r_err "
                f"{r['r_err']:.2f} (line {r['line_t_err']:.2f} / {r['line_r_err']:.2f}); true rotations "
                f"-> t_err {r['true_rotations']['t_err']:.2f}, true translations -> "
                f"{r['true_translations']['t_err']:.2f}"
            )
            print(
                f"    rotation scale {r['rotation_scale']:.3f}, yaw slope {r['yaw_slope']:.3f} (corr "
                f"{r['yaw_correlation']:.3f}), pitch slope {r['pitch_slope']:.3f}, direction error "
                f"{r['direction_error_deg']:.2f} deg, speed slope {r['speed_slope']:.3f}"
            )
            ac = r["yaw_residual_autocorr"]
            print(
                f"    yaw residual mean {r['yaw_residual_mean']:.3f} deg/frame, autocorrelation lag "
                f"1/5/10/20 {ac[1]:.2f} / {ac[5]:.2f} / {ac[10]:.2f} / {ac[20]:.2f}, against the sideways "
                f"step {r['yaw_sideways_corr']:.2f}"
            )
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
