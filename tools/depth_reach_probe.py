"""Can the photometric loss carry a model's depth to the truth? Free per-pixel depth, true poses.

For every N-th test target, a free log-depth map starts from the model's median-scaled depth and is
optimised (Adam) on Eq. (4) against both neighbours warped with the TRUE relative poses, plus the first-order
edge-aware smoothness at ``--smooth``: once with the loss at full resolution only ("fine"), once with the
loss averaged over an image pyramid (1, 1/2, 1/4, 1/8, SfMLearner's multi-scale; "pyramid") and once
coarse-to-fine (1/8 first, then 1/4, 1/2, 1; "coarse-to-fine"). No network is involved: where "fine"
leaves near objects too far and a wider basin brings them closer, the local reach of a bilinear warp is what
stops training there; where all stay, it is not.

    python tools/depth_reach_probe.py --checkpoint RUN --data world64c [--every 16] [--iters 200]

Needs a prepared folder with poses, depth and class maps (the built-in world). Diagnostic, not a metric.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F
from photometric_at_truth import image_tensor as normalised_or_unit  # tools/ is this script's folder
from photometric_at_truth import test_targets

from mgdepth.api import load_model
from mgdepth.data.classes import CAR, MOVING_CAR, OBJECT
from mgdepth.geometry import sample, scale_intrinsics_torch, source_coordinates
from mgdepth.losses import reconstruction_error, smoothness_loss

GROUPS = {
    "near 0-5 m": lambda gt, cls: (gt > 0) & (gt < 5),
    "5-10 m": lambda gt, cls: (gt >= 5) & (gt < 10),
    "car (parked)": lambda gt, cls: cls == CAR,
    "pole/tree": lambda gt, cls: cls == OBJECT,
    "all static": lambda gt, cls: (gt > 0) & (gt < 80) & (cls != MOVING_CAR),
}
SCHEMES = {"fine": [[1]], "pyramid": [[1, 2, 4, 8]], "coarse-to-fine": [[8], [4], [2], [1]]}


def image_tensor(image: np.ndarray) -> torch.Tensor:
    return normalised_or_unit(image, "normalized")


def photometric(log_depth, target, sources, poses, K, factor, smooth):
    """Eq. (4) mean over inside pixels of both sources + first-order smoothness, at 1/factor resolution."""
    H, W = target.shape[-2:]
    size = (H // factor, W // factor)
    depth = torch.exp(log_depth)
    if factor > 1:
        depth = F.interpolate(depth, size=size, mode="area")
        target = F.interpolate(target, size=size, mode="area")
        sources = [F.interpolate(s, size=size, mode="area") for s in sources]
    Ks = scale_intrinsics_torch(K, 1.0 / factor) if factor > 1 else K
    total = 0.0
    for src, T in zip(sources, poses, strict=True):
        grid, _, inside = source_coordinates(depth, T, Ks)
        err = reconstruction_error(target, sample(src, grid), 0.85, 1.0)
        total = total + (err * inside).sum() / inside.sum().clamp_min(1)
    return total / len(sources) + smooth * smoothness_loss(1.0 / depth, target, order=1)


def optimise(init_depth, target, sources, poses, K, stages, iters, lr, smooth):
    log_depth = torch.log(torch.as_tensor(init_depth, dtype=torch.float32))[None, None].clone()
    log_depth.requires_grad_(True)
    for factors in stages:
        opt = torch.optim.Adam([log_depth], lr=lr)
        for _ in range(iters):
            opt.zero_grad()
            levels = [photometric(log_depth, target, sources, poses, K, f, smooth) for f in factors]
            loss = sum(levels) / len(factors)
            loss.backward()
            opt.step()
    return torch.exp(log_depth).detach()[0, 0].numpy()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--every", type=int, default=16, help="every N-th target frame")
    p.add_argument("--iters", type=int, default=200, help="Adam iterations per stage")
    p.add_argument("--lr", type=float, default=0.02)
    p.add_argument("--smooth", type=float, default=0.1)
    p.add_argument("--poses", choices=("true", "model"), default="true",
                   help="warp with the true relative poses (depth starts median-scaled and stays metric) or "
                        "with the model's PoseNet (depth and poses keep the model's scale; every result is "
                        "median-scaled afterwards)")
    p.add_argument("--schemes", default=",".join(SCHEMES), help="comma-separated subset of the schemes")
    args = p.parse_args()
    schemes = {k: SCHEMES[k] for k in args.schemes.split(",")}
    torch.set_num_threads(1)
    model = load_model(args.checkpoint, device="cpu")
    rows = {s: {g: [] for g in GROUPS} for s in ("model", *schemes)}
    for target in test_targets(args.data, args.every):
        name, t, images = target.scene.name, target.index, target.images
        scene, gt, cls, K = target.scene, target.depth, target.classes, target.K
        valid = (gt > 1e-3) & (gt < 80)
        pred = model.predict_depth(images[t])
        if args.poses == "true":
            pred = pred * np.median(gt[valid]) / np.median(pred[valid])
            relative = [np.linalg.inv(scene.poses[j]) @ scene.poses[t] for j in (t - 1, t + 1)]
            poses = [torch.as_tensor(T, dtype=torch.float32)[None] for T in relative]
        else:
            T = model.predict_snippet_poses([images[j] for j in (t - 1, t, t + 1)])[0]  # target -> t-1, t+1
            poses = [torch.as_tensor(T[i], dtype=torch.float32)[None] for i in range(2)]
        target_image = image_tensor(images[t])
        sources = [image_tensor(images[j]) for j in (t - 1, t + 1)]
        results = {"model": pred}
        for scheme, stages in schemes.items():
            results[scheme] = optimise(
                pred, target_image, sources, poses, K, stages, args.iters, args.lr, args.smooth
            )
        for scheme, depth in results.items():
            if args.poses == "model":  # the model's poses keep its own scale; true poses give metres
                depth = depth * np.median(gt[valid]) / np.median(depth[valid])
            for group, select in GROUPS.items():
                m = select(gt, cls) & valid
                if m.any():
                    rows[scheme][group].append((np.abs(depth[m] - gt[m]) / gt[m], depth[m] / gt[m]))
        print(f"{name} frame {t} done", flush=True)
    print(f"\nabs rel (median of pred/gt) per group, {args.poses} poses, {args.iters} iterations a stage, "
          f"smooth {args.smooth}")
    print(f"{'start / scheme':<16}" + "".join(f"{g:>20}" for g in GROUPS))
    for scheme, groups in rows.items():
        cells = []
        for group in GROUPS:
            if groups[group]:
                err = np.concatenate([a for a, _ in groups[group]])
                ratio = np.concatenate([b for _, b in groups[group]])
                cells.append(f"{err.mean():.3f} ({np.median(ratio):.2f})")
            else:
                cells.append("-")
        print(f"{scheme:<16}" + "".join(f"{c:>20}" for c in cells))


if __name__ == "__main__":
    main()
