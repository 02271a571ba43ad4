"""KITTI: calibration parsing, velodyne depth on real frames, split lists, gt_depths.npz, preparers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mgdepth.cli import main
from mgdepth.data.calib import calib_matrix, read_calib_file, read_object_velo_to_image
from mgdepth.data.kitti import (
    load_gt_depths_npz,
    read_split_list,
    read_static_frames,
    read_test_scenes,
    save_gt_depths_npz,
)
from mgdepth.data.preparers import pick_val
from mgdepth.data.velodyne import depth_from_calib, generate_depth_map, load_velodyne_points
from mgdepth.errors import MgdepthError
from tests.fixtures_datasets import (
    KITTI_SPLITS,
    OBJECT_VIS,
    RAW_CALIB_0926,
    copy_real_raw_calib,
    copy_tree_file,
    kitti_poses,
    make_kitti_drive,
    make_kitti_odom,
    need,
    odom_projection,
    raw_projection,
    write_kitti_poses,
    write_synthetic_raw_calib,
    write_velodyne,
)

# Real 2011_09_26 values (P_rect_02, S_rect_02), to check the parser and the hand-computed intrinsics.
FX, CX, FY, CY = 7.215377e02, 6.095593e02, 7.215377e02, 1.728540e02
FULL_HW = (375, 1242)


def expected_resized_K(fx, cx, fy, cy, old_hw, new_hw):
    """Hand-computed: pixel centres at integer coordinates, u' = (u + 0.5) * s - 0.5."""
    sx, sy = new_hw[1] / old_hw[1], new_hw[0] / old_hw[0]
    return np.array([[fx * sx, 0, (cx + 0.5) * sx - 0.5], [0, fy * sy, (cy + 0.5) * sy - 0.5], [0, 0, 1]])


def read_cam(path: Path) -> np.ndarray:
    return np.loadtxt(path).reshape(3, 3)


def frames_in(scene: Path) -> list[str]:
    return sorted(p.name for p in scene.glob("*.png"))


def split_names(out: Path, name: str) -> list[str]:
    return (out / f"{name}.txt").read_text().split()


# --------------------------------------------------------------------------- calibration


def test_read_calib_file_real_cam_to_cam_skips_text_values():
    calib = read_calib_file(need(RAW_CALIB_0926 / "calib_cam_to_cam.txt"))
    assert "calib_time" not in calib  # '09-Jan-2012 13:57:47' is not numeric
    assert calib["corner_dist"].tolist() == [9.95e-02]
    P2 = calib_matrix(calib, "P_rect_02", (3, 4), "x")
    assert P2[0, 0] == FX and P2[0, 2] == CX and P2[1, 2] == CY and P2[0, 3] == 4.485728e01
    assert calib["S_rect_02"].tolist() == [1242.0, 375.0]
    odom_style = read_calib_file(need(OBJECT_VIS / "calib" / "000001.txt"))
    assert calib_matrix(odom_style, "P2", (3, 4), "x")[0, 3] == 4.485728e01


@pytest.mark.parametrize(
    ("bad_line", "fragment"),
    [
        ("P_rect_02: 7.2e+02 nan 6.0e+02 4.4e+01 0 7.2e+02 1.7e+02 2.1e-01 0 0 1 2.7e-03", "'P_rect_02'"),
        ("P_rect_02: 7.2e+02 inf 6.0e+02 4.4e+01 0 7.2e+02 1.7e+02 2.1e-01 0 0 1 2.7e-03", "NaN or Inf"),
        ("P_rect_02: 7.2e+02 0 6.0e+02 4.4e+01 0 7.2e+02 1.7e+02 2.1e-01 0 0 1", "11 numbers"),
        ("P_rect_02 7.2e+02 0 6.0e+02 4.4e+01 0 7.2e+02 1.7e+02 2.1e-01 0 0 1 2.7e-03", "line"),
        ("P_rect_99: 1 2 3", "no numeric key 'P_rect_02'"),
    ],
)
def test_bad_calibration_names_file_and_key(tmp_path, bad_line, fragment):
    date_dir = write_synthetic_raw_calib(tmp_path / "2011_09_28", (30, 100))
    path = date_dir / "calib_cam_to_cam.txt"
    lines = [bad_line if line.startswith("P_rect_02:") else line for line in path.read_text().splitlines()]
    path.write_text("\n".join(lines) + "\n")
    write_velodyne(tmp_path / "v.bin", np.array([[10.0, 0, 0, 1]]))
    with pytest.raises(MgdepthError) as err:
        generate_depth_map(date_dir, tmp_path / "v.bin", cam=2)
    assert str(path) in str(err.value) and fragment in str(err.value)


