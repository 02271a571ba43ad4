"""Time stamps as data (issue 36, class 3; docs/reliability.md): ``mgdepth.limits.RANGES`` holds the
range of a time stamp (seconds), of the step between two frames of one camera (strictly increasing)
and between two ground-truth poses (never decreasing), and of a frame rate. They are checked where
stamps are read (KITTI ``times.txt``, TUM files: ``--gt`` as ground truth, ``eval-pose --pred`` as one
pose a frame), derived (``predict-trajectory``'s stamps from ``--times``, ``--rate`` or the video's frame
rate) and written (the TUM writer). The rows run through the real CLI; the property test draws stamp
sequences at and beyond every edge through the readers and the writer."""

from __future__ import annotations

import math
import re
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from mgdepth.errors import MgdepthError
from mgdepth.limits import RANGES, check_timestamps
from mgdepth.poses import read_kitti_times, read_tum_trajectory, write_tum_trajectory
from tests.reliability.common import Scenario, class_test, frames_folder, row, sentinel

TUM_POSE = " 0 0 {z} 0 0 0 1\n"


def _times(tmp: Path, stamps: list[float]) -> Path:
    return sentinel(tmp / "times.txt", "".join(f"{t!r}\n" for t in stamps))


def _trajectory_argv(tmp: Path, shared: dict, *extra: str) -> tuple[list[str], Path]:
    out = tmp / "traj.txt"
    argv = ["predict-trajectory", str(frames_folder(tmp)), "--checkpoint", str(shared["checkpoint"]),
            "--out", str(out), "--format", "tum", "--no-progress", *extra]  # fmt: skip
    return argv, out


@row("predict-trajectory", "--times in nanoseconds (a ROS export: 1.7e18 + 1e8 k)",
     "exit 2, names the file, line 1 and that stamps are seconds", klass="silent")  # fmt: skip
def row_times_in_nanoseconds(tmp, shared):
    times = _times(tmp, [1.7e18 + 1e8 * k for k in range(4)])
    argv, out = _trajectory_argv(tmp, shared, "--times", str(times))
    return Scenario(argv, mentions=[str(times), "line 1", "seconds", "[-1e+11, 1e+11]"], absent=[out])


@row("predict-trajectory", "--times whose third stamp is before the second",
     "exit 2, names the file, line 3, both values", klass="silent")  # fmt: skip
def row_times_decreasing(tmp, shared):
    times = _times(tmp, [0.0, 0.2, 0.1, 0.3])
    argv, out = _trajectory_argv(tmp, shared, "--times", str(times))
    return Scenario(argv, mentions=[str(times), "line 3", "0.1 is before the previous one (0.2)"],
                    absent=[out])


@row("predict-trajectory", "--times one nanosecond apart (no camera takes 10^9 frames a second)",
     "exit 2, names the file, line 2 and the frame-interval range", klass="silent")  # fmt: skip
def row_times_too_close(tmp, shared):
    times = _times(tmp, [100.0 + 1e-9 * k for k in range(4)])
    argv, out = _trajectory_argv(tmp, shared, "--times", str(times))
    expected = "[1e-07, 1e+06] seconds between consecutive frames"
    return Scenario(argv, mentions=[str(times), "line 2", expected], absent=[out])


@row("predict-trajectory", "--rate 1e300 (stamps 1e-300 s apart)",
     "exit 2, names --rate and [1e-06, 1e+07] frames per second (was: accepted)", klass="silent")  # fmt: skip
def row_rate_absurd(tmp, shared):
    argv, out = _trajectory_argv(tmp, shared, "--rate", "1e300")
    return Scenario(argv, mentions=["--rate", "1e+300", "[1e-06, 1e+07] frames per second"], absent=[out])


def _tum(path: Path, stamps: list[float]) -> Path:
    return sentinel(path, "".join(f"{t!r}" + TUM_POSE.format(z=0.1 * i) for i, t in enumerate(stamps)))


def _eval_pose(tmp: Path, gt_stamps: list[float], pred_stamps: list[float]) -> tuple[list[str], Path, Path]:
    gt, pred = _tum(tmp / "gt.txt", gt_stamps), _tum(tmp / "pred.txt", pred_stamps)
    return ["eval-pose", "--pred", str(pred), "--gt", str(gt)], gt, pred


@row("eval-pose", "a TUM --pred with a repeated stamp (two poses for one instant)",
     "exit 2, names --pred's file, line 3, 'repeats' "
     "(was: one of the two poses silently dropped by the association)",
     klass="silent")  # fmt: skip
def row_tum_prediction_repeated_stamp(tmp, shared):
    argv, gt, pred = _eval_pose(tmp, [0.1 * k for k in range(6)], [0.0, 0.1, 0.1, 0.3, 0.4, 0.5])
    return Scenario(argv, mentions=[str(pred), "line 3", "repeats", "strictly increasing"], protected=[gt])


@row("eval-pose", "a TUM ground truth with one repeated stamp (as TUM RGB-D's fr2_desk has)",
     "works: evaluated (ground truth may repeat a rounded stamp)", klass="silent")  # fmt: skip
