"""`mgdepth predict-depth`: depth maps for image files, folders of images and videos.

Outputs, per input frame, under ``--out`` (names from the input names, see docs/inference.md):
``<name>_depth.png`` (uint16, depth * 256, like KITTI's depth PNGs; 0 never occurs), ``<name>_depth.npy``
(float32) and ``<name>_colour.png`` (inverse depth, magma). A rerun skips frames whose outputs all exist.
``depth_info.json`` in ``--out`` says the units: relative, or metres with ``--camera-height``
(mgdepth.commands.depth_metric: intrinsics, undistortion, road-plane scale, point clouds).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mgdepth.commands import add_checkpoint_argument, checkpoint_or_shipped, warn_if_shipped
from mgdepth.commands.inputs import InputPlan, frames_of, known_frame_count, plan_inputs
from mgdepth.errors import MgdepthError

NAME = "predict-depth"
HELP = "predict depth maps (16-bit PNG / .npy / colour PNG) for images, folders of images or videos"
OUTPUTS = ("out",)  # checked against the inputs (mgdepth.cli); per-image outputs in run()

PNG16_SCALE = 256.0  # uint16 value = depth * 256 (KITTI depth PNG convention)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "inputs",
        nargs="+",
        type=Path,
        metavar="INPUT",
        help="image files, folders of images, or videos (mp4/avi/mov/...; streamed)",
    )
    add_checkpoint_argument(parser)
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("depth_predictions"),
        help="output folder (default ./depth_predictions)",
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


# --------------------------------------------------------------------------- the outputs


def output_paths(base: Path, fmt: str, colour: bool) -> dict[str, Path]:
    """What is written for one frame whose outputs are named ``base`` (a path without suffix)."""
    out: dict[str, Path] = {}
    if fmt in ("png16", "both"):
        out["png16"] = base.with_name(base.name + "_depth.png")
    if fmt in ("npy", "both"):
        out["npy"] = base.with_name(base.name + "_depth.npy")
    if colour:
        out["colour"] = base.with_name(base.name + "_colour.png")
    return out


# --------------------------------------------------------------------------- writing


CHUNK_PIXELS = 1 << 22  # per step of the per-pixel conversions: bounded temporaries for 100 Mpixel maps


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """uint16 depth * 256, clipped to 1..65535 (0 stays free for 'invalid', as in KITTI)."""
    depth = np.asarray(depth)
    out = np.empty(depth.shape, np.uint16)
    for rows in _row_chunks(depth.shape):
        out[rows] = np.clip(np.round(depth[rows].astype(np.float64) * PNG16_SCALE), 1, 65535)
    return out


def _row_chunks(shape: tuple[int, ...]) -> Iterator[slice]:
    step = max(1, CHUNK_PIXELS // max(int(np.prod(shape[1:])), 1))
    return (slice(r, r + step) for r in range(0, shape[0], step))


def colourise(depth: np.ndarray, cmap: str = "magma") -> np.ndarray:
    """uint8 RGB of the inverse depth, from its minimum to its 95th percentile (monodepth2's display).
    The colour map is applied through its own lookup table, row chunk by row chunk, with matplotlib's
    rule for float inputs (index floor(x * N), N - 1 at 1): the same colours as colormaps[cmap](x)
    without its float64 RGBA copy of the whole map (3.2 GB at 100 Mpixels)."""
    from matplotlib import colormaps

    colours = colormaps[cmap]
    lut = (colours(np.arange(colours.N))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    disp = np.reciprocal(np.maximum(np.asarray(depth, np.float32), np.float32(1e-6)))
    lo, hi = float(disp.min()), float(np.percentile(disp, 95))
    out = np.empty(disp.shape + (3,), np.uint8)
    for rows in _row_chunks(disp.shape):
        scaled = np.clip((disp[rows].astype(np.float64) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
        out[rows] = lut[np.minimum((scaled * colours.N).astype(np.int64), colours.N - 1)]
    return out


def write_outputs(paths: dict[str, Path], depth: np.ndarray) -> None:
    from mgdepth.io import atomic_save_image, atomic_save_npy

    if "png16" in paths:
        atomic_save_image(paths["png16"], depth_to_png16(depth))
    if "npy" in paths:
        atomic_save_npy(paths["npy"], depth.astype(np.float32))
    if "colour" in paths:
        atomic_save_image(paths["colour"], colourise(depth))


def _refuse_overwriting_inputs(plans: list[InputPlan], fmt: str, colour: bool) -> None:
    """No depth or colour PNG may land on an input image (e.g. --out being the images' own folder)."""
    from mgdepth.safe_paths import refuse_overwriting

    stills = [p for p in plans if p.kind != "video"]  # frames_of is lazy: nothing is decoded here
    outputs = [path for base, *_ in frames_of(stills) for path in output_paths(base, fmt, colour).values()]
    inputs = [f for p in stills for f in ([p.path] if p.kind == "image" else p.files or [])]
    refuse_overwriting(NAME, outputs, inputs)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mgdepth.commands.depth_metric import DepthMetric
    from mgdepth.inference.model import load_model

    if args.batch_size < 1:
        raise MgdepthError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.out.exists() and not args.out.is_dir():
        raise MgdepthError(f"--out {args.out} exists and is not a folder; give a folder for the depth maps.")
    plans = plan_inputs(list(args.inputs), args.out)
    metric = DepthMetric(args, single_image=len(plans) == 1 and plans[0].kind == "image")
    _refuse_overwriting_inputs(plans, args.format, args.colour)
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
