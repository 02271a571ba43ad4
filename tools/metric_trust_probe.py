"""When can the metric trajectory's translation-length search be trusted? (issue 37, point 4)

Renders held-out drives of the built-in world, as they are and changed in the probe only (the road's
asphalt made flat or low in contrast, the camera raised or lowered), runs the metric trajectory from the
drive's true camera height, and prints per drive what the trust check reads (searched steps, the
searches' contrast, the step factors' spread, the road's texture and fraction) beside the path length
against the truth and t_err with ``--align none`` against Sim(3), for both scale sources: the length
search and the depth scale alone (PoseNet's translations times the road-plane scale).

    python tools/metric_trust_probe.py --drives 3 --frames 240 --variants default flat low-contrast \\
        height-1.2 height-2.0 --json trust.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

VARIANTS = ("default", "flat", "low-contrast", "height-1.2", "height-2.0")


def scale_asphalt(world, contrast: float) -> None:
    """Every mip level of the world's asphalt texture pulled towards its mean by ``contrast`` (0: flat)."""
    atlas, tex = world.atlas, world.ids.asphalt
    for level in range(int(atlas.levels[tex])):
        key = tex * atlas.max_levels + level
        start, side = int(atlas.level_offset[key]), int(atlas.level_size[key])
        rgb = atlas.texels[start : start + side * side, :3]
        mean = rgb.mean(axis=0, keepdims=True)
        atlas.texels[start : start + side * side, :3] = mean + contrast * (rgb - mean)


def drive(seed: int, frames: int, variant: str, size: tuple[int, int]):
    """(sequence, camera height, its mounting (pitch, roll) in degrees) of one drive of ``variant``: one
    of VARIANTS, or ``world:NAME`` for a held-out world variant (mgdepth.data.world.style.VARIANTS)
    with the scene's drawn style."""
    from mgdepth.data.world import CAMERA_HEIGHT, render_sequence

    if variant.startswith("world:"):
        from mgdepth.data.world.style import draw_style, variant_ranges

        style = draw_style(variant_ranges(variant.split(":", 1)[1]), seed)
        seq = render_sequence(seed, frames, *size, style=style)
        return seq, style.camera_height, (style.mount_pitch_deg, style.mount_roll_deg)
    seq = render_sequence(seed, frames, *size)
    height = CAMERA_HEIGHT
    if variant == "flat":
        scale_asphalt(seq.world, 0.0)
    elif variant == "low-contrast":
        scale_asphalt(seq.world, 0.25)
    elif variant.startswith("height-"):
        height = float(variant.split("-", 1)[1])
        seq.world.poses[:, 1, 3] *= height / CAMERA_HEIGHT  # the road is y = 0, the camera at y = -h
    return seq, height, (0.0, 0.0)


def path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def scored(gt: np.ndarray, pred: np.ndarray) -> dict:
    from mgdepth.evaluation.odometry import evaluate_trajectory

    none = evaluate_trajectory(gt, pred, "none")["t_err"]
    sim3 = evaluate_trajectory(gt, pred, "7dof")["t_err"]
    return {"path_m": path_length(pred), "t_err_none": none, "t_err_sim3": sim3, "ratio": none / sim3}


