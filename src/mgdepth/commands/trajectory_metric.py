"""What ``predict-trajectory`` adds for the user's own camera: the camera from any intrinsics source,
lens undistortion of every frame, and a metric trajectory from ``--camera-height``.

The metric trajectory is :meth:`mgdepth.api.DepthPoseModel.predict_metric_trajectory`: the sequence's
robust road-plane scale of the DepthNet's depth, with each translation's length searched against the
road pixels (``--metric-translation``, :mod:`mgdepth.metric.trajectory`), or, where that search fails
its trust check (``--length-fallback``, ``--min-*``), the depth scale alone.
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
    _add_trust_arguments(parser)
    add_camera_arguments(
        parser,
        "FX FY CX CY (pixels at the input frames' size) or a cam.txt (3x3, or a 3x4 projection), for "
        "--refine-steps and --camera-height (default: the prepared scene's cam.txt)",
    )


def _add_trust_arguments(parser: argparse.ArgumentParser) -> None:
    """When the road's length search is trusted, and what replaces it (mgdepth.metric.trajectory)."""
    from mgdepth.metric.trajectory import LENGTH_FALLBACKS, LengthTrust

    default = LengthTrust()
    parser.add_argument(
        "--length-fallback",
        choices=LENGTH_FALLBACKS,
        default=default.fallback,
        help="with --camera-height: where a sequence's road length search fails the trust check below, "
        "the translations take the depth scale alone, their length searched against every in-view pixel "
        "(image, default) or PoseNet's own (posenet); none: always keep the road search",
    )
    parser.add_argument(
        "--min-road-fraction", type=float, default=default.min_road_fraction, metavar="F",
        help=f"trust check: median road pixels / image pixels of the searched frames (default "
        f"{default.min_road_fraction:g})",
    )
    parser.add_argument(
        "--min-search-contrast", type=float, default=default.min_contrast, metavar="C",
        help="trust check: median depth of the road search's minimum, (mean - min) / min of its error "
        f"over 0.5-2x, low on a road without texture (default {default.min_contrast:g})",
    )
    parser.add_argument(
        "--min-road-texture", type=float, default=default.min_road_texture, metavar="T",
        help="trust check: with a contrast under --min-search-contrast, the median grey-level step (0-1) "
        "between neighbouring road pixels under which the road counts as untextured (a shallow minimum "
        f"over a textured road is little parallax, not a flat road; default {default.min_road_texture:g})",
    )
    parser.add_argument(
        "--min-searched-steps", type=float, default=default.min_searched_fraction, metavar="F",
        help="trust check: fraction of the searched steps with a clear minimum (default "
        f"{default.min_searched_fraction:g})",
    )


def length_trust(args: argparse.Namespace):
    """The :class:`mgdepth.metric.trajectory.LengthTrust` of the options (checked)."""
    from mgdepth.metric.trajectory import LengthTrust

    options = {"min_road_fraction": "--min-road-fraction", "min_contrast": "--min-search-contrast",
               "min_road_texture": "--min-road-texture", "min_searched_fraction": "--min-searched-steps"}
    for key, option in options.items():
        try:
            LengthTrust(**{key: getattr(args, option[2:].replace("-", "_"))})
        except MgdepthError as error:
            raise MgdepthError(f"{option}: {error}") from None
    return LengthTrust(
        min_road_fraction=args.min_road_fraction, min_contrast=args.min_search_contrast,
        min_road_texture=args.min_road_texture, min_searched_fraction=args.min_searched_steps,
        fallback=args.length_fallback,
    )


def check_arguments(args: argparse.Namespace) -> None:
    from mgdepth.metric.road_plane import check_camera_height

    if args.camera_height is not None:
        check_camera_height(args.camera_height)
    if args.scale_every < 1:
        raise MgdepthError(f"--scale-every must be >= 1, got {args.scale_every}")
    from mgdepth.commands.camera_options import plane_fit_options

    plane_fit_options(args)  # checked before any work
    length_trust(args)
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


def describe_lengths(metric) -> str:
    """The printed part that says which scale the translations took, and why."""
    if metric.translation == "posenet":
        return "PoseNet's translation lengths (--metric-translation posenet)"
    summary = metric.summary()
    searched = f"{summary['steps_with_factor']} of {summary['steps']} steps"
    if metric.scale_source == "length-search":
        if metric.length_factor is None:
            return "no step's length could be searched against the road: PoseNet's lengths kept"
        each = ", each its own" if metric.translation == "frame" else ""
        return (
            f"scale source length-search: translation lengths x {metric.length_factor:.4g} against the road "
            f"({searched} with a clear minimum{each}; {metric.scale_source_reason})"
        )
    if metric.depth_scale_lengths == "image":
        lengths = f"translation lengths x {metric.applied_length_factor:.4g} searched against the whole image"
    else:
        lengths = "PoseNet's translation lengths"
    gave = "no length" if metric.length_factor is None else f"x {metric.length_factor:.4g}"
    return (
        f"scale source depth-scale: {lengths}, because the road's length search is not trusted "
        f"({metric.scale_source_reason}; it gave {gave} from {searched})"
    )