def test_missing_calibration_file_is_named(tmp_path):
    write_velodyne(tmp_path / "v.bin", np.array([[10.0, 0, 0, 1]]))
    with pytest.raises(MgdepthError, match="calib_cam_to_cam.txt does not exist"):
        generate_depth_map(tmp_path, tmp_path / "v.bin")


# --------------------------------------------------------------------------- velodyne depth, real frames


def naive_depth(
    points: np.ndarray, M: np.ndarray, hw: tuple[int, int], offset: int = 1, vel_depth: bool = True
) -> np.ndarray:
    """Reference written step by step (monodepth2's protocol: x >= 0, round, minus ``offset``, the stored
    value the velodyne x with ``vel_depth`` as export_gt_depth.py asks, else the camera z, and a plain
    loop keeping the nearest point per pixel)."""
    pts = points[points[:, 0] >= 0].astype(np.float64)
    uvw = np.c_[pts[:, :3], np.ones(len(pts))] @ M.T
    depth = np.zeros(hw)
    for (u, v, w), x in zip(uvw, pts[:, 0], strict=True):
        if w <= 0:
            continue
        value = x if vel_depth else w
        col, row = int(np.round(u / w)) - offset, int(np.round(v / w)) - offset
        if 0 <= col < hw[1] and 0 <= row < hw[0] and (depth[row, col] == 0 or value < depth[row, col]):
            depth[row, col] = value
    return depth


