"""The metric trajectory's translation lengths, searched against the road (mgdepth.metric.trajectory)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mgdepth.errors import MgdepthError
from mgdepth.inference.pose_refine import sequence_length_factor, translation_length_factors
from mgdepth.metric.parallax import UNTRUSTED_REASON, ParallaxScale
from mgdepth.metric.road_plane import fit_ground_plane, road_pixels
from mgdepth.metric.trajectory import LengthTrust, judge_length_search, metric_relative_poses


@pytest.fixture(scope="module")
def drive():
    """Seven frames of the built-in world at 64x224 with their exact depth and poses."""
    from mgdepth.data.world import render_sequence

    seq = render_sequence(seed=31, num_frames=7, height=64, width=224)
    return seq.intrinsics, [seq.render(i) for i in range(7)]


def _pair(drive, target=1, source=0):
    K, frames = drive
    t, s = frames[target], frames[source]
    T = np.linalg.inv(s.pose) @ t.pose  # T_target->source: target camera points into the source camera
    image = lambda f: torch.as_tensor(f.image).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    depth = torch.as_tensor(t.depth)[None, None].float()
    return K, image(t), image(s), depth, T, t


def test_road_pixels_are_the_plane_of_the_lower_region_without_objects():
    h, w, height = 32, 64, 1.5
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 15.5], [0, 0, 1]])
    v = np.arange(h, dtype=np.float64)[:, None] - K[1, 2]
    depth = np.where(v > 0, height * K[1, 1] / np.maximum(v, 1e-9), 500.0) * np.ones((1, w))
    depth[24:30, 10:20] = 4.0  # a box standing on the road
    plane = fit_ground_plane(depth, K, camera_pitch_deg=0.0)
    assert plane.height == pytest.approx(height, rel=1e-6)
    road = road_pixels(depth, K, plane)
    assert not road[:16].any()  # above the region (the horizon and the sky)
    assert not road[24:30, 10:20].any()  # the box is not road
    assert road[16:][depth[16:] != 4.0].mean() > 0.95


@pytest.mark.parametrize("true_factor", [1.1, 0.85])
def test_search_recovers_a_mis_scaled_translation_on_the_exact_road(drive, true_factor):
    """Exact depth and rotation, every translation shortened (or lengthened) by the same factor: the
    road pixels say by how much. Per pair the photometric minimum scatters by about 3 % at 224x64 even
    with the exact geometry (texture sampling), so the median over six pairs is checked."""
    K, frames = drive
    found = []
    for i in range(1, len(frames)):
        _, target, source, depth, T, frame = _pair(drive, i, i - 1)
        assert np.linalg.norm(T[:3, 3]) > 0.3  # the drive moves enough for a parallax on the road
        road = road_pixels(frame.depth, K, fit_ground_plane(frame.depth, K, camera_pitch_deg=0.0))
        assert road.sum() > 1000 and (frame.classes[road] == 1).mean() > 0.95  # class 1: ground
        wrong = T.copy()
        wrong[:3, 3] /= true_factor
        weights = torch.as_tensor(road)[None, None].float()
        f = translation_length_factors(target, source, depth, torch.as_tensor(wrong)[None].float(),
                                       torch.as_tensor(K).float(), weights)
        assert f.shape == (1,) and f.dtype == torch.float64
        found.append(float(f[0]))
    assert np.isfinite(found).all()
    assert np.median(found) == pytest.approx(true_factor, rel=0.02)
    assert np.max(np.abs(np.asarray(found) / true_factor - 1)) < 0.05


def test_search_gives_nan_without_pixels_or_motion(drive):
    K, target, source, depth, T, frame = _pair(drive)
    Ts = torch.as_tensor(np.stack([T, T]))
    Ts[1, :3, 3] = 0.0  # at rest: the length changes nothing
    weights = torch.ones(2, 1, *frame.depth.shape)
    weights[0] = 0.0  # no pixel to compare
    f = translation_length_factors(target.expand(2, -1, -1, -1), source.expand(2, -1, -1, -1),
                                   depth.expand(2, -1, -1, -1), Ts.float(), torch.as_tensor(K).float(),
                                   weights)
    assert torch.isnan(f).all()
    with pytest.raises(MgdepthError, match="weights must be"):
        translation_length_factors(target, source, depth, Ts[:1].float(), torch.as_tensor(K).float(),
                                   weights)


def test_sequence_factor_is_the_path_length_weighted_mean_of_the_found_steps():
    assert sequence_length_factor(np.array([1.1, np.nan, 1.3]), np.array([1.0, 5.0, 3.0])) == pytest.approx(
        (1.1 * 1 + 1.3 * 3) / 4
    )
    assert sequence_length_factor(np.array([np.nan, np.nan]), np.array([1.0, 1.0])) is None


def test_metric_relative_poses_by_mode():
    rel = np.tile(np.eye(4), (3, 1, 1))
    rel[:, :3, 3] = [[0, 0, -1.0], [0, 0, -2.0], [0.5, 0, -1.0]]
    steps = np.array([1.2, np.nan, 0.9])
    seq = metric_relative_poses(rel, 10.0, steps, 1.05, "sequence")
    np.testing.assert_allclose(seq[:, :3, 3], rel[:, :3, 3] * 10.5)
    frame = metric_relative_poses(rel, 10.0, steps, 1.05, "frame")
    np.testing.assert_allclose(frame[:, :3, 3], rel[:, :3, 3] * np.array([12.0, 10.5, 9.0])[:, None])
    pose = metric_relative_poses(rel, 10.0, steps, 1.05, "posenet")
    np.testing.assert_allclose(pose[:, :3, 3], rel[:, :3, 3] * 10.0)
    np.testing.assert_allclose(seq[:, :3, :3], rel[:, :3, :3])
    with pytest.raises(MgdepthError, match="translation='road'"):
        metric_relative_poses(rel, 10.0, steps, 1.05, "road")


def test_api_metric_trajectory_applies_its_factors(drive):
    """The shipped model on the three frames: the sequence mode is PoseNet's relative poses times the
    scale and one factor; the frame mode takes each step's own factor where one was found."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint

    K, frames = drive
    images = [f.image for f in frames[:3]]
    model = load_model(shipped_checkpoint(), device="cpu")
    plain = model.predict_relative_poses(images)
    seq = model.predict_metric_trajectory(images, K, 1.65, camera_pitch_deg=0.0)
    assert seq.scale == pytest.approx(np.median(seq.frame_scales)) and len(seq.frame_scales) == 3
    # The textured default drive keeps the road search: its minimum is deep (contrast ~0.55-0.6).
    assert seq.scale_source == "length-search" and seq.applied_length_factor == seq.length_factor
    assert seq.length_trust["contrast"] > 0.45 and seq.summary()["scale_source"] == "length-search"
    assert seq.step_factors.shape == (2,) and seq.poses.shape == (3, 4, 4)
    assert seq.length_factor is not None and 0.8 < seq.length_factor < 1.3
    factor = seq.length_factor if seq.length_factor is not None else 1.0
    np.testing.assert_allclose(seq.relative[:, :3, 3], plain[:, :3, 3] * seq.scale * factor, rtol=1e-6)
    np.testing.assert_allclose(seq.relative[:, :3, :3], plain[:, :3, :3], atol=1e-9)
    frame = model.predict_metric_trajectory(images, K, 1.65, translation="frame", camera_pitch_deg=0.0)
    expected = np.where(np.isfinite(frame.step_factors), frame.step_factors, factor)
    np.testing.assert_allclose(frame.relative[:, :3, 3], plain[:, :3, 3] * (seq.scale * expected)[:, None],
                               rtol=1e-6)
    assert seq.image_length_factor is None and seq.parallax_depth_scale is None  # parallax=False
    with_parallax = model.predict_metric_trajectory(images, K, 1.65, parallax=True, camera_pitch_deg=0.0)
    np.testing.assert_allclose(with_parallax.relative, seq.relative, rtol=1e-9)  # the same trajectory
    assert with_parallax.parallax_depth_scale == pytest.approx(
        seq.scale * seq.length_factor / with_parallax.image_length_factor, rel=1e-9
    )
    posenet = model.predict_metric_trajectory(images, K, 1.65, translation="posenet", camera_pitch_deg=0.0)
    assert posenet.length_factor is None and posenet.summary()["translation"] == "posenet"
    with pytest.raises(MgdepthError, match="intrinsics"):
        model.predict_metric_trajectory(images, None, 1.65)
    every2 = model.predict_metric_trajectory(images, K, 1.65, scale_every=2, camera_pitch_deg=0.0)
    assert len(every2.frame_scales) + every2.frames_refused == 2  # frames 0 and 2
    assert np.isnan(every2.step_factors[0])  # the step into frame 1 is not searched
    assert every2.step_factors[1] == pytest.approx(seq.step_factors[1], rel=1e-9, nan_ok=True)
    with pytest.raises(MgdepthError, match="scale_every"):
        model.predict_metric_trajectory(images, K, 1.65, scale_every=0)


