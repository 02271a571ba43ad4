"""``mgdepth prepare kitti-raw | kitti-odom | kitti-gt-depth``: the options of the KITTI preparers
and their runs (the work is :mod:`mgdepth.data.kitti`'s)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from mgdepth.commands.paths import declare
from mgdepth.commands.prepare.options import add_size_arguments, report
from mgdepth.data.kitti import (
    ODOM_DEFAULT_SEQUENCES,
    gt_depth_maps,
    parse_sequences,
    plan_odom_scenes,
    plan_raw_scenes,
    read_split_list,
    read_static_frames,
    read_test_scenes,
    save_gt_depths_monodepth2,
    save_gt_depths_npz,
)
from mgdepth.data.prepared_format import write_split_files
from mgdepth.data.preparers import VAL_FRACTION, check_out_size, pick_val, write_jobs
from mgdepth.data.velodyne import VELODYNE_DEPTH
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_FILE, INPUT_FOLDER, OUTPUT_FILE, OUTPUT_FOLDER


def _cams(value: str) -> list[int]:
    return {"02": [2], "03": [3], "both": [2, 3]}[value]


def add_raw_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--raw", required=True, type=Path, help="KITTI raw root (holds the <date> folders)"
        ),
        INPUT_FOLDER, root=True,
    )
    declare(
        parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)"),
        OUTPUT_FOLDER,
    )
    add_size_arguments(parser)
    declare(
        parser.add_argument(
            "--static-frames", type=Path, help="SfMLearner static_frames.txt: frames to remove"
        ),
        INPUT_FILE, fmt="text",
    )
    declare(
        parser.add_argument(
            "--test-scenes", type=Path, help="SfMLearner test_scenes_eigen.txt: drives to exclude"
        ),
        INPUT_FILE, fmt="text",
    )
    parser.add_argument("--cam", choices=("02", "03", "both"), default="both", help="colour camera(s) to use")
    parser.add_argument("--with-depth", action="store_true", help="also write velodyne depth per frame")
    add_velodyne_depth_argument(parser)
    parser.add_argument(
        "--val-fraction", type=float, default=VAL_FRACTION, help="share of drives for val.txt"
    )


def run_raw(args: argparse.Namespace) -> int:
    out_hw = check_out_size(args.height, args.width)
    static = read_static_frames(args.static_frames) if args.static_frames else {}
    test_scenes = read_test_scenes(args.test_scenes) if args.test_scenes else set()
    if not args.test_scenes:
        print(
            "note: no --test-scenes given; every drive is used for training "
            "(pass test_scenes_eigen.txt for the Eigen split)"
        )
    jobs, excluded = plan_raw_scenes(
        Path(args.raw), _cams(args.cam), static, test_scenes, args.with_depth, args.velodyne_depth
    )
    if not jobs:
        raise MgdepthError(f"no training drives left under {args.raw} after excluding the test scenes.")
    val_drives = pick_val({j.name[:-3] for j in jobs}, args.val_fraction)
    splits = {
        "train": [j.name for j in jobs if j.name[:-3] not in val_drives],
        "val": [j.name for j in jobs if j.name[:-3] in val_drives],
    }
    out = Path(args.out)
    summary = write_jobs(out, jobs, out_hw, args.image_ext, "kitti-raw")
    write_split_files(out, splits)
    if excluded:
        print(f"excluded {len(excluded)} test drive(s)")
    report(summary, out, splits)
    return 0


def add_odom_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--odom", required=True, type=Path, help="KITTI odometry root (holds sequences/)"
        ),
        INPUT_FOLDER, root=True,
    )
    declare(
        parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)"),
        OUTPUT_FOLDER,
    )
    add_size_arguments(parser)
    declare(
        parser.add_argument(
            "--poses", type=Path, help="folder of ground-truth poses NN.txt (written as poses.txt)"
        ),
        INPUT_FOLDER,
    )
    parser.add_argument(
        "--sequences",
        default=ODOM_DEFAULT_SEQUENCES,
        help="sequences to prepare, e.g. 00-10 or 00,09 (default 00-10)",
    )
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=VAL_FRACTION,
        help="last share of each training sequence written as scene NN_val for val.txt (0: none)",
    )


def run_odom(args: argparse.Namespace) -> int:
    out_hw = check_out_size(args.height, args.width)
    if not 0 <= args.val_fraction < 1:
        raise MgdepthError(f"--val-fraction must be in [0, 1), got {args.val_fraction}.")
    jobs, splits = plan_odom_scenes(
        Path(args.odom), parse_sequences(args.sequences), args.poses, args.val_fraction
    )
    out = Path(args.out)
    summary = write_jobs(out, jobs, out_hw, args.image_ext, "kitti-odom")
    write_split_files(out, splits)
    report(summary, out, splits)
    return 0


def add_velodyne_depth_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--velodyne-depth",
        choices=VELODYNE_DEPTH,
        default="lidar-x",
        help="what a ground-truth pixel stores: lidar-x, the point's forward coordinate in the velodyne "
        "frame (default; monodepth2's export_gt_depth.py, vel_depth=True, the published Eigen numbers), "
        "or camera-z, its depth along the camera axis (about 0.27 m smaller)",
    )


def add_gt_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--raw", required=True, type=Path, help="KITTI raw root (holds the <date> folders)"
        ),
        INPUT_FOLDER, root=True,
    )
    declare(
        parser.add_argument(
            "--split", required=True, type=Path, help="split list, e.g. splits/eigen/test_files.txt"
        ),
        INPUT_FILE, fmt="text",
    )
    declare(
        parser.add_argument("--out", required=True, type=Path, help="output .npz (e.g. gt_depths.npz)"),
        OUTPUT_FILE,
    )
    add_velodyne_depth_argument(parser)
    parser.add_argument(
        "--layout",
        choices=("mgdepth", "monodepth2"),
        default="mgdepth",
        help="mgdepth: one array a map, readable without pickle (default); monodepth2: the pickled "
        "object array under key 'data' that monodepth2's evaluate_depth.py reads",
    )


def run_gt(args: argparse.Namespace) -> int:
    raw = Path(args.raw)
    if not raw.is_dir():
        raise MgdepthError(f"KITTI raw root {raw} does not exist or is not a folder.")
    entries = read_split_list(args.split, root=raw)
    maps = gt_depth_maps(raw, entries, Path(args.split), args.velodyne_depth)
    bar = tqdm(maps, total=len(entries), desc="kitti-gt-depth", unit="frame")
    save = save_gt_depths_monodepth2 if args.layout == "monodepth2" else save_gt_depths_npz
    count = save(args.out, bar)
    print(f"wrote {count} ground-truth depth map(s) to {args.out}")
    return 0


PREPARERS = [
    (
        "kitti-raw",
        "KITTI raw (Eigen split protocol) -> prepared scenes per drive and camera",
        add_raw_arguments,
        run_raw,
    ),
    (
        "kitti-odom",
        "KITTI odometry sequences 00-08 train, 09-10 test -> prepared scenes",
        add_odom_arguments,
        run_odom,
    ),
    (
        "kitti-gt-depth",
        "velodyne ground-truth depth for a split list -> gt_depths.npz",
        add_gt_arguments,
        run_gt,
    ),
]
