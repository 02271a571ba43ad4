"""`mgdepth predict-trajectory`: a camera trajectory from a prepared scene, a folder of frames or a video.

The PoseNet's snippet estimates are combined into consecutive transforms and chained without any
rescaling (mgdepth.api, docs/inference.md). Output: KITTI (12 numbers a line, one line a kept frame, as
evo and kitti-odom-eval read), ``kitti-indexed`` (13: the input frame index first, which kitti-odom-eval
and mgdepth eval-pose match to the ground truth when ``--every`` skips frames) or TUM (timestamp from a
KITTI ``times.txt`` given with ``--times``, else input frame index / ``--rate``, the video's fps by
default, 1 without either), and optionally a top-view plot against the ground truth (the scene's
``poses.txt`` or ``--gt``), the prediction scale-aligned to it for display.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mgdepth.commands import add_checkpoint_argument, checkpoint_or_shipped, warn_if_shipped
from mgdepth.commands.inputs import FrameSequence, open_sequence, subsample
from mgdepth.commands.paths import MAX_MEDIA_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, INPUT_FILE, OUTPUT_FILE

NAME = "predict-trajectory"
HELP = "predict the camera trajectory of a prepared scene, a folder of frames or a video (KITTI/TUM poses)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_input_arguments(parser)
    _add_format_arguments(parser)
    _add_plot_arguments(parser)
    _add_pose_arguments(parser)
    from mgdepth.commands import trajectory_metric

    trajectory_metric.add_arguments(parser)  # --camera-height and the camera's sources
    _add_run_arguments(parser)


def _add_input_arguments(parser: argparse.ArgumentParser) -> None:
    """The input sequence, the checkpoint and the output file."""
    declare(
        parser.add_argument(
            "input",
            type=Path,
            metavar="SEQUENCE|VIDEO",
            help="prepared scene folder (frames and cam.txt), folder of frames, or video file",
        ),
        INPUT_ANY, max_bytes=MAX_MEDIA_BYTES, fmt="media",
    )
    add_checkpoint_argument(parser)
    declare(
        parser.add_argument(
            "--out",
            type=Path,
            default=None,
            metavar="FILE",
            help="trajectory file (default ./<input name>_<format>.txt)",
        ),
        OUTPUT_FILE,
    )


def _add_format_arguments(parser: argparse.ArgumentParser) -> None:
    """The trajectory file's format and its time stamps."""
    parser.add_argument(
        "--format",
        choices=("kitti", "kitti-indexed", "tum"),
        default="kitti",
        help="kitti: 12 numbers a line (evo, kitti-odom-eval; default); kitti-indexed: the input frame "
        "index first (13 columns: kitti-odom-eval and mgdepth eval-pose match skipped frames by it); "
        "tum: timestamp tx ty tz qx qy qz qw",
    )
    declare(
        parser.add_argument(
            "--times",
            type=Path,
            default=None,
            metavar="TIMES_TXT",
            help="tum: KITTI times.txt, one stamp a line for every input frame (sequences/NN/times.txt)",
        ),
        INPUT_FILE, fmt="text",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="HZ",
        help="tum without --times: input frames per second, stamp = frame index / rate (default: the "
        "video's fps, else 1, the frame index)",
    )


def _add_plot_arguments(parser: argparse.ArgumentParser) -> None:
    """Frame subsampling and the top view against the ground truth."""
    declare(
        parser.add_argument(
            "--plot", type=Path, default=None, metavar="OUT.png", help="write an x-z top view"
        ),
        OUTPUT_FILE,
    )
    parser.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th input frame")
    declare(
        parser.add_argument(
            "--gt",
            type=Path,
            default=None,
            metavar="GT_POSES",
            help="ground truth for the plot (KITTI one pose per input frame, or TUM); default "
            "the scene's poses.txt",
        ),
        INPUT_FILE, fmt="text", parse="mgdepth.poses:read_trajectory",
    )


def _add_pose_arguments(parser: argparse.ArgumentParser) -> None:
    """How the snippets' poses are combined and refined."""
    parser.add_argument(
        "--combine",
        choices=("average", "forward"),
        default="average",
        help="average the forward and inverted backward snippet estimates of each pair "
        "(default) or take the forward one",
    )
    parser.add_argument(
        "--refine-steps",
        type=int,
        default=0,
        metavar="N",
        help="refine each frame-to-frame pose by N gradient steps on the photometric error against the "
        "model's depth (not in the paper; 30 is a good start; default 0 = PoseNet's poses). Needs the "
        "intrinsics: a prepared scene's cam.txt or --intrinsics",
    )


