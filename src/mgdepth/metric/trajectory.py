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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.metric.parallax import parallax_depth_scale
from mgdepth.metric.road_plane import SequenceScale

TRANSLATION_MODES = ("sequence", "frame", "posenet")
# The parallax scale's poses are refined photometrically first: with PoseNet's own rotations the image-wide
# search absorbs a rotation error (docs/metric.md: within 2 % on 12 of 13 drives at 0, 13 of 13 at 30).
PARALLAX_REFINE_STEPS = 30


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

    @property
    def parallax_depth_scale(self) -> float | None:
        """The depth scale at which the whole image's parallax agrees with the metric translation:
        ``scale * length_factor / image_length_factor`` (:mod:`mgdepth.metric.parallax`)."""
        return parallax_depth_scale(self.scale, self.length_factor, self.image_length_factor)

    def summary(self) -> dict:
        """JSON-ready figures (no arrays but the step factors' count)."""
        found = np.isfinite(self.step_factors)
        fits = SequenceScale(list(self.frame_scales), self.frames_refused).summary()
        return {
            "units": "metres",
            "camera_height": self.camera_height,
            **fits,  # scale (= self.scale), frames_with_plane, frames_refused, std_over_median
            "translation": self.translation,
            "length_factor": self.length_factor,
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
