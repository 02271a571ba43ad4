"""The run-evaluation protocol of the report, the same for ``mgdepth demo`` and ``mgdepth report``:

* depth on up to ``DEPTH_FRAMES`` held-out test frames, generic protocol (per-image median scaling,
  1e-3 < gt < 80 m), next to the constant-depth and average-layout baselines
  (:mod:`mgdepth.evaluation.baselines`);
* the full trajectory of the first test sequence: ATE after a Sim(3) (7-DoF Umeyama) alignment, KITTI
  t_err / r_err after a least-squares scale alignment, next to a constant-velocity straight line.

Data: the run's own (``run.json``) when it has test scenes with depth and poses, else a held-out part
of the built-in world (:func:`mgdepth.data.world.render_held_out_world`).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.checkpoint import read_manifest, resolve_checkpoint
from mgdepth.data.classes import read_class_map
from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
from mgdepth.data.world import CAMERA_HEIGHT, held_out_seed, read_scene_styles, render_held_out_world
from mgdepth.defaults import REFINE_STEPS
from mgdepth.errors import MgdepthError
from mgdepth.evaluation import baselines
from mgdepth.evaluation.depth import aggregate, evaluate_depth_pair
from mgdepth.evaluation.depth_classes import depth_breakdowns_with_baselines
from mgdepth.evaluation.masknet import evaluate_masknet
from mgdepth.evaluation.odometry import anchor, evaluate_trajectory
from mgdepth.evaluation.pose_breakdown import pose_error_breakdown
from mgdepth.inference.model import load_model
from mgdepth.io import finite_or_none, read_image, resolve_under
from mgdepth.run_folder import run_data_root

DEPTH_FRAMES = 80  # most test frames the depth metrics average over
EXAMPLE_FRAMES = 4  # rows of the depth figure
LAYOUT_FRAMES = 400  # most training frames the average-layout prior is the median of


Stage = Callable[[str], None]


def _no_stage(name: str) -> None:
    return None


# --------------------------------------------------------------------------- evaluation data


@dataclass
class EvalData:
    """Prepared-format scenes to evaluate on: test scenes (depth + the first one's trajectory) and the
    training scenes whose ground truth makes the average-layout prior."""

    root: Path
    test_scenes: list[str]
    train_scenes: list[str]
    description: str


def _scene_has(root: Path, name: str, need_poses: bool) -> bool:
    try:
        scene = load_scene(resolve_under(root, name), name)
    except MgdepthError:
        return False
    has_depth = any(p is not None for p in scene.depth_paths)
    return has_depth and (scene.poses is not None or not need_poses) and len(scene.frames) >= 5


def eval_data_in(root: Path, description: str) -> EvalData | None:
    """The test (else val) scenes of a prepared folder that have depth, the first with poses; None when
    the folder cannot give both depth metrics and a trajectory."""
    if not root.is_dir():
        return None
    split = "test" if (root / "test.txt").is_file() else "val"
    try:
        scenes = read_split(root, split)
        train = read_split(root, "train") if (root / "train.txt").is_file() else []
    except MgdepthError:
        return None
    with_poses = [s for s in scenes if _scene_has(root, s, need_poses=True)]
    if not with_poses:
        return None
    ordered = with_poses + [s for s in scenes if s not in with_poses and _scene_has(root, s, False)]
    train = [s for s in train if _scene_has(root, s, need_poses=False)]
    return EvalData(root, ordered, train, f"{description} ({split} split of {root})")


def run_data(run_dir: Path) -> EvalData | None:
    """The data a run was trained on (its ``run.json``), if it can be evaluated on."""
    root = run_data_root(run_dir)
    if root is None:
        return None
    return eval_data_in(root, "the run's own held-out data")


def run_data_problem(run_dir: Path) -> str | None:
    """Why the run's own data cannot be evaluated on (no depth: KITTI odometry; no poses: KITTI raw),
    or None when the run names no data folder."""
    root = run_data_root(run_dir, checked=False)
    if root is None:
        return None
    if not root.is_dir():
        return f"the run's data {root} is not there any more"
    split = "test" if (root / "test.txt").is_file() else "val"
    try:
        scenes = [load_scene(resolve_under(root, n), n) for n in read_split(root, split)]
    except MgdepthError as err:
        return f"the {split} scenes of the run's data {root} cannot be read ({err})"
    depth = any(any(p is not None for p in s.depth_paths) for s in scenes)
    poses = any(s.poses is not None for s in scenes)
    lacks = " and ".join(w for w, has in (("depth/*.npy", depth), ("poses.txt", poses)) if not has)
    return (
        f"the run's data {root} has no {lacks or 'scene of 5+ frames with both depth and poses'} in its "
        f"{split} scenes (KITTI raw has no poses, KITTI odometry no depth), so its figures are not computed"
    )


def held_out_data(
    out: Path,
    height: int,
    width: int,
    train_seed: int = 0,
    seed: int = 0,
    scenes: tuple[int, int, int] = (2, 0, 1),
    **kwargs: Any,
) -> EvalData:
    """A held-out part of the built-in world rendered into ``out`` (:func:`render_held_out_world`,
    whose further arguments pass through), as the data to evaluate on."""
    splits = render_held_out_world(out, height, width, train_seed, seed, scenes, **kwargs)
    base = held_out_seed(train_seed, seed)
    return EvalData(out, splits["test"], splits["train"], f"a held-out world (seed base {base}) in {out}")


# --------------------------------------------------------------------------- loading frames


@dataclass
class _Frames:
    images: list[np.ndarray]
    depths: list[np.ndarray]
    names: list[str]
    classes: list[np.ndarray | None] = field(default_factory=list)  # class maps where the data has them


def _read_frames(root: Path, scenes: list[str], limit: int, need_images: bool = True) -> _Frames:
    """Up to ``limit`` frames with depth from ``scenes``, evenly spaced over all of them."""
    pairs = []
    for name in scenes:
        scene = load_scene(resolve_under(root, name), name)
        cls = scene.class_paths or [None] * len(scene.frames)
        pairs += [
            (name, f, d, c)
            for f, d, c in zip(scene.frames, scene.depth_paths, cls, strict=True)
            if d is not None
        ]
    if not pairs:
        return _Frames([], [], [])
    keep = np.unique(np.linspace(0, len(pairs) - 1, min(limit, len(pairs))).round().astype(int))
    out = _Frames([], [], [])
    for i in keep:
        name, frame, depth, cls = pairs[i]
        hw = image_size(frame)
        out.depths.append(read_depth(depth, hw))
        out.classes.append(read_class_map(cls, hw) if cls is not None else None)
        out.names.append(f"{name}/{frame.stem}")
        if need_images:
            out.images.append(read_image(frame))
    return out


# --------------------------------------------------------------------------- evaluation


@dataclass
class Evaluation:
    """Everything the report shows; arrays are kept for the figures, ``summary()`` is the JSON."""

    checkpoint: Path
    step: int | None
    model_info: dict[str, Any]
    data_description: str
    depth: dict[str, dict[str, float]]  # model / constant / layout -> metrics
    depth_names: list[str]
    trajectory: dict[str, dict[str, Any]]  # model / [refined] / straight -> t_err, r_err, ate, ...
    sequence: str
    gt_poses: np.ndarray  # anchored ground truth of the sequence
    aligned: dict[str, np.ndarray]  # Sim(3)-aligned model / [refined] / straight-line poses
    examples: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]  # name, image, scaled pred, gt
    masks: Any | None  # mgdepth.api.MaskPrediction
    mask_frame: str
    seconds: float
    notes: list[str] = field(default_factory=list)
    refine_steps: int = 0  # steps of the "refined" trajectory row; 0 = no such row
    depth_by_class: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # model/... -> group
    depth_by_distance: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # ... -> band
    object_contrast: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)  # ... -> group
    masknet: Any | None = None  # mgdepth.evaluation.masknet.MaskNetEvaluation, with true geometry
    pose_breakdown: dict[str, dict[str, Any]] = field(default_factory=dict)  # model / [refined] -> figures

    def summary(self) -> dict[str, Any]:
        traj = finite_or_none(self.trajectory)
        return {
            "checkpoint": str(self.checkpoint),
            "step": self.step,
            "model": self.model_info,
            "data": self.data_description,
            "depth": {
                "protocol": "generic: per-image median scaling, 1e-3 < gt < 80 m",
                "n_images": len(self.depth_names),
                **finite_or_none(self.depth),
                "by_class": {
                    "protocol": "each image median-scaled on all its pixels, errors pooled per class group",
                    **finite_or_none(self.depth_by_class),
                },
                "by_distance": {
                    "protocol": "each image median-scaled on all its pixels, errors pooled per band of true "
                    "distance; median_ratio = median(scaled prediction / gt)",
                    **finite_or_none(self.depth_by_distance),
                },
                "object_contrast": {
                    "protocol": "per object instance: median depth of a 3-px ring around it / median depth "
                    "inside, for prediction and truth; instances with true contrast >= 1.25 count; recovered "
                    "= log(pred contrast) / log(true contrast), visible = recovered >= 0.5",
                    **finite_or_none(self.object_contrast),
                },
            },
            "masknet": None
            if self.masknet is None
            else {
                "n_pairs": self.masknet.n_pairs,
                "theta": self.model_info.get("theta"),
                "coverage": finite_or_none(self.masknet.coverage),
                "discriminator": finite_or_none(self.masknet.discriminator),
            },
            "trajectory": {
                "sequence": self.sequence,
                "n_frames": int(len(self.gt_poses)),
                "path_length_m": float(_path_length(self.gt_poses)),
                "alignment": "ATE after Sim(3) (7-DoF Umeyama); t_err, r_err after least-squares scale",
                "model_is": "PoseNet's chained frame-to-frame poses (the paper)",
                "refine_steps": self.refine_steps,
                **traj,
                "breakdown": {
                    "protocol": "frame-to-frame: rotation_scale = least-squares slope of predicted on "
                    "true rotation vectors; t_err / r_err chained with the true rotations or translations",
                    **finite_or_none(self.pose_breakdown),
                },
            },
            "evaluation_seconds": round(self.seconds, 2),
            "notes": self.notes,
        }


def _path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def _trajectory_metrics(gt: np.ndarray, pred: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
    """t_err / r_err after scale alignment and ATE after Sim(3); returns also the Sim(3)-aligned poses."""
    scaled = evaluate_trajectory(gt, pred, align_mode="scale")
    sim3 = evaluate_trajectory(gt, pred, align_mode="7dof")
    metrics = {
        "t_err": scaled["t_err"],
        "r_err": scaled["r_err"],
        "n_segments": scaled["n_segments"],
        "ate": sim3["ate"],
        "ate_scale_aligned": scaled["ate"],
        "rpe_trans": sim3["rpe_trans"],
        "rpe_rot": sim3["rpe_rot"],
    }
    return metrics, sim3["aligned_poses"]


def _metric_trajectory_metrics(model, scene, gt: np.ndarray, style: dict | None) -> dict:
    """The default world's camera is mounted level, CAMERA_HEIGHT above the road: PoseNet's trajectory
    in metres from that alone (``predict-trajectory --camera-height``, docs/metric.md), scored with no
    alignment at all; ``length_ratio`` is the least-squares scale that would still align it. A styled
    scene (styles.json) gives its own true height, and its mounting is left to the road fit."""
    height = float(style["camera_height"]) if style else CAMERA_HEIGHT
    pitch = None if style else 0.0
    metric = model.predict_metric_trajectory(
        (read_image(f) for f in scene.frames), scene.intrinsics, height, camera_pitch_deg=pitch
    )
    none = evaluate_trajectory(gt, metric.poses, align_mode="none")
    scaled = evaluate_trajectory(gt, metric.poses, align_mode="scale")
    return {
        "t_err": none["t_err"],
        "r_err": none["r_err"],
        "n_segments": none["n_segments"],
        "ate": none["ate"],
        "rpe_trans": none["rpe_trans"],
        "rpe_rot": none["rpe_rot"],
        "camera_height": height,
        "path_length": _path_length(metric.poses),
        "path_length_true": _path_length(gt),
        "depth_scale": metric.scale,
        "length_factor": metric.length_factor,
        "length_ratio": scaled["alignment"]["scale"],
        "scale_source": metric.scale_source,  # the road's length search, or the depth scale alone
        "scale_source_reason": metric.scale_source_reason,
        "applied_length_factor": metric.applied_length_factor,
    }


def evaluate(
    model, data: EvalData, stage: Stage = _no_stage, refine_steps: int = REFINE_STEPS
) -> Evaluation:
    """Evaluate a loaded :class:`mgdepth.api.DepthPoseModel` on ``data`` with the baselines.

    The trajectory is PoseNet's (row "model") and, with ``refine_steps`` > 0, also PoseNet's poses
    refined photometrically against the DepthNet's depth (row "refined",
    :mod:`mgdepth.inference.pose_refine`)."""
    start = time.monotonic()
    notes: list[str] = []
    depth = _evaluate_depth(model, data, stage, notes)
    trajectory = _evaluate_trajectory(model, data, stage, notes, refine_steps)
    masks = _evaluate_masks(model, trajectory, stage, notes)
    manifest = read_manifest(Path(model.checkpoint)) if model.checkpoint is not None else None
    return Evaluation(
        checkpoint=Path(model.checkpoint) if model.checkpoint is not None else Path("?"),
        step=int(manifest["step"]) if manifest and "step" in manifest else None,
        model_info=_model_info(model),
        data_description=data.description,
        depth=depth.metrics,
        depth_names=depth.names,
        trajectory=trajectory.metrics,
        sequence=trajectory.name,
        gt_poses=trajectory.gt,
        aligned=trajectory.aligned,
        examples=depth.examples,
        masks=masks.masks,
        mask_frame=masks.frame,
        seconds=time.monotonic() - start,
        notes=notes,
        refine_steps=refine_steps,
        depth_by_class=depth.breakdowns["by_class"],
        depth_by_distance=depth.breakdowns["by_distance"],
        object_contrast=depth.breakdowns["object_contrast"],
        masknet=masks.masknet,
        pose_breakdown=trajectory.pose_breakdown,
    )


@dataclass
class _DepthResults:
    metrics: dict[str, dict[str, float]]  # model / constant / layout -> metrics
    names: list[str]
    breakdowns: dict[str, Any]  # by_class, by_distance, object_contrast
    examples: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]


def _evaluate_depth(model, data: EvalData, stage: Stage, notes: list[str]) -> _DepthResults:
    """The test frames' depth beside the constant and average-layout baselines, per class and distance."""
    stage("evaluate depth")
    test = _read_frames(data.root, data.test_scenes, DEPTH_FRAMES)
    if not test.depths:
        raise MgdepthError(f"no test frame with depth in {data.root}; cannot evaluate depth")
    preds = model.predict_depth(test.images)
    per_image = [
        evaluate_depth_pair(p, g, protocol="generic") for p, g in zip(preds, test.depths, strict=True)
    ]
    train = _read_frames(data.root, data.train_scenes, LAYOUT_FRAMES, need_images=False)
    prior = None
    if train.depths and len({d.shape for d in train.depths}) == 1:
        prior = baselines.layout_prior(train.depths)
    else:
        notes.append("average-layout baseline skipped: no training frames with depth of one size")
    depth = {"model": aggregate(per_image), **baselines.evaluate_depth_baselines(test.depths, prior)}
    stage("depth per class and distance")
    with_classes = bool(test.classes) and all(c is not None for c in test.classes)
    if not with_classes:
        notes.append("no class maps in the test data: depth is not broken down by class")
    breakdowns = depth_breakdowns_with_baselines(
        preds, test.depths, test.classes if with_classes else None, prior
    )
    picks = np.unique(np.linspace(0, len(preds) - 1, min(EXAMPLE_FRAMES, len(preds))).round().astype(int))
    examples = [
        (test.names[i], test.images[i], preds[i] * per_image[i]["scale"], test.depths[i]) for i in picks
    ]
    return _DepthResults(depth, test.names, breakdowns, examples)