def one_drive(model, seed: int, frames: int, variant: str, size, mounting: str, compare: bool) -> dict:
    from mgdepth.poses.trajectory import chain_relative_poses

    seq, height, (mount_pitch, mount_roll) = drive(seed, frames, variant, size)
    rendered = [seq.render(i) for i in range(frames)]
    gt = np.stack([r.pose for r in rendered])
    fit = {
        "free": {}, "level": {"camera_pitch_deg": 0.0},
        "known": {"camera_pitch_deg": mount_pitch, "camera_roll_deg": mount_roll},
    }[mounting]
    metric = model.predict_metric_trajectory(
        [r.image for r in rendered], seq.intrinsics, height, parallax=compare, **fit
    )
    posenet = metric.relative.copy()  # PoseNet's translations times the road-plane scale alone
    posenet[:, :3, 3] /= metric.applied_length_factor or 1.0
    paths = {"chosen": metric.poses, "depth_scale": chain_relative_poses(posenet)}
    for name, factor in (("search", metric.length_factor), ("image_search", metric.image_length_factor)):
        if factor is None:
            continue
        scaled = posenet.copy()
        scaled[:, :3, 3] *= factor or 1.0
        paths[name] = chain_relative_poses(scaled)
    found = np.isfinite(metric.step_factors)
    f = metric.step_factors[found]
    q1, q3 = np.percentile(f, [25, 75]) if found.any() else (np.nan, np.nan)
    return {
        "seed": seed, "variant": variant, "camera_height": height, "mounting": fit,
        "truth_m": path_length(gt),
        "scale": metric.scale, "length_factor": metric.length_factor,
        "searched_fraction": float(found.mean()),
        "factor_spread": float((q3 - q1) / np.median(f)) if found.any() else None,
        "contrast_median": float(np.nanmedian(metric.step_contrast)),
        "road_texture_median": float(np.nanmedian(metric.step_road_texture)),
        "road_fraction_median": float(np.nanmedian(metric.step_road_fraction)),
        "summary": metric.summary(),
        "scale_source": metric.scale_source, "scale_source_reason": metric.scale_source_reason,
        "depth_scale_lengths": metric.depth_scale_lengths,
        "image_length_factor": metric.image_length_factor,
        **{name: scored(gt, poses) for name, poses in paths.items()},
    }


def describe(drive: int, row: dict) -> str:
    """One line: the truth, each scale source's path and t_err (none / Sim(3)), the check's figures."""
    paths = " | ".join(
        f"{name} {row[name]['path_m']:6.1f} m {row[name]['t_err_none']:5.2f}/{row[name]['t_err_sim3']:5.2f}"
        for name in ("chosen", "search", "image_search", "depth_scale")
        if name in row
    )
    trust = row["summary"]["length_trust"]
    return (
        f"drive {drive} {row['variant']:13s} H {row['camera_height']:.2f} truth {row['truth_m']:6.1f} m | "
        f"{paths} | {row['scale_source']} ({row['scale_source_reason']}) f {row['length_factor'] or 0:.3f} "
        f"checked: searched {trust['searched_fraction'] or 0:.2f} contrast {trust['contrast'] or 0:.3f} "
        f"road {trust['road_fraction'] or 0:.2f} texture {trust.get('road_texture') or 0:.4f} | "
        f"spread {row['factor_spread'] or 0:.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="default: the shipped model")
    parser.add_argument("--drives", type=int, default=2, help="held-out test drives (world seed 9000)")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument(
        "--variants", nargs="+", default=list(VARIANTS),
        help=f"{', '.join(VARIANTS)}, or world:NAME (a held-out world variant, its drawn camera height)",
    )
    parser.add_argument(
        "--mounting", choices=("known", "level", "free"), default="known",
        help="the plane fit: the drive's true mounting pitch and roll (default), level (0), or free",
    )
    parser.add_argument(
        "--no-compare", action="store_true",
        help="skip the image-wide search where the road search is trusted (half the search time)",
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.world import scene_seed
    from mgdepth.errors import MgdepthError

    model = load_model(args.checkpoint or shipped_checkpoint(), device="cpu")
    rows = []
    for i in range(args.drives):
        for variant in args.variants:
            start = time.monotonic()
            seed = scene_seed(9000, "test", i)
            try:
                row = one_drive(
                    model, seed, args.frames, variant, (64, 224), args.mounting, not args.no_compare
                )
            except MgdepthError as error:  # e.g. no frame gave a road plane: recorded, the rest go on
                rows.append({"seed": seed, "variant": variant, "error": str(error)})
                print(f"drive {i} {variant}: {error}", flush=True)
                continue
            row["seconds"] = time.monotonic() - start
            rows.append(row)
            print(describe(i, row), flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