def _flat_road(world) -> None:
    """The world's asphalt, every mip level, replaced by its mean colour: a road without texture (the
    lane paint stays)."""
    atlas, tex = world.atlas, world.ids.asphalt
    for level in range(int(atlas.levels[tex])):
        key = tex * atlas.max_levels + level
        start, side = int(atlas.level_offset[key]), int(atlas.level_size[key])
        rgb = atlas.texels[start : start + side * side, :3]
        rgb[:] = rgb.mean(axis=0, keepdims=True)


def test_a_road_without_texture_falls_back_to_the_depth_scale_and_says_so(caplog):
    """The drive of the fixture with a flat asphalt: the road search's minimum is shallow (contrast
    ~0.25 against ~0.55 textured, docs/metric.md), so the sequence takes the depth scale, its length
    searched against the whole image, and the result, its summary and the log say why."""
    from mgdepth.api import load_model
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.world import render_sequence

    seq = render_sequence(seed=31, num_frames=5, height=64, width=224)
    _flat_road(seq.world)
    images = [seq.render(i).image for i in range(5)]
    model = load_model(shipped_checkpoint(), device="cpu")
    with caplog.at_level("WARNING", logger="mgdepth"):
        flat = model.predict_metric_trajectory(images, seq.intrinsics, 1.65, camera_pitch_deg=0.0)
    assert flat.scale_source == "depth-scale" and flat.depth_scale_lengths == "image"
    assert "low road texture" in flat.scale_source_reason and flat.length_trust["contrast"] < 0.45
    assert flat.length_trust["road_texture"] < 0.028
    assert "not trusted (low road texture" in caplog.text
    summary = flat.summary()
    assert summary["scale_source"] == "depth-scale" and "contrast" in summary["scale_source_reason"]
    assert flat.image_length_factor is not None and flat.applied_length_factor == flat.image_length_factor
    plain = model.predict_relative_poses(images)
    expected = plain[:, :3, 3] * flat.scale * flat.image_length_factor
    np.testing.assert_allclose(flat.relative[:, :3, 3], expected, rtol=1e-6)
    assert flat.parallax_depth_scale == pytest.approx(flat.scale)  # no trusted road length: the road's
    parallax = ParallaxScale.of_trajectory(flat, refine_steps=0)  # predict-depth keeps the road scale
    assert parallax.scale is None and parallax.reason.startswith(UNTRUSTED_REASON + " (low road texture")