@pytest.mark.parametrize("frame", ["000001", "000002"])
def test_generate_depth_map_on_real_frames(frame):
    velo = need(OBJECT_VIS / "velodyne" / f"{frame}.bin")
    depth = generate_depth_map(need(RAW_CALIB_0926), velo, cam=2)
    assert depth.shape == FULL_HW and depth.dtype == np.float32  # S_rect_02 = 1242 x 375, like image_2
    valid = depth > 0
    assert 5_000 < valid.sum() < 0.10 * depth.size  # sparse: a few per cent of the pixels
    assert depth[valid].min() > 0 and depth[valid].max() < 120
    assert valid[: FULL_HW[0] // 4].sum() < 0.02 * valid.sum()  # the 64 beams do not reach the sky rows

    # The object-format calib (P2, R0_rect, Tr_velo_to_cam) of the same frame gives the same map.
    obj_calib = read_object_velo_to_image(OBJECT_VIS / "calib" / f"{frame}.txt", cam=2)
    np.testing.assert_array_equal(depth_from_calib(obj_calib, velo, FULL_HW), depth)

    # An independent per-point loop of monodepth2's protocol agrees exactly.
    np.testing.assert_allclose(naive_depth(load_velodyne_points(velo), obj_calib.matrix(), FULL_HW), depth)
    camera_z = generate_depth_map(RAW_CALIB_0926, velo, cam=2, value="camera-z")
    np.testing.assert_allclose(
        naive_depth(load_velodyne_points(velo), obj_calib.matrix(), FULL_HW, vel_depth=False), camera_z
    )


@pytest.mark.parametrize("frame", ["000001", "000002"])
def test_default_ground_truth_is_the_velodyne_forward_coordinate(frame):
    """The standard Eigen gt (vel_depth=True) lies about 0.28 m beyond the camera z: the velodyne sits
    behind the camera. Both maps hold the same pixels; the difference is the x-to-camera offset."""
    velo = need(OBJECT_VIS / "velodyne" / f"{frame}.bin")
    lidar_x = generate_depth_map(need(RAW_CALIB_0926), velo)
    camera_z = generate_depth_map(RAW_CALIB_0926, velo, value="camera-z")
    garg = np.zeros(FULL_HW, dtype=bool)
    garg[int(0.40810811 * 375) : int(0.99189189 * 375), int(0.03594771 * 1242) : int(0.96405229 * 1242)] = 1
    both = (lidar_x > 0) & (camera_z > 0) & garg
    assert both.sum() > 0.99 * ((lidar_x > 0) & garg).sum()
    assert 0.26 < np.median(lidar_x[both] - camera_z[both]) < 0.30
    # A prediction equal to the camera z is off by about 1 % in abs rel against the standard gt.
    abs_rel = np.mean(np.abs(lidar_x[both] - camera_z[both]) / lidar_x[both])
    assert 0.005 < abs_rel < 0.03


def monodepth2_literal(points: np.ndarray, M: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """monodepth2's kitti_utils.generate_depth_map steps as published, its sub2ind included, called as
    export_gt_depth.py calls it (vel_depth=True)."""
    velo = points.astype(np.float64).copy()
    velo[:, 3] = 1
    velo = velo[velo[:, 0] >= 0]
    v = (M @ velo.T).T
    v[:, :2] /= v[:, 2:3]
    v[:, 2] = velo[:, 0]  # vel_depth
    v[:, :2] = np.round(v[:, :2]) - 1
    v = v[(v[:, 0] >= 0) & (v[:, 1] >= 0) & (v[:, 0] < hw[1]) & (v[:, 1] < hw[0])]
    depth = np.zeros(hw)
    depth[v[:, 1].astype(int), v[:, 0].astype(int)] = v[:, 2]
    inds = v[:, 1] * (hw[1] - 1) + v[:, 0] - 1  # monodepth2's sub2ind: (r, W-1) and (r+1, 0) collide
    values, counts = np.unique(inds, return_counts=True)
    for dd in values[counts > 1]:
        pts = np.where(inds == dd)[0]
        depth[int(v[pts[0], 1]), int(v[pts[0], 0])] = v[pts, 2].min()
    depth[depth < 0] = 0
    return depth.astype(np.float32)


@pytest.mark.parametrize("frame", ["000001", "000002"])
def test_matches_monodepth2_except_its_row_wrap_collisions(frame):
    velo = need(OBJECT_VIS / "velodyne" / f"{frame}.bin")
    depth = generate_depth_map(need(RAW_CALIB_0926), velo)
    M = read_object_velo_to_image(OBJECT_VIS / "calib" / f"{frame}.txt").matrix()
    reference = monodepth2_literal(load_velodyne_points(velo), M, FULL_HW)
    differ = np.argwhere(depth != reference)
    assert len(differ) <= 5 and all(col in (0, FULL_HW[1] - 1) for _, col in differ)


def test_points_behind_the_camera_are_dropped(tmp_path):
    points = load_velodyne_points(need(OBJECT_VIS / "velodyne" / "000001.bin"))
    behind = points[points[:, 0] < 0]
    assert len(behind) > 10_000  # a 360-degree scan: plenty of points behind the car
    write_velodyne(tmp_path / "behind.bin", behind)
    assert not generate_depth_map(need(RAW_CALIB_0926), tmp_path / "behind.bin").any()


def points_at_pixels(M: np.ndarray, targets: list[tuple[float, float, float]]) -> np.ndarray:
    """Velodyne points that the 3x4 matrix M maps to pixel (u, v) with depth d: solve A X = d [u v 1] - b."""
    A, b = M[:, :3], M[:, 3]
    pts = [np.linalg.solve(A, d * np.array([u, v, 1.0]) - b) for u, v, d in targets]
    return np.concatenate([np.array(pts), np.ones((len(pts), 1))], axis=1)


def test_nearest_point_kept_and_outside_points_dropped(tmp_path):
    hw = (30, 100)
    date_dir = write_synthetic_raw_calib(tmp_path / "2011_09_28", hw)
    R_rect = np.eye(4)
    R_rect[:3, :3] = np.array(
        [[0.99992, 0.00984, -0.00745], [-0.00987, 0.99994, -0.00428], [0.0074, 0.00435, 0.99996]]
    )
    calib = read_calib_file(date_dir / "calib_velo_to_cam.txt")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = calib["R"].reshape(3, 3), calib["T"]
    M = raw_projection(hw, 2) @ R_rect @ T
    # monodepth2's offset: pixel (u, v) lands in column round(u) - 1, row round(v) - 1.
    targets = [(11.0, 6.0, 8.0), (11.2, 5.9, 5.0), (11.0, 6.0, 9.0), (51.0, 21.0, 30.0), (400.0, 10.0, 7.0)]
    points = points_at_pixels(M, targets)
    write_velodyne(tmp_path / "v.bin", points)
    depth = generate_depth_map(date_dir, tmp_path / "v.bin", cam=2, value="camera-z")
    assert depth.shape == hw
    assert depth[5, 10] == pytest.approx(5.0, rel=1e-5)  # three points on one pixel: the nearest wins
    assert depth[20, 50] == pytest.approx(30.0, rel=1e-5)
    assert (depth > 0).sum() == 2  # the point at u = 400 is outside the 100-pixel-wide image
    wider = generate_depth_map(date_dir, tmp_path / "v.bin", cam=2, image_shape=(30, 500), value="camera-z")
    assert (wider > 0).sum() == 3 and wider[9, 399] == pytest.approx(7.0, rel=1e-5)
    # The default stores each kept point's velodyne x (the nearest by x wins), not its camera z.
    lidar_x = generate_depth_map(date_dir, tmp_path / "v.bin", cam=2)
    assert lidar_x[5, 10] == pytest.approx(points[1, 0], rel=1e-6)
    assert lidar_x[20, 50] == pytest.approx(points[3, 0], rel=1e-6)
    assert abs(points[1, 0] - 5.0) > 0.2  # the synthetic rig puts the velodyne behind the camera


def test_truncated_velodyne_file(tmp_path):
    (tmp_path / "v.bin").write_bytes(b"\0" * 17)
    with pytest.raises(MgdepthError, match="v.bin has 17 bytes"):
        load_velodyne_points(tmp_path / "v.bin")


# --------------------------------------------------------------------------- split lists


def test_read_split_list_real_monodepth2_and_sfmlearner_agree():
    mono = read_split_list(need(KITTI_SPLITS / "monodepth2" / "eigen" / "test_files.txt"))
    sfm = read_split_list(need(KITTI_SPLITS / "SfMLearner" / "test_files_eigen.txt"))
    assert len(mono) == 697 and mono == sfm
    assert mono[0] == ("2011_09_26/2011_09_26_drive_0002_sync", 69, "l")
    zhou = read_split_list(need(KITTI_SPLITS / "monodepth2" / "eigen_zhou" / "train_files.txt"))
    assert zhou[0] == ("2011_09_26/2011_09_26_drive_0022_sync", 473, "r") and len(zhou) == 39810
    assert read_split_list(need(KITTI_SPLITS / "monodepth2" / "odom" / "test_files_09.txt"))[1] == (
        "9",
        1,
        "l",
    )


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ("../../etc 5 l", "line 2"),
        ("/abs/2011_09_26_drive_0001_sync 5 l", "line 2"),
        ("2011_09_26/2011_09_26_drive_0001_sync 5", "line 2 is malformed"),
        ("2011_09_26/2011_09_26_drive_0001_sync five l", "line 2 is malformed"),
        ("2011_09_26/2011_09_26_drive_0001_sync 1\u00b2 l", "line 2 is malformed"),
        ("2011_09_26/2011_09_26_drive_0001_sync 5 x", "line 2 is malformed"),
        ("2011_09_26/x/image_04/data/0000000001.png", "line 2 is malformed"),
    ],
)
def test_read_split_list_refuses_bad_lines(tmp_path, line, fragment):
    path = tmp_path / "split.txt"
    path.write_text(f"2011_09_26/2011_09_26_drive_0001_sync 1 l\n{line}\n")
    with pytest.raises(MgdepthError) as err:
        read_split_list(path)
    assert str(path) in str(err.value) and fragment in str(err.value)


