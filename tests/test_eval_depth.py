"""Depth metrics and protocols (hand-computed values, crops, resizing, Make3D), saved predictions,
and the eval-depth command on prepared / KITTI / Make3D data (through --predictions)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mgdepth.cli import main
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import (
    aggregate,
    compute_depth_errors,
    crop_box,
    crop_mask,
    evaluate_depth_pair,
    format_depth_table,
    make3d_crop_gt,
    make3d_crop_image,
    resize_bilinear,
    resize_nearest_cv2,
)
from mgdepth.evaluation.predictions import PredictionFile, save_predictions
from mgdepth.evaluation.samples import kitti_samples

SPLITS = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_splits"


# --------------------------------------------------------------------------- metrics


def test_metrics_by_hand():
    gt = np.array([1.0, 1.0, 1.0, 1.0])
    pred = np.array([1.0, 1.3, 1.6, 2.0])
    m = compute_depth_errors(gt, pred)
    assert set(m) == {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}
    assert m["abs_rel"] == pytest.approx((0 + 0.3 + 0.6 + 1.0) / 4)
    assert m["sq_rel"] == pytest.approx((0 + 0.09 + 0.36 + 1.0) / 4)
    assert m["rmse"] == pytest.approx(np.sqrt((0.09 + 0.36 + 1.0) / 4))
    assert m["rmse_log"] == pytest.approx(
        np.sqrt((np.log(1.3) ** 2 + np.log(1.6) ** 2 + np.log(2.0) ** 2) / 4)
    )
    # thresholds 1.25, 1.5625, 1.953125 against ratios 1, 1.3, 1.6, 2.0
    assert (m["a1"], m["a2"], m["a3"]) == (0.25, 0.5, 0.75)
    m10 = compute_depth_errors(gt, pred, log10=True)
    assert m10["rmse_log"] == pytest.approx(m["rmse_log"] / np.log(10))
    assert m10["abs_rel"] == m["abs_rel"]


def test_metrics_are_asymmetric_in_gt():
    m = compute_depth_errors(np.array([2.0, 4.0]), np.array([4.0, 2.0]))
    assert m["abs_rel"] == pytest.approx((2 / 2 + 2 / 4) / 2)  # divided by the gt, not the prediction
    assert m["sq_rel"] == pytest.approx((4 / 2 + 4 / 4) / 2)
    with pytest.raises(MgdepthError, match="positive"):
        compute_depth_errors(np.array([1.0, 0.0]), np.array([1.0, 1.0]))


# --------------------------------------------------------------------------- crops


def test_crop_boxes_for_kitti_size():
    # Garg: rows 0.40810811-0.99189189, cols 0.03594771-0.96405229, truncated to int32
    assert crop_box((375, 1242), "garg") == (153, 371, 44, 1197)
    # Eigen: rows 0.3324324-0.91351351, cols 0.0359477-0.96405229
    assert crop_box((375, 1242), "eigen") == (124, 342, 44, 1197)
    mask = crop_mask((375, 1242), "garg")
    assert mask.sum() == (371 - 153) * (1197 - 44)
    assert (
        mask[153, 44] and mask[370, 1196] and not mask[152, 44] and not mask[153, 1197] and not mask[371, 500]
    )
    assert crop_mask((10, 10), "none").all()


def test_kitti_crop_and_caps_decide_the_pixels():
    rng = np.random.default_rng(0)
    gt = rng.uniform(2.0, 60.0, (375, 1242))
    pred = gt * 0.5
    pred[:150] = 1e4  # outside the Garg crop (rows < 153): must not matter
    gt[300, 600] = 95.0  # beyond 80 m: not a valid gt pixel
    gt[301, 600] = 0.0  # no lidar return
    m = evaluate_depth_pair(pred, gt, "kitti", "garg")
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12) and m["a1"] == 1.0
    assert m["scale"] == pytest.approx(2.0)
    assert m["n_pixels"] == (371 - 153) * (1197 - 44) - 2
    # the Eigen crop starts at row 124 and so sees the bad rows above 150
    eigen = evaluate_depth_pair(pred, gt, "kitti", "eigen")
    bad_fraction = (150 - 124) * (1197 - 44) / eigen["n_pixels"]
    assert eigen["a1"] < 1.0 - 0.9 * bad_fraction and eigen["abs_rel"] > 0.1


def test_median_scaling_makes_scaled_prediction_perfect_and_clamps():
    gt = np.linspace(1.0, 70.0, 400 * 500).reshape(400, 500)
    m = evaluate_depth_pair(0.037 * gt, gt, "kitti", "none")
    assert m["scale"] == pytest.approx(1 / 0.037)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12) and m["rmse"] == pytest.approx(0.0, abs=1e-9)
    unscaled = evaluate_depth_pair(0.037 * gt, gt, "kitti", "none", median_scaling=False)
    assert unscaled["scale"] == 1.0
    # unscaled 0.037 gt is clamped below at 1e-3 only where smaller; abs_rel = 1 - 0.037 everywhere
    assert unscaled["abs_rel"] == pytest.approx(1 - 0.037, rel=1e-9)
    # predictions above the 80 m cap are clamped to 80 before the metrics
    far = evaluate_depth_pair(
        np.full_like(gt, 500.0), np.full_like(gt, 40.0), "kitti", "none", median_scaling=False
    )
    assert far["abs_rel"] == pytest.approx(1.0)  # |40 - 80| / 40


def test_prediction_is_resized_bilinearly_to_the_gt():
    gt = np.full((12, 40), 10.0)
    pred = np.full((6, 20), 3.0)  # half size, constant: resizing keeps it constant
    m = evaluate_depth_pair(pred, gt, "kitti", "none")
    assert m["abs_rel"] == pytest.approx(0.0) and m["n_pixels"] == 12 * 40
    with pytest.raises(MgdepthError, match="NaN"):
        evaluate_depth_pair(np.full((6, 20), np.nan), gt)
    with pytest.raises(MgdepthError, match="no valid ground-truth pixel"):
        evaluate_depth_pair(pred, np.zeros((12, 40)))


def test_resize_matches_torch_bilinear_and_cv2_nearest():
    a = np.random.default_rng(1).uniform(1, 50, (7, 13)).astype(np.float32)
    t = torch.from_numpy(a).double()[None, None]  # float64, like resize_bilinear
    for size in ((21, 40), (3, 5), (7, 30)):
        ref = F.interpolate(t, size=size, mode="bilinear", align_corners=False)[0, 0].numpy()
        np.testing.assert_allclose(resize_bilinear(a, size), ref, rtol=1e-12)
        # torch's legacy 'nearest' is OpenCV INTER_NEAREST: floor(i * in / out)
        ref_nn = F.interpolate(t, size=size, mode="nearest")[0, 0].numpy()
        np.testing.assert_array_equal(resize_nearest_cv2(a, size), ref_nn)
    # by hand: 4 -> 3 rows takes rows floor(0), floor(1.33), floor(2.67) = 0, 1, 2 (not centred)
    np.testing.assert_array_equal(resize_nearest_cv2(np.arange(4.0)[:, None], (3, 1))[:, 0], [0, 1, 2])


# --------------------------------------------------------------------------- Make3D


def test_make3d_crops():
    image = np.zeros((2272, 1704, 3), dtype=np.uint8)
    image[710:1562] = 7
    cropped = make3d_crop_image(image)
    assert cropped.shape == (852, 1704, 3) and (cropped == 7).all()  # rows (2272-852)/2 .. (2272+852)/2
    assert make3d_crop_image(cropped).shape == cropped.shape  # already 2:1: unchanged
    with pytest.raises(MgdepthError, match="portrait"):
        make3d_crop_image(np.zeros((1704, 2272, 3), dtype=np.uint8))  # a rotated decode
    gt = np.arange(55)[:, None] * np.ones((1, 305))
    band = make3d_crop_gt(gt)
    assert band.shape == (21, 305) and band[0, 0] == 17 and band[-1, 0] == 37  # rows (55-21)/2 .. (55+21)/2


def test_make3d_protocol_by_hand():
    gt = np.full((55, 305), 200.0)  # rows outside the central band: ignored
    gt[17:38] = 10.0
    gt[17:38, :5] = 20.0
    gt[17:38, 5:10] = 80.0  # >= 70 m: excluded (C1)
    pred = np.full((21, 305), 2.0)  # at the band's size: no resize
    pred[:, :5] = 8.0  # these pixels read 4x too far after scaling
    m = evaluate_depth_pair(pred, gt, "make3d")
    # valid: 21 x 5 pixels of gt 20 / pred 8 and 21 x 295 of gt 10 / pred 2; medians 10 and 2 -> scale 5
    assert m["scale"] == pytest.approx(5.0) and m["n_pixels"] == 21 * 300
    w_bad = 5 / 300
    # scaled pred 40 vs gt 20 on the bad pixels: abs_rel 1, log10 ratio log10(2)
    assert m["abs_rel"] == pytest.approx(w_bad * 1.0)
    assert m["rmse_log"] == pytest.approx(np.sqrt(w_bad * np.log10(2.0) ** 2))
    assert m["rmse"] == pytest.approx(np.sqrt(w_bad * 400.0))
    # the 70 m cap applies to the scaled prediction
    capped = evaluate_depth_pair(
        np.full((21, 305), 30.0), np.full((55, 305), 10.0), "make3d", median_scaling=False
    )
    assert capped["abs_rel"] == pytest.approx(2.0)  # 30 m, not capped; now push above 70
    capped = evaluate_depth_pair(
        np.full((21, 305), 300.0), np.full((55, 305), 10.0), "make3d", median_scaling=False
    )
    assert capped["abs_rel"] == pytest.approx(6.0)  # |10 - 70| / 10


def test_make3d_prediction_resized_nearest_to_the_band():
    gt = np.full((55, 305), 10.0)
    pred = np.ones((192, 640))
    pred[:, ::2] = 3.0  # alternate columns: nearest sampling picks exact values, never blends
    m = evaluate_depth_pair(pred, gt, "make3d", median_scaling=False)
    cols = np.floor(np.arange(305) * (1.0 / (305 / 640))).astype(int)
    picked = np.where(cols % 2 == 0, 3.0, 1.0)
    assert m["abs_rel"] == pytest.approx(np.mean(np.abs(10 - picked) / 10))


# --------------------------------------------------------------------------- aggregation / table


def test_aggregate_is_mean_per_image_and_table_layout():
    a = evaluate_depth_pair(np.full((2, 2), 2.0), np.full((2, 2), 1.0), "generic", median_scaling=False)
    b = evaluate_depth_pair(np.full((10, 10), 1.0), np.full((10, 10), 1.0), "generic", median_scaling=False)
    agg = aggregate([a, b])
    assert agg["abs_rel"] == pytest.approx(0.5)  # (1 + 0) / 2, not pixel-weighted (4 vs 100 pixels)
    assert "scale" not in agg
    table = format_depth_table(agg, "test")
    header, _, row = table.splitlines()
    assert [h.strip() for h in header.split("|")] == [
        "Method", "Abs Rel", "Sq Rel", "RMSE", "RMSE log", "δ<1.25", "δ<1.25²", "δ<1.25³"
    ]  # fmt: skip
    assert [v.strip() for v in row.split("|")][:3] == ["test", "0.500", "0.500"]
    with pytest.raises(MgdepthError):
        aggregate([])


def test_generic_protocol_ignores_zero_gt_and_has_no_crop():
    gt = np.full((8, 8), 5.0)
    gt[0, 0] = 0.0
    pred = np.full((8, 8), 5.0)
    pred[0, 0] = 1e3
    m = evaluate_depth_pair(pred, gt, "generic", median_scaling=False)
    assert m["abs_rel"] == 0.0 and m["n_pixels"] == 63


# --------------------------------------------------------------------------- saved predictions


def test_predictions_file_round_trip_with_mixed_sizes(tmp_path):
    depths = [
        np.random.default_rng(i).uniform(1, 9, hw).astype(np.float32) for i, hw in enumerate([(5, 7), (6, 4)])
    ]
    save_predictions(tmp_path / "p.npz", ["a", "b"], depths)
    f = PredictionFile(tmp_path / "p.npz")
    assert f.names == ["a", "b"] and len(f) == 2
    assert isinstance(f.depths, np.memmap)  # np.savez stores uncompressed: read one image at a time
    for i in range(2):
        np.testing.assert_array_equal(f.depth(i), depths[i])
    # compressed files and files without 'hw' still load
    np.savez_compressed(
        tmp_path / "c.npz", depth=np.stack([depths[0], depths[0]]), names=np.array(["x", "y"])
    )
    g = PredictionFile(tmp_path / "c.npz")
    np.testing.assert_array_equal(g.depth(1), depths[0])


def test_predictions_file_refuses_pickles_and_bad_files(tmp_path):
    np.savez(tmp_path / "o.npz", depth=np.ones((1, 2, 2), np.float32), names=np.array(["a"], dtype=object))
    with pytest.raises(MgdepthError, match="no pickle"):
        PredictionFile(tmp_path / "o.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(MgdepthError, match="not a readable npz"):
        PredictionFile(tmp_path / "bad.npz")
    np.savez(tmp_path / "k.npz", depth=np.ones((1, 2, 2), np.float32))
    with pytest.raises(MgdepthError, match="no 'names' array"):
        PredictionFile(tmp_path / "k.npz")


# --------------------------------------------------------------------------- eval-depth command


def _prepared(tmp_path: Path) -> tuple[Path, list[str], list[np.ndarray]]:
    root = tmp_path / "prep"
    rng = np.random.default_rng(5)
    names, gts = [], []
    for scene in ("s1", "s2"):
        frames = []
        for _ in range(2):
            gt = rng.uniform(1.0, 50.0, (12, 16)).astype(np.float32)
            gt[0] = 0.0  # invalid row
            frames.append(Frame(image=rng.integers(0, 255, (12, 16, 3), dtype=np.uint8), depth=gt))
            gts.append(gt)
        write_scene(root, scene, frames, np.eye(3))
        names += [f"{scene}/000000", f"{scene}/000001"]
    write_split_files(root, {"train": [], "val": ["s1", "s2"]})
    return root, names, gts


def test_eval_depth_generic_from_predictions(tmp_path, capsys):
    root, names, gts = _prepared(tmp_path)
    preds = [0.25 * g + 1e-3 for g in gts]
    preds[3] = preds[3] * np.linspace(0.5, 1.5, 16)[None, :].astype(np.float32)  # one imperfect image
    save_predictions(tmp_path / "p.npz", names[::-1], preds[::-1])  # order differs: matched by name
    out = tmp_path / "r.json"
    args = [
        "eval-depth",
        "--protocol",
        "generic",
        "--predictions",
        str(tmp_path / "p.npz"),
        "--data",
        str(root),
    ]
    assert main([*args, "--json", str(out)]) == 0
    assert "Abs Rel" in capsys.readouterr().out
    data = json.loads(out.read_text())
    per = [evaluate_depth_pair(p, g, "generic") for p, g in zip(preds, gts, strict=True)]
    assert data["n_images"] == 4 and data["protocol"] == "generic" and data["median_scaling"] is True
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
        assert data[key] == pytest.approx(np.mean([m[key] for m in per]), rel=1e-12)
    assert data["abs_rel"] > 0.01 and [p["name"] for p in data["per_image"]] == names


def test_eval_depth_count_and_name_mismatch(tmp_path, capsys):
    root, names, gts = _prepared(tmp_path)
    save_predictions(tmp_path / "three.npz", names[:3], gts[:3])
    args = ["eval-depth", "--protocol", "generic", "--data", str(root), "--predictions"]
    assert main([*args, str(tmp_path / "three.npz")]) == 2
    assert "holds 3 predictions but the generic test set has 4 images" in capsys.readouterr().err
    save_predictions(tmp_path / "wrong.npz", [*names[:3], "s9/000000"], gts)
    assert main([*args, str(tmp_path / "wrong.npz")]) == 2
    assert "no prediction named 's2/000001'" in capsys.readouterr().err


@pytest.mark.skipif(not SPLITS.is_dir(), reason=f"reference data absent: {SPLITS}")
def test_kitti_names_agree_on_both_real_eigen_list_formats(tmp_path):
    mono = kitti_samples(tmp_path, SPLITS / "monodepth2" / "eigen" / "test_files.txt", None)
    sfm = kitti_samples(tmp_path, SPLITS / "SfMLearner" / "test_files_eigen.txt", None)
    assert len(mono) == len(sfm) == 697
    assert [s.name for s in mono] == [s.name for s in sfm]
    assert mono[0].name == "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l"
    bench = kitti_samples(tmp_path, SPLITS / "monodepth2" / "eigen_benchmark" / "test_files.txt", None)
    assert len(bench) == 652 and all(len(s.name.split()[1]) == 10 for s in bench)  # unpadded in the file
    with pytest.raises(MgdepthError, match="velodyne scan .* is missing"):
        mono[0].load_gt()  # no KITTI raw here: the projected gt names the missing scan


def test_eval_depth_kitti_with_gt_npz(tmp_path):
    from mgdepth.data.kitti import save_gt_depths_npz

    split = tmp_path / "split.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n2011_09_26/2011_09_26_drive_0002_sync 70 l\n"
    )
    yy, xx = np.mgrid[0:375, 0:1242]
    gts = [(5 + 60 * xx / 1242 + k * np.sin(yy / 30.0)).astype(np.float32) for k in (2, 4)]  # smooth scenes
    save_gt_depths_npz(tmp_path / "gt.npz", gts)
    names = [s.name for s in kitti_samples(tmp_path, split, None)]
    preds = [resize_bilinear(g, (128, 416)).astype(np.float32) for g in gts]  # network-size predictions
    save_predictions(tmp_path / "p.npz", names, preds)
    out = tmp_path / "k.json"
    base = [
        "eval-depth",
        "--data",
        str(tmp_path),
        "--split",
        str(split),
        "--gt-depth",
        str(tmp_path / "gt.npz"),
    ]
    assert main([*base, "--predictions", str(tmp_path / "p.npz"), "--crop", "eigen", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    pairs = list(zip(preds, gts, strict=True))
    expected = aggregate([evaluate_depth_pair(p, g, "kitti", "eigen", resize="inverse") for p, g in pairs])
    assert data["abs_rel"] == pytest.approx(expected["abs_rel"], rel=1e-12)  # disparity resized
    assert 0.0 < data["abs_rel"] < 0.01  # smooth gt: resampling error only
    assert data["resize"] == "disparity"
    argv = [*base, "--predictions", str(tmp_path / "p.npz"), "--crop", "eigen", "--json", str(out)]
    assert main([*argv, "--resize", "depth"]) == 0
    by_depth = aggregate([evaluate_depth_pair(p, g, "kitti", "eigen", resize="depth") for p, g in pairs])
    assert json.loads(out.read_text())["abs_rel"] == pytest.approx(by_depth["abs_rel"], rel=1e-12)
    assert by_depth["abs_rel"] != pytest.approx(expected["abs_rel"], rel=1e-3)
    assert data["crop"] == "eigen" and data["max_depth"] == 80.0 and data["rmse_log_base"] == "e"
    save_gt_depths_npz(tmp_path / "gt1.npz", gts[:1])
    bad = [
        "eval-depth",
        "--data",
        str(tmp_path),
        "--split",
        str(split),
        "--gt-depth",
        str(tmp_path / "gt1.npz"),
    ]
    assert main([*bad, "--predictions", str(tmp_path / "p.npz")]) == 2


def test_eval_depth_make3d_with_real_loader(tmp_path):
    from PIL import Image
    from scipy.io import savemat

    rng = np.random.default_rng(3)
    (tmp_path / "Test134").mkdir()
    (tmp_path / "Gridlaserdata").mkdir()
    depths = []
    for name in ("a", "b"):
        Image.fromarray(rng.integers(0, 255, (400, 300, 3), dtype=np.uint8)).save(
            tmp_path / "Test134" / f"img-{name}.jpg"
        )
        grid = rng.uniform(1, 90, (55, 305, 4))
        savemat(tmp_path / "Gridlaserdata" / f"depth_sph_corr-{name}.mat", {"Position3DGrid": grid})
        depths.append(grid[:, :, 3].astype(np.float32))
    preds = [rng.uniform(1, 5, (150, 300)).astype(np.float32) for _ in depths]  # at the 2:1 crop of 400x300
    save_predictions(tmp_path / "m.npz", ["a", "b"], preds)
    out = tmp_path / "m.json"
    args = [
        "eval-depth",
        "--protocol",
        "make3d",
        "--data",
        str(tmp_path),
        "--predictions",
        str(tmp_path / "m.npz"),
    ]
    assert main([*args, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    expected = aggregate([evaluate_depth_pair(p, d, "make3d") for p, d in zip(preds, depths, strict=True)])
    assert data["rmse_log"] == pytest.approx(expected["rmse_log"], rel=1e-6)
    assert data["max_depth"] == 70.0 and data["rmse_log_base"] == "10" and data["n_images"] == 2


class _StubModel:
    """Stands in for mgdepth.api's model: depth = 1 + mean intensity, one (1,H,W) map an image."""

    def __init__(self):
        self.batches: list[int] = []

    def predict_depth(self, images):
        self.batches.append(len(images))
        return [np.full((1, *im.shape[:2]), 1.0 + im.mean(), dtype=np.float64) for im in images]


def test_predict_with_model_batches_and_checks():
    from mgdepth.evaluation.predictions import predict_with_model

    images = [np.full((4, 6, 3), i, dtype=np.uint8) for i in range(5)]
    model = _StubModel()
    out = predict_with_model(model, images, batch_size=2)
    assert model.batches == [2, 2, 1]
    assert [d.shape for d in out] == [(4, 6)] * 5 and all(d.dtype == np.float32 for d in out)
    assert [float(d[0, 0]) for d in out] == [1.0, 2.0, 3.0, 4.0, 5.0]
    model.predict_depth = lambda batch: []
    with pytest.raises(MgdepthError, match="returned 0 depth maps for 2 images"):
        predict_with_model(model, images[:2], batch_size=2)
    with pytest.raises(MgdepthError, match="batch-size"):
        predict_with_model(model, images, batch_size=0)
