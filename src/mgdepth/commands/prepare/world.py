"""``mgdepth prepare world``: render the built-in synthetic world (:mod:`mgdepth.data.world`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mgdepth.commands.paths import declare
from mgdepth.safe_paths import OUTPUT_FOLDER


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)"),
        OUTPUT_FOLDER,
    )
    parser.add_argument("--height", type=int, default=128, help="image height (default 128)")
    parser.add_argument("--width", type=int, default=416, help="image width (default 416)")
    parser.add_argument("--train-scenes", type=int, default=8, help="training scenes (default 8)")
    parser.add_argument("--val-scenes", type=int, default=2, help="validation scenes (default 2)")
    parser.add_argument("--test-scenes", type=int, default=2, help="held-out test scenes (default 2)")
    parser.add_argument("--frames-per-scene", type=int, default=200, help="frames per scene (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument(
        "--no-traffic",
        action="store_true",
        help="leave the moving cars out (the same scenes otherwise): what moving objects cost a model",
    )
    parser.add_argument(
        "--stopped-cars",
        action="store_true",
        help="no moving cars, standing queues in the oncoming lane instead: near cars on the road whose "
        "depth a static-world loss can explain (training data; docs/experiments/standing_cars.md)",
    )
    parser.add_argument(
        "--style",
        default="default",
        choices=("default", "randomised", "tall_narrow", "low_wide", "dusk_clutter"),
        help="ranges each scene's look and camera are drawn from: default (the fixed world), randomised "
        "(domain randomisation: textures, light, object sizes and density, camera height 1.2-2.0 m, "
        "pitch/roll, field of view) or a held-out variant; the drawn values go to styles.json",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from mgdepth.data.world import render_world_dataset

    traffic = not (args.no_traffic or args.stopped_cars)  # standing cars replace the moving ones
    out = render_world_dataset(
        args.out,
        height=args.height,
        width=args.width,
        train_scenes=args.train_scenes,
        val_scenes=args.val_scenes,
        test_scenes=args.test_scenes,
        frames_per_scene=args.frames_per_scene,
        seed=args.seed,
        progress=not args.no_progress,
        traffic=traffic,
        style=args.style,
        stopped_cars=args.stopped_cars,
    )
    scenes = args.train_scenes + args.val_scenes + args.test_scenes
    print(
        f"wrote the built-in world to {out}: {scenes} scenes x {args.frames_per_scene} frames = "
        f"{scenes * args.frames_per_scene} frames at {args.width}x{args.height} "
        f"(train {args.train_scenes}, val {args.val_scenes}, test {args.test_scenes})"
        + ("" if traffic else ", no moving cars")
        + (", standing cars in the oncoming lane" if args.stopped_cars else "")
        + (f", {args.style} style" if args.style != "default" else "")
    )
    return 0


PREPARERS = [
    ("world", "render the built-in synthetic driving world (no download needed)", add_arguments, run),
]
