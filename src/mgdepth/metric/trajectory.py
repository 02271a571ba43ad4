"""A metric trajectory from the camera's height above the road (issue 13; not in the paper).

Depth and PoseNet's translations share one scale in training (Eq. (3) uses both), but the camera
height fixes only the road: ``scale`` (the sequence's median road-plane scale,
:mod:`mgdepth.metric.road_plane`)
makes the road's depth metric. PoseNet's translations come out a few per cent short against its own depth
(docs/metric.md), and the rest of the image is not exactly in the road's scale, so each step's length
is searched photometrically against the road pixels alone
(:func:`mgdepth.inference.pose_refine.translation_length_factors`): the length that the road -- the part made
metric -- agrees with. Modes (``translation``):

* ``sequence`` (default): one factor for the whole sequence, the path-length-weighted mean of the steps'
  factors; the steps keep PoseNet's relative lengths.
* ``frame``: each step its own factor (a step without a clear minimum takes the sequence's).
* ``posenet``: no search; PoseNet's translations times ``scale``.

The road search needs a textured road in view. Per sequence, :func:`judge_length_search` checks it
(:class:`LengthTrust`: enough road pixels, a deep enough minimum -- the road's texture along the
parallax --, and enough steps with a clear minimum); where it cannot be trusted the translations take
the **depth scale** alone (``scale_source`` "depth-scale"): the length searched against every in-view
pixel of the depth at ``scale`` (``fallback`` "image", the default) or PoseNet's own lengths
(``fallback`` "posenet"). docs/metric.md has the measurement behind the thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.metric.parallax import parallax_depth_scale
from mgdepth.metric.road_plane import SequenceScale

TRANSLATION_MODES = ("sequence", "frame", "posenet")
SCALE_SOURCES = ("length-search", "depth-scale")
LENGTH_FALLBACKS = ("image", "posenet", "none")
# The parallax scale's poses are refined photometrically first: with PoseNet's own rotations the image-wide
# search absorbs a rotation error (docs/metric.md: within 2 % on 12 of 13 drives at 0, 13 of 13 at 30).
PARALLAX_REFINE_STEPS = 30


@dataclass(frozen=True)
class LengthTrust:
    """When the road's translation-length search is trusted, per sequence (medians over the steps
    searched into). Defaults measured on the built-in world (docs/metric.md); ``fallback``: "image"
    (the length searched against every in-view pixel at the depth scale), "posenet" (PoseNet's
    lengths times the depth scale) or "none" (always keep the road search, the check off)."""

    min_road_fraction: float = 0.05  # road pixels / image pixels of the searched targets
    min_contrast: float = 0.45  # the road search's contrast (LengthSearch.contrast) ...
    min_road_texture: float = 0.028  # ... and the road's grey-level steps: low texture needs both low
    min_searched_fraction: float = 0.5  # steps with a clear minimum / steps searched into
    fallback: str = "image"

    def __post_init__(self) -> None:
        if self.fallback not in LENGTH_FALLBACKS:
            raise MgdepthError(
                f"length fallback {self.fallback!r} is unknown; choose one of {', '.join(LENGTH_FALLBACKS)}"
            )
        for name in ("min_road_fraction", "min_contrast", "min_road_texture", "min_searched_fraction"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise MgdepthError(f"{name} must be a number >= 0, got {value!r}")
        if self.min_road_fraction > 1 or self.min_searched_fraction > 1:
            raise MgdepthError("min_road_fraction and min_searched_fraction are fractions: at most 1")

    def record(self) -> dict:
        return {
            "min_road_fraction": self.min_road_fraction,
            "min_contrast": self.min_contrast,
            "min_road_texture": self.min_road_texture,
            "min_searched_fraction": self.min_searched_fraction,
            "fallback": self.fallback,
        }


@dataclass(frozen=True)
class LengthDecision:
    """Which scale the translations take (``source``, one of SCALE_SOURCES) and why; ``figures``: what
    the check read (None where no step was searched)."""

    source: str
    reason: str
    figures: dict = field(default_factory=dict)

    @property
    def trusted(self) -> bool:
        return self.source == "length-search"


def _median(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None


def length_search_figures(step_factors, contrast, road_fraction, road_texture=None) -> dict:
    """The medians and fraction the check reads: the road fraction over the steps into fitted frames
    (0 where a frame had no road plane, NaN where it was not fitted), the rest over the steps searched
    into (finite contrast); given, the road texture's median (reported only: the contrast is the
    texture that matters)."""
    searched = np.isfinite(np.asarray(contrast, dtype=np.float64))
    found = np.isfinite(np.asarray(step_factors, dtype=np.float64)) & searched
    figures = {
        "steps_searched": int(searched.sum()),
        "searched_fraction": float(found.sum() / searched.sum()) if searched.any() else None,
        "road_fraction": _median(np.asarray(road_fraction, dtype=np.float64)),
        "contrast": _median(np.asarray(contrast, dtype=np.float64)[searched]),
    }
    if road_texture is not None:
        figures["road_texture"] = _median(np.asarray(road_texture, dtype=np.float64)[searched])
    return figures


def judge_length_search(
    step_factors, contrast, road_fraction, trust: LengthTrust, road_texture=None
) -> LengthDecision:
    """Trust the road's length search of one sequence, or say why not (the first failed rule)."""
    figures = length_search_figures(step_factors, contrast, road_fraction, road_texture)
    if trust.fallback == "none":
        return LengthDecision("length-search", "the trust check is off (length fallback none)", figures)
    if not figures["steps_searched"]:
        return LengthDecision("depth-scale", "no step had road pixels to search against", figures)
    road = figures["road_fraction"]
    if road < trust.min_road_fraction:
        reason = f"few road pixels (road_fraction {road:.3g} < {trust.min_road_fraction:g})"
        return LengthDecision("depth-scale", reason, figures)
    # A shallow minimum alone also comes from little parallax (a slow start): the road's own texture
    # must be low too, where it was measured.
    texture = figures.get("road_texture")
    if figures["contrast"] < trust.min_contrast and (texture is None or texture < trust.min_road_texture):
        reason = (
            f"low road texture: the search's minimum is shallow (contrast {figures['contrast']:.3g} < "
            f"{trust.min_contrast:g})"
        )
        if texture is not None:
            reason += (
                f" and the road's grey-level steps small (road_texture {texture:.3g} < "
                f"{trust.min_road_texture:g})"
            )
        return LengthDecision("depth-scale", reason, figures)
    if figures["searched_fraction"] < trust.min_searched_fraction:
        reason = (
            f"few steps with a clear minimum (searched_fraction {figures['searched_fraction']:.3g} < "
            f"{trust.min_searched_fraction:g})"
        )
        return LengthDecision("depth-scale", reason, figures)
    return LengthDecision("length-search", "the road search passed the trust check", figures)


