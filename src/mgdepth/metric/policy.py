"""The per-frame scale policy of metric depth from a camera height (``predict-depth --camera-height``).

Each frame's depth gets the scale of the road plane fitted to it
(:func:`mgdepth.metric.road_plane.estimate_scale`), or, in a sequence (a folder or video) with
``scale_per="sequence"``, the sequence's running scale: the median of its frames' road-plane scales so
far (:class:`mgdepth.metric.road_plane.SequenceScale`), or its parallax scale when one was measured for it
(``sequence_scale="parallax"``, :mod:`mgdepth.metric.parallax`). A frame that has no scale -- no road
plane, and in a sequence no earlier frame with one -- is refused: nothing is written in an unknown unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.metric.parallax import ParallaxScale
from mgdepth.metric.road_plane import ScaleEstimate, SequenceScale, check_camera_height, estimate_scale

SCALE_PER = ("sequence", "frame")
SEQUENCE_SCALES = ("road", "parallax")


@dataclass(frozen=True)
class FrameScale:
    """What the policy decided for one frame: ``scale`` (None: refused) and the road plane's estimate."""

    scale: float | None
    estimate: ScaleEstimate

    @property
    def refused(self) -> bool:
        return self.scale is None

    def scaled(self, depth: np.ndarray) -> np.ndarray:
        """float32 metric depth (the frame must not be refused)."""
        return (depth * np.float32(self.scale)).astype(np.float32)

    def record(self) -> dict:
        """JSON-ready: the frame's own scale, its plane, and the scale applied or why it was refused."""
        est = self.estimate
        record: dict = {"frame_scale": est.scale}
        if est.plane is not None:
            p = est.plane
            record["plane"] = {
                "normal": p.normal.tolist(), "height_network_units": p.height, "tilt_deg": p.tilt_deg,
                "pitch_deg": p.pitch_deg, "roll_deg": p.roll_deg, "inlier_fraction": p.inlier_fraction,
            }
        if est.reason:
            record["no_plane"] = est.reason
        if self.scale is None:
            record["refused"] = est.reason
        else:
            record["scale"] = self.scale
        return record


class ScalePolicy:
    """Scales the frames of one run: per frame, or per sequence (see the module docstring).

    ``camera_height``: metres above the road; ``fit_options``: keyword arguments of
    :func:`mgdepth.metric.road_plane.fit_ground_plane`; ``scale_per``: "sequence" or "frame";
    ``sequence_scale``: "road" (the running median) or "parallax" (a measured :class:`ParallaxScale`
    per sequence, given with :meth:`set_parallax`, where it has a scale)."""

    def __init__(
        self,
        camera_height: float,
        fit_options: dict | None = None,
        scale_per: str = "sequence",
        sequence_scale: str = "road",
    ) -> None:
        if scale_per not in SCALE_PER:
            raise MgdepthError(f"scale_per={scale_per!r} is unknown; choose one of {', '.join(SCALE_PER)}")
        if sequence_scale not in SEQUENCE_SCALES:
            raise MgdepthError(
                f"sequence_scale={sequence_scale!r} is unknown; choose one of {', '.join(SEQUENCE_SCALES)}"
            )
        self.camera_height = check_camera_height(camera_height)
        self.fit_options = dict(fit_options or {})
        self.scale_per, self.sequence_scale = scale_per, sequence_scale
        self.sequences: dict[str, SequenceScale] = {}  # the running road scale of each sequence
        self.parallax: dict[str, ParallaxScale] = {}  # with sequence_scale "parallax"
        self.refused = 0

    @property
    def wants_parallax(self) -> bool:
        """Whether each sequence's parallax scale should be measured first (:meth:`set_parallax`)."""
        return self.scale_per == "sequence" and self.sequence_scale == "parallax"

    def set_parallax(self, sequence: str, parallax: ParallaxScale) -> None:
        self.parallax[sequence] = parallax

    def scale(self, depth: np.ndarray, K: np.ndarray, sequence: str | None = None) -> FrameScale:
        """The scale of one frame's depth (``K``: its 3x3 intrinsics); ``sequence``: the name of the
        sequence it belongs to, None for a single image."""
        est = estimate_scale(depth, K, self.camera_height, **self.fit_options)
        if self.scale_per == "frame" or sequence is None:
            scale = est.scale
        else:
            scale = self.sequences.setdefault(sequence, SequenceScale()).add(est)
            parallax = self.parallax.get(sequence)
            if parallax is not None and parallax.scale is not None:
                scale = parallax.scale
        if scale is None:
            self.refused += 1
        return FrameScale(scale, est)

    def parallax_used(self) -> int:
        """How many sequences are scaled by their parallax."""
        return sum(1 for p in self.parallax.values() if p.scale is not None)

    def summary(self) -> dict:
        """JSON-ready: the policy and each sequence's running scale and parallax scale."""
        return {
            "camera_height": self.camera_height,
            "scale_per": self.scale_per,
            "plane_fit": self.fit_options,
            "sequence_scale": self.sequence_scale,
            "sequences": {k: s.summary() for k, s in self.sequences.items()},
            "parallax": {k: p.record() for k, p in self.parallax.items()},
        }


__all__ = ["FrameScale", "SCALE_PER", "SEQUENCE_SCALES", "ScalePolicy"]
