"""The camera options shared by ``prepare video``, ``predict-depth`` and ``predict-trajectory``:
intrinsics from several sources (mgdepth.camera.sources) and metric scale from a camera height
(mgdepth.metric.road_plane). Argparse glue, like the preparers' own; no torch here (``mgdepth --help``
builds these parsers)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mgdepth.commands.paths import declare
from mgdepth.safe_paths import INPUT_FILE, MAX_CONFIG_BYTES

SOURCES_HELP = (
    "intrinsics, first given wins: --intrinsics, --hfov, --calibration, --colmap, a prepared scene's "
    "cam.txt, a photo's EXIF 35 mm focal length; the one used is printed"
)


def add_camera_arguments(parser: argparse.ArgumentParser, intrinsics_help: str | None = None) -> None:
    group = parser.add_argument_group("camera", SOURCES_HELP)
    declare(
        group.add_argument(
            "--intrinsics",
            nargs="+",
            default=None,
            metavar="FX_FY_CX_CY|CAM_TXT",
            help=intrinsics_help
            or "four numbers FX FY CX CY in pixels at the input frames' size, or a cam.txt file (3x3, or "
            "a 3x4 projection)",
        ),
        INPUT_FILE, max_bytes=MAX_CONFIG_BYTES, fmt="text", parse="mgdepth.camera.cam_txt:read_intrinsics",
        skip="numbers",
    )
    group.add_argument("--hfov", type=float, default=None, metavar="DEG",
                       help="horizontal field of view in degrees (square pixels, centred principal point)")
    declare(
        group.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                           help="OpenCV calibration (YAML from cv::FileStorage or ROS camera_info, or JSON): "
                           "camera matrix, distortion (k1 k2 p1 p2 k3, or fisheye k1..k4), image size"),
        INPUT_FILE, max_bytes=MAX_CONFIG_BYTES, fmt="text",
        parse="mgdepth.camera.sources:read_opencv_calibration",
    )
    declare(
        group.add_argument("--colmap", type=Path, default=None, metavar="CAMERAS_TXT",
                           help="a COLMAP cameras.txt (PINHOLE, SIMPLE_RADIAL, OPENCV, OPENCV_FISHEYE, ...)"),
        INPUT_FILE, fmt="text",
    )
    group.add_argument("--colmap-camera", type=int, default=None, metavar="ID",
                       help="which camera of --colmap, when it lists several")


def add_camera_height_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--camera-height",
        type=float,
        default=None,
        metavar="METRES",
        help=f"the camera's height above the road (KITTI: 1.65): {what} in metres, scaled by the road "
        "plane fitted to the predicted depth (needs the intrinsics)",
    )
    add_plane_fit_arguments(parser, "with --camera-height")


def add_plane_fit_arguments(parser: argparse.ArgumentParser, when: str) -> None:
    """``--max-tilt``, ``--camera-pitch``, ``--camera-roll``: how the road plane is fitted."""
    from mgdepth.metric.road_plane import DEFAULT_MAX_TILT_DEG

    parser.add_argument(
        "--max-tilt",
        type=float,
        default=DEFAULT_MAX_TILT_DEG,
        metavar="DEG",
        help=f"{when}: refuse a road plane tilted more than DEG from the camera's vertical "
        f"(pitch/roll; default {DEFAULT_MAX_TILT_DEG:g})",
    )
    parser.add_argument(
        "--camera-pitch",
        type=float,
        default=None,
        metavar="DEG",
        help=f"{when}: the camera's known mounting pitch to the road (positive: looking down; a car's "
        "forward camera: about 0); fixes the road's normal and fits only its distance, which is more "
        "accurate with a network's depth (docs/metric.md). Default: fit the normal as well",
    )
    parser.add_argument(
        "--camera-roll",
        type=float,
        default=0.0,
        metavar="DEG",
        help=f"{when} and --camera-pitch: the camera's known roll to the road (default 0)",
    )


def add_parallax_refine_argument(parser: argparse.ArgumentParser) -> None:
    """``--parallax-refine-steps``: the photometric pose refinement of the parallax scale's pass."""
    from mgdepth.metric.trajectory import PARALLAX_REFINE_STEPS

    parser.add_argument(
        "--parallax-refine-steps",
        type=int,
        default=PARALLAX_REFINE_STEPS,
        metavar="N",
        help="with --sequence-scale parallax: refine each step's pose photometrically for N steps "
        f"before the length searches (default {PARALLAX_REFINE_STEPS}; 0: PoseNet's poses, faster, "
        "more often off by more than 2 %% where PoseNet's rotation is off; docs/metric.md)",
    )


def parallax_refine_steps(args: argparse.Namespace) -> int:
    from mgdepth.errors import MgdepthError

    steps = args.parallax_refine_steps
    if steps < 0:
        raise MgdepthError(f"--parallax-refine-steps must be >= 0, got {steps}")
    return steps


def describe_plane_fit(options: dict) -> str:
    """How the road plane is fitted, for the commands' summaries."""
    if options.get("camera_pitch_deg") is None:
        return "road plane fitted freely"
    return (f"road normal fixed by the mounting: pitch {options['camera_pitch_deg']:g} deg, "
            f"roll {options.get('camera_roll_deg', 0.0):g} deg")


def plane_fit_options(args: argparse.Namespace) -> dict:
    """The keyword arguments of :func:`mgdepth.metric.road_plane.fit_ground_plane` the options give,
    checked (a bad value is an error naming the option)."""
    from mgdepth.errors import MgdepthError

    if not 0.0 < args.max_tilt < 90.0:
        raise MgdepthError(f"--max-tilt must be in (0, 90) degrees, got {args.max_tilt}")
    options: dict = {"max_tilt_deg": float(args.max_tilt)}
    pitch, roll = getattr(args, "camera_pitch", None), getattr(args, "camera_roll", 0.0)
    for flag, angle in (("--camera-pitch", pitch), ("--camera-roll", roll)):
        if angle is not None and not -60.0 <= angle <= 60.0:
            raise MgdepthError(f"{flag} must be in [-60, 60] degrees, got {angle}")
    if pitch is not None:
        options.update(camera_pitch_deg=float(pitch), camera_roll_deg=float(roll))
    elif roll:
        raise MgdepthError("--camera-roll fixes the road's normal together with --camera-pitch; add it.")
    return options


def camera_sources_given(args: argparse.Namespace) -> bool:
    return any(getattr(args, k, None) is not None for k in ("intrinsics", "hfov", "calibration", "colmap"))


def camera_from_args(args: argparse.Namespace, hw: tuple[int, int], scene_K=None, exif_image=None):
    """The :class:`mgdepth.camera.sources.Camera` of frames of size ``hw``, or None."""
    from mgdepth.camera.sources import resolve_camera
    from mgdepth.errors import MgdepthError

    if getattr(args, "colmap_camera", None) is not None and getattr(args, "colmap", None) is None:
        raise MgdepthError("--colmap-camera picks a camera of --colmap CAMERAS_TXT; add --colmap.")
    return resolve_camera(
        hw,
        explicit=args.intrinsics,
        hfov=args.hfov,
        calibration=args.calibration,
        colmap=args.colmap,
        colmap_camera=getattr(args, "colmap_camera", None),
        scene_K=scene_K,
        exif_image=exif_image,
    )


def missing_camera_message(what: str) -> str:
    return (
        f"{what} needs the camera intrinsics: give --intrinsics FX FY CX CY (or a cam.txt), --hfov DEG, "
        "--calibration FILE (OpenCV YAML/JSON) or --colmap cameras.txt, or use photos whose EXIF holds "
        "the 35 mm-equivalent focal length."
    )
