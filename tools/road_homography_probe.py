"""Can the road plane of a known camera height and mounting give a metric trajectory without the network's
depth? (issue 37, point 4)

The metric trajectory (docs/metric.md) takes its scale from a plane fitted to the network's depth and its
lengths from a search against that depth. On the held-out world variants the network's road is not a plane,
so both inherit its error. Here the road's depth comes from the camera alone: ``z = H / (n . K^-1 [u, v, 1])``
for the drive's true height H and mounting normal n (:func:`mgdepth.metric.road_plane.known_road_normal`).
On chosen road pixels, per drive:

1. one length factor for PoseNet's translations (times the median plane-to-network depth ratio), searched
   on a 0.25-4x log grid against Eq. (4) between each target and its source warped with the plane's depth:
   ``pooled`` (the mean error curve of all steps), ``stepw`` (the steps' minima, path-weighted), ``median``;
2. ``frame``: each step its own factor, then (``--plane-refine N``) all six degrees of freedom of every
   step refined for N Adam steps on the same pixels and depth (direct plane-based odometry; ``--trim Q``
   keeps the pixels under the Q-quantile of the error after the first third).

Road pixels (``--selections``): ``ground`` (the world's ground class: the oracle, road and sidewalk),
``lower`` (every pixel of the lower image half whose plane depth is under ``--max-depth``), ``corridor``
(those within ``--half-lane`` metres of the camera's axis). ``--gt-rotation`` / ``--gt-direction`` replace
PoseNet's rotations / translation directions by the truth (keeping its lengths) to split the error.
``--mounting level`` takes the plane level instead of the drive's true pitch and roll; ``--fit-mounting`` lets
each pair's plane pitch and roll move with its pose in the refinement.

    python tools/road_homography_probe.py --variants world:low_wide --drives 0 --frames 120 \\
        --plane-refine 60 --max-depth 30 --trim 0.5 --selections ground lower
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from metric_trust_probe import drive, path_length, scored  # noqa: E402

from mgdepth.poses import rigid_inverse  # noqa: E402
from mgdepth.poses.trajectory import chain_relative_poses  # noqa: E402

GRID = np.exp(np.linspace(math.log(0.25), math.log(4.0), 41))
CHUNK = 32


def plane_depth(K: np.ndarray, hw: tuple[int, int], height: float, normal: np.ndarray) -> np.ndarray:
    """(h, w) z-depth of the road plane ``normal . X = height``; 0 where a pixel's ray misses it."""
    h, w = hw
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
    nd = rays @ normal
    return np.where(nd > 1e-6, height / np.maximum(nd, 1e-6), 0.0).reshape(h, w)


def error_curves(targets, sources, depth, T, K, weights, alpha3: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, F) mean Eq. (4) error over ``weights`` for each factor of GRID on T's translation; (N,) counts:
    the length search's own error curve (:mod:`mgdepth.inference.pose_refine`) on a wider grid."""
    from mgdepth.inference.pose_refine import _search

    factors = torch.as_tensor(GRID).expand(len(T), -1)
    with torch.inference_mode():
        errors, counts = _search(targets, sources, depth, T, K.expand(len(T), 3, 3), weights, alpha3, factors)
    return errors.numpy(), counts.numpy()


def curve_minimum(curve: np.ndarray) -> float:
    """The factor at the minimum of ``curve`` over GRID, refined by a parabola in log(factor)."""
    x = np.log(GRID)
    k = min(max(int(np.argmin(curve)), 1), len(curve) - 2)
    y0, y1, y2 = curve[k - 1 : k + 2]
    c = y0 - 2 * y1 + y2
    shift = float(np.clip(0.5 * (y0 - y2) / c, -1, 1)) if c > 0 else 0.0
    return math.exp(x[k] + shift * (x[1] - x[0]))


def torch_plane_depth(K: torch.Tensor, hw, height: float, pitch: torch.Tensor, roll: torch.Tensor):
    """(N,1,h,w) z-depth of the road plane for per-pair mounting angles (radians, (N,)), 1e3 where a ray
    misses it; (N,1,h,w) float mask of the pixels whose ray meets it."""
    h, w = hw
    v, u = torch.meshgrid(
        torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij"
    )
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T
    normal = torch.stack(
        [torch.sin(roll) * torch.cos(pitch), torch.cos(roll) * torch.cos(pitch), torch.sin(pitch)], -1
    )
    nd = torch.einsum("hwc,nc->nhw", rays, normal)[:, None]
    hit = nd > 1e-6
    return torch.where(hit, height / nd.clamp(min=1e-6), torch.full_like(nd, 1e3)), hit.float()