def _add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Batching, device and progress."""
    parser.add_argument("--batch-size", type=int, default=8, help="snippets per network call (default 8)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def frame_stamps(
    indices: np.ndarray, n_input: int, times: np.ndarray | None, rate: float | None, times_path: Path | None,
    rate_source: str = "--rate",
) -> np.ndarray:
    """Seconds of the kept input frames: ``times[index]`` from a times.txt (which must have one stamp
    per input frame), else index / rate, else the index; checked against mgdepth.limits' ranges (a
    frame rate, strictly increasing stamps) after the derivation. ``rate_source`` names the rate."""
    from mgdepth.limits import check_range, check_timestamps

    if times is not None:
        if len(times) != n_input:
            raise MgdepthError(
                f"--times {times_path} has {len(times)} stamps but the input has {n_input} frames; use the "
                "times.txt of the same sequence."
            )
        stamps, source = times[indices], f"--times {times_path}"
    elif rate:
        check_range("frame_rate", rate, rate_source)
        stamps, source = indices / rate, f"{rate_source} {rate:g}"
    else:
        stamps, source = indices.astype(np.float64), "the frame indices"
    check_timestamps(stamps, f"time stamps from {source}:", [f"input frame {i}" for i in indices])
    return stamps


def ground_truth_for_plot(
    gt, gt_path: Path | None, scene_gt: np.ndarray | None, kept: np.ndarray, stamps: np.ndarray, n_input: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """(gt poses, rows of the prediction they match) for the plot, or None without ground truth.
    ``gt`` is the --gt Trajectory (matched by timestamp when it has them, else one pose a frame)."""
    from mgdepth.evaluation.odometry import associate_timestamps

    if gt is None:
        if scene_gt is None:
            return None
        return scene_gt[kept], np.arange(len(kept))
    if gt.timestamps is not None:
        rows, idx = associate_timestamps(gt.timestamps, stamps)
        if len(rows) < 2:
            raise MgdepthError(f"--gt {gt_path}: fewer than 2 timestamps match the predicted frames' times.")
        return gt.poses[idx], rows
    if len(gt) != n_input:
        raise MgdepthError(
            f"--gt {gt_path} has {len(gt)} poses but the input has {n_input} frames; a KITTI ground truth "
            "needs one pose per input frame."
        )
    return gt.poses[kept], np.arange(len(kept))


def plot_prediction_only(path: Path, poses: np.ndarray, title: str) -> None:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mgdepth.io import atomic_write_bytes

    fig = Figure(figsize=(6, 6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    xz = poses[:, [0, 2], 3]
    ax.plot(xz[:, 0], xz[:, 1], "r-", linewidth=1.2, label="Prediction (network scale)")
    ax.plot(xz[0, 0], xz[0, 1], "ko", markersize=5, label="Start")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best")
    ax.set_title(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def write_plot(
    path: Path, poses: np.ndarray, truth: tuple[np.ndarray, np.ndarray] | None, title: str
) -> None:
    from mgdepth.evaluation.odometry import align, anchor
    from mgdepth.evaluation.plots import plot_trajectory_top_view

    if truth is None:
        plot_prediction_only(path, poses, title)
        return
    gt, rows = truth
    gt = anchor(gt)
    pred = anchor(poses[rows])
    try:
        pred, params = align(gt, pred, "scale")
        label = f"Prediction (scale x{params['scale']:.3g})"
    except MgdepthError:  # a prediction that does not move cannot be scaled; show it as is
        label = "Prediction (not scaled)"
    plot_trajectory_top_view(path, gt, pred, title=title, labels=("Ground truth", label))


def check_arguments(args: argparse.Namespace) -> None:
    """Every option checked before the model loads."""
    from mgdepth.commands import trajectory_metric

    if args.every < 1:
        raise MgdepthError(f"--every must be >= 1, got {args.every}")
    if args.batch_size < 1:
        raise MgdepthError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.gt is not None and args.plot is None:
        raise MgdepthError(
            "--gt is only used by --plot; add --plot OUT.png, or evaluate with mgdepth eval-pose."
        )
    if args.refine_steps < 0:
        raise MgdepthError(f"--refine-steps must be >= 0, got {args.refine_steps}")
    if (args.times is not None or args.rate is not None) and args.format != "tum":
        raise MgdepthError("--times and --rate set TUM timestamps; add --format tum.")
    if args.times is not None and args.rate is not None:
        raise MgdepthError("give --times or --rate, not both: the stamps come from one of them.")
    if args.rate is not None:
        from mgdepth.limits import check_range

        check_range("frame_rate", args.rate, "--rate")
    trajectory_metric.check_arguments(args)


def run(args: argparse.Namespace) -> int:
    from mgdepth.inference.model import load_model
    from mgdepth.poses import read_kitti_times, read_trajectory

    check_arguments(args)
    times = read_kitti_times(args.times) if args.times is not None else None
    gt = read_trajectory(args.gt) if args.gt is not None else None  # errors before the slow part
    checkpoint = checkpoint_or_shipped(args.checkpoint)
    warn_if_shipped(checkpoint, "trajectory")
    model = load_model(checkpoint, device=args.device)
    seq = open_sequence(args.input)
    out = args.out or Path(f"{seq.name}_{args.format}.txt")
    _check_derived_outputs(args, out)
    poses, metric, camera, kept, n_input = predict_poses(args, model, seq)
    indices = np.asarray(kept, dtype=np.int64)
    rate_source = "--rate" if args.rate else f"the frame rate of {args.input}"
    stamps = frame_stamps(indices, n_input, times, args.rate or seq.fps, args.times, rate_source)
    write_poses(args, out, poses, indices, stamps, n_input, "in network units" if metric is None else "m")
    if metric is not None:
        print_metric(args, out, metric, camera)
    if args.plot is not None:
        truth = ground_truth_for_plot(gt, args.gt, seq.gt, indices, stamps, n_input)
        write_plot(args.plot, poses, truth, title=seq.name)
        print(f"wrote {args.plot}")
    return 0


def _check_derived_outputs(args: argparse.Namespace, out: Path) -> None:
    """The default --out (./<input name>_<format>.txt, checked like a given one: the working folder may
    be the input's) and the ``<out>_metric.json`` beside it may not alias an input."""
    from mgdepth.safe_paths import check_command_paths, refuse_overwriting

    if args.out is None:
        check_command_paths(NAME, argparse.Namespace(**{**vars(args), "out": out}), ("out", "plot"))
    if args.camera_height is not None:
        given = [p for p in (args.input, args.times, args.gt, args.calibration, args.colmap) if p is not None]
        refuse_overwriting(NAME, [out.with_name(out.stem + "_metric.json")], given)


def predict_poses(args: argparse.Namespace, model, seq: FrameSequence):
    """(poses, the MetricTrajectory or None, the camera or None, indices of the input frames used, input
    frames read) of every ``--every``-th frame, metric with ``--camera-height``; closes ``seq``."""
    from tqdm import tqdm

    from mgdepth.commands import trajectory_metric as tm

    try:
        frames, camera = tm.camera_frames(args, seq.frames, seq.intrinsics, str(args.input))
    except BaseException:
        seq.close()
        raise
    K = camera.K if camera is not None else None
    kept: list[int] = []
    counted = [0]  # input frames read (tqdm does not count when disabled)

    def counting(frames: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
        for frame in frames:
            counted[0] += 1
            yield frame

    bar = tqdm(counting(frames), total=seq.total, unit="frame", desc="predict trajectory",
               disable=args.no_progress or None)
    used = subsample(bar, args.every, kept)
    metric = None
    try:
        if args.camera_height is not None:
            from mgdepth.commands.camera_options import plane_fit_options

            metric = model.predict_metric_trajectory(
                used, K, args.camera_height, translation=args.metric_translation, batch_size=args.batch_size,
                combine=args.combine, refine_steps=args.refine_steps, scale_every=args.scale_every,
                length_trust=tm.length_trust(args), **plane_fit_options(args),
            )
            poses = metric.poses
        else:
            poses = model.predict_trajectory(
                used, batch_size=args.batch_size, combine=args.combine, refine_steps=args.refine_steps,
                intrinsics=K,
            )
    finally:
        bar.close()
        seq.close()
    return poses, metric, camera, kept, counted[0]


def write_poses(
    args: argparse.Namespace, out: Path, poses: np.ndarray, indices: np.ndarray, stamps: np.ndarray,
    n_input: int, units: str,
) -> None:
    from mgdepth.poses import write_kitti_poses, write_tum_trajectory

    if args.format == "tum":
        write_tum_trajectory(out, poses, stamps)
    else:
        write_kitti_poses(out, poses, indices if args.format == "kitti-indexed" else None)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    print(
        f"{len(poses)} poses of {n_input} input frames -> {out} ({args.format}); "
        f"path length {steps.sum():.4g} {units}"
    )


def print_metric(args: argparse.Namespace, out: Path, metric, camera) -> None:
    """``<out>_metric.json`` and the metric trajectory's line: its scale and translation lengths."""
    from mgdepth.commands import trajectory_metric as tm
    from mgdepth.commands.camera_options import describe_plane_fit, plane_fit_options

    fit_options = plane_fit_options(args)
    info = tm.write_scale_info(out, metric, fit_options, camera)
    summary = metric.summary()
    lengths = tm.describe_lengths(metric)
    print(
        f"metric trajectory from camera height {metric.camera_height:g} m "
        f"({describe_plane_fit(fit_options)}): scale {metric.scale:.4g} (median of "
        f"{summary['frames_with_plane']} frames' road planes, {summary['frames_refused']} refused), "
        f"{lengths} -> {info}"
    )
