"""Metric scale from a known camera height: the road-plane fit on synthetic depth (outliers, a tilted
camera, frames with no road), the running sequence scale, the API, and the metric round trip through
predict-depth / eval-depth / predict-trajectory on rendered frames of the built-in world."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mgdepth.cli import main
from mgdepth.metric.road_plane import (
    NoGroundPlaneError,
    ScaleEstimate,
    SequenceScale,
    estimate_scale,
    fit_ground_plane,
    known_road_normal,
)

H, W = 60, 180


def intrinsics(h: int = H, w: int = W) -> np.ndarray:
    f = 0.58 * w
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Camera-to-world rotation (world y down): pitch about x (positive looks down), then roll."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    Rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rx @ Rz


def ground_depth(height: float, pitch_deg: float = 0.0, roll_deg: float = 0.0, K=None) -> np.ndarray:
    """Exact z-depth of the road plane y_world = height seen by a camera at the origin; sky = 0.

    Written out here (ray r = K^-1 [u, v, 1], world direction R r, hit where its y reaches the
    height), independently of mgdepth's back-projection."""
    K = intrinsics() if K is None else K
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    down = rays @ rotation(pitch_deg, roll_deg).T
    with np.errstate(divide="ignore"):
        t = np.where(down[..., 1] > 1e-6, height / down[..., 1], 0.0)
    return np.where(t < 1e4, t, 0.0)  # the ray parameter is the z-depth, rays having z = 1