def plane_refine(
    targets, sources, depth, T_init, K, weights, steps: int, trim: float, alpha3: float, mounting=None
):
    """T_target->source (N,4,4) refined in all six degrees of freedom on the weighted pixels (Adam, the
    learning rates and cosine of :func:`mgdepth.inference.pose_refine.refine_relative_poses`). With
    ``mounting`` = (height, pitch, roll in radians) each pair's plane pitch and roll move too (at the
    rotations' rate), the plane's depth recomputed from them at every step."""
    from mgdepth import losses
    from mgdepth.geometry import inverse_warp, mat_to_pose_vec, pose_vec_to_mat
    from mgdepth.inference.pose_refine import ROTATION_LR, TRANSLATION_LR

    n = len(T_init)
    K_one, K = K, K.expand(n, 3, 3)
    d_mount = torch.zeros(n, 2, requires_grad=mounting is not None)
    with torch.enable_grad():
        start = mat_to_pose_vec(T_init.float().clone(), "euler")
        unit = start[:, :3].norm(dim=1, keepdim=True).clamp(min=1e-3)
        d_t = torch.zeros_like(start[:, :3], requires_grad=True)
        d_r = torch.zeros_like(start[:, 3:], requires_grad=True)
        rates = (ROTATION_LR, TRANSLATION_LR, ROTATION_LR)
        opt = torch.optim.Adam(
            [{"params": [p], "lr": lr} for p, lr in zip((d_r, d_t, d_mount), rates, strict=True)]
        )
        hit = 1.0
        for step in range(steps):
            decay = 0.5 * (1 + math.cos(math.pi * step / steps))
            for group, lr in zip(opt.param_groups, rates, strict=True):
                group["lr"] = lr * decay
            if mounting is not None:
                height, pitch, roll = mounting
                depth, hit = torch_plane_depth(
                    K_one, targets.shape[-2:], height, pitch + d_mount[:, 0], roll + d_mount[:, 1]
                )
            vec = torch.cat([start[:, :3] + unit * d_t, start[:, 3:] + d_r], 1)
            synth, valid = inverse_warp(sources, depth, pose_vec_to_mat(vec, "euler"), K)
            w = weights * valid * hit
            e = losses.reconstruction_error(targets, synth, alpha3)
            if trim and step >= steps // 3:
                q = torch.nanquantile(torch.where(w > 0, e, torch.nan).flatten(1).detach(), trim, dim=1)
                w = w * (e.detach() <= q[:, None, None, None]).float()
            per_pair = (e * w).flatten(1).sum(1) / w.flatten(1).sum(1).clamp(min=1)
            opt.zero_grad(set_to_none=True)
            per_pair.sum().backward()
            opt.step()
        vec = torch.cat([start[:, :3] + unit * d_t, start[:, 3:] + d_r], 1).detach()
    return pose_vec_to_mat(vec, "euler"), d_mount.detach()


def with_truth(relative: np.ndarray, gt: np.ndarray, rotation: bool, direction: bool) -> np.ndarray:
    """PoseNet's T_{i->i+1} with the true rotations and/or translation directions (its lengths kept)."""
    true = np.linalg.inv(gt[1:]) @ gt[:-1]  # T_{i->i+1}: chain_relative_poses' convention
    out = relative.copy()
    if rotation:
        out[:, :3, :3] = true[:, :3, :3]
    if direction:
        length = np.linalg.norm(out[:, :3, 3], axis=1, keepdims=True)
        unit = true[:, :3, 3] / np.linalg.norm(true[:, :3, 3], axis=1, keepdims=True).clip(1e-9)
        out[:, :3, 3] = unit * length
    return out


