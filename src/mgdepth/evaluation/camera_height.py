"""Depth evaluated at the scale a known camera height gives (``eval-depth --scaling camera-height``).

Each prediction is scaled by the road plane fitted to it (:mod:`mgdepth.metric.road_plane`), per frame or
by the running scale of its sequence (what ``predict-depth --camera-height`` writes), and then scored
without median scaling. The same frames are also scored median-scaled, whose per-image ratio
``median(gt) / median(pred)`` is the true scale the camera-height scale is compared with:

* per frame: ``scale / true_scale - 1``;
* per sequence: the sequence's scale (median of its frames' road-plane scales, or the parallax scale
  of its metric trajectory with ``--sequence-scale parallax``) against the median of its frames' true
  scales.
"""

from __future__ import annotations

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import METRIC_KEYS, aggregate, evaluate_depth_pair
from mgdepth.metric.road_plane import DEFAULT_MAX_TILT_DEG, SequenceScale, check_camera_height, estimate_scale

SCOPES = ("sequence", "frame")


def sequence_of(name: str, protocol: str) -> str:
    """The sequence a test image belongs to: a prepared scene (``scene/frame``) or a KITTI drive
    (``date/drive frame side``)."""
    if protocol == "kitti":
        return name.split(" ", 1)[0]
    return name.rsplit("/", 1)[0] if "/" in name else name


class CameraHeightEvaluation:
    """Accumulates the per-image records; :meth:`summary` gives the figures."""

    def __init__(
        self,
        camera_height: float,
        scope: str,
        protocol: str,
        fit_options: dict | None = None,
        sequence_scales: dict[str, float] | None = None,
    ) -> None:
        """``fit_options``: keyword arguments of :func:`mgdepth.metric.road_plane.fit_ground_plane`
        (``max_tilt_deg``, ``camera_pitch_deg``, ...). ``sequence_scales``: a fixed scale per sequence
        (``--sequence-scale parallax``) applied in the sequence scope instead of the running road scale."""
        if scope not in SCOPES:
            raise MgdepthError(f"unknown scale scope {scope!r}; use sequence or frame")
        self.fit_options = dict(fit_options or {})
        max_tilt = self.fit_options.get("max_tilt_deg", DEFAULT_MAX_TILT_DEG)
        if not 0.0 < max_tilt < 90.0:
            raise MgdepthError(f"--max-tilt must be in (0, 90) degrees, got {max_tilt}")
        self.camera_height = check_camera_height(camera_height)
        self.scope, self.protocol = scope, protocol
        self.sequence_scales = dict(sequence_scales or {})
        self._new_sequence = SequenceScale
        self.sequences: dict[str, SequenceScale] = {}
        self.true_scales: dict[str, list[float]] = {}
        self.per_image: list[dict] = []
        self.refused: list[dict] = []

    def add(self, name: str, pred: np.ndarray, gt: np.ndarray, K: np.ndarray, **protocol_options) -> None:
        seq = sequence_of(name, self.protocol)
        est = estimate_scale(pred, K, self.camera_height, **self.fit_options)
        running = self.sequences.setdefault(seq, self._new_sequence()).add(est)
        scale = est.scale if self.scope == "frame" else self.sequence_scales.get(seq, running)
        reference = evaluate_depth_pair(pred, gt, median_scaling=True, **protocol_options)
        self.true_scales.setdefault(seq, []).append(reference["scale"])
        record = {
            "name": name,
            "sequence": seq,
            "frame_scale": est.scale,
            "true_scale": reference["scale"],
            "median_scaled": {k: reference[k] for k in METRIC_KEYS},
        }
        if est.plane is not None:
            record["plane_tilt_deg"] = est.plane.tilt_deg
            record["plane_pitch_deg"] = est.plane.pitch_deg
            record["plane_inlier_fraction"] = est.plane.inlier_fraction
        if est.reason:
            record["no_plane"] = est.reason
        if scale is None:
            self.refused.append(record)
            return
        scaled = np.asarray(pred, dtype=np.float64) * scale
        metrics = evaluate_depth_pair(scaled, gt, median_scaling=False, **protocol_options)
        metrics["scale"] = scale
        metrics["scale_error"] = scale / reference["scale"] - 1.0
        if est.scale is not None:
            metrics["frame_scale_error"] = est.scale / reference["scale"] - 1.0
        self.per_image.append({**record, **metrics})

    def summary(self) -> dict:
        if not self.per_image:
            reasons = {r.get("no_plane") for r in self.refused}
            raise MgdepthError(
                f"no image got a camera-height scale: all {len(self.refused)} were refused (no road plane: "
                f"{'; '.join(sorted(r for r in reasons if r))[:400]})."
            )
        camera = aggregate(self.per_image)
        median = aggregate([r["median_scaled"] for r in self.per_image])
        frame_errors = np.array(
            [r["frame_scale_error"] for r in self.per_image if "frame_scale_error" in r], dtype=np.float64
        )
        applied = np.array([r["scale_error"] for r in self.per_image], dtype=np.float64)
        sequences = {}
        for seq, tracker in self.sequences.items():
            if tracker.current is None:
                sequences[seq] = {"scale": None, "frames_refused": tracker.refused}
                continue
            true = float(np.median(self.true_scales[seq]))
            seq_scale = self.sequence_scales.get(seq, tracker.current)
            sequences[seq] = {
                **tracker.summary(),
                "true_scale": true,
                "scale": seq_scale,
                "scale_error": seq_scale / true - 1.0,
                "road_plane_scale": tracker.current,
                "road_plane_scale_error": tracker.current / true - 1.0,
                "scale_from": "parallax" if seq in self.sequence_scales else "road plane",
            }
        seq_errors = np.array(
            [s["scale_error"] for s in sequences.values() if s.get("scale") is not None], dtype=np.float64
        )

        def stats(errors: np.ndarray) -> dict:
            if not errors.size:
                return {"n": 0}
            return {
                "n": int(errors.size),
                "median_abs": float(np.median(np.abs(errors))),
                "mean": float(np.mean(errors)),
                "max_abs": float(np.max(np.abs(errors))),
            }

        return {
            "camera_height": self.camera_height,
            "scope": self.scope,
            "plane_fit": self.fit_options,
            "metrics": camera,
            "median_scaled_same_images": median,
            "abs_rel_ratio": camera["abs_rel"] / median["abs_rel"],
            "frame_scale_error": stats(frame_errors),
            "applied_scale_error": stats(applied),
            "sequence_scale_error": stats(seq_errors),
            "sequences": sequences,
            "n_images": len(self.per_image),
            "n_refused": len(self.refused),
        }


