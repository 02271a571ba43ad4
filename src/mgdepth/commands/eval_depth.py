"""`mgdepth eval-depth`: single-image depth metrics on KITTI (Eigen split), Make3D Test134 or any
prepared-format folder with depth/*.npy, from a checkpoint or from saved predictions.

Saved predictions (``--save-predictions`` / ``--predictions``) are an ``.npz`` without pickles:
``depth`` float32 (N,H,W), ``names`` str (N,), and ``hw`` int32 (N,2), each prediction's own size:
predictions of different sizes are stored top-left in the (N, max H, max W) array, zero-padded.
``--predictions`` also reads a bare ``.npy`` of N maps in the test set's order, with
``--predictions-hold disparity`` (monodepth2's ``--ext_disp_to_eval`` / ``--save_pred_disps`` file) or
``depth`` (SC-SfMLearner's ``test_disp.py`` ``predictions.npy``).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mgdepth.commands.paths import MAX_ARRAY_FILE_BYTES, MAX_MODEL_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, INPUT_FILE, INPUT_FOLDER, OUTPUT_FILE

if TYPE_CHECKING:
    from mgdepth.evaluation.samples import DepthSample

NAME = "eval-depth"
RESIZE_MODES = ("disparity", "depth", "sc-sfmlearner")
HELP = "evaluate single-image depth (KITTI Eigen, Make3D, prepared folders) from a checkpoint or predictions"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_source_arguments(parser)
    _add_data_arguments(parser)
    _add_protocol_arguments(parser)
    _add_camera_height_scaling_arguments(parser)
    _add_output_arguments(parser)


def _add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """The model or the saved predictions."""
    src = parser.add_mutually_exclusive_group(required=True)
    declare(
        src.add_argument(
            "--checkpoint", type=Path, help="model checkpoint to predict with (mgdepth.api.load_model)"
        ),
        INPUT_ANY, max_bytes=MAX_MODEL_BYTES, fmt="safetensors",
    )
    declare(
        src.add_argument(
            "--predictions",
            type=Path,
            metavar="FILE",
            help="saved predictions to evaluate instead: mgdepth's .npz (--save-predictions), or an .npy of "
            "N maps in the test set's order (monodepth2's disparities, SC-SfMLearner's predictions.npy) with "
            "--predictions-hold",
        ),
        INPUT_FILE, max_bytes=MAX_ARRAY_FILE_BYTES, fmt="npy-npz",
    )
    parser.add_argument(
        "--predictions-hold",
        choices=("disparity", "depth"),
        default=None,
        help="what an .npy --predictions file holds: disparity (monodepth2's --ext_disp_to_eval / "
        "disps_eigen_split.npy) or depth (SC-SfMLearner's predictions.npy); required for .npy",
    )


def _add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """The test data and its ground truth."""
    declare(
        parser.add_argument(
            "--data",
            required=True,
            type=Path,
            help="kitti: KITTI raw root; make3d: folder with Test134; generic: a prepared-format folder",
        ),
        INPUT_FOLDER, root=True,
    )
    declare(
        parser.add_argument(
            "--split",
            type=Path,
            default=None,
            help="kitti: test list ('<date>/<drive> <frame> l' a line, e.g. the Eigen test_files.txt); "
            "generic: scene list (default DATA/test.txt, else DATA/val.txt)",
        ),
        INPUT_FILE, fmt="text",
    )
    declare(
        parser.add_argument(
            "--gt-depth",
            type=Path,
            default=None,
            metavar="FILE.npz",
            help="kitti: ground truth in split order (default: projected from the velodyne scans)",
        ),
        INPUT_FILE, max_bytes=MAX_ARRAY_FILE_BYTES, fmt="zip",
    )
    parser.add_argument(
        "--velodyne-depth",
        choices=("lidar-x", "camera-z"),
        default="lidar-x",
        help="kitti without --gt-depth: what the projected ground truth stores, the velodyne forward "
        "coordinate (default, as monodepth2's export_gt_depth.py) or the camera z",
    )
    parser.add_argument(
        "--allow-pickle",
        action="store_true",
        help="kitti: accept a --gt-depth file that needs unpickling (monodepth2's export_gt_depth.py "
        "gt_depths.npz); unpickling can run code from the file, so only for files you trust",
    )


def _add_protocol_arguments(parser: argparse.ArgumentParser) -> None:
    """The protocol: crop, scaling, resizing."""
    parser.add_argument("--protocol", choices=("kitti", "make3d", "generic"), default="kitti")
    parser.add_argument(
        "--crop", choices=("garg", "eigen", "none"), default="garg", help="kitti crop (default garg)"
    )
    parser.add_argument(
        "--no-median-scaling", action="store_true", help="evaluate metric-scale predictions as is"
    )
    parser.add_argument(
        "--resize",
        choices=RESIZE_MODES,
        default="disparity",
        help="kitti/generic: how a prediction is resized (bilinear) to the ground-truth size: as "
        "disparity, 1/depth (default; monodepth2's evaluate_depth.py), as depth (SfMLearner), or "
        "sc-sfmlearner (disparity with the 1e-6 that SC-SfMLearner's eval_depth.py adds before each "
        "inversion)",
    )


def _add_camera_height_scaling_arguments(parser: argparse.ArgumentParser) -> None:
    """--scaling camera-height: the road plane's scale."""
    parser.add_argument(
        "--scaling",
        choices=("median", "camera-height", "none"),
        default=None,
        help="median: per-image median(gt)/median(pred) (default); camera-height: the scale the road "
        "plane of each prediction gives for --camera-height (kitti, generic; reports its error against "
        "the median ratio); none: as is (= --no-median-scaling)",
    )
    parser.add_argument(
        "--camera-height", type=float, default=1.65, metavar="METRES",
        help="with --scaling camera-height: the camera's height above the road (default 1.65, KITTI's)",
    )
    parser.add_argument(
        "--scale-per", choices=("sequence", "frame"), default="sequence",
        help="with --scaling camera-height: a running scale per scene/drive, as predict-depth writes it "
        "(default), or each frame's own",
    )
    parser.add_argument(
        "--sequence-scale", choices=("road", "parallax"), default="road",
        help="with --scaling camera-height --scale-per sequence: road (default): the running road-plane "
        "scale; parallax: the parallax scale of each scene's metric trajectory, as predict-depth "
        "--sequence-scale parallax writes it (generic protocol, --checkpoint, consecutive test frames; "
        "measured with --camera-pitch)",
    )
    from mgdepth.commands.camera_options import add_parallax_refine_argument, add_plane_fit_arguments

    add_parallax_refine_argument(parser)
    add_plane_fit_arguments(parser, "with --scaling camera-height")


