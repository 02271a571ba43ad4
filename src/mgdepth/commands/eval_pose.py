"""`mgdepth eval-pose`: KITTI odometry drift, ATE, RPE and snippet ATE of a predicted trajectory."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mgdepth.commands.paths import declare
from mgdepth.safe_paths import INPUT_FILE, OUTPUT_FILE

NAME = "eval-pose"
HELP = "evaluate a predicted trajectory against ground truth (KITTI t_err/r_err, ATE, RPE)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--pred", required=True, type=Path, help="predicted trajectory (KITTI or TUM text file)"
        ),
        INPUT_FILE, fmt="text", parse="mgdepth.poses:read_trajectory",
    )
    declare(
        parser.add_argument("--gt", required=True, type=Path, help="ground-truth trajectory (same format)"),
        INPUT_FILE, fmt="text", parse="mgdepth.poses:read_trajectory",
    )
    parser.add_argument(
        "--align",
        choices=("none", "scale", "6dof", "7dof"),
        default="scale",
        help="alignment before the metrics (default scale: the usual choice for monocular methods, "
        "kitti-odom-eval --align scale)",
    )
    parser.add_argument(
        "--format",
        choices=("kitti", "tum"),
        default=None,
        help="file format (default: from the column count)",
    )
    declare(
        parser.add_argument(
            "--json", type=Path, default=None, metavar="OUT.json", help="write every figure as JSON"
        ),
        OUTPUT_FILE,
    )
    declare(
        parser.add_argument(
            "--plot",
            type=Path,
            default=None,
            metavar="OUT.png",
            help="write the x-z top view here and the per-length drift beside it (OUT_per_length.png)",
        ),
        OUTPUT_FILE,
    )


def _num(value: float | None, fmt: str = ".3f") -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def _json_ready(result: dict) -> dict:
    from mgdepth.io import finite_or_none

    out = {k: v for k, v in result.items() if k not in ("aligned_poses", "gt_poses_matched")}
    # JSON has no NaN: t_err, r_err and the per-length rows of a drive without a 100 m sub-sequence
    # (and the breakdown of a standing camera) are written as null.
    return finite_or_none(out)


def format_pose_report(result: dict, pred: Path, gt: Path) -> str:
    a = result["alignment"]
    lines = [
        f"prediction   {pred}",
        f"ground truth {gt}",
        f"frames       {result['n_frames']} matched of {result['n_gt_frames']} "
        f"(first gt frame {result['first_frame']})",
        f"alignment    {a['mode']} (scale {a['scale']:.6g})",
        "",
        f"t_err (%)           {_num(result['t_err'])}",
        f"r_err (deg/100 m)   {_num(result['r_err'])}",
        f"ATE (m)             {_num(result['ate'])}",
        f"RPE trans (m)       {_num(result['rpe_trans'], '.4f')}",
        f"RPE rot (deg)       {_num(result['rpe_rot'], '.4f')}",
    ]
    if "snippet_ate" in result:
        s = result["snippet_ate"]
        lines.append(
            f"ATE {s['length']}-frame (m)  {s['mean']:.4f} +- {s['std']:.4f}  ({s['n_snippets']} snippets)"
        )
    b = result.get("breakdown")
    if b is not None:
        lines += [
            "",
            "where the drift comes from (frame to frame; docs/evaluation.md)",
            f"rotation scale      {_num(b['rotation_scale'])}   (1 = rotations of the right size)",
            f"rotation error      {_num(b['rotation_error_deg'], '.4f')} deg/frame of "
            f"{_num(b['true_rotation_deg'], '.4f')}",
            f"direction error     {_num(b['direction_error_deg'], '.2f')} deg (median)",
            f"speed slope         {_num(b['speed_slope'])}   (1 = each step's length followed)",
            f"t_err with the true rotations     {_num(b['true_rotations']['t_err'])} %",
            f"t_err with the true translations  {_num(b['true_translations']['t_err'])} %",
        ]
    if result["n_segments"] == 0:
        lines.append("(no sub-sequence of 100 m or more: t_err and r_err are undefined)")
    else:
        lines += ["", "length (m)  t_err (%)  r_err (deg/100 m)  segments"]
        for row in result["per_length"]:
            t, r = _num(row["t_err"]), _num(row["r_err"])
            lines.append(f"{row['length']:10.0f}  {t:>9}  {r:>17}  {row['n_segments']:8d}")
    return "\n".join(lines)


def _check_same_format(gt, pred, args: argparse.Namespace) -> None:
    """A TUM prediction is matched to the ground truth by timestamp, a KITTI one by frame: a TUM file
    against a KITTI one (each detected from its columns) has neither to match by."""
    from mgdepth.errors import MgdepthError

    kinds = {
        True: "a TUM trajectory (t tx ty tz qx qy qz qw, 8 numbers a line)",
        False: "a KITTI pose file (12 or 13 numbers a line)",
    }
    if (gt.timestamps is None) != (pred.timestamps is None):
        raise MgdepthError(
            f"--pred {args.pred} is {kinds[pred.timestamps is not None]} but --gt {args.gt} is "
            f"{kinds[gt.timestamps is not None]}; both must be in one format (TUM poses are matched by "
            "timestamp, KITTI poses by frame): convert one of them, or pass the ground truth in the "
            "prediction's format."
        )


def run(args: argparse.Namespace) -> int:
    from mgdepth.evaluation.odometry import evaluate_trajectory
    from mgdepth.evaluation.pose_breakdown import pose_error_breakdown
    from mgdepth.io import atomic_write_json
    from mgdepth.poses import read_trajectory

    gt = read_trajectory(args.gt, args.format)
    pred = read_trajectory(args.pred, args.format, interval="frame_interval")  # one pose a frame
    _check_same_format(gt, pred, args)
    result = evaluate_trajectory(gt, pred, align_mode=args.align)
    if result["n_frames"] >= 3:  # between matched frames: a gap in the prediction spans its frames
        result["breakdown"] = pose_error_breakdown(result["gt_poses_matched"], result["aligned_poses"])
    print(format_pose_report(result, args.pred, args.gt))
    if args.json:
        payload = _json_ready(result)
        payload.update({"pred": str(args.pred), "gt": str(args.gt), "format": args.format or "auto"})
        atomic_write_json(args.json, payload)
        print(f"wrote {args.json}")
    if args.plot:
        from mgdepth.evaluation.plots import plot_per_length_errors, plot_trajectory_top_view

        title = f"{args.pred.name} ({args.align} alignment)"
        plot_trajectory_top_view(args.plot, result["gt_poses_matched"], result["aligned_poses"], title=title)
        print(f"wrote {args.plot}")
        if result["n_segments"]:
            per_length_path = args.plot.with_name(f"{args.plot.stem}_per_length.png")
            plot_per_length_errors(per_length_path, result["per_length"], title=title)
            print(f"wrote {per_length_path}")
    return 0
