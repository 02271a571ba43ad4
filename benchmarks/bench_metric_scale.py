"""Camera-height scale of a model on a held-out built-in world: its error against the true scale,
depth metrics, metric trajectories, and the failure cases (strong pitch, no visible road).

Run from a world rendered by ``mgdepth prepare world`` (test scenes), e.g.

    mgdepth prepare world --out /tmp/w --height 64 --width 224 --train-scenes 0 --val-scenes 0 \\
        --test-scenes 3 --frames-per-scene 240 --seed 9000
    python benchmarks/bench_metric_scale.py --world /tmp/w --json metric_scale.json

The per-frame and per-sequence figures come from ``mgdepth eval-depth --scaling camera-height`` (and
``--sequence-scale parallax`` for the parallax scale), the
trajectories from ``predict-trajectory --camera-height`` and ``eval-pose --align none|scale``; the
pitch cases re-render every ``--pitch-every``-th frame of the first test scene with the camera
turned about its x axis (the ground truth re-rendered with it). Default model: the shipped one.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

import numpy as np


def run_cli(argv: list[str]) -> str:
    from mgdepth.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    if code:
        raise SystemExit(f"mgdepth {' '.join(argv)} exited {code}")
    return buf.getvalue()


def depth_figures(world: Path, checkpoint: Path, out: Path, fit_flags: list[str]) -> dict:
    figures = {}
    runs = {"frame": ("frame", []), "sequence": ("sequence", []),
            "parallax": ("sequence", ["--sequence-scale", "parallax"])}
    for name, (scope, extra) in runs.items():
        path = out / f"eval_camera_height_{name}.json"
        run_cli(
            [
                "eval-depth",
                "--checkpoint",
                str(checkpoint),
                "--data",
                str(world),
                "--protocol",
                "generic",
                "--scaling",
                "camera-height",
                "--scale-per",
                scope,
                "--json",
                str(path),
                *extra,
                *fit_flags,
            ]
        )
        r = json.loads(path.read_text())
        figures[name] = {
            k: r[k]
            for k in (
                "metrics",
                "median_scaled_same_images",
                "abs_rel_ratio",
                "frame_scale_error",
                "applied_scale_error",
                "sequence_scale_error",
                "sequences",
                "n_images",
                "n_refused",
            )
        }
    return figures


def trajectory_figures(
    world: Path, checkpoint: Path, out: Path, fit_flags: list[str], refine_steps: int, translation: str
) -> dict:
    from mgdepth.data.prepared import read_split

    rows = {}
    for scene in read_split(world, "test"):
        pred = out / f"{scene}_metric.txt"
        run_cli(
            [
                "predict-trajectory",
                str(world / scene),
                "--checkpoint",
                str(checkpoint),
                "--camera-height",
                "1.65",
                "--out",
                str(pred),
                "--no-progress",
                "--refine-steps",
                str(refine_steps),
                "--metric-translation",
                translation,
                *fit_flags,
            ]
        )
        info = json.loads((out / f"{scene}_metric_metric.json").read_text())
        row = {
            "metric_scale": info["scale"],  # "none" / "scale" below are the two alignments
            "frames_refused": info["frames_refused"],
            "length_factor": info["length_factor"],
            "steps_with_factor": info["steps_with_factor"],
        }
        for align in ("none", "scale"):
            path = out / f"{scene}_pose_{align}.json"
            gt = world / scene / "poses.txt"
            run_cli(
                ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--align", align, "--json", str(path)]
            )
            r = json.loads(path.read_text())
            row[align] = {
                "t_err": r["t_err"],
                "r_err": r["r_err"],
                "ate": r["ate"],
                "alignment_scale": r["alignment"]["scale"],
            }
        row["t_err_ratio"] = row["none"]["t_err"] / row["scale"]["t_err"]
        rows[scene] = row
    return rows


def parallax_errors(depth: dict) -> dict:
    """Per scene: the sequence scale's error against the median of its frames' true scales, with the
    road-plane scale and with the parallax scale (``eval-depth --sequence-scale parallax``)."""
    return {
        scene: {"road_plane": row["road_plane_scale_error"], "parallax": row["scale_error"]}
        for scene, row in depth["parallax"]["sequences"].items()
        if row.get("scale") is not None
    }


def pitch_figures(world: Path, checkpoint: Path, angles: list[float], every: int, fit_options: dict) -> dict:
    """Re-render frames of the first test scene with the camera pitched by each angle (positive:
    down) and fit the road plane on the model's depth; ``true`` is median(gt)/median(pred)."""
    from mgdepth.api import load_model
    from mgdepth.data.prepared import read_split
    from mgdepth.data.world import render_sequence, scene_seed
    from mgdepth.metric.road_plane import estimate_scale

    settings = json.loads((world / "world.json").read_text())
    h, w, n = settings["height"], settings["width"], settings["frames_per_scene"]
    first = read_split(world, "test")[0]
    index = int(first.rsplit("_", 1)[1])
    model = load_model(checkpoint, device="cpu")
    out = {}
    for angle in angles:
        seq = render_sequence(scene_seed(settings["seed"], "test", index), n, h, w)
        a = np.radians(angle)
        # world.py's R_x(+a) turns the camera up; post-multiplying turns it about its own x axis.
        turn = np.array([[1, 0, 0], [0, np.cos(-a), -np.sin(-a)], [0, np.sin(-a), np.cos(-a)]])
        seq.world.poses[:, :3, :3] = seq.world.poses[:, :3, :3] @ turn
        errors, refused, reasons = [], 0, {}
        for i in range(0, n, every):
            r = seq.render(i)
            pred = model.predict_depth(r.image)
            valid = (r.depth > 1e-3) & (r.depth < 80)
            est = estimate_scale(pred, seq.intrinsics, 1.65, **fit_options)
            if not est.ok:
                refused += 1
                key = est.reason.split(":")[0][:60]
                reasons[key] = reasons.get(key, 0) + 1
                continue
            if valid.sum() > 100:
                errors.append(est.scale / (np.median(r.depth[valid]) / np.median(pred[valid])) - 1)
        e = np.abs(np.asarray(errors))
        out[f"{angle:+g}"] = {
            "frames": len(range(0, n, every)),
            "refused": refused,
            "refusal_reasons": reasons,
            "median_abs_scale_error": float(np.median(e)) if e.size else None,
            "mean_scale_error": float(np.mean(errors)) if errors else None,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=Path, required=True, help="a rendered world with test scenes")
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped model")
    parser.add_argument("--out", type=Path, default=Path("metric_scale_out"))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--pitch", type=float, nargs="*", default=[0.0, 5.0, 10.0, 20.0, -20.0, -35.0])
    parser.add_argument("--pitch-every", type=int, default=8)
    parser.add_argument("--skip", nargs="*", default=[], choices=("depth", "trajectory", "pitch"))
    parser.add_argument(
        "--camera-pitch",
        type=float,
        default=None,
        metavar="DEG",
        help="the known mounting pitch (the world's camera: 0): fit only the road's height",
    )
    parser.add_argument(
        "--refine-steps", type=int, default=0, help="predict-trajectory's photometric refinement"
    )
    parser.add_argument(
        "--metric-translation",
        default="sequence",
        choices=("sequence", "frame", "posenet"),
        help="predict-trajectory's --metric-translation (default sequence)",
    )
    args = parser.parse_args(argv)
    fit_flags = [] if args.camera_pitch is None else ["--camera-pitch", str(args.camera_pitch)]
    fit_options = {} if args.camera_pitch is None else {"camera_pitch_deg": args.camera_pitch}
    from mgdepth.assets import shipped_checkpoint

    checkpoint = args.checkpoint or shipped_checkpoint()
    args.out.mkdir(parents=True, exist_ok=True)
    result: dict = {
        "world": str(args.world),
        "checkpoint": str(checkpoint),
        "camera_pitch": args.camera_pitch,
        "refine_steps": args.refine_steps,
        "metric_translation": args.metric_translation,
    }
    start = time.monotonic()
    if "depth" not in args.skip:
        result["depth"] = depth_figures(args.world, checkpoint, args.out, fit_flags)
        print(json.dumps(result["depth"], indent=1, default=float)[:3000])
        result["parallax_sequence_scale_error"] = parallax_errors(result["depth"])
        print("sequence scale error, road plane / parallax:", result["parallax_sequence_scale_error"])
    if "trajectory" not in args.skip:
        result["trajectory"] = trajectory_figures(
            args.world, checkpoint, args.out, fit_flags, args.refine_steps, args.metric_translation
        )
        print(json.dumps(result["trajectory"], indent=1))

    if "pitch" not in args.skip:
        result["pitch"] = pitch_figures(args.world, checkpoint, args.pitch, args.pitch_every, fit_options)
        print(json.dumps(result["pitch"], indent=1))
    result["seconds"] = time.monotonic() - start
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