def format_summary(summary: dict) -> str:
    f, s = summary["frame_scale_error"], summary["sequence_scale_error"]
    abs_rel, reference = summary["metrics"]["abs_rel"], summary["median_scaled_same_images"]["abs_rel"]
    lines = [
        f"camera-height scale ({summary['camera_height']:g} m, {summary['scope']} scope): "
        f"abs rel {abs_rel:.3f} vs {reference:.3f} "
        f"median-scaled on the same {summary['n_images']} images (ratio {summary['abs_rel_ratio']:.3f})",
    ]
    if f["n"]:
        lines.append(
            f"per-frame scale error vs median(gt)/median(pred): median |e| {f['median_abs']:.1%}, "
            f"mean {f['mean']:+.1%}, max |e| {f['max_abs']:.1%} ({f['n']} frames with a road plane)"
        )
    if s["n"]:
        parallax = sum(1 for q in summary["sequences"].values() if q.get("scale_from") == "parallax")
        source = f", {parallax} by their parallax scale" if parallax else ""
        lines.append(
            f"sequence scale error: median |e| {s['median_abs']:.1%}, mean {s['mean']:+.1%}, "
            f"max |e| {s['max_abs']:.1%} ({s['n']} sequences{source})"
        )
    if summary["n_refused"]:
        lines.append(f"{summary['n_refused']} image(s) refused (no road plane and no running scale yet)")
    return "\n".join(lines)