def test_the_trust_rules_and_their_reasons():
    factors = np.array([1.0, 1.1, np.nan, 0.9, np.nan])
    contrast = np.array([0.6, 0.7, 0.5, 0.65, np.nan])  # the last step was not searched
    road = np.array([0.2, 0.2, 0.1, 0.2, np.nan])
    ok = judge_length_search(factors, contrast, road, LengthTrust())
    assert ok.trusted and ok.figures == {
        "steps_searched": 4, "searched_fraction": 0.75, "road_fraction": pytest.approx(0.2),
        "contrast": pytest.approx(0.625),
    }
    few_road = judge_length_search(factors, contrast, road / 10, LengthTrust())
    assert few_road.source == "depth-scale"
    assert few_road.reason.startswith("few road pixels (road_fraction 0.02")
    mostly_no_plane = np.array([0.0, 0.0, 0.0, 0.2, 0.0])  # 0: a fitted frame without a road plane
    assert judge_length_search(factors, contrast, mostly_no_plane, LengthTrust()).reason.startswith(
        "few road pixels (road_fraction 0 < 0.05)"
    )
    shallow = judge_length_search(factors, contrast, road, LengthTrust(min_contrast=0.7))
    assert shallow.reason.startswith("low road texture") and "0.625 < 0.7" in shallow.reason
    flat, textured = np.full(5, 0.02), np.full(5, 0.04)  # the road's grey-level steps
    flat_road = judge_length_search(factors, contrast, road, LengthTrust(min_contrast=0.7), flat)
    assert flat_road.reason.endswith("road_texture 0.02 < 0.028)")
    assert flat_road.figures["road_texture"] == 0.02
    # A shallow minimum over a textured road is little parallax (a slow start), not a flat road: kept.
    assert judge_length_search(factors, contrast, road, LengthTrust(min_contrast=0.7), textured).trusted
    unclear = judge_length_search(factors, contrast, road, LengthTrust(min_searched_fraction=0.8))
    assert unclear.reason.startswith("few steps with a clear minimum (searched_fraction 0.75 < 0.8)")
    none = judge_length_search(np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan), LengthTrust())
    assert not none.trusted and none.reason == "no step had road pixels to search against"
    assert judge_length_search(factors, contrast, road / 10, LengthTrust(fallback="none")).trusted
    bad_values = (
        ({"fallback": "road"}, "length fallback 'road'"), ({"min_contrast": -1.0}, "min_contrast"),
        ({"min_road_fraction": 2.0}, "at most 1"), ({"min_searched_fraction": np.nan}, "min_searched"),
    )
    for bad, match in bad_values:
        with pytest.raises(MgdepthError, match=match):
            LengthTrust(**bad)


