"""Trajectory file I/O: the real KITTI / evo files, strict errors, exact round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgdepth.errors import MgdepthError
from mgdepth.poses import (
    detect_format,
    format_kitti_poses,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_kitti_poses,
    read_trajectory,
    read_tum_trajectory,
    write_kitti_poses,
    write_tum_trajectory,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI = SHARED / "kitti_odom"
EVO = SHARED / "evo"
needs_data = pytest.mark.skipif(
    not KITTI.is_dir() or not EVO.is_dir(), reason=f"reference data absent: {SHARED}"
)


# --------------------------------------------------------------------------- real files


@needs_data
def test_kitti_gt_matches_plain_parse():
    traj = read_kitti_poses(KITTI / "gt_poses" / "09.txt")
    raw = np.loadtxt(KITTI / "gt_poses" / "09.txt")
    assert traj.poses.shape == (1591, 4, 4) and traj.poses.dtype == np.float64
    assert traj.frame_indices is None and traj.timestamps is None
    np.testing.assert_array_equal(traj.poses[:, :3, :4].reshape(-1, 12), raw)
    np.testing.assert_array_equal(traj.poses[:, 3], np.tile([0, 0, 0, 1.0], (1591, 1)))


@needs_data
def test_13_column_result_returns_frame_indices():
    traj = read_kitti_poses(KITTI / "kitti-odom-eval_result_example_0" / "09.txt")
    raw = np.loadtxt(KITTI / "kitti-odom-eval_result_example_0" / "09.txt")
    assert len(traj) == 1589
    np.testing.assert_array_equal(traj.frame_indices, np.arange(2, 1591))
    np.testing.assert_array_equal(traj.poses[:, :3, :4].reshape(-1, 12), raw[:, 1:])
    traj10 = read_kitti_poses(KITTI / "kitti-odom-eval_result_example_0" / "10.txt")
    np.testing.assert_array_equal(traj10.frame_indices, np.arange(4, 1201))


@needs_data
def test_evo_kitti_gt_equals_kitti_odom_gt():
    a = read_trajectory(EVO / "KITTI_00_gt.txt")
    b = read_trajectory(KITTI / "gt_poses" / "00.txt")
    np.testing.assert_array_equal(a.poses, b.poses)
    assert len(read_trajectory(EVO / "KITTI_00_ORB.txt")) == 4541


@needs_data
def test_tum_files_with_comments_and_repeated_stamps():
    gt = read_tum_trajectory(EVO / "freiburg1_xyz-groundtruth.txt")
    assert len(gt) == 3000  # 3003 lines minus 3 comment lines
    first = np.array([1.3563, 0.6305, 1.6380])
    np.testing.assert_array_equal(gt.poses[0, :3, 3], first)
    assert gt.timestamps[0] == 1305031098.6659
    # 4-decimal quaternion (0.6132, 0.5962, -0.3311, -0.3986): rotation built from its normalised form
    q = np.array([0.6132, 0.5962, -0.3311, -0.3986])
    np.testing.assert_allclose(gt.poses[0, :3, :3], quaternion_to_matrix(q / np.linalg.norm(q)), atol=1e-15)
    # fr2_desk ground truth has two equal (rounded) timestamps: legal, kept
    desk = read_tum_trajectory(EVO / "fr2_desk_groundtruth.txt")
    assert np.any(np.diff(desk.timestamps) == 0) and np.all(np.diff(desk.timestamps) >= 0)
    assert detect_format(EVO / "georeferenced.tum") == "tum"
    assert detect_format(KITTI / "kitti-odom-eval_result_example_0" / "09.txt") == "kitti"


@needs_data
@pytest.mark.parametrize(
    "name",
    ["gt_poses/09.txt", "kitti-odom-eval_result_example_0/10.txt", "kitti-odom-eval_result_example_1/10.txt"],
)
def test_kitti_real_round_trip_is_bit_exact(tmp_path, name):
    a = read_kitti_poses(KITTI / name)
    write_kitti_poses(tmp_path / "a.txt", a.poses, a.frame_indices)
    b = read_kitti_poses(tmp_path / "a.txt")
    np.testing.assert_array_equal(a.poses, b.poses)
    if a.frame_indices is None:
        assert b.frame_indices is None
    else:
        np.testing.assert_array_equal(a.frame_indices, b.frame_indices)
    write_kitti_poses(tmp_path / "b.txt", b.poses, b.frame_indices)
    assert (tmp_path / "a.txt").read_text() == (tmp_path / "b.txt").read_text()


@needs_data
def test_tum_real_round_trip(tmp_path):
    a = read_tum_trajectory(EVO / "fr2_desk_ORB.txt")
    write_tum_trajectory(tmp_path / "a.txt", a.poses, a.timestamps)
    b = read_tum_trajectory(tmp_path / "a.txt")
    np.testing.assert_array_equal(a.timestamps, b.timestamps)
    np.testing.assert_array_equal(a.poses[:, :3, 3], b.poses[:, :3, 3])
    np.testing.assert_allclose(a.poses[:, :3, :3], b.poses[:, :3, :3], atol=1e-14, rtol=0)  # a few ulp


# --------------------------------------------------------------------------- strict errors


IDENTITY_12 = "1 0 0 0 0 1 0 0 0 0 1 0"


def _write(tmp_path: Path, text: str, name: str = "poses.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_wrong_column_count_names_line(tmp_path):
    p = _write(tmp_path, f"{IDENTITY_12}\n{IDENTITY_12}\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(MgdepthError, match=r"poses\.txt line 3: 11 numbers"):
        read_kitti_poses(p)
    with pytest.raises(MgdepthError, match="line 1: 7 numbers"):
        read_kitti_poses(_write(tmp_path, "1 2 3 4 5 6 7\n"))


def test_nan_and_text_refused(tmp_path):
    with pytest.raises(MgdepthError, match="line 2: NaN or Inf"):
        read_kitti_poses(_write(tmp_path, f"{IDENTITY_12}\n1 0 0 nan 0 1 0 0 0 0 1 0\n"))
    with pytest.raises(MgdepthError, match="line 1: not a number"):
        read_kitti_poses(_write(tmp_path, "1 0 0 x 0 1 0 0 0 0 1 0\n"))
    with pytest.raises(MgdepthError, match="line 1: NaN or Inf"):
        read_tum_trajectory(_write(tmp_path, "0 0 0 inf 0 0 0 1\n"))


def test_non_orthonormal_rotation_reports_error_value(tmp_path):
    p = _write(tmp_path, f"{IDENTITY_12}\n1.01 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(
        MgdepthError, match=r"line 2: rotation is not orthonormal \(max \|R\^T R - I\| = 0\.0201"
    ):
        read_kitti_poses(p)
    assert len(read_kitti_poses(p, rotation_tolerance=0.05)) == 2  # within a looser tolerance
    with pytest.raises(MgdepthError, match="determinant"):
        read_kitti_poses(_write(tmp_path, "-1 0 0 0 0 1 0 0 0 0 1 0\n"))


def test_empty_and_missing_files(tmp_path):
    with pytest.raises(MgdepthError, match=r"empty\.txt is empty"):
        read_kitti_poses(_write(tmp_path, "\n# only a comment\n\n", "empty.txt"))
    with pytest.raises(MgdepthError, match="does not exist"):
        read_trajectory(tmp_path / "nope.txt")
    with pytest.raises(MgdepthError, match="12 \\(or 13 with a frame index\\), TUM has 8"):
        detect_format(_write(tmp_path, "1 2 3\n"))


def test_frame_index_checks(tmp_path):
    with pytest.raises(MgdepthError, match="line 1: frame index 2.5 is not a non-negative integer"):
        read_kitti_poses(_write(tmp_path, f"2.5 {IDENTITY_12}\n"))
    with pytest.raises(MgdepthError, match="line 2: frame index 3 does not increase"):
        read_kitti_poses(_write(tmp_path, f"3 {IDENTITY_12}\n3 {IDENTITY_12}\n"))


def test_tum_checks(tmp_path):
    with pytest.raises(MgdepthError, match="line 1: quaternion norm is 2"):
        read_tum_trajectory(_write(tmp_path, "0 0 0 0 0 0 0 2\n"))
    with pytest.raises(MgdepthError, match="line 2: timestamp 0.5 is before"):
        read_tum_trajectory(_write(tmp_path, "1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n"))
    with pytest.raises(MgdepthError, match="line 1: 12 numbers, expected 8"):
        read_tum_trajectory(_write(tmp_path, IDENTITY_12 + "\n"))


def test_writers_refuse_bad_input(tmp_path):
    with pytest.raises(MgdepthError, match="NaN"):
        write_kitti_poses(tmp_path / "x.txt", np.full((1, 4, 4), np.nan))
    with pytest.raises(MgdepthError, match="frame indices"):
        write_kitti_poses(tmp_path / "x.txt", np.eye(4)[None], frame_indices=np.array([1, 2]))
    with pytest.raises(MgdepthError, match="timestamps"):
        write_tum_trajectory(tmp_path / "x.txt", np.eye(4)[None], np.array([1.0, 2.0]))
    assert not (tmp_path / "x.txt").exists()
    assert format_kitti_poses(np.eye(4)[None], np.array([7])).startswith("7 1.0 0.0 0.0 0.0 ")


# --------------------------------------------------------------------------- quaternions


def test_quaternion_known_rotations():
    s = np.sqrt(0.5)
    Rz90 = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, s, s]), Rz90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_quaternion(Rz90), [0, 0, s, s], atol=1e-15)
    # 180 degrees about x: trace -1, the branch that a naive formula divides by zero in
    Rx180 = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(matrix_to_quaternion(Rx180), [1, 0, 0, 0], atol=1e-15)
    # qw >= 0 on output, and q and -q give the same matrix
    q = np.array([0.1, -0.2, 0.3, -0.9])
    q /= np.linalg.norm(q)
    np.testing.assert_allclose(quaternion_to_matrix(q), quaternion_to_matrix(-q), atol=1e-15)
    np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(q)), -q, atol=1e-15)


unit = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(unit, unit, unit, unit).filter(lambda q: np.linalg.norm(q) > 0.1)
coords = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


def _poses(qs, ts) -> np.ndarray:
    P = np.tile(np.eye(4), (len(qs), 1, 1))
    P[:, :3, :3] = quaternion_to_matrix(np.array(qs))
    P[:, :3, 3] = np.array(ts)
    return P


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(quats, st.tuples(coords, coords, coords)), min_size=1, max_size=8))
def test_kitti_round_trip_property(tmp_path_factory, items):
    poses = _poses([q for q, _ in items], [t for _, t in items])
    path = tmp_path_factory.mktemp("rt") / "p.txt"
    write_kitti_poses(path, poses)
    np.testing.assert_array_equal(read_kitti_poses(path).poses, poses)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(quats, st.tuples(coords, coords, coords)), min_size=1, max_size=8),
    st.floats(0.0, 2e9, allow_nan=False),
)
def test_tum_round_trip_property(tmp_path_factory, items, t0):
    poses = _poses([q for q, _ in items], [t for _, t in items])
    stamps = t0 + np.arange(len(items)) * 0.1
    path = tmp_path_factory.mktemp("rt") / "p.txt"
    write_tum_trajectory(path, poses, stamps)
    back = read_tum_trajectory(path)
    np.testing.assert_array_equal(back.timestamps, stamps)
    np.testing.assert_array_equal(back.poses[:, :3, 3], poses[:, :3, 3])
    np.testing.assert_allclose(back.poses[:, :3, :3], poses[:, :3, :3], atol=1e-14, rtol=0)


@settings(max_examples=60, deadline=None)
@given(quats)
def test_quaternion_matrix_round_trip_property(q):
    q = np.array(q) / np.linalg.norm(q)
    R = quaternion_to_matrix(q)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    back = matrix_to_quaternion(R)
    expected = q if q[3] >= 0 else -q
    if abs(q[3]) < 1e-12:  # qw = 0: q and -q are both valid "qw >= 0" answers
        expected = back if np.allclose(back, q, atol=1e-12) else -q
    np.testing.assert_allclose(back, expected, atol=1e-12)
