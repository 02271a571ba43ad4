"""The parallax depth scale (not in the paper; docs/metric.md): the depth scale at which the whole
image's parallax agrees with the translation the road gives.

The metric trajectory (:mod:`mgdepth.metric.trajectory`) searches each step's translation length twice:
against the road pixels (``length_factor``: the length the road, made metric by the camera height,
agrees with) and against every in-view pixel (``image_length_factor``). Where the rest of the image is
not in the road's scale the two differ, and ``road scale x length_factor / image_length_factor`` is the
depth scale that makes the whole image agree with the metric translation. Model-free: the searches run
in :mod:`mgdepth.inference.metric_trajectory`, which gives :class:`ParallaxScale` its figures.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# A sequence whose steps gave no length (a camera at rest, every road pixel refused) keeps the road's scale.
NO_LENGTH_REASON = "no step's length could be searched (a camera at rest?): road scale kept"
UNTRUSTED_REASON = "the road's length search is not trusted"
FIGURES = ("length_factor", "image_length_factor", "steps_with_factor", "steps")


def parallax_depth_scale(
    road_scale: float, length_factor: float | None, image_length_factor: float | None
) -> float | None:
    """``road_scale * length_factor / image_length_factor``; None when either search found no length."""
    if length_factor is None or image_length_factor is None:
        return None
    return road_scale * length_factor / image_length_factor


@dataclass(frozen=True)
class ParallaxScale:
    """One sequence's parallax scale, or why it has none (``scale`` None: the road's scale is kept).

    ``figures``: the metric trajectory's ``length_factor``, ``image_length_factor``, ``steps_with_factor``
    and ``steps``; empty when the trajectory itself failed (``reason`` says why)."""

    scale: float | None
    reason: str | None = None
    road_plane_scale: float | None = None
    refine_steps: int | None = None
    figures: dict = field(default_factory=dict)

    @classmethod
    def of_trajectory(cls, trajectory, refine_steps: int) -> ParallaxScale:
        """From a :class:`mgdepth.metric.trajectory.MetricTrajectory` searched with ``parallax=True``."""
        summary = trajectory.summary()
        scale = trajectory.parallax_depth_scale
        reason = NO_LENGTH_REASON if scale is None else None
        if trajectory.scale_source != "length-search":  # no metric length to measure the image against
            scale = None
            reason = f"{UNTRUSTED_REASON} ({trajectory.scale_source_reason}): road scale kept"
        return cls(
            scale=scale,
            reason=reason,
            road_plane_scale=trajectory.scale,
            refine_steps=refine_steps,
            figures={name: summary[name] for name in FIGURES},
        )

    @classmethod
    def failed(cls, reason: str) -> ParallaxScale:
        """No metric trajectory at all (e.g. no frame gave a road plane)."""
        return cls(scale=None, reason=reason)

    def record(self) -> dict:
        """JSON-ready, as ``depth_info.json`` keeps it per sequence."""
        if not self.figures:
            return {"scale": None, "reason": self.reason}
        entry = {"road_plane_scale": self.road_plane_scale, "scale": self.scale}
        entry.update(refine_steps=self.refine_steps, **self.figures)
        if self.reason is not None:
            entry["reason"] = self.reason
        return entry


__all__ = ["NO_LENGTH_REASON", "UNTRUSTED_REASON", "ParallaxScale", "parallax_depth_scale"]
