"""The self-contained HTML report of a run: metrics beside baselines, depth maps, MaskNet masks with the
Boolean-masked discriminator inputs (the paper's Fig. 4 and 5), the trajectory (Fig. 7) and the loss
curves.

One HTML file: every image is an inline base64 PNG, the CSS is inline and nothing refers to an outside
URL, so the file opens anywhere. Beside it ``metrics.json`` holds the same figures for machines.

Evaluation (the same for ``mgdepth demo`` and ``mgdepth report``):

* depth on up to ``DEPTH_FRAMES`` held-out test frames, generic protocol (per-image median scaling,
  1e-3 < gt < 80 m), next to the constant-depth and average-layout baselines (:mod:`mgdepth.baselines`);
* the full trajectory of the first test sequence: ATE after a Sim(3) (7-DoF Umeyama) alignment, KITTI
  t_err / r_err after a least-squares scale alignment, next to a constant-velocity straight line.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.errors import MgdepthError

REPORT_FILE = "report.html"
SUMMARY_FILE = "metrics.json"
DEPTH_FRAMES = 80  # most test frames the depth metrics average over
EXAMPLE_FRAMES = 4  # rows of the depth figure
REFINE_STEPS = 30  # photometric refinement of PoseNet's poses for the second trajectory row (0 = none)
LAYOUT_FRAMES = 400  # most training frames the average-layout prior is the median of
DISPLAY_WIDTH = 448  # CSS width of one picture; small network-size images are upscaled
TRAIN_CURVES = ("total", "rec", "smooth", "scale", "mask", "gan")
VAL_CURVES = ("photometric", "abs_rel", "abs_rel_objects", "d_acc", "d_acc_no_border")
DEPTH_COLUMNS = (
    ("abs_rel", "Abs Rel", "low"),
    ("sq_rel", "Sq Rel", "low"),
    ("rmse", "RMSE", "low"),
    ("rmse_log", "RMSE log", "low"),
    ("a1", "δ<1.25", "high"),
    ("a2", "δ<1.25²", "high"),
    ("a3", "δ<1.25³", "high"),
)
TRAJ_COLUMNS = (("t_err", "t_err (%)", "low"), ("r_err", "r_err (°/100 m)", "low"), ("ate", "ATE (m)", "low"))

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
    from mgdepth.data.prepared import load_scene
    from mgdepth.io import resolve_under

    try:
        scene = load_scene(resolve_under(root, name), name)
    except MgdepthError:
        return False
    has_depth = any(p is not None for p in scene.depth_paths)
    return has_depth and (scene.poses is not None or not need_poses) and len(scene.frames) >= 5


def eval_data_in(root: Path, description: str) -> EvalData | None:
    """The test (else val) scenes of a prepared folder that have depth, the first with poses; None when
    the folder cannot give both depth metrics and a trajectory."""
    from mgdepth.data.prepared import read_split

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
    from mgdepth.commands.train import RUN_FILE
    from mgdepth.safe_paths import read_json

    try:
        info = read_json(run_dir / RUN_FILE, "run file")
        data = Path(info["data"])
    except (OSError, ValueError, KeyError, TypeError, MgdepthError):
        return None
    root = data if data.is_absolute() else run_dir / data
    return eval_data_in(root, "the run's own held-out data")


def run_data_problem(run_dir: Path) -> str | None:
    """Why the run's own data cannot be evaluated on (no depth: KITTI odometry; no poses: KITTI raw),
    or None when the run names no data folder."""
    from mgdepth.commands.train import RUN_FILE
    from mgdepth.data.prepared import load_scene, read_split
    from mgdepth.io import resolve_under

    try:
        info = json.loads((run_dir / RUN_FILE).read_text(encoding="utf-8"))
        data = Path(info["data"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    root = data if data.is_absolute() else run_dir / data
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


# --------------------------------------------------------------------------- loading frames


@dataclass
class _Frames:
    images: list[np.ndarray]
    depths: list[np.ndarray]
    names: list[str]
    classes: list[np.ndarray | None] = field(default_factory=list)  # class maps where the data has them


def _read_frames(root: Path, scenes: list[str], limit: int, need_images: bool = True) -> _Frames:
    """Up to ``limit`` frames with depth from ``scenes``, evenly spaced over all of them."""
    from mgdepth.data.classes import read_class_map
    from mgdepth.data.prepared import image_size, load_scene, read_depth
    from mgdepth.io import read_image, resolve_under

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
    masknet: Any | None = None  # mgdepth.evaluation.masknet.MaskNetEvaluation, with true geometry

    def summary(self) -> dict[str, Any]:
        traj = {
            name: {k: _finite_or_none(v) for k, v in values.items()}
            for name, values in self.trajectory.items()
        }
        return {
            "checkpoint": str(self.checkpoint),
            "step": self.step,
            "model": self.model_info,
            "data": self.data_description,
            "depth": {
                "protocol": "generic: per-image median scaling, 1e-3 < gt < 80 m",
                "n_images": len(self.depth_names),
                **{name: {k: _finite_or_none(v) for k, v in m.items()} for name, m in self.depth.items()},
                "by_class": {
                    "protocol": "each image median-scaled on all its pixels, errors pooled per class group",
                    **{
                        name: {g: {k: _finite_or_none(v) for k, v in m.items()} for g, m in groups.items()}
                        for name, groups in self.depth_by_class.items()
                    },
                },
            },
            "masknet": None
            if self.masknet is None
            else {
                "n_pairs": self.masknet.n_pairs,
                "theta": self.model_info.get("theta"),
                "coverage": {
                    k: {kk: _finite_or_none(vv) for kk, vv in v.items()}
                    for k, v in self.masknet.coverage.items()
                },
                "discriminator": {k: _finite_or_none(v) for k, v in self.masknet.discriminator.items()},
            },
            "trajectory": {
                "sequence": self.sequence,
                "n_frames": int(len(self.gt_poses)),
                "path_length_m": float(_path_length(self.gt_poses)),
                "alignment": "ATE after Sim(3) (7-DoF Umeyama); t_err, r_err after least-squares scale",
                "model_is": "PoseNet's chained frame-to-frame poses (the paper)",
                "refine_steps": self.refine_steps,
                **traj,
            },
            "evaluation_seconds": round(self.seconds, 2),
            "notes": self.notes,
        }


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def _path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def _trajectory_metrics(gt: np.ndarray, pred: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
    """t_err / r_err after scale alignment and ATE after Sim(3); returns also the Sim(3)-aligned poses."""
    from mgdepth.evaluation.odometry import evaluate_trajectory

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


def evaluate(
    model, data: EvalData, stage: Stage = _no_stage, refine_steps: int = REFINE_STEPS
) -> Evaluation:
    """Evaluate a loaded :class:`mgdepth.api.DepthPoseModel` on ``data`` with the baselines.

    The trajectory is PoseNet's (row "model") and, with ``refine_steps`` > 0, also PoseNet's poses
    refined photometrically against the DepthNet's depth (row "refined", :mod:`mgdepth.pose_refine`)."""
    from mgdepth import baselines
    from mgdepth.data.prepared import load_scene
    from mgdepth.evaluation.depth import aggregate, evaluate_depth_pair
    from mgdepth.evaluation.odometry import anchor
    from mgdepth.io import read_image, resolve_under
    from mgdepth.train.checkpoint import read_manifest

    start = time.monotonic()
    notes: list[str] = []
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
    depth_by_class = {}
    if test.classes and all(c is not None for c in test.classes):
        stage("depth per class")
        from mgdepth.evaluation.depth_classes import depth_by_class_with_baselines

        depth_by_class = depth_by_class_with_baselines(preds, test.depths, test.classes, prior)
    else:
        notes.append("no class maps in the test data: depth is not broken down by class")
    picks = np.unique(np.linspace(0, len(preds) - 1, min(EXAMPLE_FRAMES, len(preds))).round().astype(int))
    examples = [
        (test.names[i], test.images[i], preds[i] * per_image[i]["scale"], test.depths[i]) for i in picks
    ]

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
    if refine_steps:
        stage("refine trajectory")
        refined = model.predict_trajectory(
            (read_image(f) for f in scene.frames), refine_steps=refine_steps, intrinsics=scene.intrinsics
        )
        trajectory["refined"], aligned["refined"] = _trajectory_metrics(gt, refined)
    trajectory["straight"], aligned["straight"] = line_metrics, line_aligned
    if model_metrics["n_segments"] == 0:
        notes.append(
            f"t_err and r_err need sub-sequences of at least 100 m; sequence {name} is "
            f"{_path_length(gt):.0f} m long, so they are undefined (n/a)"
        )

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
        from mgdepth.evaluation.masknet import evaluate_masknet

        masknet = evaluate_masknet(model, scene)
        if masknet is None:
            notes.append(f"scene {name} lacks depth or poses: MaskNet coverage is not measured")

    manifest = read_manifest(Path(model.checkpoint)) if model.checkpoint is not None else None
    cfg = model.config
    return Evaluation(
        checkpoint=Path(model.checkpoint) if model.checkpoint is not None else Path("?"),
        step=int(manifest["step"]) if manifest and "step" in manifest else None,
        model_info={
            "depth_encoder": cfg.depth_encoder,
            "height": cfg.height,
            "width": cfg.width,
            "sequence_length": cfg.sequence_length,
            "mask_processing": cfg.mask_processing,
            "use_gan": cfg.use_gan,
            "theta": cfg.theta,
            "device": str(model.device),
        },
        data_description=data.description,
        depth=depth,
        depth_names=test.names,
        trajectory=trajectory,
        sequence=name,
        gt_poses=gt,
        aligned=aligned,
        examples=examples,
        masks=masks,
        mask_frame=mask_frame,
        seconds=time.monotonic() - start,
        notes=notes,
        refine_steps=refine_steps,
        depth_by_class=depth_by_class,
        masknet=masknet,
    )