def _add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """Depth range, outputs, batching and device."""
    parser.add_argument(
        "--min-depth", type=float, default=1e-3, help="lower depth bound in metres (default 1e-3)"
    )
    parser.add_argument(
        "--max-depth", type=float, default=None, help="depth cap in metres (default 80; 70 for make3d)"
    )
    declare(
        parser.add_argument(
            "--json", type=Path, default=None, metavar="OUT.json", help="write the figures as JSON"
        ),
        OUTPUT_FILE,
    )
    declare(
        parser.add_argument("--save-predictions", type=Path, default=None, metavar="OUT.npz"),
        OUTPUT_FILE,
    )
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")


# --------------------------------------------------------------------------- scoring


def _score_all(samples, args: argparse.Namespace, score) -> None:
    """Every (sample, prediction) through ``score(sample, pred)``, which returns the prediction as it was
    scored; with ``--save-predictions`` those are saved, in sample order, after the last one."""
    from tqdm import tqdm

    from mgdepth.evaluation.predictions import predictions_for, save_predictions

    kept_names, kept_depths = [], []
    total = len(samples) if isinstance(samples, list) else None
    pairs = predictions_for(
        samples, args.predictions, args.predictions_hold, args.protocol, args.checkpoint, args.device,
        args.batch_size,
    )
    pairs = tqdm(pairs, total=total, unit="img", disable=None, leave=False)
    for sample, pred in pairs:
        pred = score(sample, pred)
        if args.save_predictions is not None:
            kept_names.append(sample.name)
            kept_depths.append(pred)
    if args.save_predictions is not None:
        save_predictions(args.save_predictions, kept_names, kept_depths)
        print(f"wrote {args.save_predictions}")


# --------------------------------------------------------------------------- command


def build_samples(args: argparse.Namespace) -> Iterable[DepthSample]:
    from mgdepth.commands.inputs import depth_samples

    return depth_samples(
        args.protocol, args.data, args.split, args.gt_depth, args.allow_pickle, args.velodyne_depth
    )


def run(args: argparse.Namespace) -> int:
    from mgdepth.evaluation.depth import DEFAULT_MAX_DEPTH, aggregate

    if args.save_predictions is not None and args.checkpoint is None:
        raise MgdepthError("--save-predictions needs --checkpoint (the predictions file is already saved)")
    scaling = resolve_scaling(args)
    if scaling == "camera-height":
        return run_camera_height(args)
    median_scaling = scaling == "median"
    max_depth = DEFAULT_MAX_DEPTH[args.protocol] if args.max_depth is None else args.max_depth
    per_image, by_class_inputs = _score_median(args, median_scaling, max_depth)
    summary = aggregate(per_image)
    scales, breakdowns = _print_results(args, summary, per_image, by_class_inputs, median_scaling, max_depth)
    if args.json:
        _write_json(args, summary, per_image, breakdowns, scales, median_scaling, max_depth)
    return 0


