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

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import torch

from mgdepth.camera.intrinsics import resize_checked
from mgdepth.errors import MgdepthError
from mgdepth.geometry import disparity_to_depth
from mgdepth.inference.frames import KeptFrames, check_pose_options, checked_intrinsics
from mgdepth.inference.pose_refine import (
    sequence_length_factor,
    translation_length_factors,
    translation_length_search,
)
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
    LengthDecision,
    LengthTrust,
    MetricTrajectory,
    check_translation_mode,
    fallback_factor,
    judge_length_search,
    metric_relative_poses,
)
from mgdepth.poses import rigid_inverse
from mgdepth.poses.trajectory import chain_relative_poses

log = logging.getLogger(__name__)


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


@dataclass
class StepSearches:
    """Every step's searches and what the trust check reads of them (N-1,), NaN where not searched:
    the factor against the road and against every in-view pixel, the road search's contrast
    (:class:`mgdepth.inference.pose_refine.LengthSearch`), the target's road fraction (0 where a fitted
    target had no road plane) and the road's texture (mean absolute grey-level step between
    neighbouring road pixels, 0-1 units)."""

    on_road: np.ndarray
    on_image: np.ndarray
    contrast: np.ndarray
    road_fraction: np.ndarray
    road_texture: np.ndarray

    @classmethod
    def empty(cls, steps: int) -> StepSearches:
        return cls(*(np.full(steps, np.nan) for _ in range(5)))


def road_texture(images: torch.Tensor, road: torch.Tensor) -> np.ndarray:
    """(B,) mean absolute grey-level difference between horizontally and vertically neighbouring road
    pixels of ``images`` (B,3,h,w) in [0, 1], ``road`` (B,h,w) bool; NaN without a road pair."""
    grey = images.float().mean(1)
    sums, counts = torch.zeros(len(grey)), torch.zeros(len(grey))
    for dim in (1, 2):
        n = grey.shape[dim] - 1
        step = (grey.narrow(dim, 1, n) - grey.narrow(dim, 0, n)).abs()
        both = (road.narrow(dim, 1, n) & road.narrow(dim, 0, n)).float()
        sums += (step * both).flatten(1).sum(1).cpu()
        counts += both.flatten(1).sum(1).cpu()
    return torch.where(counts > 0, sums / counts.clamp(min=1), torch.nan).double().numpy()


def _step_batch(model, kept: KeptFrames, index: range, targets: list[int], relative: np.ndarray):
    """(steps, their sources (B,3,h,w), T_target->source (B,4,4)) of the steps into ``index[targets]``."""
    steps = [index[k] - 1 for k in targets]
    T = torch.as_tensor(rigid_inverse(relative[steps]), dtype=torch.float32, device=model.device)
    return steps, kept.batch(steps), T


def search_lengths(
    model,
    kept: KeptFrames,
    index: range,
    images: torch.Tensor,
    depth: torch.Tensor,
    road: np.ndarray,
    relative: np.ndarray,
    K: torch.Tensor,
    searches: StepSearches,
    parallax: bool = False,
) -> None:
    """Search the steps into the frames ``index`` that have road pixels, into ``searches``: against
    the road, and with ``parallax`` against every in-view pixel. Step i-1 -> i has frame i as its
    target (its depth and road) and frame i-1 as the source."""
    targets = [k for k, i in enumerate(index) if i >= 1 and road[k].any()]
    if not targets:
        return
    steps, sources, T = _step_batch(model, kept, index, targets, relative)
    weights = torch.as_tensor(road[targets][:, None], dtype=torch.float32, device=model.device)
    found = translation_length_search(
        images[targets], sources, depth[targets], T, K, weights, model.config.alpha3
    )
    searches.on_road[steps] = found.factors.numpy()
    searches.contrast[steps] = found.contrast.numpy()
    searches.road_texture[steps] = road_texture(images[targets].cpu(), torch.as_tensor(road[targets]))
    if parallax:
        searches.on_image[steps] = translation_length_factors(
            images[targets], sources, depth[targets], T, K, torch.ones_like(weights), model.config.alpha3
        ).numpy()


def search_image_lengths(
    model, kept: KeptFrames, relative: np.ndarray, K: torch.Tensor, searches: StepSearches, batch_size: int
) -> None:
    """The image-wide search (every in-view pixel) of the steps the road search was run on, into
    ``searches.on_image``: the depth-scale fallback's lengths, a second pass over the kept frames."""
    searched = np.isfinite(searches.contrast)
    chunk, n = 2 * batch_size, len(kept.images)
    for start in range(1, n, chunk):
        index = range(start, min(start + chunk, n))
        targets = [k for k, i in enumerate(index) if searched[i - 1]]
        if not targets:
            continue
        images, depth = frame_depths(model, kept, index)
        steps, sources, T = _step_batch(model, kept, index, targets, relative)
        ones = torch.ones_like(depth[targets])
        searches.on_image[steps] = translation_length_factors(
            images[targets], sources, depth[targets], T, K, ones, model.config.alpha3
        ).numpy()


def decide_lengths(searches: StepSearches, translation: str, trust: LengthTrust) -> LengthDecision:
    """Whether the road search sets the translations' length, or the depth scale alone (and why)."""
    if translation == "posenet":
        return LengthDecision("depth-scale", "--metric-translation posenet: no length search")
    decision = judge_length_search(
        searches.on_road, searches.contrast, searches.road_fraction, trust, searches.road_texture
    )
    if not decision.trusted:
        log.warning("metric trajectory: the road's length search is not trusted (%s); the translations "
                    "take the depth scale alone", decision.reason)
    return decision


def assemble(
    relative: np.ndarray,
    fits: RoadFits,
    searches: StepSearches,
    translation: str,
    camera_height: float,
    decision: LengthDecision,
    trust: LengthTrust,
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
        length_factor = sequence_length_factor(searches.on_road, lengths)
        image_factor = sequence_length_factor(searches.on_image, lengths)
    step_factors = searches.on_road
    if decision.trusted:
        applied, whose = length_factor, None
        metric = metric_relative_poses(relative, scale, step_factors, length_factor, translation)
    else:  # one factor for the sequence: the image-wide search's, or PoseNet's lengths (None: 1)
        applied, whose = fallback_factor(trust, image_factor)
        metric = metric_relative_poses(relative, scale, step_factors, applied, "sequence")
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
        step_contrast=searches.contrast,
        step_road_fraction=searches.road_fraction,
        step_road_texture=searches.road_texture,
        scale_source=decision.source,
        scale_source_reason=decision.reason,
        depth_scale_lengths=whose,
        applied_length_factor=applied,
        length_trust={**decision.figures, **trust.record()},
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
    trust: LengthTrust | None = None,
) -> MetricTrajectory:
    """The stages above over ``frames`` (see ``predict_metric_trajectory`` for the arguments)."""
    trust = LengthTrust() if trust is None else trust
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
    searches = StepSearches.empty(len(relative))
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
            if search and i >= 1:  # 0 where the frame had no road plane: the check counts it
                searches.road_fraction[i - 1] = road[index.index(i)].mean()
        if search:
            search_lengths(model, kept, index, images, depth, road, relative, K_t, searches, parallax)
    decision = decide_lengths(searches, translation, trust)
    if not decision.trusted and trust.fallback == "image" and search and not parallax:
        search_image_lengths(model, kept, relative, K_t, searches, batch_size)
    return assemble(relative, fits, searches, translation, camera_height, decision, trust)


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