def test_read_split_list_with_root_refuses_symlink_escape(tmp_path):
    root = tmp_path / "raw"
    (root / "2011_09_26").mkdir(parents=True)
    os.symlink(tmp_path, root / "2011_09_26" / "outside")
    path = tmp_path / "split.txt"
    path.write_text("2011_09_26/outside 1 l\n")
    with pytest.raises(MgdepthError, match="escapes the dataset root"):
        read_split_list(path, root=root)
    assert read_split_list(path) == [("2011_09_26/outside", 1, "l")]  # lexically fine without a root


def test_real_sfmlearner_static_frames_and_test_scenes_parse():
    static = read_static_frames(need(KITTI_SPLITS / "SfMLearner" / "static_frames.txt"))
    assert sum(len(v) for v in static.values()) == 8044 and 386 in static["2011_09_26_drive_0009_sync"]
    scenes = read_test_scenes(need(KITTI_SPLITS / "SfMLearner" / "test_scenes_eigen.txt"))
    assert len(scenes) == 28 and "2011_09_26_drive_0117" in scenes
    # Every drive of the Eigen test files is one of the excluded test scenes.
    eigen = read_split_list(KITTI_SPLITS / "monodepth2" / "eigen" / "test_files.txt")
    assert {e.folder.split("/")[1].removesuffix("_sync") for e in eigen} <= scenes


# --------------------------------------------------------------------------- gt_depths.npz