def test_level_plane_with_outliers_gives_the_exact_height():
    depth = ground_depth(1.3)
    rng = np.random.default_rng(0)
    bottom = np.zeros_like(depth, bool)
    bottom[H // 2 :] = True
    outliers = bottom & (rng.random(depth.shape) < 0.3)
    depth[outliers] = rng.uniform(0.5, 40.0, outliers.sum())  # 30 % of the road: random depths
    depth[45:, 20:60] = 4.0  # a box standing on the road (a fronto-parallel face)
    plane = fit_ground_plane(depth, intrinsics())
    assert plane.height == pytest.approx(1.3, rel=1e-9)
    np.testing.assert_allclose(plane.normal, [0, 1, 0], atol=1e-9)
    assert plane.tilt_deg < 1e-6
    assert 0.3 < plane.inlier_fraction < 0.75
    # Depth in "network units" (1/7 of metres): the scale that restores metres is 7.
    est = estimate_scale(depth / 7.0, intrinsics(), 1.3)
    assert est.ok and est.scale == pytest.approx(7.0, rel=1e-9)


def test_tilted_camera_recovers_height_pitch_and_roll():
    depth = ground_depth(1.65, pitch_deg=8.0, roll_deg=-4.0)
    plane = fit_ground_plane(depth / 3.0, intrinsics())
    assert plane.height == pytest.approx(1.65 / 3.0, rel=1e-9)
    assert plane.pitch_deg == pytest.approx(8.0, abs=1e-6) and plane.roll_deg == pytest.approx(-4.0, abs=1e-6)
    expected_normal = rotation(8.0, -4.0).T @ np.array([0.0, 1.0, 0.0])  # the road's down axis, in the camera
    np.testing.assert_allclose(plane.normal, expected_normal, atol=1e-9)
    assert plane.tilt_deg == pytest.approx(np.degrees(np.arccos(expected_normal[1])), abs=1e-6)
    assert estimate_scale(depth / 3.0, intrinsics(), 1.65).scale == pytest.approx(3.0, rel=1e-9)


def test_frames_without_a_road_are_refused_with_a_reason():
    wall = np.full((H, W), 5.0)  # a wall filling the view: its normal is the camera's z axis
    with pytest.raises(NoGroundPlaneError, match="vertical"):
        fit_ground_plane(wall, intrinsics())
    est = estimate_scale(wall, intrinsics(), 1.65)
    assert not est.ok and est.scale is None and "vertical" in est.reason
    noise = np.random.default_rng(1).uniform(1.0, 50.0, (H, W))
    with pytest.raises(NoGroundPlaneError, match="holds only"):
        fit_ground_plane(noise, intrinsics())
    with pytest.raises(NoGroundPlaneError, match="positive depth"):
        fit_ground_plane(np.zeros((H, W)), intrinsics())


def test_strong_pitch_is_refused_unless_allowed():
    depth = ground_depth(1.5, pitch_deg=25.0)
    with pytest.raises(NoGroundPlaneError, match="tilted|vertical"):
        fit_ground_plane(depth, intrinsics())
    plane = fit_ground_plane(depth, intrinsics(), max_tilt_deg=30.0)
    assert plane.height == pytest.approx(1.5, rel=1e-9) and plane.pitch_deg == pytest.approx(25.0, abs=1e-6)


def test_known_mounting_angles_fix_the_normal_and_give_the_exact_height():
    """With the camera's pitch and roll given, only the height is fitted: exact among outliers, the
    normal is the one the free fit reports for that camera (one convention), and a wrong mounting
    angle is refused rather than turned into a scale."""
    depth = ground_depth(1.65, pitch_deg=6.0, roll_deg=2.0)
    rng = np.random.default_rng(3)
    outliers = (depth > 0) & (rng.random(depth.shape) < 0.3)
    depth[outliers] = rng.uniform(0.5, 40.0, outliers.sum())
    plane = fit_ground_plane(depth / 5.0, intrinsics(), camera_pitch_deg=6.0, camera_roll_deg=2.0)
    assert plane.height == pytest.approx(1.65 / 5.0, rel=1e-9)
    np.testing.assert_allclose(plane.normal, rotation(6.0, 2.0).T @ np.array([0.0, 1.0, 0.0]), atol=1e-12)
    assert plane.pitch_deg == pytest.approx(6.0, abs=1e-9) and plane.roll_deg == pytest.approx(2.0, abs=1e-9)
    free = fit_ground_plane(ground_depth(1.65, pitch_deg=6.0, roll_deg=2.0), intrinsics())
    np.testing.assert_allclose(known_road_normal(6.0, 2.0), free.normal, atol=1e-9)
    est = estimate_scale(depth / 5.0, intrinsics(), 1.65, camera_pitch_deg=6.0, camera_roll_deg=2.0)
    assert est.ok and est.scale == pytest.approx(5.0, rel=1e-9)
    # The same road seen by a camera pitched 6 deg, fitted as if it were level: few points lie
    # within 5 % of one level height, so the frame is refused with the reason.
    with pytest.raises(NoGroundPlaneError, match="mounted at that angle"):
        fit_ground_plane(ground_depth(1.65, pitch_deg=6.0), intrinsics(), camera_pitch_deg=-6.0)
    with pytest.raises(NoGroundPlaneError, match="holds only|below the camera"):
        fit_ground_plane(np.full((H, W), 5.0), intrinsics(), camera_pitch_deg=0.0)  # a wall
    with pytest.raises(Exception, match="camera pitch"):
        fit_ground_plane(depth, intrinsics(), camera_pitch_deg=float("nan"))


def test_on_a_curved_road_the_free_fit_extrapolates_and_the_level_fit_measures_the_road_seen():
    """A network's road often comes out slightly curved, its far part too near. Here the depth is
    the level road's times ``1 / (1 + 0.01 z)`` (0.99 at 1 m, 0.8 at 25 m). The free fit reads the
    curvature as a pitch and its height is the road's extrapolated to the camera's foot (z -> 0, no
    distortion there); the level fit's height is the robust centre of the heights of the road pixels
    it sees. The median-scaling reference of the depth metrics is the scale of the pixels seen, so
    that is what the level fit is nearer to (docs/metric.md). Expected values worked out here."""
    true = ground_depth(1.65)
    K = intrinsics()
    pred = true / (1.0 + 0.01 * true)
    free = fit_ground_plane(pred, K)
    level = fit_ground_plane(pred, K, camera_pitch_deg=0.0)
    seen = pred[H // 2 :] > 0
    heights = 1.65 * pred[H // 2 :][seen] / true[H // 2 :][seen]  # each road pixel's own height
    assert free.pitch_deg > 0.5  # the curvature read as the camera looking down
    assert free.height == pytest.approx(1.65, rel=0.01)
    assert level.height == pytest.approx(np.median(heights), rel=0.02)
    assert level.pitch_deg == 0.0 and level.height < 0.95 * free.height


def test_sequence_scale_is_a_running_median_robust_to_bad_frames():
    seq = SequenceScale()
    assert seq.add(ScaleEstimate(None, None, "no road")) is None
    assert seq.add(ScaleEstimate(10.0, None)) == 10.0
    seq.add(ScaleEstimate(11.0, None))
    assert seq.add(ScaleEstimate(40.0, None)) == 11.0  # one wild frame does not move it
    seq.add(ScaleEstimate(10.5, None))
    assert seq.current == pytest.approx(10.75)
    summary = seq.summary()
    assert summary["frames_with_plane"] == 4 and summary["frames_refused"] == 1


def test_bad_camera_height_is_a_user_error():
    from mgdepth.errors import MgdepthError

    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(MgdepthError, match="camera height"):
            estimate_scale(ground_depth(1.0), intrinsics(), bad)


# --------------------------------------------------------------------------- the built-in world


@pytest.fixture(scope="module")
def world(module_tmp) -> Path:
    """Two test scenes of 5 frames of the built-in world at 64x224 (the shipped model's size)."""
    root = module_tmp.mktemp("metric_world") / "world"
    from mgdepth.data.world import render_world_dataset

    render_world_dataset(root, 64, 224, 0, 0, 2, frames_per_scene=5, seed=4242, progress=False)
    return root


def test_exact_world_depth_gives_the_true_scale(world):
    from mgdepth.data.prepared import image_size, load_scene, read_depth

    scene = load_scene(world / "world_test_000")
    for frame, depth_path in zip(scene.frames, scene.depth_paths, strict=True):
        gt = read_depth(depth_path, image_size(frame))
        est = estimate_scale(gt / 9.0, scene.intrinsics, 1.65)
        # the world's camera height varies by +-1 cm around 1.65 m, its pitch by +-0.4 deg
        assert est.ok and est.scale == pytest.approx(9.0, rel=0.012)


def test_eval_depth_camera_height_on_exact_depth_recovers_metres(world, tmp_path, capsys):
    """Predictions = ground truth / 9 (a perfect network up to scale): the camera-height scaling
    gives back metres, so its abs rel is near 0 and its scale error within the world's 1 cm."""
    from mgdepth.data.prepared import image_size, load_scene, read_depth
    from mgdepth.evaluation.predictions import save_predictions

    names, preds = [], []
    for scene_name in ("world_test_000", "world_test_001"):
        scene = load_scene(world / scene_name)
        for frame, d in zip(scene.frames, scene.depth_paths, strict=True):
            gt = read_depth(d, image_size(frame))
            names.append(f"{scene_name}/{frame.stem}")
            preds.append(np.where(gt > 0, gt, 1000.0).astype(np.float32) / 9.0)
    npz = tmp_path / "pred.npz"
    save_predictions(npz, names, preds)
    out = tmp_path / "ev.json"
    code = main(["eval-depth", "--predictions", str(npz), "--data", str(world), "--protocol", "generic",
                 "--scaling", "camera-height", "--scale-per", "frame", "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert report["scaling"] == "camera-height" and report["n_images"] == 10
    assert report["frame_scale_error"]["max_abs"] < 0.012
    assert report["sequence_scale_error"]["max_abs"] < 0.012
    assert report["abs_rel"] < 0.015
    assert report["median_scaled_same_images"]["abs_rel"] < 0.015
    assert "camera height 1.65 m" in capsys.readouterr().out
    assert report["plane_fit"] == {"max_tilt_deg": 15.0}
    # The world's camera is mounted level (pitch +-0.4 deg): --camera-pitch 0 fits the height alone.
    code = main(["eval-depth", "--predictions", str(npz), "--data", str(world), "--protocol", "generic",
                 "--scaling", "camera-height", "--scale-per", "frame", "--camera-pitch", "0",
                 "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert report["plane_fit"] == {"max_tilt_deg": 15.0, "camera_pitch_deg": 0.0, "camera_roll_deg": 0.0}
    # Exact otherwise; what is left is the world's own pitch (+-0.4 deg moves the far road's height),
    # which a free fit follows and a fixed normal cannot: 3 % median, 6 % at most on world9000.
    assert report["frame_scale_error"]["max_abs"] < 0.07 and report["n_refused"] == 0
    assert abs(report["sequence_scale_error"]["mean"]) < 0.02
    assert "road normal fixed by the mounting: pitch 0 deg, roll 0 deg" in capsys.readouterr().out
    code = main(["eval-depth", "--predictions", str(npz), "--data", str(world), "--protocol", "generic",
                 "--scaling", "camera-height", "--camera-roll", "2"])
    assert code == 2 and "--camera-pitch" in capsys.readouterr().err


def test_predict_depth_camera_height_writes_metres_and_says_so(world, tmp_path, capsys):
    """The shipped model on 5 world frames: depth_info.json says metres; each written map is the
    network's relative depth times the running median of the frames' road-plane scales."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.prepared import load_scene
    from mgdepth.io import read_image

    scene = load_scene(world / "world_test_000")
    out = tmp_path / "pred"
    code = main(["predict-depth", str(world / "world_test_000"), "--out", str(out), "--format", "npy",
                 "--no-colour", "--camera-height", "1.65", "--intrinsics",
                 str(world / "world_test_000/cam.txt"), "--no-progress", "--device", "cpu"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "intrinsics from intrinsics file" in printed
    assert "metric depth from camera height 1.65 m" in printed
    assert "--sequence-scale parallax with --camera-pitch" in printed  # the more accurate scale, named
    info = json.loads((out / "depth_info.json").read_text())
    assert info["units"] == "metres" and info["camera_height"] == 1.65 and info["scale_per"] == "sequence"
    model = load_model(shipped_checkpoint(), device="cpu")
    frame_scales, api_scales = [], []
    for frame in scene.frames:
        rel = model.predict_depth(read_image(frame))
        est = estimate_scale(rel, scene.intrinsics, 1.65)
        api_scales.append(est.scale)
        record = info["frames"][f"world_test_000/{frame.stem}"]
        frame_scales.append(record["frame_scale"])
        # predict-depth runs the frames as one batch, this loop one at a time: the depth differs in
        # the last float bits (batch-size dependent kernels), which can move a RANSAC inlier.
        assert record["frame_scale"] == pytest.approx(est.scale, rel=2e-3)
        assert record["scale"] == pytest.approx(np.median(frame_scales), rel=1e-6)
        written = np.load(out / "world_test_000" / f"{frame.stem}_depth.npy")
        np.testing.assert_allclose(written, rel * record["scale"], rtol=1e-5)
    # API: the same per-frame scale and plane, and the metric depth itself.
    result = model.predict_metric_depth(read_image(scene.frames[0]), scene.intrinsics, 1.65)
    assert result.ok and result.scale == pytest.approx(api_scales[0], rel=1e-6)
    assert result.plane.height * result.scale == pytest.approx(1.65, rel=1e-9)
    first = read_image(scene.frames[0])
    level = model.predict_metric_depth(first, scene.intrinsics, 1.65, camera_pitch_deg=0.0)
    assert level.ok and level.plane.pitch_deg == 0.0
    assert level.plane.height * level.scale == pytest.approx(1.65)
    np.testing.assert_allclose(
        model.predict_depth(first, camera_height=1.65, intrinsics=scene.intrinsics,
                            camera_pitch_deg=0.0), level.depth, rtol=1e-6)
    metric = model.predict_depth(read_image(scene.frames[0]), camera_height=1.65, intrinsics=scene.intrinsics)
    np.testing.assert_allclose(metric, result.depth)
    # A rerun into the same folder without --camera-height would mix units: refused.
    code = main(["predict-depth", str(world / "world_test_000"), "--out", str(out), "--format", "npy",
                 "--no-colour", "--no-progress", "--device", "cpu"])
    assert code == 2 and "metres" in capsys.readouterr().err


def test_predict_depth_refuses_frames_without_road_until_a_scale_exists(tmp_path):
    """predict-depth's per-frame step: in a sequence, a frame with no road plane before any other
    frame gave one is refused (not written in an unknown unit); after one, it takes the running
    scale. Each refusal is recorded with its reason."""
    import argparse

    from mgdepth.camera.sources import Camera
    from mgdepth.commands.depth_metric import DepthMetric

    args = argparse.Namespace(
        out=tmp_path, camera_height=1.3, max_tilt=15.0, pointcloud=None, pointcloud_max_depth=None,
        scale_per="sequence", sequence_scale="road", parallax_refine_steps=30, overwrite=False,
        intrinsics=None, hfov=None, calibration=None, colmap=None,
    )
    metric = DepthMetric(args, single_image=False)
    camera = Camera(intrinsics(), "test", (H, W))
    wall, road = np.full((H, W), 5.0), ground_depth(1.3) / 4.0
    seq = tmp_path / "clip"
    assert metric.finish(seq / "000000", wall, camera) is None
    np.testing.assert_allclose(metric.finish(seq / "000001", road, camera), road * 4.0, rtol=1e-6)
    np.testing.assert_allclose(metric.finish(seq / "000002", wall, camera), wall * 4.0, rtol=1e-6)
    assert metric.refused == 1
    metric.write_info()
    info = json.loads((tmp_path / "depth_info.json").read_text())
    assert "vertical" in info["frames"]["clip/000000"]["refused"]
    assert "vertical" in info["frames"]["clip/000002"]["no_plane"]
    assert info["frames"]["clip/000002"]["scale"] == pytest.approx(4.0)
    assert info["sequences"]["clip"]["frames_refused"] == 2
    # Scaled per frame, the second wall is refused too.
    args.scale_per = "frame"
    per_frame = DepthMetric(args, single_image=False)
    assert per_frame.finish(seq / "000001", road, camera) is not None
    assert per_frame.finish(seq / "000002", wall, camera) is None


def test_predict_depth_parallax_sequence_scale_is_the_metric_trajectorys(world, tmp_path, capsys):
    """--sequence-scale parallax: every frame of the folder gets the parallax_depth_scale of the
    sequence's metric trajectory (the API's, with the default photometric refinement of its poses), and
    depth_info.json records it beside the road's."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.prepared import load_scene
    from mgdepth.io import read_image
    from mgdepth.metric.trajectory import PARALLAX_REFINE_STEPS

    scene = load_scene(world / "world_test_000")
    out = tmp_path / "pred"
    code = main(["predict-depth", str(world / "world_test_000"), "--out", str(out), "--format", "npy",
                 "--no-colour", "--camera-height", "1.65", "--camera-pitch", "0", "--sequence-scale",
                 "parallax", "--intrinsics", str(world / "world_test_000/cam.txt"), "--no-progress",
                 "--device", "cpu"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "scaled by their parallax" in printed and "--sequence-scale parallax with" not in printed
    info = json.loads((out / "depth_info.json").read_text())
    assert info["sequence_scale"] == "parallax"
    entry = info["parallax"]["world_test_000"]
    model = load_model(shipped_checkpoint(), device="cpu")
    frames = [read_image(f) for f in scene.frames]
    assert entry["refine_steps"] == PARALLAX_REFINE_STEPS > 0
    api = model.predict_metric_trajectory(frames, scene.intrinsics, 1.65, refine_steps=PARALLAX_REFINE_STEPS,
                                          parallax=True, camera_pitch_deg=0.0)
    assert entry["scale"] == pytest.approx(api.parallax_depth_scale, rel=1e-6)
    assert entry["road_plane_scale"] == pytest.approx(api.scale, rel=1e-6)
    assert entry["scale"] == pytest.approx(api.scale * api.length_factor / api.image_length_factor, rel=1e-9)
    for frame, image in zip(scene.frames, frames, strict=True):
        record = info["frames"][f"world_test_000/{frame.stem}"]
        assert record["scale"] == pytest.approx(entry["scale"], rel=1e-9)
        written = np.load(out / "world_test_000" / f"{frame.stem}_depth.npy")
        np.testing.assert_allclose(written, model.predict_depth(image) * entry["scale"], rtol=1e-4)


def test_predict_depth_parallax_falls_back_to_the_road_scale_without_a_trajectory(world, tmp_path, capsys):
    """Two frames are too few for the PoseNet's 3-frame snippets: the folder keeps the road's running
    scale, says why, and every frame is still written in metres."""
    import shutil

    folder = tmp_path / "two"
    folder.mkdir()
    for name in ("000000.png", "000001.png"):
        shutil.copy(world / "world_test_000" / name, folder / name)
    out = tmp_path / "pred"
    code = main(["predict-depth", str(folder), "--out", str(out), "--format", "npy", "--no-colour",
                 "--camera-height", "1.65", "--camera-pitch", "0", "--sequence-scale", "parallax",
                 "--intrinsics", str(world / "world_test_000/cam.txt"), "--no-progress", "--device", "cpu"])
    assert code == 0
    assert "kept the road's scale" in capsys.readouterr().out
    info = json.loads((out / "depth_info.json").read_text())
    entry = info["parallax"]["two"]
    assert entry["scale"] is None and "sequence_length" in entry["reason"]
    road = info["sequences"]["two"]["scale"]
    assert info["frames"]["two/000001"]["scale"] == pytest.approx(road)
    assert (out / "two" / "000000_depth.npy").is_file() and (out / "two" / "000001_depth.npy").is_file()


def test_eval_depth_parallax_sequence_scale(world, tmp_path, capsys):
    """eval-depth --sequence-scale parallax scores each scene at its metric trajectory's parallax
    scale (the API's; here with PoseNet's unrefined poses), keeps the road-plane scale beside it, and
    refuses what it cannot do."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.prepared import load_scene
    from mgdepth.io import read_image

    out = tmp_path / "ev.json"
    base = ["eval-depth", "--checkpoint", str(shipped_checkpoint()), "--data", str(world), "--protocol",
            "generic", "--scaling", "camera-height", "--camera-pitch", "0", "--device", "cpu"]
    unrefined = ["--sequence-scale", "parallax", "--parallax-refine-steps", "0"]
    assert main([*base, *unrefined, "--json", str(out)]) == 0
    assert "by their parallax scale" in capsys.readouterr().out
    report = json.loads(out.read_text())
    model = load_model(shipped_checkpoint(), device="cpu")
    for name in ("world_test_000", "world_test_001"):
        scene = load_scene(world / name)
        api = model.predict_metric_trajectory([read_image(f) for f in scene.frames], scene.intrinsics, 1.65,
                                              parallax=True, camera_pitch_deg=0.0)
        seq = report["sequences"][name]
        assert seq["scale_from"] == "parallax"
        assert seq["scale"] == pytest.approx(api.parallax_depth_scale, rel=1e-6)
        assert seq["scale_error"] == pytest.approx(seq["scale"] / seq["true_scale"] - 1, rel=1e-9)
        assert seq["road_plane_scale"] == pytest.approx(np.median(seq_scales(report, name)), rel=1e-9)
        for record in report["per_image"]:
            if record["sequence"] == name:
                assert record["scale"] == pytest.approx(seq["scale"], rel=1e-12)
    assert main([*base, "--sequence-scale", "parallax", "--scale-per", "frame"]) == 2
    assert "--sequence-scale parallax needs --scale-per sequence" in capsys.readouterr().err
    assert main([*base, "--sequence-scale", "parallax", "--parallax-refine-steps", "-1"]) == 2
    assert "--parallax-refine-steps must be >= 0" in capsys.readouterr().err


def seq_scales(report: dict, name: str) -> list[float]:
    return [r["frame_scale"] for r in report["per_image"] + report["refused"]
            if r["sequence"] == name and r["frame_scale"] is not None]


def test_predict_depth_camera_height_needs_intrinsics(world, tmp_path, capsys):
    code = main(["predict-depth", str(world / "world_test_000" / "000000.png"), "--out", str(tmp_path / "p"),
                 "--camera-height", "1.65", "--no-progress", "--device", "cpu"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--intrinsics" in err and "--camera-height" in err


def test_predict_trajectory_camera_height_scales_the_translations(world, tmp_path, capsys):
    from mgdepth.poses import read_kitti_poses

    scene = world / "world_test_001"
    plain, metric, searched = tmp_path / "plain.txt", tmp_path / "metric.txt", tmp_path / "searched.txt"
    common = ["--no-progress", "--device", "cpu"]
    assert main(["predict-trajectory", str(scene), "--out", str(plain), *common]) == 0
    assert main(["predict-trajectory", str(scene), "--out", str(metric), "--camera-height", "1.65",
                 "--metric-translation", "posenet", *common]) == 0
    printed = capsys.readouterr().out
    assert "intrinsics from the prepared scene's cam.txt" in printed and "path length" in printed
    assert "PoseNet's translation lengths" in printed
    info = json.loads((tmp_path / "metric_metric.json").read_text())
    assert info["units"] == "metres" and info["frames_with_plane"] + info["frames_refused"] == 5
    assert info["scale"] == pytest.approx(np.median(info["frame_scales"]))
    assert info["translation"] == "posenet" and info["length_factor"] is None
    assert info["scale_source"] == "depth-scale" and info["depth_scale_lengths"] == "posenet"
    a, b = read_kitti_poses(plain).poses, read_kitti_poses(metric).poses
    np.testing.assert_allclose(b[:, :3, :3], a[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(b[:, :3, 3], a[:, :3, 3] * info["scale"], rtol=1e-4, atol=1e-6)
    # The default: the same poses with every translation times one factor searched against the road.
    assert main(["predict-trajectory", str(scene), "--out", str(searched), "--camera-height", "1.65",
                 *common]) == 0
    info = json.loads((tmp_path / "searched_metric.json").read_text())
    assert info["translation"] == "sequence" and len(info["step_factors"]) == 4
    # The textured road passes the trust check; the log line and the JSON name the source and why.
    assert "scale source length-search" in capsys.readouterr().out
    assert info["scale_source"] == "length-search" and info["length_trust"]["fallback"] == "image"
    assert info["length_trust"]["contrast"] > info["length_trust"]["min_contrast"]
    factor = info["length_factor"] if info["length_factor"] is not None else 1.0
    c = read_kitti_poses(searched).poses
    np.testing.assert_allclose(c[:, :3, :3], a[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(c[:, :3, 3], a[:, :3, 3] * info["scale"] * factor, rtol=1e-4, atol=1e-6)
    bad = ["predict-trajectory", str(scene), "--out", str(tmp_path / "bad.txt"), "--camera-height", "1.65"]
    assert main([*bad, "--min-search-contrast", "-1", *common]) == 2
    assert "--min-search-contrast: min_contrast must be a number >= 0, got -1" in capsys.readouterr().err
