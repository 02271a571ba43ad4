"""`mgdepth predict-trajectory` against bad input: its rows of the bad-input table in docs/reliability.md,
each run through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import numpy as np

from tests.reliability.common import (
    POSE12,
    Scenario,
    class_test,
    convert_frames,
    copy_data,
    evil_pt,
    frames_folder,
    good_pose_lines,
    row,
    sentinel,
    truncate,
)


@row("predict-trajectory", "--checkpoint a malicious .pt file", "exit 2; payload not run")
def row_predict_trajectory_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(evil),
            "--out",
            str(tmp / "traj.txt"),
        ],
        mentions=[str(evil)],
        absent=[marker, tmp / "traj.txt"],
    )


@row("predict-trajectory", "a prepared scene with NaN in poses.txt", "exit 2, names poses.txt")
def row_predict_trajectory_scene_nan_poses(tmp, shared):
    data = copy_data(shared, tmp)
    poses = data / "tr0" / "poses.txt"
    poses.write_text(good_pose_lines(5) + POSE12.format(z="nan"))
    return Scenario(
        [
            "predict-trajectory",
            str(data / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "traj.txt"),
            "--no-progress",
        ],
        mentions=[str(poses)],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--gt with 8 columns on one line and 12 on the next", "exit 2, names --gt file")
def row_predict_trajectory_bad_gt(tmp, shared):
    gt = tmp / "gt.txt"
    gt.write_text("0 0 0 0 0 0 0 1\n" + POSE12.format(z=1))
    return Scenario(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "traj.txt"),
            "--plot",
            str(tmp / "p.png"),
            "--gt",
            str(gt),
        ],
        mentions=[str(gt), "line 2"],
        absent=[tmp / "traj.txt", tmp / "p.png"],
    )


@row(
    "predict-trajectory",
    "a folder of frames with a truncated one",
    "exit 2, names the frame; --out untouched",
)
def row_predict_trajectory_truncated_frame(tmp, shared):
    folder = frames_folder(tmp, n=5)
    bad = truncate(folder / "003.png")
    out = sentinel(tmp / "traj.txt", "previous trajectory\n")
    return Scenario(
        [
            "predict-trajectory",
            str(folder),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(out),
            "--no-progress",
        ],
        mentions=[str(bad)],
        protected=[out],
    )


@row("predict-trajectory", "16-bit and RGBA frames", "exit 0, a KITTI trajectory")
def row_predict_trajectory_16bit_frames(tmp, shared):
    folder = frames_folder(tmp, n=5)
    convert_frames(sorted(folder.iterdir()), modes=("I;16", "RGBA"))
    out = tmp / "traj.txt"

    def check(stdout, stderr):
        from mgdepth.poses import read_kitti_poses

        assert len(read_kitti_poses(out)) == 5

    return Scenario(
        [
            "predict-trajectory",
            str(folder),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(out),
            "--no-progress",
        ],
        code=0,
        check=check,
    )


@row(
    "predict-trajectory",
    "--refine-steps on a folder of frames without --intrinsics",
    "exit 2, asks for --intrinsics; no output",
)
def row_predict_trajectory_refine_without_intrinsics(tmp, shared):
    folder = frames_folder(tmp, n=4)
    return Scenario(
        ["predict-trajectory", str(folder), "--checkpoint", str(shared["run"]), "--refine-steps", "3",
         "--out", str(tmp / "traj.txt"), "--no-progress"],
        mentions=["--intrinsics"],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--intrinsics with 8 numbers", "exit 2, names the intrinsics file")
def row_predict_trajectory_short_intrinsics(tmp, shared):
    folder = frames_folder(tmp, n=4)
    cam = tmp / "cam.txt"
    cam.write_text("40 0 40 0 40 20 0 0\n")
    return Scenario(
        ["predict-trajectory", str(folder), "--checkpoint", str(shared["run"]), "--refine-steps", "3",
         "--intrinsics", str(cam), "--out", str(tmp / "traj.txt"), "--no-progress"],
        mentions=[str(cam)],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--refine-steps 2 on a prepared scene (its cam.txt)", "exit 0, a KITTI trajectory")
def row_predict_trajectory_refined_scene(tmp, shared):
    out = tmp / "traj.txt"

    def check(stdout, stderr):
        from mgdepth.poses import read_kitti_poses

        poses = read_kitti_poses(out)
        assert len(poses) >= 3 and np.isfinite(poses.poses).all()

    return Scenario(
        ["predict-trajectory", str(shared["data"] / "tr0"), "--checkpoint", str(shared["run"]),
         "--refine-steps", "2", "--out", str(out), "--no-progress"],
        code=0,
        check=check,
    )


test_bad_input = class_test('', __name__)