def test_gt_depths_roundtrip_without_pickle(tmp_path):
    maps = [np.arange(12, dtype=np.float32).reshape(3, 4), np.ones((5, 7), dtype=np.float64)]
    assert save_gt_depths_npz(tmp_path / "gt.npz", iter(maps)) == 2
    with np.load(tmp_path / "gt.npz", allow_pickle=False) as npz:  # readable by plain numpy, no pickle
        assert sorted(npz.files) == ["depth_000000", "depth_000001"]
    loaded = load_gt_depths_npz(tmp_path / "gt.npz")
    assert [m.shape for m in loaded] == [(3, 4), (5, 7)] and all(m.dtype == np.float32 for m in loaded)
    np.testing.assert_array_equal(loaded[0], maps[0])
    assert [p.name for p in tmp_path.iterdir()] == ["gt.npz"]  # no temporary file left behind


def test_gt_depths_monodepth2_object_array_needs_explicit_pickle(tmp_path):
    data = np.empty(2, dtype=object)
    data[0], data[1] = np.zeros((3, 4), np.float32), np.full((2, 6), 4.0, np.float32)
    np.savez_compressed(tmp_path / "gt_depths.npz", data=data)
    with pytest.raises(MgdepthError) as err:
        load_gt_depths_npz(tmp_path / "gt_depths.npz")
    assert "object array" in str(err.value) and "allow_pickle=True" in str(err.value)
    loaded = load_gt_depths_npz(tmp_path / "gt_depths.npz", allow_pickle=True)
    assert [m.shape for m in loaded] == [(3, 4), (2, 6)] and loaded[1][0, 0] == 4.0


def test_gt_depths_stacked_and_bad_files(tmp_path):
    np.savez(tmp_path / "stacked.npz", data=np.ones((3, 4, 5)))
    assert len(load_gt_depths_npz(tmp_path / "stacked.npz")) == 3
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(MgdepthError, match="bad.npz is not a readable"):
        load_gt_depths_npz(tmp_path / "bad.npz")
    np.savez(tmp_path / "gap.npz", depth_000000=np.ones((2, 2)), depth_000002=np.ones((2, 2)))
    with pytest.raises(MgdepthError, match="missing some"):
        load_gt_depths_npz(tmp_path / "gap.npz")


def test_pick_val_is_deterministic_and_about_ten_percent():
    names = [f"drive_{i:02d}" for i in range(33)]
    val = pick_val(reversed(names))
    assert val == pick_val(names) and len(val) == 3
    assert pick_val(["a"]) == set() and pick_val(names, 0.0) == set() and len(pick_val(["a", "b"])) == 1


# --------------------------------------------------------------------------- kitti-raw preparer

SYN_HW = (30, 100)


def synthetic_raw(tmp_path: Path) -> Path:
    root = tmp_path / "raw"
    write_synthetic_raw_calib(root / "2011_09_28", SYN_HW)
    for drive, frames in [("0001", 6), ("0002", 5), ("0003", 4), ("0004", 5)]:
        make_kitti_drive(root, f"2011_09_28_drive_{drive}_sync", frames, SYN_HW)
    (tmp_path / "static.txt").write_text(
        "2011_09_28 2011_09_28_drive_0001_sync 0000000002\n2011_09_28 2011_09_28_drive_0001_sync 0000000003\n"
        "2011_09_26 2011_09_26_drive_0009_sync 0000000386\n"
    )
    (tmp_path / "test_scenes.txt").write_text("2011_09_26_drive_0117\n2011_09_28_drive_0003\n")
    return root


def run_raw(tmp_path: Path, root: Path, *extra: str) -> int:
    return main(
        ["prepare", "kitti-raw", "--raw", str(root), "--out", str(tmp_path / "out"), "--height", "15",
         "--width", "50", "--static-frames", str(tmp_path / "static.txt"),
         "--test-scenes", str(tmp_path / "test_scenes.txt"), *extra]
    )  # fmt: skip