@dataclass
class MetricTrajectory:
    """What :meth:`mgdepth.api.DepthPoseModel.predict_metric_trajectory` returns."""

    poses: np.ndarray  # (N,4,4) camera-to-world, metres, P_0 = I
    relative: np.ndarray  # (N-1,4,4) T_{i->i+1} in metres
    scale: float  # the depth's scale: median of the fitted frames' road-plane scales
    translation: str  # one of TRANSLATION_MODES
    length_factor: float | None  # the sequence's factor (None: ``posenet``, or no step had one)
    step_factors: np.ndarray  # (N-1,) each step's searched factor, NaN where none (empty: ``posenet``)
    camera_height: float
    # The same search over every in-view pixel instead of the road (None: ``posenet``, or no step had one)
    image_length_factor: float | None = None
    frame_scales: list[float] = field(default_factory=list)  # the accepted per-frame scales
    frames_refused: int = 0
    refused_reasons: list[str] = field(default_factory=list)
    # What the trust check reads, per step (NaN where not searched): the road search's contrast, the
    # target's road fraction and the road's texture (mgdepth.inference.metric_trajectory.StepSearches)
    step_contrast: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_road_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_road_texture: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # Which scale the translations took (SCALE_SOURCES) and why (judge_length_search); with the depth
    # scale, ``depth_scale_lengths`` says whose lengths: "image" (searched) or "posenet"
    scale_source: str = "length-search"
    scale_source_reason: str = ""
    depth_scale_lengths: str | None = None
    applied_length_factor: float | None = None  # the sequence factor the translations took (None: 1)
    length_trust: dict = field(default_factory=dict)  # the check's figures and thresholds

    @property
    def parallax_depth_scale(self) -> float | None:
        """The depth scale at which the whole image's parallax agrees with the metric translation:
        ``scale * applied_length_factor / image_length_factor`` (:mod:`mgdepth.metric.parallax`; the
        road's scale itself where the translations fell back to the image-wide search)."""
        return parallax_depth_scale(self.scale, self.applied_length_factor, self.image_length_factor)

    def summary(self) -> dict:
        """JSON-ready figures (no arrays but the step factors' count)."""
        found = np.isfinite(self.step_factors)
        fits = SequenceScale(list(self.frame_scales), self.frames_refused).summary()
        return {
            "units": "metres",
            "camera_height": self.camera_height,
            **fits,  # scale (= self.scale), frames_with_plane, frames_refused, std_over_median
            "translation": self.translation,
            "scale_source": self.scale_source,
            "scale_source_reason": self.scale_source_reason,
            "depth_scale_lengths": self.depth_scale_lengths,
            "length_factor": self.length_factor,
            "applied_length_factor": self.applied_length_factor,
            "length_trust": self.length_trust,
            "image_length_factor": self.image_length_factor,
            "parallax_depth_scale": self.parallax_depth_scale,
            "steps_with_factor": int(found.sum()),
            "steps": int(len(self.relative)),
            **(
                {"step_factor_median": float(np.median(self.step_factors[found]))}
                if found.any()
                else {}
            ),
        }


def fallback_factor(trust: LengthTrust, image_factor: float | None):
    """(the sequence factor, whose lengths) of a sequence whose road search was not trusted: the
    image-wide search's where asked for and found, else PoseNet's own (factor None: 1)."""
    if trust.fallback == "image" and image_factor is not None:
        return image_factor, "image"
    return None, "posenet"


def check_translation_mode(translation: str) -> str:
    if translation not in TRANSLATION_MODES:
        raise MgdepthError(
            f"translation={translation!r} is unknown; choose one of {', '.join(TRANSLATION_MODES)}"
        )
    return translation


def metric_relative_poses(
    relative: np.ndarray,
    scale: float,
    step_factors: np.ndarray,
    length_factor: float | None,
    translation: str,
) -> np.ndarray:
    """(N-1,4,4) T_{i->i+1} with every translation in metres: times ``scale`` and the mode's factor.

    A factor scales T_{i+1->i}'s translation and so T_{i->i+1}'s (the inverse keeps it proportional)."""
    check_translation_mode(translation)
    out = np.array(relative, dtype=np.float64, copy=True)
    factors = np.ones(len(out))
    if translation != "posenet" and length_factor is not None:
        factors[:] = length_factor
        if translation == "frame":
            found = np.isfinite(step_factors)
            factors[found] = step_factors[found]
    out[:, :3, 3] *= (scale * factors)[:, None]
    return out
