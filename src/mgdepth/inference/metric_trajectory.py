"""A metric trajectory from the camera's height above the road, in stages
(:meth:`mgdepth.inference.model.DepthPoseModel.predict_metric_trajectory`; :mod:`mgdepth.metric.trajectory`).

1. :func:`relative_poses_and_frames`: PoseNet's T_{i->i+1} (refined photometrically with ``refine_steps``),
   every frame kept at the network size;
2. chunk by chunk (:func:`frame_depths`): :func:`fit_road_scales` fits the road plane of every
   ``scale_every``-th frame's depth (its scale, and the road pixels it makes metric), and
   :func:`search_lengths` searches each step's translation length into those frames against the road
   pixels (and, for the parallax scale, against every in-view pixel);
3. :func:`assemble`: the sequence's scale and length factor, the metric relative poses and their chain.

:func:`parallax_scale` is the parallax pass of ``predict-depth`` and ``eval-depth --sequence-scale
parallax``: one metric trajectory with the image-wide search, reduced to its :class:`ParallaxScale`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import torch

from mgdepth.camera.intrinsics import resize_checked
from mgdepth.errors import MgdepthError
from mgdepth.geometry import disparity_to_depth
from mgdepth.inference.frames import KeptFrames, check_pose_options, checked_intrinsics
from mgdepth.inference.pose_refine import sequence_length_factor, translation_length_factors
from mgdepth.metric.parallax import ParallaxScale
from mgdepth.metric.road_plane import (
    DEFAULT_INLIER_THRESHOLD,
    DEFAULT_REGION,
    ScaleEstimate,
    SequenceScale,
    check_camera_height,
    estimate_scale,
    road_pixels,
)
from mgdepth.metric.trajectory import (
    PARALLAX_REFINE_STEPS,
    MetricTrajectory,
    check_translation_mode,
    metric_relative_poses,
)
from mgdepth.poses import rigid_inverse
from mgdepth.poses.trajectory import chain_relative_poses


@dataclass
class RoadFits:
    """The road-plane fits of a sequence so far: its running scale and why frames were refused."""

    sequence: SequenceScale = field(default_factory=SequenceScale)
    reasons: list[str] = field(default_factory=list)

    def add(self, frame: int, estimate: ScaleEstimate) -> None:
        self.sequence.add(estimate)
        if not estimate.ok:
            self.reasons.append(f"frame {frame}: {estimate.reason}")


# --------------------------------------------------------------------------- the stages


def relative_poses_and_frames(
    model, frames: Iterable[np.ndarray], batch_size: int, combine: str, refine_steps: int, intrinsics
) -> tuple[np.ndarray, KeptFrames]:
    """(N-1,4,4) T_{i->i+1} of ``model`` (a :class:`mgdepth.inference.model.DepthPoseModel`), refined
    with ``refine_steps`` > 0, and every frame kept at the network size (h*w*3 bytes each)."""
    check_pose_options(combine, refine_steps)
    K = checked_intrinsics(intrinsics, "a metric trajectory", "predict_trajectory (network units)")
    kept = KeptFrames()
    return model._relative_poses(frames, batch_size, combine, refine_steps, K, kept), kept


def frame_depths(model, kept: KeptFrames, index: range) -> tuple[torch.Tensor, torch.Tensor]:
    """(images (B,3,h,w) in [0, 1], DepthNet depth (B,1,h,w)) of the kept frames ``index``."""
    images = kept.batch(index)
    with torch.inference_mode():
        depth = disparity_to_depth(model._disparity(images))
    return images, depth


def fit_road_scales(
    depth: np.ndarray,
    index: range,
    K: np.ndarray,
    camera_height: float,
    scale_every: int = 1,
    with_road: bool = True,
    **fit_options,
) -> tuple[dict[int, ScaleEstimate], np.ndarray]:
    """({frame: road-plane estimate} of every ``scale_every``-th frame of ``index``, road pixels (B,h,w))
    for depth maps (B,h,w) at the intrinsics ``K``; with ``with_road`` the road pixels of each frame with
    a plane (:func:`mgdepth.metric.road_plane.road_pixels`, with the fit's region and threshold)."""
    road_options = {
        "region": fit_options.get("region", DEFAULT_REGION),
        "inlier_threshold": fit_options.get("inlier_threshold", DEFAULT_INLIER_THRESHOLD),
    }
    estimates: dict[int, ScaleEstimate] = {}
    road = np.zeros(depth.shape, dtype=bool)
    for k, i in enumerate(index):
        if i % scale_every:  # fitted, and searched into, every scale_every-th frame only
            continue
        est = estimates[i] = estimate_scale(depth[k], K, camera_height, **fit_options)
        if est.ok and with_road:
            road[k] = road_pixels(depth[k], K, est.plane, **road_options)
    return estimates, road


def search_lengths(
    model,
    kept: KeptFrames,
    index: range,
    images: torch.Tensor,
    depth: torch.Tensor,
    road: np.ndarray,
    relative: np.ndarray,
    K: torch.Tensor,
    parallax: bool = False,
) -> tuple[list[int], np.ndarray, np.ndarray | None]:
    """(steps, their length factors against the road, against every in-view pixel or None without
    ``parallax``) of the steps into the frames ``index`` that have road pixels. Step i-1 -> i has
    frame i as its target (its depth and road) and frame i-1 as the source."""
    targets = [k for k, i in enumerate(index) if i >= 1 and road[k].any()]
    if not targets:
        return [], np.zeros(0), None
    steps = [index[k] - 1 for k in targets]
    sources = kept.batch(steps)
    T = torch.as_tensor(rigid_inverse(relative[steps]), dtype=torch.float32, device=model.device)
    weights = torch.as_tensor(road[targets][:, None], dtype=torch.float32, device=model.device)
    alpha3 = model.config.alpha3
    on_road = translation_length_factors(
        images[targets], sources, depth[targets], T, K, weights, alpha3
    ).numpy()
    if not parallax:
        return steps, on_road, None
    on_image = translation_length_factors(
        images[targets], sources, depth[targets], T, K, torch.ones_like(weights), alpha3
    ).numpy()
    return steps, on_road, on_image


def assemble(
    relative: np.ndarray,
    fits: RoadFits,
    step_factors: np.ndarray,
    image_factors: np.ndarray,
    translation: str,
    camera_height: float,
) -> MetricTrajectory:
    """The :class:`MetricTrajectory`: the fits' scale, the path-length-weighted length factors and the
    metric relative poses chained; raises :class:`MgdepthError` when no frame had a road plane."""
    scale = fits.sequence.current
    if scale is None:
        first = fits.reasons[0] if fits.reasons else "no frame was fitted"
        raise MgdepthError(
            f"no frame of the sequence gave a road plane ({fits.sequence.refused} refused; the first: "
            f"{first}); a metric trajectory needs the road in view."
        )
    length_factor = image_factor = None
    if translation != "posenet":
        lengths = np.linalg.norm(relative[:, :3, 3], axis=1)
        length_factor = sequence_length_factor(step_factors, lengths)
        image_factor = sequence_length_factor(image_factors, lengths)
    metric = metric_relative_poses(relative, scale, step_factors, length_factor, translation)
    return MetricTrajectory(
        poses=chain_relative_poses(metric),
        relative=metric,
        scale=scale,
        translation=translation,
        length_factor=length_factor,
        step_factors=step_factors if translation != "posenet" else np.zeros(0),
        image_length_factor=image_factor,
        camera_height=camera_height,
        frame_scales=list(fits.sequence.scales),
        frames_refused=fits.sequence.refused,
        refused_reasons=fits.reasons,
    )


# --------------------------------------------------------------------------- the whole


def metric_trajectory(
    model,
    frames: Iterable[np.ndarray],
    intrinsics: np.ndarray,
    camera_height: float,
    translation: str,
    batch_size: int,
    combine: str,
    refine_steps: int,
    scale_every: int,
    parallax: bool,
    fit_options: dict,
) -> MetricTrajectory:
    """The stages above over ``frames`` (see ``predict_metric_trajectory`` for the arguments)."""
    camera_height = check_camera_height(camera_height)
    check_translation_mode(translation)
    if isinstance(scale_every, bool) or not isinstance(scale_every, int) or scale_every < 1:
        raise MgdepthError(f"scale_every must be an integer >= 1, got {scale_every!r}")
    check_pose_options(combine, refine_steps)
    K = checked_intrinsics(intrinsics, "a metric trajectory", "predict_trajectory (network units)")
    relative, kept = relative_poses_and_frames(model, frames, batch_size, combine, refine_steps, K)
    K_net = resize_checked(K, kept.frame_hw, (model.height, model.width), "the intrinsics")
    K_t = torch.as_tensor(K_net, dtype=torch.float32, device=model.device)
    fits = RoadFits()
    step_factors = np.full(len(relative), np.nan)
    image_factors = np.full(len(relative), np.nan)  # the same search over every in-view pixel
    chunk, n = 2 * batch_size, len(kept.images)
    search = translation != "posenet"
    for start in range(0, n, chunk):
        index = range(start, min(start + chunk, n))
        images, depth = frame_depths(model, kept, index)
        depth_np = depth[:, 0].double().cpu().numpy()
        estimates, road = fit_road_scales(
            depth_np, index, K_net, camera_height, scale_every, search, **fit_options
        )
        for i, est in estimates.items():
            fits.add(i, est)
        if not search:
            continue
        steps, on_road, on_image = search_lengths(
            model, kept, index, images, depth, road, relative, K_t, parallax
        )
        step_factors[steps] = on_road
        if on_image is not None:
            image_factors[steps] = on_image
    return assemble(relative, fits, step_factors, image_factors, translation, camera_height)


def parallax_scale(
    model,
    frames: Iterable[np.ndarray],
    intrinsics: np.ndarray,
    camera_height: float,
    batch_size: int = 8,
    refine_steps: int = PARALLAX_REFINE_STEPS,
    fit_options: dict | None = None,
) -> ParallaxScale:
    """One sequence's parallax scale (:mod:`mgdepth.metric.parallax`): its metric trajectory with the
    image-wide length search, poses refined for ``refine_steps``. Raises :class:`MgdepthError` where the
    trajectory does (no road plane in any frame)."""
    result = model.predict_metric_trajectory(
        frames, intrinsics, camera_height, batch_size=batch_size, refine_steps=refine_steps, parallax=True,
        **(fit_options or {}),
    )
    return ParallaxScale.of_trajectory(result, refine_steps)
