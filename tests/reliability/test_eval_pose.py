"""`mgdepth eval-pose` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import json

import pytest

from tests.reliability.common import (
    POSE12,
    SHARED,
    Scenario,
    class_test,
    eval_pose_row,
    good_pose_lines,
    row,
)


@row("eval-pose", "--pred that does not exist", "exit 2, names the file; --json untouched")
def row_eval_pose_missing_pred(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines())
    (tmp / "pred.txt").unlink()
    return sc


@row("eval-pose", "an empty file", "exit 2, names the file")
def row_eval_pose_empty_file(tmp, shared):
    return eval_pose_row(tmp, "# only a comment\n\n")


@row("eval-pose", "a line with 11 numbers", "exit 2, names file and line")
def row_eval_pose_wrong_columns(tmp, shared):
    lines = good_pose_lines().splitlines()
    lines[2] = lines[2].rsplit(" ", 1)[0]
    sc = eval_pose_row(tmp, "\n".join(lines) + "\n")
    sc.mentions.append("line 3")
    return sc


@row("eval-pose", "KITTI lines mixed with TUM lines", "exit 2, names file and line")
def row_eval_pose_mixed_columns(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(3) + "0.1 0 0 0 0 0 0 1\n")
    sc.mentions.append("line 4")
    return sc


@row("eval-pose", "NaN in a pose", "exit 2, names file and line")
def row_eval_pose_nan(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(4) + POSE12.format(z="nan") + POSE12.format(z=5))
    sc.mentions.append("line 5")
    return sc


@row("eval-pose", "Inf in a pose", "exit 2, names file and line")
def row_eval_pose_inf(tmp, shared):
    sc = eval_pose_row(tmp, POSE12.format(z="-inf") + good_pose_lines(5))
    sc.mentions.append("line 1")
    return sc


@row("eval-pose", "a word among the numbers", "exit 2, names file and line")
def row_eval_pose_word(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(2) + POSE12.format(z="three") + good_pose_lines(3))
    sc.mentions.append("line 3")
    return sc


@row("eval-pose", "a binary file", "exit 2, names the file")
def row_eval_pose_binary(tmp, shared):
    return eval_pose_row(tmp, b"\x00\xff\xfe\x81" * 64)


@row("eval-pose", "a 3x3 block that is not a rotation", "exit 2, names file and line")
def row_eval_pose_not_a_rotation(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(5) + "2 0 0 0 0 2 0 0 0 0 2 5\n")
    sc.mentions.append("line 6")
    return sc


@row("eval-pose", "huge numbers whose R^T R overflows to NaN", "exit 2, names file and line")
def row_eval_pose_overflowing_rotation(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(5) + "1e200 1e200 0 0 -1e200 1e200 0 0 0 0 1 5\n")
    sc.mentions.append("line 6")
    return sc


@row("eval-pose", "a TUM file with a non-unit quaternion", "exit 2, names file and line")
def row_eval_pose_tum_bad_quaternion(tmp, shared):
    gt = tmp / "gt.txt"
    gt.write_text("".join(f"{i}.0 0 0 {i} 0 0 0 1\n" for i in range(6)))
    pred = tmp / "pred.txt"
    pred.write_text("".join(f"{i}.0 0 0 {i} 0 0 0 {1 if i != 2 else 3}\n" for i in range(6)))
    return Scenario(["eval-pose", "--pred", str(pred), "--gt", str(gt)], mentions=[str(pred), "line 3"])


@row("eval-pose", "a real KITTI prediction (kitti-odom-eval example, sequence 09)", "exit 0, the figures")
def row_eval_pose_real_kitti(tmp, shared):
    pred = SHARED / "data" / "kitti_odom" / "kitti-odom-eval_result_example_0" / "09.txt"
    gt = SHARED / "data" / "kitti_odom" / "gt_poses" / "09.txt"
    if not pred.is_file() or not gt.is_file():
        pytest.skip(f"reference data {pred.parent} is not available (../shared missing)")
    out = tmp / "out.json"

    def check(stdout, stderr):
        assert "t_err" in stdout and json.loads(out.read_text())["n_frames"] > 1000

    return Scenario(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(out)], code=0, check=check
    )


test_bad_input = class_test('', __name__)