@dataclass
class _TrajectoryResults:
    name: str  # the test scene
    scene: Any  # mgdepth.data.prepared.Scene
    gt: np.ndarray  # anchored ground truth
    metrics: dict[str, dict[str, Any]]  # model / [refined] / [metric] / straight
    aligned: dict[str, np.ndarray]
    pose_breakdown: dict[str, dict[str, Any]]


def _evaluate_trajectory(
    model, data: EvalData, stage: Stage, notes: list[str], refine_steps: int
) -> _TrajectoryResults:
    """The first test scene's trajectory: PoseNet's, refined, metric (the built-in world), a straight line."""
    stage("evaluate trajectory")
    name = data.test_scenes[0]
    scene = load_scene(resolve_under(data.root, name), name)
    n = len(scene.frames)
    # A generator: a long drive (KITTI: thousands of frames) never sits in memory at once.
    pred_poses = model.predict_trajectory(read_image(f) for f in scene.frames)
    gt = anchor(np.asarray(scene.poses, dtype=np.float64))
    model_metrics, model_aligned = _trajectory_metrics(gt, pred_poses)
    line_metrics, line_aligned = _trajectory_metrics(gt, baselines.straight_line_trajectory(n))
    trajectory = {"model": model_metrics}
    aligned = {"model": model_aligned}
    pose_breakdown = {"model": pose_error_breakdown(gt, pred_poses)}
    if refine_steps:
        stage("refine trajectory")
        refined = model.predict_trajectory(
            (read_image(f) for f in scene.frames), refine_steps=refine_steps, intrinsics=scene.intrinsics
        )
        trajectory["refined"], aligned["refined"] = _trajectory_metrics(gt, refined)
        pose_breakdown["refined"] = pose_error_breakdown(gt, refined)
    if (data.root / "world.json").is_file():
        stage("metric trajectory")
        try:
            style = read_scene_styles(data.root).get(name)
            trajectory["metric"] = _metric_trajectory_metrics(model, scene, gt, style)
        except MgdepthError as err:  # e.g. an untrained model's depth has no road plane
            notes.append(f"no metric trajectory from the camera height: {err}")
    trajectory["straight"], aligned["straight"] = line_metrics, line_aligned
    if model_metrics["n_segments"] == 0:
        notes.append(
            f"t_err and r_err need sub-sequences of at least 100 m; sequence {name} is "
            f"{_path_length(gt):.0f} m long, so they are undefined (n/a)"
        )
    return _TrajectoryResults(name, scene, gt, trajectory, aligned, pose_breakdown)


