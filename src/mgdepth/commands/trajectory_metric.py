"""What ``predict-trajectory`` adds for the user's own camera: the camera from any intrinsics source,
lens undistortion of every frame, and a metric trajectory from ``--camera-height``.

The metric scale is the sequence's robust scale (:class:`mgdepth.metric_scale.SequenceScale`: the
median of the per-frame road-plane scales of the DepthNet's depth). Depth and PoseNet translation
share one scale (the view synthesis of Eq. (3) uses both), so the translations are multiplied by it.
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
    parser.add_argument(
        "--scale-every",
        type=int,
        default=1,
        metavar="N",
        help="with --camera-height: fit the road plane on every N-th frame used (default 1)",
    )
    add_camera_arguments(
        parser,
        "FX FY CX CY (pixels at the input frames' size) or a cam.txt (3x3, or a 3x4 projection), for "
        "--refine-steps and --camera-height (default: the prepared scene's cam.txt)",
    )


def check_arguments(args: argparse.Namespace) -> None:
    from mgdepth.metric_scale import check_camera_height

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
    from mgdepth.commands.camera_options import camera_from_args, camera_sources_given, missing_camera_message
    from mgdepth.undistort import undistorter_for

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


class ScaleTap:
    """Passes frames through unchanged while estimating the road-plane scale of every
    ``every``-th one, ``batch_size`` depth maps at a time."""

    def __init__(self, model, K: np.ndarray, camera_height: float, every: int, batch_size: int,
                 fit_options: dict) -> None:
        from mgdepth.metric_scale import SequenceScale

        self.model, self.K, self.height = model, K, camera_height
        self.every, self.batch_size, self.fit_options = every, batch_size, dict(fit_options)
        self.sequence = SequenceScale()
        self.reasons: list[str] = []
        self._buffer: list[np.ndarray] = []

    def _flush(self) -> None:
        from mgdepth.metric_scale import estimate_scale

        if not self._buffer:
            return
        for depth in self.model.predict_depth(self._buffer, batch_size=self.batch_size):
            est = estimate_scale(depth, self.K, self.height, **self.fit_options)
            self.sequence.add(est)
            if not est.ok:
                self.reasons.append(est.reason)
        self._buffer = []

    def __call__(self, frames: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
        for index, frame in enumerate(frames):
            if index % self.every == 0:
                self._buffer.append(frame)
                if len(self._buffer) == self.batch_size:
                    self._flush()
            yield frame
        self._flush()

    def scale(self) -> float:
        s = self.sequence.current
        if s is None:
            reason = self.reasons[0] if self.reasons else "no frame was fitted"
            raise MgdepthError(
                f"no frame of the sequence gave a road plane ({self.sequence.refused} refused; the first: "
                f"{reason}); a metric trajectory needs the road in view. Run without --camera-height."
            )
        return s


def metric_poses(poses: np.ndarray, scale: float) -> np.ndarray:
    """Camera-to-world poses with every translation multiplied by ``scale``."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, 3] *= scale
    return out


def write_scale_info(out: Path, tap: ScaleTap, scale: float, camera) -> Path:
    from mgdepth.io import atomic_write_json

    path = out.with_name(out.stem + "_metric.json")
    atomic_write_json(
        path,
        {
            "units": "metres",
            "camera_height": tap.height,
            "scale": scale,
            **tap.sequence.summary(),
            "frame_scales": tap.sequence.scales,
            "refused_reasons": tap.reasons,
            "plane_fit": tap.fit_options,
            "intrinsics": camera.describe(),
        },
    )
    return path