# --------------------------------------------------------------------------- pictures


def png_data_uri(image: np.ndarray) -> str:
    """uint8 (H,W[,3]) or float [0,1] image -> ``data:image/png;base64,...``."""
    from PIL import Image

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def colour_depth(depth: np.ndarray, top_disparity: float) -> np.ndarray:
    """Inverse depth through the magma map (near bright, far dark); invalid (<= 0) pixels black."""
    import matplotlib

    d = np.asarray(depth, dtype=np.float64)
    disp = np.where(d > 0, 1.0 / np.maximum(d, 1e-6), 0.0)
    rgb = matplotlib.colormaps["magma"](np.clip(disp / top_disparity, 0.0, 1.0))[..., :3]
    rgb[d <= 0] = 0.0
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def _top_disparity(gt: np.ndarray) -> float:
    valid = gt[(gt > 1e-3) & (gt < 80.0)]
    return float(np.percentile(1.0 / valid, 95)) if valid.size else 1.0


def _figure_png(fig) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def trajectory_figure(gt: np.ndarray, aligned: dict[str, np.ndarray], title: str) -> str:
    """Top view (x-z plane, as the paper's Fig. 7) of the ground truth, the model and the baseline."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(1, 1, 1)
    styles = (
        (gt, "Ground truth", dict(color="#222222", linewidth=2.0)),
        (aligned["model"], "mgdepth PoseNet (Sim(3)-aligned)", dict(color="#d1495b", linewidth=1.6)),
        *(
            [(aligned["refined"], "PoseNet + refinement (Sim(3)-aligned)", dict(color="#2e86ab", lw=1.6))]
            if "refined" in aligned
            else []
        ),
        (
            aligned["straight"],
            "Straight line (Sim(3)-aligned)",
            dict(color="#8d99ae", linewidth=1.2, ls="--"),
        ),
    )
    for poses, label, style in styles:
        ax.plot(poses[:, 0, 3], poses[:, 2, 3], label=label, **style)
    ax.plot(gt[0, 0, 3], gt[0, 2, 3], "o", color="#222222", markersize=6, label="Start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title, fontsize=10)
    return _figure_png(fig)


def read_training_log(run_dir: Path) -> tuple[list[dict], list[dict]]:
    """(train records, val records) of ``RUN_DIR/metrics.jsonl``; unreadable lines are skipped."""
    from mgdepth.train.logging import METRICS_FILE

    path = run_dir / METRICS_FILE
    train, val = [], []
    if not path.is_file():
        return train, val
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(record, dict) or "event" in record:
            continue
        if record.get("split") == "train" and isinstance(record.get("losses"), dict):
            train.append(record)
        elif record.get("split") == "val" and isinstance(record.get("metrics"), dict):
            val.append(record)
    return train, val


def _numeric(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else float("nan")


def _running_mean(values: list[float], window: int) -> np.ndarray:
    """Trailing mean over ``window`` points (fewer at the start), NaNs skipped."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    sums = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    counts = np.concatenate([[0], np.cumsum(ok)])
    hi = np.arange(1, len(v) + 1)
    lo = np.maximum(hi - window, 0)
    n = counts[hi] - counts[lo]
    return np.divide(sums[hi] - sums[lo], n, out=np.full(len(v), np.nan), where=n > 0)