@dataclass
class _MaskResults:
    masks: Any | None  # mgdepth.api.MaskPrediction
    frame: str
    masknet: Any | None  # mgdepth.evaluation.masknet.MaskNetEvaluation


def _evaluate_masks(model, trajectory: _TrajectoryResults, stage: Stage, notes: list[str]) -> _MaskResults:
    """The masks of the scene's middle snippet, and MaskNet against the true geometry."""
    name, scene = trajectory.name, trajectory.scene
    n = len(scene.frames)
    stage("masks")
    masks, mask_frame = None, ""
    if model.config.use_mask:
        stride = model.config.frame_stride  # the snippets the model was trained on
        half = (model.sequence_length // 2) * stride
        c = min(max(n // 2, half), n - 1 - half)
        sources = [read_image(scene.frames[c + k]) for k in range(-half, half + 1, stride) if k != 0]
        masks = model.predict_masks(read_image(scene.frames[c]), sources, scene.intrinsics)
        mask_frame = f"{name}/{scene.frames[c].stem}"
    else:
        notes.append("the model has no MaskNet (use_mask=false): no mask figure")

    masknet = None
    if model.config.use_mask:
        stage("MaskNet against the true geometry")

        masknet = evaluate_masknet(model, scene)
        if masknet is None:
            notes.append(f"scene {name} lacks depth or poses: MaskNet coverage is not measured")
    return _MaskResults(masks, mask_frame, masknet)


def _model_info(model) -> dict[str, Any]:
    cfg = model.config
    return {
        "depth_encoder": cfg.depth_encoder,
        "height": cfg.height,
        "width": cfg.width,
        "sequence_length": cfg.sequence_length,
        "mask_processing": cfg.mask_processing,
        "use_gan": cfg.use_gan,
        "theta": cfg.theta,
        "device": str(model.device),
    }


def evaluate_run(
    run_dir: str | Path,
    device: str = "auto",
    checkpoint: str | Path | None = None,
    data: EvalData | None = None,
    stage: Stage = _no_stage,
    work_dir: str | Path | None = None,
    refine_steps: int = REFINE_STEPS,
) -> Evaluation:
    """Evaluate ``checkpoint`` (default: the run's best, else its last); ``refine_steps`` as in
    :func:`evaluate`.

    Data: ``data`` if given, else the run's own data if it has test scenes with depth and poses, else a
    small held-out world rendered into ``work_dir`` (default: a temporary folder, deleted after)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise MgdepthError(f"run folder {run_dir} does not exist; give a folder made by mgdepth train/demo")
    resolved = resolve_checkpoint(checkpoint if checkpoint is not None else run_dir)
    stage("load model")
    model = load_model(resolved, device=device)
    problem = None
    with tempfile.TemporaryDirectory(prefix="mgdepth-report-") as tmp:
        if data is None:
            data = run_data(run_dir)
        if data is None:
            problem = run_data_problem(run_dir)
            if problem:
                stage(f"{problem}: evaluating on a rendered held-out world instead")
            else:
                stage("render held-out world")
            data = held_out_data(
                Path(work_dir) if work_dir is not None else Path(tmp) / "world",
                model.height,
                model.width,
                train_seed=model.config.seed,
            )
        ev = evaluate(model, data, stage, refine_steps)
    if problem:
        ev.notes.insert(0, f"{problem}; every figure here is on the rendered held-out world instead")
        ev.data_description += f" (not the run's own data: {problem})"
    return ev