def row_tum_ground_truth_repeated_stamp_works(tmp, shared):
    argv, gt, pred = _eval_pose(tmp, [0.0, 0.1, 0.2, 0.2, 0.3, 0.4, 0.5], [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])

    def check(stdout, stderr):
        assert "ATE" in stdout or "ate" in stdout.lower(), stdout

    return Scenario(argv, code=0, check=check, protected=[gt, pred])


@row("eval-pose", "a TUM ground truth in milliseconds (Unix time 1.7e12)",
     "exit 2, names --gt's file, line 1, 'seconds'", klass="silent")  # fmt: skip
def row_tum_ground_truth_in_milliseconds(tmp, shared):
    argv, gt, pred = _eval_pose(tmp, [1.7e12 + 100.0 * k for k in range(6)], [0.1 * k for k in range(6)])
    return Scenario(argv, mentions=[str(gt), "line 1", "seconds"], protected=[pred])


test_no_silent_wrong_results = class_test("silent", __name__)


# --------------------------------------------------------------------------- the table, property-tested

STAMP = RANGES["timestamp"]
STEP_KINDS = ["inside", "at-low", "at-high", "zero", "negative", "below", "above", "far"]


def _step(interval: str, kind: str, t: float, far: float) -> float:
    low, high, _ = RANGES[interval]
    return {
        "inside": low + t * (high - low) if low > 0 else 0.1 + t,
        "at-low": low,
        "at-high": high,
        "zero": 0.0,
        "negative": -(0.001 + t),
        "below": low - max(low * 1e-6, 1e-12) if low > 0 else -1e-12,
        "above": high * (1 + 1e-9),
        "far": high * far,
    }[kind]


def _expected_ok(stamps: np.ndarray, interval: str) -> bool:
    """Re-derived from the table, independently of check_timestamps."""
    low, high, _ = RANGES[interval]
    steps = np.diff(stamps)
    inside = bool(np.all((stamps >= STAMP[0]) & (stamps <= STAMP[1])))
    return inside and bool(np.all((steps >= low) & (steps <= high)))


@settings(max_examples=100, deadline=None, derandomize=True)  # a fixed set of examples a CI run
@given(
    start=st.one_of(st.floats(-1e11, 1e11), st.sampled_from([0.0, 1.3e9, 1.7e12, 1.7e18, -2e11, 1e11])),
    kinds=st.lists(st.sampled_from(["inside"] * 6 + STEP_KINDS), min_size=1, max_size=4),
    t=st.floats(0.0, 1.0),
    far=st.floats(1.5, 1e6),
)
def test_stamps_are_refused_exactly_outside_the_table(tmp_path_factory, start, kinds, t, far):
    """KITTI times.txt (frames), TUM ground truth (poses) and the TUM writer (frames) accept a stamp
    sequence exactly when the table does, and name the file, the line and the value otherwise."""
    tmp = tmp_path_factory.mktemp("stamps")
    for interval in ("frame_interval", "pose_interval"):
        stamps = np.array([start] + [_step(interval, k, t, far) for k in kinds]).cumsum()
        if not np.all(np.isfinite(stamps)):
            continue
        ok = _expected_ok(stamps, interval)
        for read, path in _readers(tmp, interval, [float(v) for v in stamps]):
            event(f"{path.name}: {'accepted' if ok else 'refused'}")
            if ok:
                read()
                continue
            with pytest.raises(MgdepthError) as err:
                read()
            text = str(err.value)
            assert str(path) in text and "timestamp" in text, text
            assert re.search(r"(line|pose) \d+: timestamp", text), text


def _readers(tmp: Path, interval: str, stamps: list[float]):
    """(call, the file its error must name) of each place that takes stamps of ``interval``."""
    if interval == "pose_interval":
        gt = tmp / "gt.txt"
        gt.write_text("".join(f"{v!r}" + TUM_POSE.format(z=i) for i, v in enumerate(stamps)))
        return [(lambda: read_tum_trajectory(gt), gt)]
    times, written = tmp / "times.txt", tmp / "written.txt"
    times.write_text("".join(f"{v!r}\n" for v in stamps))
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))

    def write() -> None:
        with mock.patch("os.fsync"):  # the disk's part is not under test: 100 examples stay fast
            write_tum_trajectory(written, poses, np.array(stamps))

    return [(lambda: read_kitti_times(times), times), (write, written)]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_stamps_are_refused(value):
    with pytest.raises(MgdepthError, match="line 2: timestamp"):
        check_timestamps([0.0, value, 2.0], "stamps")


def test_every_time_range_is_in_the_table():
    for key in ("timestamp", "frame_interval", "pose_interval", "frame_rate"):
        low, high, unit = RANGES[key]
        assert low <= high and unit
    assert RANGES["frame_interval"][0] > 0 == RANGES["pose_interval"][0]  # strictly / never decreasing
    low, high, _ = RANGES["frame_rate"]
    assert math.isclose(1 / high, RANGES["frame_interval"][0])
    assert math.isclose(1 / low, RANGES["frame_interval"][1])