def loss_figure(train: list[dict], val: list[dict]) -> str | None:
    """Small multiples: each logged generator term (and the discriminator loss beside L_GAN), then the
    validation photometric error and Abs Rel."""
    from matplotlib.figure import Figure

    panels = []
    steps = [r["step"] for r in train]
    for key in TRAIN_CURVES:
        if any(key in r["losses"] for r in train):
            series = [("train " + key, steps, [_numeric(r["losses"].get(key)) for r in train])]
            if key == "gan" and any("disc" in r["losses"] for r in train):
                series.append(("discriminator", steps, [_numeric(r["losses"].get("disc")) for r in train]))
            panels.append((key, series))
    vsteps = [r["step"] for r in val]
    for key in VAL_CURVES:
        if any(key in r["metrics"] for r in val):
            panels.append(
                (f"val {key}", [("val " + key, vsteps, [_numeric(r["metrics"].get(key)) for r in val])])
            )
    if not panels:
        return None
    cols = min(4, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig = Figure(figsize=(3.2 * cols, 2.5 * rows))
    for i, (title, series) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for (label, x, y), colour in zip(series, ("#2e86ab", "#d1495b"), strict=False):
            if len(x) < 20:
                ax.plot(x, y, marker=".", color=colour, linewidth=1.2, label=label)
                continue
            ax.plot(x, y, color=colour, linewidth=0.8, alpha=0.3)  # raw, behind its running mean
            ax.plot(x, _running_mean(y, max(3, len(y) // 15)), color=colour, linewidth=1.4, label=label)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, linewidth=0.3)
        if len(series) > 1:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return _figure_png(fig)


# --------------------------------------------------------------------------- HTML

CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; margin: 0;
       color: #1d2733; background: #f4f6f8; line-height: 1.45; }
main { max-width: 1120px; margin: 0 auto; padding: 24px 28px 48px; }
header { background: #1d2733; color: #f4f6f8; padding: 22px 28px; }
header h1 { margin: 0 0 4px; font-size: 22px; font-weight: 600; }
header p { margin: 0; color: #b8c4d0; font-size: 13px; }
section { background: #fff; border-radius: 8px; padding: 18px 22px; margin: 18px 0;
          box-shadow: 0 1px 3px rgba(0,0,0,0.08); }
h2 { font-size: 17px; margin: 0 0 10px; }
h3 { font-size: 14px; margin: 16px 0 6px; color: #394b5e; }
p.caption { font-size: 13px; color: #52616f; margin: 6px 0 12px; }
table { border-collapse: collapse; font-size: 13px; margin: 6px 0 14px; }
th, td { padding: 5px 10px; text-align: right; border-bottom: 1px solid #e3e8ed; }
th:first-child, td:first-child { text-align: left; }
thead th { background: #eef2f5; font-weight: 600; }
td.best { font-weight: 700; color: #0b6e4f; }
tr.model td:first-child { font-weight: 600; }
.grid { display: grid; gap: 6px 10px; align-items: start; }
.grid figure { margin: 0; }
.grid img { width: 100%; image-rendering: pixelated; border-radius: 3px; display: block;
            outline: 1px solid #cfd7df; }  /* a white mask stays visible on the white page */
.grid figcaption, .colhead { font-size: 12px; color: #52616f; text-align: center; }
.colhead { font-weight: 600; }
img.plot { max-width: 100%; display: block; margin: 0 auto; }
ul.notes { font-size: 13px; color: #7a4b00; }
dl.kv { display: grid; grid-template-columns: max-content auto; gap: 2px 16px; font-size: 13px; }
dl.kv dt { color: #52616f; } dl.kv dd { margin: 0; font-family: ui-monospace, Menlo, monospace; }
details summary { cursor: pointer; font-size: 13px; color: #394b5e; }
"""


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}" if isinstance(value, float | int) else _esc(value)


def _table(columns, rows: list[tuple[str, str, dict]]) -> str:
    """``rows``: (label, css class, values); the best value of each column is marked."""
    best = {}
    for key, _, direction in columns:
        values = [r[2].get(key) for r in rows]
        finite = [v for v in values if isinstance(v, float | int) and math.isfinite(v)]
        if len(finite) > 1:
            best[key] = min(finite) if direction == "low" else max(finite)
    head = "".join(f"<th>{_esc(title)} {'↓' if d == 'low' else '↑'}</th>" for _, title, d in columns)
    body = []
    for label, css, values in rows:
        cells = []
        for key, _, _ in columns:
            v = values.get(key)
            mark = ' class="best"' if key in best and v == best[key] else ""
            cells.append(f"<td{mark}>{_fmt(v)}</td>")
        body.append(f'<tr class="{css}"><td>{_esc(label)}</td>{"".join(cells)}</tr>')
    return f"<table><thead><tr><th>Method</th>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _picture(uri: str, caption: str = "") -> str:
    cap = f"<figcaption>{_esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{uri}" alt="{_esc(caption)}">{cap}</figure>'


def _grid(columns: int, headers: list[str], cells: list[str]) -> str:
    heads = "".join(f'<div class="colhead">{_esc(h)}</div>' for h in headers)
    style = f"grid-template-columns: repeat({columns}, minmax(0, {DISPLAY_WIDTH}px));"
    return f'<div class="grid" style="{style}">{heads}{"".join(cells)}</div>'


def _metrics_section(ev: Evaluation) -> str:
    from mgdepth.baselines import BASELINE_LABELS

    depth_rows = [("mgdepth", "model", ev.depth["model"])]
    depth_rows += [
        (BASELINE_LABELS[k], "baseline", ev.depth[k]) for k in ("constant", "layout") if k in ev.depth
    ]
    traj_rows = [("mgdepth PoseNet", "model", ev.trajectory["model"])]
    if "refined" in ev.trajectory:
        traj_rows.append(
            (f"mgdepth PoseNet + refinement ({ev.refine_steps} steps)", "model", ev.trajectory["refined"])
        )
    traj_rows.append((BASELINE_LABELS["straight"], "baseline", ev.trajectory["straight"]))
    length = _path_length(ev.gt_poses)
    return (
        '<section id="metrics"><h2>Metrics beside the baselines</h2>'
        f"<h3>Depth: {len(ev.depth_names)} held-out test frames</h3>"
        + _table(DEPTH_COLUMNS, depth_rows)
        + '<p class="caption">The seven standard depth metrics, each prediction median-scaled to its ground '
        "truth and evaluated where 1e-3 &lt; depth &lt; 80 m; the baselines are a constant depth and the "
        "per-pixel median depth of the training frames (the street's average layout), so beating the "
        "latter means depth is read from each image's geometry.</p>"
        + _class_table(ev)
        + f"<h3>Trajectory: sequence {_esc(ev.sequence)}, {len(ev.gt_poses)} frames, {length:.0f} m</h3>"
        + _table(TRAJ_COLUMNS, traj_rows)
        + '<p class="caption">KITTI drift t_err and r_err (scale-aligned, sub-sequences of 100–800 m) '
        "and the absolute trajectory error after a Sim(3) alignment, against a constant-velocity "
        "straight line of the same number of frames aligned the same way. PoseNet: its frame-to-frame "
        "poses chained (the paper's odometry); + refinement: each of those poses then moved by gradient "
        "steps on the photometric error of Eq. (4) against the DepthNet's depth (not in the paper; "
        "docs/method.md).</p>"
        + (
            '<ul class="notes">' + "".join(f"<li>{_esc(n)}</li>" for n in ev.notes) + "</ul>"
            if ev.notes
            else ""
        )
        + "</section>"
    )


def _class_table(ev: Evaluation) -> str:
    """Abs Rel and δ<1.25 of the model and the baselines on the pixels of each class group."""
    if not ev.depth_by_class:
        return ""
    sources = [("mgdepth", "model"), ("constant depth", "constant"), ("average layout", "layout")]
    sources = [(label, key) for label, key in sources if key in ev.depth_by_class]
    groups = list(ev.depth_by_class["model"])
    head = "".join(f"<th>{_esc(label)} Abs Rel</th><th>δ&lt;1.25</th>" for label, _ in sources)
    body = []
    for g in groups:
        cells = []
        for _, key in sources:
            m = ev.depth_by_class[key].get(g, {})
            cells.append(f"<td>{_fmt(m.get('abs_rel'))}</td><td>{_fmt(m.get('a1'))}</td>")
        n = ev.depth_by_class["model"][g]["n_pixels"]
        body.append(f"<tr><td>{_esc(g)}</td><td>{n}</td>{''.join(cells)}</tr>")
    return (
        "<h3>Depth per class (pixels pooled over the test frames)</h3>"
        f"<table><thead><tr><th>class</th><th>pixels</th>{head}</tr></thead><tbody>{''.join(body)}"
        "</tbody></table>"
        '<p class="caption">Each image median-scaled on all its pixels as above, then its pixels split by '
        "the world's class map. A layout prior does well on the ground; cars, poles and trees "
        "(\"objects\") are where depth must be read from the image.</p>"
    )


def _masknet_tables(ev: Evaluation) -> str:
    mn = ev.masknet
    if mn is None:
        return ""
    labels = {
        "out_of_view": "out of view in the source",
        "occluded": "occluded in the source",
        "moving": "on moving cars",
        "visible_static": "visible and static",
    }
    rows = []
    for key, label in labels.items():
        c = mn.coverage[key]
        kept = _fmt(c.get("kept")) if "kept" in c else ""
        rows.append(
            f"<tr><td>{label}</td><td>{c['n_pixels']}</td><td>{_fmt(c['masked'])}</td><td>{kept}</td></tr>"
        )
    html = (
        f"<h3>What MaskNet masks: {mn.n_pairs} held-out target/source pairs, true depth and poses</h3>"
        "<table><thead><tr><th>target pixels</th><th>pixels</th><th>masked (M ≤ θ)</th>"
        f"<th>kept (M &gt; θ)</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )
    d = mn.discriminator
    if d:
        html += (
            "<h3>Discriminator on the same pairs</h3><table><thead><tr><th>inputs</th><th>accuracy</th>"
            "<th>on real</th><th>on fake</th></tr></thead><tbody>"
            f"<tr><td>as trained</td><td>{_fmt(d['accuracy'])}</td><td>{_fmt(d['real_accuracy'])}</td>"
            f"<td>{_fmt(d['fake_accuracy'])}</td></tr>"
            f"<tr><td>out-of-view border zeroed in both</td><td>{_fmt(d['accuracy_no_border'])}</td>"
            f"<td>{_fmt(d['real_accuracy_no_border'])}</td><td>{_fmt(d['fake_accuracy_no_border'])}</td></tr>"
            "</tbody></table>"
            '<p class="caption">A discriminator that separates real from fake by the black border of the '
            "warp rather than by the reconstruction loses accuracy when the border is removed from both: "
            "the gap between the two rows is the shortcut.</p>"
        )
    if mn.example is not None:
        m, cat = mn.example
        legend = np.zeros((*m.shape, 3), np.float32)
        legend[cat.visible_static] = (0.75, 0.75, 0.75)
        legend[cat.out_of_view] = (0.85, 0.2, 0.2)
        legend[cat.occluded] = (0.95, 0.75, 0.1)
        legend[cat.moving] = (0.2, 0.4, 0.9)
        html += _grid(
            2,
            ["MaskNet mask M", "True categories"],
            [
                _picture(png_data_uri(m), "white = kept"),
                _picture(png_data_uri(legend), "red: out of view, yellow: occluded, blue: moving"),
            ],
        )
    return html


def _depth_section(ev: Evaluation) -> str:
    cells = []
    for name, image, pred, gt in ev.examples:
        top = _top_disparity(gt)
        cells += [
            _picture(png_data_uri(image), name),
            _picture(png_data_uri(colour_depth(pred, top)), "predicted"),
            _picture(png_data_uri(colour_depth(gt, top)), "ground truth"),
        ]
    return (
        '<section id="depth"><h2>Depth on held-out frames</h2>'
        + _grid(3, ["Test image", "Predicted depth", "True depth"], cells)
        + '<p class="caption">Held-out test images beside the predicted and the rendered true depth, '
        "shown as inverse depth (bright = near, black = far or sky) with the prediction median-scaled "
        "to the truth and both on one colour scale.</p></section>"
    )


def _mask_section(ev: Evaluation) -> str:
    m = ev.masks
    if m is None:
        return (
            '<section id="masks"><h2>MaskNet and Boolean mask processing</h2>'
            '<p class="caption">This model has no MaskNet, so there are no masks to show.</p></section>'
        )
    rows4, rows3 = [], []
    for s in range(m.masks.shape[0]):
        label = f"source {s + 1}"
        rows4 += [
            _picture(png_data_uri(m.synthesized[s]), f"Î_s from {label}"),
            _picture(png_data_uri(m.target), "I_t"),
            _picture(png_data_uri(m.float_masked_target[s]), "M · I_t"),
            _picture(png_data_uri(m.masked_target[s]), "M_b · I_t"),
        ]
        rows3 += [
            _picture(png_data_uri(m.masks[s]), f"M ({label})"),
            _picture(png_data_uri(m.boolean_masks[s].astype(np.float32)), f"M_b = M > {m.theta:g}"),
            _picture(png_data_uri(m.masked_synthesized[s]), "M_b · Î_s"),
            _picture(png_data_uri(m.sources[s]), f"I_s ({label})"),
        ]
    return (
        '<section id="masks"><h2>MaskNet and Boolean mask processing (Fig. 4 and 5)</h2>'
        f"<h3>Snippet centred at {_esc(ev.mask_frame)}</h3>"
        + _grid(
            4, ["Synthesized target", "Real target", "FMP-processed target", "BMP-processed target"], rows4
        )
        + '<p class="caption">As the paper\'s Fig. 5: the target synthesized from each source by depth and '
        "pose (Eq. 3), the real target, the target multiplied by the float mask (FMP, Eq. 16), which only "
        "dims it, and by the Boolean mask (BMP, Eq. 13), which blanks the same unreconstructed regions the "
        "synthesized image has.</p>"
        + _grid(4, ["MaskNet mask", "Boolean mask", "Discriminator fake input", "Source image"], rows3)
        + '<p class="caption">As the paper\'s Fig. 4: the MaskNet mask (white = explainable), its Boolean '
        "version (Eq. 12), the masked synthesized image the discriminator sees as fake (Eq. 14; the "
        "BMP-processed target above is its real input) and the source it was warped from.</p>"
        + _masknet_tables(ev)
        + "</section>"
    )


def _trajectory_section(ev: Evaluation) -> str:
    uri = trajectory_figure(ev.gt_poses, ev.aligned, f"Sequence {ev.sequence}: top view")
    return (
        '<section id="trajectory"><h2>Trajectory</h2>'
        f'<img class="plot" src="{uri}" alt="trajectory top view">'
        '<p class="caption">Top view (x–z plane, as the paper\'s Fig. 7) of the full predicted trajectory, '
        "chained from PoseNet's frame-to-frame poses (and, where shown, those poses after the photometric "
        "refinement) and Sim(3)-aligned to the ground truth, with the straight-line baseline.</p></section>"
    )


def _training_section(run_dir: Path) -> str:
    train, val = read_training_log(run_dir)
    uri = loss_figure(train, val)
    if uri is None:
        body = '<p class="caption">This run folder has no training log (metrics.jsonl), so no curves.</p>'
    else:
        last = train[-1]["step"] if train else val[-1]["step"]
        body = (
            f'<img class="plot" src="{uri}" alt="loss curves">'
            f'<p class="caption">Loss terms logged during training up to step {last} (metrics.jsonl; faint: '
            "as logged, solid: running mean): the total generator loss of Eq. (1), its terms L_rec, "
            "L_smooth, L_scale, L_mask and L_GAN (with the discriminator's loss), and the validation "
            "photometric error and Abs Rel.</p>"
        )
    return f'<section id="training"><h2>Training curves</h2>{body}</section>'


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted keys, for the key/value list."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _details_section(ev: Evaluation, info: dict[str, Any]) -> str:
    rows = {
        "checkpoint": ev.checkpoint,
        "step": ev.step if ev.step is not None else "n/a",
        **{k: v for k, v in ev.model_info.items()},
        "evaluated on": ev.data_description,
        "evaluation time": f"{ev.seconds:.1f} s",
    }
    timings = info.get("timings") or {}
    extra = _flatten({k: v for k, v in info.items() if k != "timings"})
    kv = "".join(f"<dt>{_esc(k)}</dt><dd>{_esc(v)}</dd>" for k, v in {**rows, **extra}.items())
    timing_table = ""
    if timings:
        cells = "".join(f"<tr><td>{_esc(k)}</td><td>{v:.1f} s</td></tr>" for k, v in timings.items())
        timing_table = (
            "<h3>Stage timings</h3><table><thead><tr><th>Stage</th><th>Wall clock</th></tr></thead>"
            f"<tbody>{cells}</tbody></table>"
        )
    return f'<section id="details"><h2>Run details</h2><dl class="kv">{kv}</dl>{timing_table}</section>'


def render_html(ev: Evaluation, run_dir: Path, info: dict[str, Any] | None = None) -> str:
    """The whole report as one HTML string (no external resources)."""
    info = dict(info or {})
    summary = json.dumps({**ev.summary(), **info}, sort_keys=True, default=str).replace("</", "<\\/")
    created = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    title = f"mgdepth report: {run_dir.name or run_dir}"
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<style>{CSS}</style></head><body>"
        f"<header><h1>{_esc(title)}</h1><p>{_esc(ev.model_info['depth_encoder'])} DepthNet at "
        f"{ev.model_info['width']}×{ev.model_info['height']}, checkpoint {_esc(ev.checkpoint)} "
        f"(step {_esc(ev.step if ev.step is not None else 'n/a')}), evaluated on "
        f"{_esc(ev.data_description)}; {created}</p></header><main>"
        + _metrics_section(ev)
        + _depth_section(ev)
        + _mask_section(ev)
        + _trajectory_section(ev)
        + _training_section(run_dir)
        + _details_section(ev, info)
        + f'<script type="application/json" id="metrics-data">{summary}</script>'
        + "</main></body></html>\n"
    )


# --------------------------------------------------------------------------- writing


def write_outputs(
    ev: Evaluation, run_dir: Path, html_path: Path, json_path: Path, info: dict[str, Any] | None = None
) -> None:
    """Write ``report.html`` and ``metrics.json`` atomically."""
    from mgdepth.io import atomic_write_json, atomic_write_text

    info = dict(info or {})
    atomic_write_json(json_path, {**ev.summary(), **info})
    atomic_write_text(html_path, render_html(ev, run_dir, info))


def report_paths(run_dir: Path, out: str | Path | None) -> tuple[Path, Path]:
    """(report.html, metrics.json): RUN_DIR's by default; ``out`` FILE.html puts FILE.json beside it."""
    html_path = Path(out) if out is not None else run_dir / REPORT_FILE
    if html_path.suffix.lower() not in (".html", ".htm"):
        raise MgdepthError(f"--out {html_path} must end in .html (the metrics go beside it as .json)")
    return html_path, (run_dir / SUMMARY_FILE if out is None else html_path.with_suffix(".json"))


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
    import tempfile

    from mgdepth.api import load_model
    from mgdepth.train.checkpoint import resolve_checkpoint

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
            from mgdepth.demo import render_held_out_world

            problem = run_data_problem(run_dir)
            if problem:
                stage(f"{problem}: evaluating on a rendered held-out world instead")
            else:
                stage("render held-out world")
            data = render_held_out_world(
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


def format_summary(ev: Evaluation) -> str:
    """Plain-text tables for the terminal: depth (papers' layout) and trajectory."""
    from mgdepth.evaluation.depth import format_depth_table

    names = {"model": "mgdepth", "constant": "constant depth", "layout": "average layout",
             "refined": "mgdepth + refinement"}
    width = max(len(n) for n in names.values())
    names = {k: v.ljust(width) for k, v in names.items()}  # one name width: the columns line up
    tables = [
        format_depth_table(ev.depth[k], names[k]) for k in ("model", "constant", "layout") if k in ev.depth
    ]
    lines = [tables[0]] + [t.splitlines()[-1] for t in tables[1:]]
    traj = [f"{'trajectory':<{width}} {'t_err %':>8} {'r_err °/100m':>13} {'ATE m':>8}"]
    rows = (("model", "mgdepth"), ("refined", "mgdepth + refinement"), ("straight", "straight line"))
    for key, label in rows:
        if key not in ev.trajectory:
            continue
        t = ev.trajectory[key]
        traj.append(
            f"{label:<{width}} {_fmt(t['t_err'], 2):>8} {_fmt(t['r_err'], 2):>13} {_fmt(t['ate'], 2):>8}"
        )
    text = "\n".join(lines) + "\n\n" + "\n".join(traj)
    if ev.depth_by_class:
        bc = ev.depth_by_class
        keys = [k for k in ("model", "constant", "layout") if k in bc]
        row = [f"{'abs rel per class':<{width}}"] + [f"{k.replace('model', 'mgdepth'):>9}" for k in keys]
        out = [" ".join(row)]
        for g in bc["model"]:
            vals = [f"{_fmt(bc[k].get(g, {}).get('abs_rel')):>9}" for k in keys]
            out.append(" ".join([f"{g:<{width}}", *vals]))
        text += "\n\n" + "\n".join(out)
    if ev.masknet is not None:
        c, d = ev.masknet.coverage, ev.masknet.discriminator
        text += (
            f"\n\nMaskNet (M <= theta): out of view {_fmt(c['out_of_view']['masked'])}, occluded "
            f"{_fmt(c['occluded']['masked'])}, moving {_fmt(c['moving']['masked'])}; visible static kept "
            f"{_fmt(c['visible_static'].get('kept'))}"
        )
        if d:
            text += (
                f"\ndiscriminator accuracy {_fmt(d['accuracy'])}, "
                f"border removed {_fmt(d['accuracy_no_border'])}"
            )
    return text


__all__ = [
    "EvalData",
    "Evaluation",
    "REPORT_FILE",
    "SUMMARY_FILE",
    "eval_data_in",
    "evaluate",
    "evaluate_run",
    "format_summary",
    "render_html",
    "report_paths",
    "run_data",
    "write_outputs",
]