def test_kitti_raw_frames_static_removal_test_exclusion_splits(tmp_path, capsys):
    root = synthetic_raw(tmp_path)
    assert run_raw(tmp_path, root) == 0
    out = tmp_path / "out"
    scenes = sorted(p.name for p in out.iterdir() if p.is_dir())
    expected = [f"2011_09_28_drive_{d}_sync_0{c}" for d in ("0001", "0002", "0004") for c in (2, 3)]
    assert scenes == expected  # drive 0003 is a test scene: not written at all
    assert len(frames_in(out / "2011_09_28_drive_0001_sync_02")) == 4  # 6 frames, 2 static removed
    assert len(frames_in(out / "2011_09_28_drive_0001_sync_03")) == 4
    assert len(frames_in(out / "2011_09_28_drive_0002_sync_02")) == 5
    # Frame 000002 of drive 0001 is the source frame 4 (2 and 3 were static): compare pixels.
    from mgdepth.data.preparers import resize_rgb
    from mgdepth.io import read_image

    src = read_image(root / "2011_09_28/2011_09_28_drive_0001_sync/image_02/data/0000000004.png")
    got = read_image(out / "2011_09_28_drive_0001_sync_02" / "000002.png")
    np.testing.assert_array_equal(got, resize_rgb(src, (15, 50)))
    # 3 training drives -> 1 validation drive (both cameras), chosen deterministically.
    assert split_names(out, "val") == ["2011_09_28_drive_0002_sync_02", "2011_09_28_drive_0002_sync_03"]
    assert len(split_names(out, "train")) == 4 and not set(split_names(out, "train")) & set(
        split_names(out, "val")
    )
    # cam 03 intrinsics come from P_rect_03 (its cx differs from P_rect_02 in the fixture).
    for cam in (2, 3):
        P = raw_projection(SYN_HW, cam)
        K = expected_resized_K(P[0, 0], P[0, 2], P[1, 1], P[1, 2], SYN_HW, (15, 50))
        np.testing.assert_allclose(
            read_cam(out / f"2011_09_28_drive_0001_sync_0{cam}" / "cam.txt"), K, rtol=1e-7
        )
    assert "excluded 1 test drive" in capsys.readouterr().out


def test_kitti_raw_resumes_and_skips_complete_scenes(tmp_path, capsys):
    root = synthetic_raw(tmp_path)
    assert run_raw(tmp_path, root, "--cam", "02") == 0
    out = tmp_path / "out"
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    # Simulate an interrupted run: one scene lost its completion marker and half its frames.
    broken = out / "2011_09_28_drive_0004_sync_02"
    (broken / ".complete").unlink()
    for p in sorted(broken.glob("*.png"))[2:]:
        p.unlink()
    capsys.readouterr()
    assert run_raw(tmp_path, root, "--cam", "02") == 0
    assert "wrote 1 scene(s), skipped 2 already complete" in capsys.readouterr().out
    assert len(frames_in(broken)) == 5 and (broken / ".complete").is_file()
    untouched = [p for p in stamps if broken not in p.parents]
    assert untouched and all(p.stat().st_mtime_ns == stamps[p] for p in untouched)
    # A complete scene of another size (or frame count) is never silently mixed in: the run stops.
    default_size = ["prepare", "kitti-raw", "--raw", str(root), "--out", str(tmp_path / "out"), "--cam", "02"]
    assert main(default_size) == 2
    assert "is complete but was prepared differently" in capsys.readouterr().err


def test_kitti_raw_real_calibration_intrinsics_and_velodyne_depth(tmp_path):
    root = tmp_path / "raw"
    copy_real_raw_calib(root / "2011_09_26")
    velo = load_velodyne_points(need(OBJECT_VIS / "velodyne" / "000001.bin"))
    make_kitti_drive(root, "2011_09_26_drive_0001_sync", 2, FULL_HW, cams=(2,), velodyne=velo)
    out = tmp_path / "out"
    argv = ["prepare", "kitti-raw", "--raw", str(root), "--out", str(out), "--cam", "02", "--with-depth"]
    assert main(argv) == 0
    scene = out / "2011_09_26_drive_0001_sync_02"
    K = expected_resized_K(FX, CX, FY, CY, FULL_HW, (128, 416))
    np.testing.assert_allclose(read_cam(scene / "cam.txt"), K, rtol=1e-7)
    assert K[0, 0] == pytest.approx(241.67446, abs=1e-4) and K[1, 2] == pytest.approx(58.67150, abs=1e-4)
    depth = np.load(scene / "depth" / "000000.npy")
    assert depth.shape == (128, 416) and depth.dtype == np.float32
    valid = depth > 0
    full = generate_depth_map(root / "2011_09_26", OBJECT_VIS / "velodyne" / "000001.bin")
    # 1/9 of the pixels: the near rows fill up, so the density rises but never above the full-size count.
    assert 1_000 < valid.sum() <= (full > 0).sum() and depth[valid].max() < 120
    # Same as projecting with the hand-rescaled object-format matrix, centre convention (no -1 offset).
    sx, sy = 416 / 1242, 128 / 375
    S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])
    M = S @ read_object_velo_to_image(OBJECT_VIS / "calib" / "000001.txt").matrix()
    np.testing.assert_allclose(depth, naive_depth(velo, M, (128, 416), offset=0), rtol=1e-6)


