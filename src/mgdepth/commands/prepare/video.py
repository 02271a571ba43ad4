"""``mgdepth prepare video``: a video file or a folder of frames -> one prepared scene (the reading,
frame selection and intrinsics are :mod:`mgdepth.data.video`'s)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mgdepth.camera.undistort import undistorter_for
from mgdepth.commands.camera_options import add_camera_arguments, camera_from_args, missing_camera_message
from mgdepth.commands.paths import MAX_MEDIA_BYTES, declare
from mgdepth.data.prepared_format import OWNER_MARKER, remove_unfinished_scene, scene_is_complete, write_scene
from mgdepth.data.video import (
    SCENE_NAME,
    VideoStats,
    add_split_entry,
    aspect_crop_box,
    default_scene_name,
    open_input,
    output_intrinsics,
    prepared_frames,
)
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, OUTPUT_FOLDER


def input_camera(args: argparse.Namespace, in_hw: tuple[int, int], first_path: Path | None = None):
    """The camera at the input resolution, from the first source given (mgdepth.camera.sources:
    --intrinsics, --hfov, --calibration, --colmap, the first photo's EXIF)."""
    camera = camera_from_args(args, in_hw, exif_image=first_path)
    if camera is None:
        raise MgdepthError(missing_camera_message("prepare video"))
    return camera


def input_intrinsics(args: argparse.Namespace, in_hw: tuple[int, int]) -> np.ndarray:
    """Intrinsics at the input resolution (see :func:`input_camera`)."""
    return input_camera(args, in_hw).K


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument("input", type=Path, help="video file (mp4/avi/mov/...) or a folder of frames"),
        INPUT_ANY, max_bytes=MAX_MEDIA_BYTES, fmt="media",
    )
    declare(
        parser.add_argument(
            "--out", type=Path, required=True, help="prepared dataset folder (created if needed)"
        ),
        OUTPUT_FOLDER,
    )
    # Lens distortion of --calibration/--colmap is removed from every frame before it is written.
    add_camera_arguments(
        parser, "pinhole intrinsics FX FY CX CY in pixels at the INPUT resolution, or a cam.txt"
    )
    parser.add_argument("--height", type=int, default=128, help="output frame height (default 128)")
    parser.add_argument("--width", type=int, default=416, help="output frame width (default 416)")
    step = parser.add_mutually_exclusive_group()
    step.add_argument("--every", type=int, default=1, metavar="N", help="keep every N-th input frame")
    step.add_argument("--fps", type=float, default=None, metavar="F",
                      help="keep about F frames a second (videos only)")
    parser.add_argument("--static-threshold", type=float, default=2.0, metavar="T",
                        help="drop a frame whose mean absolute difference to the last kept frame is below T "
                             "grey levels (0..255) at the output size; 0 keeps all (default 2)")
    parser.add_argument("--crop-to-aspect", action="store_true",
                        help="centre-crop to the output aspect ratio before resizing instead of stretching")
    parser.add_argument("--scene", default=None, help="scene name (default: the input's file or folder name)")
    parser.add_argument("--image-ext", choices=("png", "jpg"), default="png",
                        help="format of the written frames (default png)")
    parser.add_argument("--overwrite", action="store_true", help="redo the scene even if it is complete")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _check_args(args: argparse.Namespace) -> None:
    if args.height < 1 or args.width < 1:
        raise MgdepthError(f"--height/--width must be positive, got {args.height}x{args.width}")
    if args.every < 1:
        raise MgdepthError(f"--every must be >= 1, got {args.every}")
    if args.fps is not None and not (np.isfinite(args.fps) and args.fps > 0):
        raise MgdepthError(f"--fps must be positive, got {args.fps}")
    if not (np.isfinite(args.static_threshold) and args.static_threshold >= 0):
        raise MgdepthError(f"--static-threshold must be >= 0, got {args.static_threshold}")
    if args.scene is not None and not SCENE_NAME.match(args.scene):
        raise MgdepthError(
            f"--scene {args.scene!r} must be a plain folder name (letters, digits, '_', '-', '.'; no '/')."
        )


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    input_path: Path = args.input
    out_dir: Path = args.out
    scene = args.scene or default_scene_name(input_path)
    out_hw = (args.height, args.width)
    if out_dir.exists() and not out_dir.is_dir():
        raise MgdepthError(f"--out {out_dir} exists and is not a folder; give a folder for the dataset.")
    if scene_is_complete(out_dir / scene) and not args.overwrite:
        add_split_entry(out_dir, scene)
        print(f"scene {scene} in {out_dir} is already complete; skipped (use --overwrite to redo it).")
        return 0
    source = open_input(input_path)
    if args.fps is not None and source.fps is None:
        source.close()
        raise MgdepthError(f"--fps needs a video with a frame rate; {input_path} is a folder: use --every N.")
    try:
        in_hw = source.first.shape[:2]
        crop_box = aspect_crop_box(in_hw, out_hw) if args.crop_to_aspect else None
        camera = input_camera(args, in_hw, source.first_path)
        print(camera.describe())
        undistort = undistorter_for(camera)
        K = output_intrinsics(camera.K, in_hw, out_hw, crop_box)
        stats = VideoStats()
        frames = prepared_frames(
            source, out_hw, crop_box, args.every, args.fps, args.static_threshold, stats,
            progress=not args.no_progress, undistort=undistort,
        )
        try:
            write_scene(out_dir, scene, frames, K, image_ext=args.image_ext, overwrite=True)
        except BaseException:
            # write_scene leaves an unfinished folder (no .complete) behind; nothing in it is reusable.
            if (out_dir / scene / OWNER_MARKER).is_file():  # only a folder write_scene made
                remove_unfinished_scene(out_dir / scene)
            raise
    finally:
        source.close()
    add_split_entry(out_dir, scene)
    print(
        f"scene {scene}: {stats.kept} frames written to {out_dir / scene} at {out_hw[1]}x{out_hw[0]} "
        f"({stats.read} read, {stats.subsampled_out} subsampled out, {stats.static_dropped} static dropped); "
        f"fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}; "
        "listed in train.txt and val.txt"
    )
    return 0


PREPARERS = [("video", "a video file or a folder of frames -> one prepared scene", add_arguments, run)]