def _score_median(
    args: argparse.Namespace, median_scaling: bool, max_depth: float
) -> tuple[list[dict], tuple[list, list, list] | None]:
    """(per-image metrics, the (predictions, ground truths, class maps) kept for the per-class and
    per-distance breakdown: generic protocol, data with class maps, i.e. small prepared worlds; else None)."""
    from mgdepth.evaluation.depth import evaluate_depth_pair, sc_sfmlearner_resize

    samples = build_samples(args)
    per_image = []
    by_class_inputs: tuple[list, list, list] | None = None
    if args.protocol == "generic" and median_scaling and all(s.load_classes is not None for s in samples):
        by_class_inputs = ([], [], [])

    def score(sample, pred):
        gt = sample.load_gt()
        if args.resize == "sc-sfmlearner" and args.protocol != "make3d":
            pred = sc_sfmlearner_resize(pred, gt.shape)
        try:
            metrics = evaluate_depth_pair(
                pred,
                gt,
                args.protocol,
                args.crop,
                median_scaling,
                args.min_depth,
                max_depth,
                resize="inverse" if args.resize == "disparity" else "depth",
            )
        except MgdepthError as err:
            raise MgdepthError(f"image {sample.name}: {err}") from err
        per_image.append({"name": sample.name, **metrics})
        if by_class_inputs is not None:
            for kept, value in zip(by_class_inputs, (pred, gt, sample.load_classes()), strict=True):
                kept.append(value)
        return pred

    _score_all(samples, args, score)
    return per_image, by_class_inputs


def _print_results(
    args: argparse.Namespace, summary: dict, per_image: list[dict], by_class_inputs, median_scaling: bool,
    max_depth: float,
) -> tuple[dict | None, dict]:
    """Print the tables; returns (the median scaling ratios' statistics, the breakdowns)."""
    from mgdepth.evaluation.depth import format_depth_table, scale_statistics
    from mgdepth.evaluation.depth_classes import folder_depth_breakdowns, format_class_table
    from mgdepth.evaluation.object_contrast import format_contrast_table

    label = {
        "kitti": f"KITTI ({args.crop} crop, cap {max_depth:g} m)",
        "make3d": f"Make3D (C1, cap {max_depth:g} m)",
        "generic": f"{args.data.name} (cap {max_depth:g} m)",
    }[args.protocol]
    print(format_depth_table(summary, name=label))
    scales = scale_statistics([m["scale"] for m in per_image]) if median_scaling else None
    if scales:
        med, spread = scales["median"], scales["std_over_median"]
        print(f"median scaling ratios: median {med:.3f}, std/median {spread:.3f}")
    print(f"{len(per_image)} images")
    breakdowns = {}
    if by_class_inputs is not None:
        breakdowns = folder_depth_breakdowns(*by_class_inputs, args.data, max_depth)
        print(format_class_table(breakdowns["by_class"]))
        print(format_class_table(breakdowns["by_distance"], label="true distance"))
        if breakdowns["object_contrast"].get("model"):
            print("objects against their surround: visible = recovers >= half the true depth step")
            print(format_contrast_table(breakdowns["object_contrast"]))
    return scales, breakdowns


def _write_json(
    args: argparse.Namespace, summary: dict, per_image: list[dict], breakdowns: dict, scales: dict | None,
    median_scaling: bool, max_depth: float,
) -> None:
    from mgdepth.io import atomic_write_json

    atomic_write_json(
        args.json,
        {
            **summary,
            "protocol": args.protocol,
            "crop": args.crop
            if args.protocol == "kitti"
            else ("central 21 gt rows" if args.protocol == "make3d" else "none"),
            "median_scaling": median_scaling,
            "resize": args.resize,
            "min_depth": args.min_depth,
            "max_depth": max_depth,
            "rmse_log_base": "10" if args.protocol == "make3d" else "e",
            "n_images": len(per_image),
            "scale_ratios": scales,
            "data": str(args.data),
            "source": str(args.checkpoint or args.predictions),
            **breakdowns,
            "per_image": per_image,
        },
    )
    print(f"wrote {args.json}")


# --------------------------------------------------------------------------- camera-height scaling


def resolve_scaling(args: argparse.Namespace) -> str:
    scaling = getattr(args, "scaling", None)
    if scaling is None:
        return "none" if args.no_median_scaling else "median"
    if args.no_median_scaling and scaling != "none":
        raise MgdepthError(f"--no-median-scaling contradicts --scaling {scaling}; give one of them.")
    return scaling


