"""Does the photometric objective prefer a model's depth or the true depth, per pixel group?

Eq. (4) (SSIM+L1, alpha3 = 0.85) of every test target against its two neighbours, warped with the TRUE
relative poses, once with the true depth and once with the model's median-scaled depth; pixels count
where both warps land inside the source. Where the model's depth scores higher (worse) than the truth,
its error there is a failure to reach the objective's optimum, not the objective's preference.

The column "own poses" warps the model's depth with its own PoseNet's poses (translation scaled by the
depth's median scale), as training sees it: where that is lower than "true", the model has found a
depth-and-motion pair the objective prefers to the truth, so training has no reason to leave it.
"auto-masked" is the share of those pixels the auto-mask (``auto_mask``, train/step.py) would drop:
the unwarped neighbour explains them at least as well as the own-pose warp does. The moving-car groups
show where the static-world warp is wrong and what the auto-mask makes of that.

    python tools/photometric_at_truth.py --checkpoint RUN --data world64c [--every 8] [--space normalized]

Needs a prepared folder with poses, depth and class maps (the built-in world). Diagnostic, not a metric.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from mgdepth.api import load_model
from mgdepth.data.classes import BUILDING, CAR, GROUND, MOVING_CAR, OBJECT, read_class_map
from mgdepth.data.prepared import Scene, image_size, load_scene, read_depth, read_split
from mgdepth.geometry import sample, source_coordinates
from mgdepth.io import read_image, resolve_under
from mgdepth.losses import reconstruction_error
from mgdepth.networks.resnet import SC_MEAN, SC_STD

GROUPS = {
    "near 0-5 m": lambda gt, cls: (gt > 0) & (gt < 5),
    "car (parked)": lambda gt, cls: cls == CAR,
    "pole/tree": lambda gt, cls: cls == OBJECT,
    "ground": lambda gt, cls: cls == GROUND,
    "building": lambda gt, cls: cls == BUILDING,
    "all static": lambda gt, cls: (gt > 0) & (cls != MOVING_CAR),
    "moving car <8m": lambda gt, cls: (cls == MOVING_CAR) & (gt < 8),
    "moving car 8m+": lambda gt, cls: (cls == MOVING_CAR) & (gt >= 8),
}
SKY_DEPTH_M = 1000.0  # sky has no depth in the world; far enough that its warp is the rotation alone


@dataclass
class Target:
    """One test target with its two neighbours: images by frame index, its depth, classes, intrinsics."""

    scene: Scene
    index: int
    images: dict[int, np.ndarray]
    depth: np.ndarray
    classes: np.ndarray
    K: torch.Tensor  # (1,3,3)


def test_targets(data: str, every: int) -> Iterator[Target]:
    """Every ``every``-th frame of each test scene that has both neighbours (shared by the probes)."""
    for name in read_split(data, "test"):
        scene = load_scene(resolve_under(data, name), name)
        K = torch.as_tensor(scene.intrinsics, dtype=torch.float32)[None]
        for t in range(1, len(scene.frames) - 1, every):
            hw = image_size(scene.frames[t])
            images = {j: read_image(scene.frames[j]) for j in (t - 1, t, t + 1)}
            yield Target(scene, t, images, read_depth(scene.depth_paths[t], hw),
                         read_class_map(scene.class_paths[t], hw), K)


def image_tensor(image: np.ndarray, space: str) -> torch.Tensor:
    x = torch.from_numpy(np.array(image)).permute(2, 0, 1).float()[None] / 255.0
    return (x - SC_MEAN) / SC_STD if space == "normalized" else x


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--every", type=int, default=8, help="every N-th target frame")
    p.add_argument("--space", choices=("normalized", "unit"), default="normalized")
    args = p.parse_args()
    model = load_model(args.checkpoint, device="cpu")
    sums = {k: {"true": [], "model": [], "own poses": [], "masked": [], "pixels": 0, "out_of_view": 0}
            for k in GROUPS}
    for target in test_targets(args.data, args.every):
        scene, t, images = target.scene, target.index, target.images
        gt, cls = target.depth, target.classes
        raw = model.predict_depth(images[t])
        valid = (gt > 1e-3) & (gt < 80)
        scale = np.median(gt[valid]) / np.median(raw[valid])
        pred = raw * scale
        true_motion = {j: np.linalg.inv(scene.poses[j]) @ scene.poses[t] for j in (t - 1, t + 1)}
        errors = {
            "true": warp_errors(target, np.where(gt > 0, gt, SKY_DEPTH_M), true_motion, args.space),
            "model": warp_errors(target, pred, true_motion, args.space),
            "own poses": warp_errors(target, pred, own_motion(model, target, scale), args.space),
        }
        unwarped = identity_errors(target, args.space)
        for group, select in GROUPS.items():
            pixels = select(gt, cls)
            for s in range(2):
                both = pixels & errors["true"][s][1] & errors["model"][s][1] & errors["own poses"][s][1]
                for which in ("true", "model", "own poses"):
                    sums[group][which].append(errors[which][s][0][both])
                sums[group]["masked"].append(errors["own poses"][s][0][both] >= unwarped[s][both])
                sums[group]["pixels"] += int(pixels.sum())
                sums[group]["out_of_view"] += int((pixels & ~errors["true"][s][1]).sum())
    print_table(sums)


def print_table(sums: dict) -> None:
    head = ("Eq.(4) true", "model", "own poses", "model lower", "out of view", "auto-masked")
    print(f"{'group':<14} " + " ".join(f"{h:>11}" for h in head))
    for group, s in sums.items():
        if not s["pixels"]:
            continue
        true, mine, own, masked = (np.concatenate(s[k]) for k in ("true", "model", "own poses", "masked"))
        oov = s["out_of_view"] / max(s["pixels"], 1)
        row = (f"{true.mean():.4f}", f"{mine.mean():.4f}", f"{own.mean():.4f}", f"{(mine < true).mean():.2f}",
               f"{oov:.2f}", f"{masked.mean():.2f}")
        print(f"{group:<14} " + " ".join(f"{v:>11}" for v in row))


def warp_errors(target: Target, depth: np.ndarray, motion: dict, space: str) -> list:
    """Eq. (4) of the target against each neighbour j warped by ``depth`` and ``motion[j]``
    (T_target->source, 4x4): [(error map, inside-the-source map)] in the order t-1, t+1."""
    d = torch.as_tensor(depth, dtype=torch.float32)[None, None]
    l1_clip = 1.0 if space == "normalized" else None
    reference = image_tensor(target.images[target.index], space)
    out = []
    for j in (target.index - 1, target.index + 1):
        T = torch.as_tensor(motion[j], dtype=torch.float32)
        grid, _, inside = source_coordinates(d, T[None], target.K)
        synth = sample(image_tensor(target.images[j], space), grid)
        e = reconstruction_error(reference, synth, 0.85, l1_clip)
        out.append((e[0, 0].numpy(), inside[0, 0].numpy() > 0))
    return out


def identity_errors(target: Target, space: str) -> list:
    """Eq. (4) of the target against each neighbour unwarped (what the auto-mask compares with), t-1, t+1."""
    l1_clip = 1.0 if space == "normalized" else None
    reference = image_tensor(target.images[target.index], space)
    return [
        reconstruction_error(reference, image_tensor(target.images[j], space), 0.85, l1_clip)[0, 0].numpy()
        for j in (target.index - 1, target.index + 1)
    ]


def own_motion(model, target: Target, scale: float) -> dict:
    """The model's PoseNet T_target->source for the snippet (t-1, t, t+1), translation times ``scale``
    (the factor that median-scaled its depth, so that depth and motion stay one pair)."""
    t = target.index
    snippet = model.predict_snippet_poses([target.images[j] for j in (t - 1, t, t + 1)])[0]
    motion = {}
    for j, T in zip((t - 1, t + 1), snippet, strict=True):
        T = T.copy()
        T[:3, 3] *= scale
        motion[j] = T
    return motion


if __name__ == "__main__":
    main()
