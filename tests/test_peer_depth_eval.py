"""`mgdepth eval-depth` gives monodepth2's and SC-SfMLearner's figures for the same predictions.

The references below re-derive each tool's published procedure step by step (monodepth2
``export_gt_depth.py`` + ``kitti_utils.generate_depth_map(..., vel_depth=True)`` + ``evaluate_depth.py``;
SC-SfMLearner ``eval_depth.py``), never through mgdepth's code. ``cv2.resize(..., INTER_LINEAR)`` is
re-derived as torch's bilinear interpolation with half-pixel centres (the same taps when enlarging).
The frames are the two real KITTI velodyne scans in ../shared, placed as one 2011_09_26 drive.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mgdepth.cli import main
from tests.fixtures_datasets import OBJECT_VIS, copy_real_raw_calib, copy_tree_file, need

DRIVE = "2011_09_26/2011_09_26_drive_0005_sync"
MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0
NET_HW = (192, 640)  # monodepth2's evaluation input size


def _scan(root: Path, frame: int) -> Path:
    return root / DRIVE / "velodyne_points" / "data" / f"{frame:010d}.bin"


@pytest.fixture
def kitti_root(tmp_path) -> tuple[Path, Path]:
    need(OBJECT_VIS / "velodyne" / "000001.bin")
    root = tmp_path / "raw"
    copy_real_raw_calib(root / "2011_09_26")
    for i, src in enumerate(("000001.bin", "000002.bin")):
        copy_tree_file(OBJECT_VIS / "velodyne" / src, _scan(root, i))
    split = tmp_path / "test_files.txt"
    split.write_text(f"{DRIVE} 0 l\n{DRIVE} 1 l\n")
    return root, split


def _calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, value = line.split(":", 1)
        try:
            out[key] = np.array([float(v) for v in value.split()])
        except ValueError:
            pass
    return out


def monodepth2_gt(calib_dir: Path, velo_file: Path) -> np.ndarray:
    """kitti_utils.generate_depth_map(calib_dir, velo, cam=2, vel_depth=True) as published."""
    cam2cam = _calib(calib_dir / "calib_cam_to_cam.txt")
    velo2cam = _calib(calib_dir / "calib_velo_to_cam.txt")
    velo2cam = np.vstack([np.hstack([velo2cam["R"].reshape(3, 3), velo2cam["T"][:, None]]), [0, 0, 0, 1.0]])
    im_shape = cam2cam["S_rect_02"][::-1].astype(np.int32)
    R_cam2rect = np.eye(4)
    R_cam2rect[:3, :3] = cam2cam["R_rect_00"].reshape(3, 3)
    P_velo2im = cam2cam["P_rect_02"].reshape(3, 4) @ R_cam2rect @ velo2cam
    velo = np.fromfile(velo_file, dtype=np.float32).reshape(-1, 4).astype(np.float64)
    velo[:, 3] = 1.0
    velo = velo[velo[:, 0] >= 0]
    pts = (P_velo2im @ velo.T).T
    pts[:, :2] = pts[:, :2] / pts[:, 2:3]
    pts[:, 2] = velo[:, 0]  # vel_depth=True
    pts[:, 0] = np.round(pts[:, 0]) - 1
    pts[:, 1] = np.round(pts[:, 1]) - 1
    keep = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] < im_shape[1]) & (pts[:, 1] < im_shape[0])
    pts = pts[keep]
    depth = np.zeros(im_shape[:2])
    depth[pts[:, 1].astype(int), pts[:, 0].astype(int)] = pts[:, 2]
    inds = pts[:, 1] * (im_shape[1] - 1) + pts[:, 0] - 1  # monodepth2's sub2ind, as published
    values, counts = np.unique(inds, return_counts=True)
    for dd in values[counts > 1]:
        same = np.where(inds == dd)[0]
        depth[int(pts[same[0], 1]), int(pts[same[0], 0])] = pts[same, 2].min()
    depth[depth < 0] = 0
    return depth.astype(np.float32)  # export_gt_depth.py stores float32


def cv2_resize_linear(image: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    t = torch.from_numpy(np.asarray(image, dtype=np.float64))[None, None]
    return F.interpolate(t, size=hw, mode="bilinear", align_corners=False)[0, 0].numpy()


def errors(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    thresh = np.maximum(gt / pred, pred / gt)
    return np.array([
        np.mean(np.abs(gt - pred) / gt),
        np.mean((gt - pred) ** 2 / gt),
        np.sqrt(np.mean((gt - pred) ** 2)),
        np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2)),
        (thresh < 1.25).mean(),
        (thresh < 1.25**2).mean(),
        (thresh < 1.25**3).mean(),
    ])  # fmt: skip


def garg_mask(gt: np.ndarray) -> np.ndarray:
    h, w = gt.shape
    crop = np.array([0.40810811 * h, 0.99189189 * h, 0.03594771 * w, 0.96405229 * w]).astype(np.int32)
    crop_mask = np.zeros(gt.shape)
    crop_mask[crop[0] : crop[1], crop[2] : crop[3]] = 1
    return np.logical_and(np.logical_and(gt > MIN_DEPTH, gt < MAX_DEPTH), crop_mask)


def monodepth2_eval(pred_disps: np.ndarray, gts: list[np.ndarray]) -> np.ndarray:
    """evaluate_depth.py, eigen split, monocular (median scaling)."""
    rows = []
    for pred_disp, gt in zip(pred_disps, gts, strict=True):
        pred_depth = 1 / cv2_resize_linear(pred_disp, gt.shape)
        mask = garg_mask(gt)
        pred_depth, gt_depth = pred_depth[mask], gt[mask]
        pred_depth *= np.median(gt_depth) / np.median(pred_depth)
        pred_depth[pred_depth < MIN_DEPTH] = MIN_DEPTH
        pred_depth[pred_depth > MAX_DEPTH] = MAX_DEPTH
        rows.append(errors(gt_depth.astype(np.float64), pred_depth))
    return np.array(rows).mean(0)


def sc_sfmlearner_eval(pred_depths: np.ndarray, gts: list[np.ndarray]) -> np.ndarray:
    """SC-SfMLearner eval_depth.py, --dataset kitti (resize 1/depth, Garg crop, median scaling)."""
    rows = []
    for pred, gt in zip(pred_depths, gts, strict=True):
        pred_inv = cv2_resize_linear(1 / (pred + 1e-6), gt.shape)
        pred_depth = 1 / (pred_inv + 1e-6)
        mask = garg_mask(gt)
        val_pred, val_gt = pred_depth[mask], gt[mask]
        val_pred *= np.median(val_gt) / np.median(val_pred)
        val_pred[val_pred < MIN_DEPTH] = MIN_DEPTH
        val_pred[val_pred > MAX_DEPTH] = MAX_DEPTH
        rows.append(errors(val_gt.astype(np.float64), val_pred))
    return np.array(rows).mean(0)


def fixed_disparities() -> np.ndarray:
    """Two network-size disparity maps (fixed, seeded): a flat road seen from 1.65 m with the
    2011_09_26 camera, capped at 80 m, with multiplicative texture."""
    rng = np.random.default_rng(12)
    sy = NET_HW[0] / 375
    fy, cy = 721.5377 * sy, (172.854 + 0.5) * sy - 0.5
    rows = np.arange(NET_HW[0], dtype=np.float64)[:, None]
    road = np.where(rows > cy + 1, fy * 1.65 / np.maximum(rows - cy, 1e-9), 80.0)
    depth = np.minimum(road, 80.0) * np.ones(NET_HW)
    maps = [1 / depth * np.exp(0.1 * rng.standard_normal(NET_HW)) for _ in range(2)]
    return np.array(maps, dtype=np.float32)


KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _figures(path: Path) -> np.ndarray:
    data = json.loads(path.read_text())
    return np.array([data[k] for k in KEYS])


def test_eval_depth_gives_monodepth2_figures(kitti_root, tmp_path):
    root, split = kitti_root
    disps = fixed_disparities()
    np.save(tmp_path / "disps.npy", disps)  # monodepth2's --ext_disp_to_eval / --save_pred_disps file
    gts = [monodepth2_gt(root / "2011_09_26", _scan(root, i)) for i in range(2)]
    reference = monodepth2_eval(disps, gts)
    base = ["eval-depth", "--data", str(root), "--split", str(split), "--json", str(tmp_path / "m.json")]
    preds = ["--predictions", str(tmp_path / "disps.npy"), "--predictions-hold", "disparity"]

    assert main([*base, *preds]) == 0  # ground truth projected from the scans
    np.testing.assert_allclose(_figures(tmp_path / "m.json"), reference, rtol=1e-5)

    # The same through a monodepth2-layout gt_depths.npz written by mgdepth (pickled 'data').
    gt_file = tmp_path / "gt_depths.npz"
    argv = ["prepare", "kitti-gt-depth", "--raw", str(root), "--split", str(split), "--out", str(gt_file)]
    assert main([*argv, "--layout", "monodepth2"]) == 0
    stored = np.load(gt_file, allow_pickle=True)["data"]  # how evaluate_depth.py reads it
    assert stored.dtype == object and len(stored) == 2
    for got, want in zip(stored, gts, strict=True):
        differ = np.argwhere(got != want)  # only where monodepth2's sub2ind wraps rows (edge columns)
        assert got.dtype == np.float32 and len(differ) <= 5
        assert all(col in (0, want.shape[1] - 1) for _, col in differ)
    assert main([*base, *preds, "--gt-depth", str(gt_file), "--allow-pickle"]) == 0
    np.testing.assert_allclose(_figures(tmp_path / "m.json"), reference, rtol=1e-5)

    # Before the fix (camera-z gt, depth resized) the figures differ well beyond 4 digits.
    assert main([*base, *preds, "--velodyne-depth", "camera-z", "--resize", "depth"]) == 0
    old = _figures(tmp_path / "m.json")
    assert np.abs(old[:4] / reference[:4] - 1).max() > 0.005


def test_eval_depth_gives_sc_sfmlearner_figures(kitti_root, tmp_path):
    root, split = kitti_root
    depths = 1.0 / fixed_disparities().astype(np.float64)
    np.save(tmp_path / "predictions.npy", depths)  # test_disp.py's predictions.npy (float64 depths)
    gts = [monodepth2_gt(root / "2011_09_26", _scan(root, i)) for i in range(2)]
    reference = sc_sfmlearner_eval(depths, gts)
    out = tmp_path / "s.json"
    argv = ["eval-depth", "--data", str(root), "--split", str(split), "--json", str(out),
            "--predictions", str(tmp_path / "predictions.npy"), "--predictions-hold", "depth"]  # fmt: skip
    assert main([*argv, "--resize", "sc-sfmlearner"]) == 0
    np.testing.assert_allclose(_figures(out), reference, rtol=1e-5)
    assert main(argv) == 0  # plain disparity resizing: SC's 1e-6 moves the 4th to 5th digit only
    np.testing.assert_allclose(_figures(out), reference, rtol=1e-3)


def test_unnamed_prediction_arrays_must_match_the_split(kitti_root, tmp_path, capsys):
    root, split = kitti_root
    base = ["eval-depth", "--data", str(root), "--split", str(split), "--predictions"]
    np.save(tmp_path / "three.npy", np.ones((3, *NET_HW), dtype=np.float32))
    assert main([*base, str(tmp_path / "three.npy"), "--predictions-hold", "disparity"]) == 2
    assert "holds 3 predictions but the kitti test set has 2 images" in capsys.readouterr().err
    np.save(tmp_path / "two.npy", fixed_disparities())
    assert main([*base, str(tmp_path / "two.npy")]) == 2
    assert "--predictions-hold disparity" in capsys.readouterr().err  # which quantity: the user says
    np.save(tmp_path / "ints.npy", np.ones((2, *NET_HW), dtype=np.int64))
    assert main([*base, str(tmp_path / "ints.npy"), "--predictions-hold", "depth"]) == 2
    assert "floating-point" in capsys.readouterr().err
    zero = fixed_disparities()
    zero[1, 0, 0] = 0
    np.save(tmp_path / "zero.npy", zero)
    assert main([*base, str(tmp_path / "zero.npy"), "--predictions-hold", "disparity"]) == 2
    assert "disparities <= 0" in capsys.readouterr().err