def near_plane(Dp: np.ndarray, max_depth: float) -> np.ndarray:
    """(h, w) bool: the lower image half's pixels whose plane depth is under ``max_depth``."""
    lower = np.zeros(Dp.shape, bool)
    lower[Dp.shape[0] // 2 :] = True
    return (Dp > 0) & (Dp < max_depth) & lower


def selections(rendered, Dp: np.ndarray, K: np.ndarray, args) -> dict[str, np.ndarray]:
    """{name: (frames, h, w) bool} road pixels of each selection."""
    from mgdepth.data import classes

    near = near_plane(Dp, args.max_depth)
    u = np.arange(Dp.shape[1])[None, :]
    corridor = near & (np.abs(Dp * (u - K[0, 2]) / K[0, 0]) < args.half_lane)
    ground = np.stack([r.classes == classes.GROUND for r in rendered]) & near
    shape = ground.shape
    every = {
        "ground": ground,
        "lower": np.broadcast_to(near, shape).copy(),
        "corridor": np.broadcast_to(corridor, shape).copy(),
    }
    return {name: every[name] for name in args.selections}


def by_chunks(fn, targets, sources, depth, T, K, weights, *rest) -> list:
    """``fn`` on CHUNK pairs at a time (the pairs' tensors sliced alike, ``K`` and ``rest`` shared)."""
    pieces = (targets, sources, depth, T)
    return [
        fn(*(x[s : s + CHUNK] for x in pieces), K, weights[s : s + CHUNK], *rest)
        for s in range(0, len(T), CHUNK)
    ]


def length_factors(relative, s0, pairs, alpha3) -> tuple[dict, np.ndarray]:
    """({tag: sequence factor} pooled, path-weighted and median; (N-1,) per-step factors, NaN without a
    clear curve) of PoseNet's translations times ``s0`` against the plane's depth on the road pixels."""
    targets, sources, depth, K, weights = pairs
    T = torch.as_tensor(rigid_inverse(relative), dtype=torch.float32)
    T[:, :3, 3] *= s0
    parts = by_chunks(error_curves, targets, sources, depth, T, K, weights, alpha3)
    E, counts = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    ok = counts >= 50
    lengths = np.linalg.norm(relative[:, :3, 3], axis=1)
    steps = np.array([curve_minimum(E[k]) if ok[k] else np.nan for k in range(len(E))])
    good = np.isfinite(steps)
    stepw = float((steps[good] * lengths[good]).sum() / lengths[good].sum())
    factors = {"pooled": curve_minimum(E[ok].mean(0)), "stepw": stepw, "median": float(np.nanmedian(steps))}
    return factors, steps


def one_selection(road, relative, s0, frames, Dp_t, K_t, gt, args, alpha3, mounting=None) -> dict:
    """The sequence factors, the per-step factors and the plane refinement on one road selection."""
    weights = torch.as_tensor(road[1:, None], dtype=torch.float32)
    pairs = (frames[1:], frames[:-1], Dp_t, K_t, weights)
    factors, steps = length_factors(relative, s0, pairs, alpha3)
    out = {"pixels": float(road.mean()), "searched": float(np.isfinite(steps).mean())}
    for tag, f in factors.items():
        scaled = relative.copy()
        scaled[:, :3, 3] *= s0 * f
        out[tag] = {"factor": f, **scored(gt, chain_relative_poses(scaled))}
    per_step = relative.copy()
    per_step[:, :3, 3] *= (s0 * np.where(np.isfinite(steps), steps, factors["stepw"]))[:, None]
    if args.plane_refine:
        T0 = torch.as_tensor(rigid_inverse(per_step), dtype=torch.float32)
        targets, sources, depth, K, _ = pairs
        refined = by_chunks(
            plane_refine,
            targets,
            sources,
            depth,
            T0,
            K,
            weights,
            args.plane_refine,
            args.trim,
            alpha3,
            mounting,
        )
        per_step = rigid_inverse(torch.cat([r[0] for r in refined]).double().numpy())
        if mounting is not None:  # the fitted mounting, degrees: median over the pairs
            fitted = torch.cat([r[1] for r in refined]) + torch.tensor([mounting[1], mounting[2]])
            out["fitted_pitch_roll_deg"] = torch.rad2deg(fitted.median(0).values).tolist()
    out["frame"] = scored(gt, chain_relative_poses(per_step))
    return out


def one_drive(model, seed: int, variant: str, args) -> dict:
    from mgdepth.camera.intrinsics import resize_checked
    from mgdepth.geometry import disparity_to_depth
    from mgdepth.inference.metric_trajectory import relative_poses_and_frames
    from mgdepth.metric.road_plane import known_road_normal

    seq, H, (true_pitch, true_roll) = drive(seed, args.frames, variant, (64, 224))
    pitch, roll = (true_pitch, true_roll) if args.mounting == "known" else (0.0, 0.0)
    rendered = [seq.render(i) for i in range(args.frames)]
    gt = np.stack([r.pose for r in rendered])
    relative, kept = relative_poses_and_frames(
        model, [r.image for r in rendered], 8, "average", 0, seq.intrinsics
    )
    relative = with_truth(relative, gt, args.gt_rotation, args.gt_direction)
    hw = (model.height, model.width)
    K = resize_checked(seq.intrinsics, kept.frame_hw, hw, "the intrinsics")
    Dp = plane_depth(K, hw, H, known_road_normal(pitch, roll))
    frames = kept.batch(range(args.frames))
    with torch.inference_mode():
        depth = torch.cat(
            [
                disparity_to_depth(model._disparity(frames[s : s + 16]))[:, 0]
                for s in range(0, args.frames, 16)
            ]
        )
    roads = selections(rendered, Dp, K, args)
    # PoseNet's lengths start at the median plane / network depth ratio over the lower image (whatever
    # the selections, so that each selection's figures do not depend on which others run)
    near = near_plane(Dp, args.max_depth)
    ratios = Dp[None] / depth.double().numpy()
    s0 = float(np.median([np.median(r[near]) for r in ratios]))
    Dp_t = torch.as_tensor(np.where(Dp > 0, Dp, 1e3), dtype=torch.float32)[None, None].expand(
        args.frames - 1, 1, *hw
    )
    K_t = torch.as_tensor(K, dtype=torch.float32)
    row = {
        "mounting": args.mounting,
        "true_pitch_roll_deg": [true_pitch, true_roll],
        "variant": variant,
        "seed": seed,
        "camera_height": H,
        "pitch": pitch,
        "roll": roll,
        "truth_m": path_length(gt),
        "s0": s0,
    }
    for name, road in roads.items():
        mounting = (H, math.radians(pitch), math.radians(roll)) if args.fit_mounting else None
        row[name] = one_selection(
            road, relative, s0, frames, Dp_t, K_t, gt, args, model.config.alpha3, mounting
        )
    return row


def describe(drive_index: int, row: dict, names) -> str:
    parts = [
        f"{row['variant']} drive {drive_index} H {row['camera_height']:.2f} pitch {row['pitch']:.1f} "
        f"(true {row['true_pitch_roll_deg'][0]:.1f}) truth {row['truth_m']:.1f} m"
    ]
    for name in names:
        r = row[name]
        cells = " ".join(
            f"{tag} {r[tag]['path_m']:.1f} {r[tag]['t_err_none']:.2f}/{r[tag]['t_err_sim3']:.2f}"
            for tag in ("pooled", "stepw", "frame")
        )
        fitted = r.get("fitted_pitch_roll_deg")
        cells += f" fitted pitch {fitted[0]:.2f} roll {fitted[1]:.2f}" if fitted else ""
        parts.append(f"{name} ({r['pixels']:.2f} of pixels): {cells}")
    return " | ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="default: the shipped model")
    parser.add_argument(
        "--variants", nargs="+", default=["world:low_wide"], help="as tools/metric_trust_probe.py"
    )
    parser.add_argument(
        "--drives", nargs="+", type=int, default=[0], help="test drive indices (world seed 9000)"
    )
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument(
        "--selections", nargs="+", default=["ground", "lower"], choices=("ground", "lower", "corridor")
    )
    parser.add_argument("--max-depth", type=float, default=30.0, help="metres of road plane used")
    parser.add_argument("--half-lane", type=float, default=2.5)
    parser.add_argument("--plane-refine", type=int, default=0, help="Adam steps of the six-DoF refinement")
    parser.add_argument("--trim", type=float, default=0.0)
    parser.add_argument(
        "--mounting",
        choices=("known", "level"),
        default="known",
        help="the plane's normal: the drive's true pitch and roll, or level (0, 0)",
    )
    parser.add_argument(
        "--fit-mounting",
        action="store_true",
        help="with --plane-refine: each pair's plane pitch and roll move with its pose",
    )
    parser.add_argument("--gt-rotation", action="store_true")
    parser.add_argument("--gt-direction", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.world import scene_seed

    model = load_model(args.checkpoint or shipped_checkpoint(), device="cpu")
    rows = []
    for i in args.drives:
        for variant in args.variants:
            start = time.monotonic()
            row = one_drive(model, scene_seed(9000, "test", i), variant, args)
            row["seconds"] = time.monotonic() - start
            rows.append(row)
            print(describe(i, row, args.selections), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
