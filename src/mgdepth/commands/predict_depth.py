"""`mgdepth predict-depth`: depth maps for image files, folders of images and videos.

Outputs, per input frame, under ``--out`` (names from the input names, see docs/inference.md):
``<name>_depth.png`` (uint16, depth * 256, like KITTI's depth PNGs; 0 never occurs), ``<name>_depth.npy``
(float32) and ``<name>_colour.png`` (inverse depth, magma). A rerun skips frames whose outputs all exist.
``depth_info.json`` in ``--out`` says the units: relative, or metres with ``--camera-height``
(mgdepth.commands.depth_metric: intrinsics, undistortion, road-plane scale, point clouds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mgdepth.commands import add_checkpoint_argument, checkpoint_or_shipped, warn_if_shipped
from mgdepth.commands.inputs import InputPlan, frames_of, known_frame_count, plan_inputs
from mgdepth.commands.paths import MAX_MEDIA_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, OUTPUT_FOLDER

NAME = "predict-depth"
HELP = "predict depth maps (16-bit PNG / .npy / colour PNG) for images, folders of images or videos"
# checked against the inputs (mgdepth.cli): --out and --pointcloud (whose OUT_<frame>.ply siblings share its
# folder); the per-image outputs in run()

def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "inputs",
            nargs="+",
            type=Path,
            metavar="INPUT",
            help="image files, folders of images, or videos (mp4/avi/mov/...; streamed)",
        ),
        INPUT_ANY, max_bytes=MAX_MEDIA_BYTES, fmt="media",
    )
    add_checkpoint_argument(parser)
    declare(
        parser.add_argument(
            "--out",
            type=Path,
            default=Path("depth_predictions"),
            help="output folder (default ./depth_predictions)",
        ),
        OUTPUT_FOLDER, holds_inputs=True,
    )
    parser.add_argument(
        "--format",
        choices=("png16", "npy", "both"),
        default="png16",
        help="png16: uint16 PNG of depth*256; npy: float32 depth; both (default png16)",
    )
    parser.add_argument(
        "--colour",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also write a colourised inverse-depth PNG (default on)",
    )
    parser.add_argument("--batch-size", type=int, default=8, help="images per network call (default 8)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    parser.add_argument("--overwrite", action="store_true", help="redo frames whose outputs already exist")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    from mgdepth.commands import depth_metric

    depth_metric.add_arguments(parser)


def _refuse_overwriting_inputs(plans: list[InputPlan], fmt: str, colour: bool, metric) -> None:
    """No depth or colour PNG nor point cloud may land on an input image (e.g. --out being the images'
    own folder)."""
    from mgdepth.inference.depth_files import output_paths
    from mgdepth.safe_paths import refuse_overwriting

    stills = [p for p in plans if p.kind != "video"]  # frames_of is lazy: nothing is decoded here
    outputs = [
        path
        for base, *_ in frames_of(stills)
        for path in (*output_paths(base, fmt, colour).values(), *metric.extra_paths(base).values())
    ]
    inputs = [f for p in stills for f in ([p.path] if p.kind == "image" else p.files or [])]
    refuse_overwriting(NAME, outputs, inputs)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mgdepth.commands.depth_metric import DepthMetric
    from mgdepth.inference.depth_files import output_paths, write_outputs
    from mgdepth.inference.model import load_model

    if args.batch_size < 1:
        raise MgdepthError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.out.exists() and not args.out.is_dir():
        raise MgdepthError(f"--out {args.out} exists and is not a folder; give a folder for the depth maps.")
    plans = plan_inputs(list(args.inputs), args.out)
    metric = DepthMetric(args, single_image=len(plans) == 1 and plans[0].kind == "image")
    _refuse_overwriting_inputs(plans, args.format, args.colour, metric)
    checkpoint = checkpoint_or_shipped(args.checkpoint)
    warn_if_shipped(checkpoint, "depth")
    model = load_model(checkpoint, device=args.device)
    metric.precompute_parallax_scales(plans, model, args.batch_size)
    total = known_frame_count(plans)
    written = skipped = 0
    pending: list[tuple[dict[str, Path], np.ndarray, Path, object]] = []
    bar = tqdm(total=total, unit="frame", desc="predict depth", disable=args.no_progress or None)

    def flush() -> None:
        nonlocal written
        depths = model.predict_depth([item[1] for item in pending], batch_size=args.batch_size)
        for (paths, image, base, camera), depth in zip(pending, depths, strict=True):
            depth = metric.finish(base, depth, camera)
            if depth is None:  # no road plane and no running scale yet: nothing metric to write
                continue
            write_outputs(paths, depth)
            metric.write_extra(paths, depth, image, camera)
            written += 1
        bar.update(len(pending))
        pending.clear()

    try:
        for base, load, source in frames_of(plans):
            paths = {**output_paths(base, args.format, args.colour), **metric.extra_paths(base)}
            if not args.overwrite and all(p.exists() for p in paths.values()):
                skipped += 1
                bar.update(1)
                continue
            image, camera = metric.prepare(load(), source)
            pending.append((paths, image, base, camera))
            if len(pending) == args.batch_size:
                flush()
        if pending:
            flush()
    finally:
        bar.close()
        metric.write_info()
    refused = f", {metric.refused} refused" if metric.refused else ""
    print(
        f"{written + skipped + metric.refused} frames: {written} predicted{refused}, {skipped} skipped "
        f"(outputs exist) -> {args.out}"
    )
    print(metric.summary())
    return 0
