"""What ``predict-trajectory`` adds for the user's own camera: the camera from any intrinsics source,
lens undistortion of every frame, and a metric trajectory from ``--camera-height``.

The metric trajectory is :meth:`mgdepth.api.DepthPoseModel.predict_metric_trajectory`: the sequence's
robust road-plane scale of the DepthNet's depth, with each translation's length searched against the
road pixels (``--metric-translation``, :mod:`mgdepth.metric.trajectory`).
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mgdepth.commands.camera_options import add_camera_arguments, add_camera_height_arguments

    add_camera_height_arguments(parser, "the trajectory")
    from mgdepth.metric.trajectory import TRANSLATION_MODES

    parser.add_argument(
        "--metric-translation",
        choices=TRANSLATION_MODES,
        default="sequence",
        help="with --camera-height: how the translations' length is set (default sequence: one factor "
        "for the sequence, searched photometrically against the road pixels the camera height makes "
        "metric; frame: each step its own factor; posenet: PoseNet's length times the depth's scale)",
    )
    parser.add_argument(
        "--scale-every",
        type=int,
        default=1,
        metavar="N",
        help="with --camera-height: fit the road plane on every N-th frame used, and search the "
        "translation length of the step into it (default 1)",
    )
    add_camera_arguments(
        parser,
        "FX FY CX CY (pixels at the input frames' size) or a cam.txt (3x3, or a 3x4 projection), for "
        "--refine-steps and --camera-height (default: the prepared scene's cam.txt)",
    )


def check_arguments(args: argparse.Namespace) -> None:
    from mgdepth.metric.road_plane import check_camera_height

    if args.camera_height is not None:
        check_camera_height(args.camera_height)
    if args.scale_every < 1:
        raise MgdepthError(f"--scale-every must be >= 1, got {args.scale_every}")
    from mgdepth.commands.camera_options import plane_fit_options

    plane_fit_options(args)  # checked before any work
    pinhole_only = args.intrinsics is not None or args.hfov is not None
    if pinhole_only and not args.refine_steps and args.camera_height is None:
        option = "--intrinsics" if args.intrinsics is not None else "--hfov"
        raise MgdepthError(
            f"{option} is only used by --refine-steps and --camera-height; add --refine-steps N (e.g. 30) "
            "or --camera-height METRES."
        )


def camera_frames(args: argparse.Namespace, frames: Iterator[np.ndarray], scene_K, what: str):
    """(frames, camera or None): the camera of the first frame's size from the sources given
    (``scene_K``: a prepared scene's cam.txt); frames undistorted when it has distortion."""
    from mgdepth.camera.undistort import undistorter_for
    from mgdepth.commands.camera_options import camera_from_args, camera_sources_given, missing_camera_message

    needed = bool(args.refine_steps) or args.camera_height is not None
    if not needed and not camera_sources_given(args):
        return frames, None
    try:
        first = next(frames)
    except StopIteration:
        raise MgdepthError(f"{what} holds no frames.") from None
    frames = itertools.chain([first], frames)
    camera = camera_from_args(args, first.shape[:2], scene_K=scene_K)
    if camera is None:
        if needed:
            option = "--refine-steps" if args.refine_steps else "--camera-height"
            raise MgdepthError(
                missing_camera_message(option) + f" ({what} is not a prepared scene with cam.txt)"
            )
        return frames, None
    print(camera.describe())
    undistort = undistorter_for(camera)
    if undistort is not None:
        frames = (undistort(f) for f in frames)
    return frames, camera


def write_scale_info(out: Path, result, fit_options: dict, camera) -> Path:
    """``<out>_metric.json``: the scale, the translation factor, every frame's scale and step's factor
    (null where the search found none), the refusal reasons, the plane fit's options, the camera."""
    from mgdepth.io import atomic_write_json

    path = out.with_name(out.stem + "_metric.json")
    factors = [float(f) if np.isfinite(f) else None for f in result.step_factors]
    atomic_write_json(
        path,
        {
            **result.summary(),
            "frame_scales": result.frame_scales,
            "step_factors": factors,
            "refused_reasons": result.refused_reasons,
            "plane_fit": fit_options,
            "intrinsics": camera.describe(),
        },
    )
    return path