def test_kitti_raw_with_depth_projects_with_rescaled_intrinsics(tmp_path):
    hw, out_hw = (30, 100), (15, 50)
    root = tmp_path / "raw"
    date_dir = write_synthetic_raw_calib(root / "2011_09_28", hw)
    R_rect = np.eye(4)
    R_rect[:3, :3] = read_calib_file(date_dir / "calib_cam_to_cam.txt")["R_rect_00"].reshape(3, 3)
    v2c = read_calib_file(date_dir / "calib_velo_to_cam.txt")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = v2c["R"].reshape(3, 3), v2c["T"]
    sx, sy = out_hw[1] / hw[1], out_hw[0] / hw[0]
    S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1]])  # hand-written resize map
    M = S @ raw_projection(hw, 2) @ R_rect @ T
    # Output pixel centres at integer coordinates: (7.2, 3.1) -> column 7, row 3 (no 1-pixel offset here).
    pts = points_at_pixels(M, [(7.2, 3.1, 12.0), (7.0, 3.0, 20.0), (40.0, 12.0, 6.5), (-3.0, 5.0, 9.0)])
    make_kitti_drive(root, "2011_09_28_drive_0001_sync", 3, hw, cams=(2,), velodyne=pts)
    argv = ["prepare", "kitti-raw", "--raw", str(root), "--out", str(tmp_path / "out"), "--cam", "02",
            "--with-depth", "--height", "15", "--width", "50"]  # fmt: skip
    assert main([*argv, "--velodyne-depth", "camera-z"]) == 0
    depth = np.load(tmp_path / "out" / "2011_09_28_drive_0001_sync_02" / "depth" / "000001.npy")
    assert depth[3, 7] == pytest.approx(12.0, rel=1e-5) and depth[12, 40] == pytest.approx(6.5, rel=1e-5)
    assert (depth > 0).sum() == 2
    argv[argv.index("--out") + 1] = str(tmp_path / "default")
    assert main(argv) == 0  # default: the velodyne forward coordinate of the same two points
    depth = np.load(tmp_path / "default" / "2011_09_28_drive_0001_sync_02" / "depth" / "000001.npy")
    assert depth[3, 7] == pytest.approx(pts[0, 0], rel=1e-5) and depth[12, 40] == pytest.approx(pts[2, 0])


def test_kitti_raw_bad_inputs_name_the_file(tmp_path, capsys):
    root = synthetic_raw(tmp_path)
    drive = root / "2011_09_28/2011_09_28_drive_0002_sync"
    (drive / "image_02/data/0000000002.png").unlink()
    with pytest.raises(MgdepthError, match=r"frame\(s\) missing in .*drive_0002_sync/image_02/data"):
        from mgdepth.data import kitti

        kitti.plan_raw_scenes(root, [2], {}, set(), False)
    assert run_raw(tmp_path, root) == 2 and "first missing: 2" in capsys.readouterr().err
    (root / "2011_09_28" / "calib_cam_to_cam.txt").unlink()
    assert run_raw(tmp_path, root) == 2
    assert "2011_09_28/calib_cam_to_cam.txt does not exist" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # validation happens before anything is written
    (tmp_path / "static.txt").write_text("2011_09_28 drive_0001 7\n")
    assert run_raw(tmp_path, root) == 2 and "static.txt line 1 is malformed" in capsys.readouterr().err


def test_kitti_raw_missing_velodyne_and_wrong_image_size(tmp_path, capsys):
    root = tmp_path / "raw"
    write_synthetic_raw_calib(root / "2011_09_28", SYN_HW)
    make_kitti_drive(root, "2011_09_28_drive_0001_sync", 3, (32, 100), cams=(2,))
    out = str(tmp_path / "out")
    assert (
        main(["prepare", "kitti-raw", "--raw", str(root), "--out", out, "--cam", "02", "--with-depth"]) == 2
    )
    assert "velodyne file(s) missing, first" in capsys.readouterr().err
    assert main(["prepare", "kitti-raw", "--raw", str(root), "--out", out, "--cam", "02"]) == 2
    err = capsys.readouterr().err
    assert "0000000000.png is 100x32, expected 100x30" in err


# --------------------------------------------------------------------------- kitti-odom preparer