def test_the_printed_line_names_the_scale_source_and_why():
    from mgdepth.commands.trajectory_metric import describe_lengths
    from mgdepth.metric.trajectory import MetricTrajectory

    def trajectory(**fields):
        base = dict(poses=np.tile(np.eye(4), (3, 1, 1)), relative=np.tile(np.eye(4), (2, 1, 1)), scale=4.0,
                    translation="sequence", length_factor=0.9, step_factors=np.array([0.9, np.nan]),
                    camera_height=1.65)
        return MetricTrajectory(**{**base, **fields})

    kept = describe_lengths(trajectory(scale_source_reason="the road search passed the trust check"))
    assert kept.startswith("scale source length-search: translation lengths x 0.9 against the road (1 of 2")
    reason = "low road texture: the search's minimum is shallow (contrast 0.2 < 0.45)"
    image = describe_lengths(trajectory(scale_source="depth-scale", scale_source_reason=reason,
                                        depth_scale_lengths="image", applied_length_factor=1.05))
    assert image.startswith("scale source depth-scale: translation lengths x 1.05 searched against the whole")
    assert f"not trusted ({reason}; it gave x 0.9 from 1 of 2 steps)" in image
    posenet = describe_lengths(trajectory(scale_source="depth-scale", scale_source_reason=reason,
                                          depth_scale_lengths="posenet", length_factor=None))
    assert posenet.startswith("scale source depth-scale: PoseNet's translation lengths")
    assert "gave no length" in posenet