def parallax_sequence_scales(samples: list, args: argparse.Namespace) -> dict[str, float]:
    """``--sequence-scale parallax``: each scene's ``parallax_depth_scale`` from the metric trajectory
    of its test frames (which must be consecutive frames of one camera)."""
    from mgdepth.commands.camera_options import parallax_refine_steps, plane_fit_options
    from mgdepth.evaluation.camera_height import sequence_of
    from mgdepth.evaluation.predictions import load_depth_model
    from mgdepth.inference.metric_trajectory import parallax_scale

    if args.scale_per != "sequence" or args.protocol != "generic" or args.checkpoint is None:
        raise MgdepthError(
            "--sequence-scale parallax needs --scale-per sequence, --protocol generic (scenes of "
            "consecutive frames) and --checkpoint (the model's PoseNet and depth run over each scene)."
        )
    scenes: dict[str, list] = {}
    for sample in samples:
        scenes.setdefault(sequence_of(sample.name, args.protocol), []).append(sample)
    model = load_depth_model(args.checkpoint, args.device)
    scales = {}
    for scene, members in scenes.items():
        stems = [m.name.rsplit("/", 1)[-1] for m in members]
        if not all(s.isdigit() for s in stems) or np.any(np.diff([int(s) for s in stems]) != 1):
            raise MgdepthError(
                f"--sequence-scale parallax: the test frames of {scene} are not consecutive numbered "
                "frames; it needs the whole video of each scene."
            )
        K, _ = members[0].load_intrinsics()  # at the images' own size
        parallax = parallax_scale(
            model, (m.load_image() for m in members), K, args.camera_height, batch_size=args.batch_size,
            refine_steps=parallax_refine_steps(args), fit_options=plane_fit_options(args),
        )
        if parallax.scale is not None:
            scales[scene] = parallax.scale
        else:
            print(f"{scene}: no step's length could be searched (a camera at rest?): road-plane scale kept")
    return scales


def run_camera_height(args: argparse.Namespace) -> int:
    """eval-depth with each prediction scaled by its road plane (mgdepth.evaluation.camera_height)."""
    from mgdepth.camera.intrinsics import resize_intrinsics
    from mgdepth.evaluation.camera_height import CameraHeightEvaluation, format_summary
    from mgdepth.evaluation.depth import DEFAULT_MAX_DEPTH, format_depth_table

    if args.protocol == "make3d":
        raise MgdepthError(
            "--scaling camera-height needs each image's intrinsics and a road; Make3D has neither "
            "(use --protocol kitti or generic)."
        )
    max_depth = DEFAULT_MAX_DEPTH[args.protocol] if args.max_depth is None else args.max_depth
    from mgdepth.commands.camera_options import describe_plane_fit, plane_fit_options

    samples = build_samples(args)
    sequence_scales = None
    if args.sequence_scale == "parallax":
        samples = list(samples)
        sequence_scales = parallax_sequence_scales(samples, args)
    ev = CameraHeightEvaluation(
        args.camera_height, args.scale_per, args.protocol, plane_fit_options(args), sequence_scales
    )

    def score(sample, pred):
        K, hw = sample.load_intrinsics()
        K = resize_intrinsics(K, hw, pred.shape[-2:]) if tuple(pred.shape[-2:]) != tuple(hw) else K
        try:
            ev.add(
                sample.name, np.asarray(pred).squeeze(), sample.load_gt(), K, protocol=args.protocol,
                crop=args.crop, min_depth=args.min_depth, max_depth=max_depth,
            )
        except MgdepthError as err:
            raise MgdepthError(f"image {sample.name}: {err}") from err
        return pred

    _score_all(samples, args, score)
    summary = ev.summary()
    print(format_depth_table(summary["metrics"], name=f"camera height {args.camera_height:g} m"))
    print(describe_plane_fit(ev.fit_options))
    print(format_depth_table(summary["median_scaled_same_images"], name="median-scaled, same images"))
    print(format_summary(summary))
    if args.json:
        _write_camera_height_json(args, summary, ev, max_depth)
    return 0


def _write_camera_height_json(args: argparse.Namespace, summary: dict, ev, max_depth: float) -> None:
    from mgdepth.io import atomic_write_json

    atomic_write_json(
        args.json,
        {
            **summary["metrics"],
            "scaling": "camera-height",
            **summary,
            "protocol": args.protocol,
            "crop": args.crop if args.protocol == "kitti" else "none",
            "min_depth": args.min_depth,
            "max_depth": max_depth,
            "data": str(args.data),
            "source": str(args.checkpoint or args.predictions),
            "per_image": ev.per_image,
            "refused": ev.refused,
        },
    )
    print(f"wrote {args.json}")