def test_kitti_odom_sequences_splits_poses_and_intrinsics(tmp_path, capsys):
    hw = (20, 60)
    root = make_kitti_odom(tmp_path / "odom", {"00": 10, "01": 5, "09": 4, "10": 3}, hw)
    for i, (seq, n) in enumerate({"00": 10, "01": 5, "09": 4, "10": 3}.items()):
        write_kitti_poses(tmp_path / "poses" / f"{seq}.txt", kitti_poses(n, seed=i))
    out = tmp_path / "out"
    argv = ["prepare", "kitti-odom", "--odom", str(root), "--out", str(out), "--height", "10",
            "--width", "30", "--sequences", "00-01,09,10", "--poses", str(tmp_path / "poses"),
            "--val-fraction", "0.2"]  # fmt: skip
    assert main(argv) == 0
    assert split_names(out, "test") == ["09", "10"]
    assert split_names(out, "train") == ["00", "01"] and split_names(out, "val") == ["00_val", "01_val"]
    counts = {s: len(frames_in(out / s)) for s in ("00", "00_val", "01", "01_val", "09", "10")}
    assert counts == {"00": 8, "00_val": 2, "01": 4, "01_val": 1, "09": 4, "10": 3}
    poses = np.loadtxt(out / "00_val" / "poses.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(poses, kitti_poses(10, seed=0)[8:], atol=1e-6)
    P = odom_projection(hw)
    K = expected_resized_K(P[0, 0], P[0, 2], P[1, 1], P[1, 2], hw, (10, 30))
    np.testing.assert_allclose(read_cam(out / "09" / "cam.txt"), K, rtol=1e-6)
    capsys.readouterr()
    assert main(argv) == 0 and "skipped 6 already complete" in capsys.readouterr().out


def test_kitti_odom_bad_inputs(tmp_path, capsys):
    root = make_kitti_odom(tmp_path / "odom", {"00": 4, "09": 3}, (20, 60))
    write_kitti_poses(tmp_path / "poses" / "00.txt", kitti_poses(5))
    base = ["prepare", "kitti-odom", "--odom", str(root), "--out", str(tmp_path / "out")]
    assert main(base + ["--sequences", "00", "--poses", str(tmp_path / "poses")]) == 2
    assert "00.txt has 5 poses but sequence 00 has 4 frames" in capsys.readouterr().err
    assert main(base) == 2  # default 00-10: sequence 01 is absent
    assert "sequences/01/image_2 does not exist" in capsys.readouterr().err
    calib = root / "sequences" / "09" / "calib.txt"
    calib.write_text(calib.read_text().replace("P2: ", "P2: nan "))
    assert main(base + ["--sequences", "09"]) == 2
    err = capsys.readouterr().err
    assert str(calib) in err and "'P2'" in err


# --------------------------------------------------------------------------- kitti-gt-depth preparer


def test_kitti_gt_depth_from_split_list(tmp_path, capsys):
    root = tmp_path / "raw"
    copy_real_raw_calib(root / "2011_09_26")
    drive = root / "2011_09_26" / "2011_09_26_drive_0005_sync"
    for i, src in enumerate(("000001.bin", "000002.bin")):
        copy_tree_file(OBJECT_VIS / "velodyne" / src, drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    split = tmp_path / "test_files.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0005_sync 0000000001 l\n"
        "2011_09_26/2011_09_26_drive_0005_sync 0 l\n"
        "2011_09_26/2011_09_26_drive_0005_sync 0 r\n"
    )
    out = tmp_path / "gt_depths.npz"
    assert (
        main(["prepare", "kitti-gt-depth", "--raw", str(root), "--split", str(split), "--out", str(out)]) == 0
    )
    maps = load_gt_depths_npz(out)
    velo = drive / "velodyne_points" / "data"
    np.testing.assert_array_equal(maps[0], generate_depth_map(root / "2011_09_26", velo / "0000000001.bin"))
    np.testing.assert_array_equal(maps[1], generate_depth_map(root / "2011_09_26", velo / "0000000000.bin"))
    np.testing.assert_array_equal(
        maps[2], generate_depth_map(root / "2011_09_26", velo / "0000000000.bin", cam=3)
    )
    assert not np.array_equal(maps[1], maps[2])  # the right camera sees the scan from 54 cm further left

    split.write_text("2011_09_26/2011_09_26_drive_0005_sync 0 l\n2011_09_26/2011_09_26_drive_0005_sync 7 l\n")
    assert (
        main(["prepare", "kitti-gt-depth", "--raw", str(root), "--split", str(split), "--out", str(out)]) == 2
    )
    err = capsys.readouterr().err
    assert "entry 2 names" in err and "0000000007.bin, which does not exist" in err
    assert len(load_gt_depths_npz(out)) == 3  # the earlier file is untouched by the failed run
