"""The per-frame scale policy (mgdepth.metric.policy) and the parallax scale (mgdepth.metric.parallax),
with plain values: no argparse, no model."""

from __future__ import annotations

import numpy as np
import pytest

from mgdepth.errors import MgdepthError
from mgdepth.metric.parallax import NO_LENGTH_REASON, ParallaxScale, parallax_depth_scale
from mgdepth.metric.policy import ScalePolicy
from mgdepth.metric.trajectory import MetricTrajectory
from tests.test_metric_scale import H, W, ground_depth, intrinsics

WALL = np.full((H, W), 5.0)


def road(scale: float) -> np.ndarray:
    """A level road whose camera height is 1.3 m at ``scale`` (depth * scale is metric)."""
    return ground_depth(1.3) / scale


def test_a_sequence_refuses_until_a_frame_has_a_road_then_keeps_its_running_scale():
    policy = ScalePolicy(1.3, {"max_tilt_deg": 15.0})
    first = policy.scale(WALL, intrinsics(), "clip")
    assert first.refused and "vertical" in first.record()["refused"]
    second = policy.scale(road(4.0), intrinsics(), "clip")
    assert second.scale == pytest.approx(4.0)
    np.testing.assert_allclose(second.scaled(road(4.0)), ground_depth(1.3), rtol=1e-5)
    third = policy.scale(WALL, intrinsics(), "clip")
    assert third.scale == pytest.approx(4.0) and "vertical" in third.record()["no_plane"]
    assert policy.refused == 1
    summary = policy.summary()
    assert summary["sequences"]["clip"]["frames_refused"] == 2 and summary["parallax"] == {}
    record = second.record()
    assert record["scale"] == pytest.approx(4.0) and record["plane"]["height_network_units"] > 0


def test_per_frame_and_single_images_use_their_own_plane():
    per_frame = ScalePolicy(1.3, scale_per="frame")
    assert not per_frame.scale(road(2.0), intrinsics(), "clip").refused
    assert per_frame.scale(WALL, intrinsics(), "clip").refused
    assert per_frame.sequences == {}
    sequence = ScalePolicy(1.3)
    assert sequence.scale(road(2.0), intrinsics(), None).scale == pytest.approx(2.0)
    assert sequence.scale(WALL, intrinsics(), None).refused  # a single image has no running scale


def test_a_measured_parallax_scale_replaces_the_road_scale_of_its_sequence():
    policy = ScalePolicy(1.3, sequence_scale="parallax")
    assert policy.wants_parallax and not ScalePolicy(1.3, scale_per="frame").wants_parallax
    policy.set_parallax("clip", ParallaxScale(scale=7.5, road_plane_scale=4.0, refine_steps=30,
                                              figures={"length_factor": 1.0}))
    policy.set_parallax("rest", ParallaxScale.failed("no frame of the sequence gave a road plane"))
    assert policy.scale(WALL, intrinsics(), "clip").scale == 7.5  # even before any road plane
    assert policy.scale(road(4.0), intrinsics(), "rest").scale == pytest.approx(4.0)
    assert policy.parallax_used() == 1
    assert policy.summary()["parallax"]["rest"] == {"scale": None,
                                                    "reason": "no frame of the sequence gave a road plane"}


def test_the_policy_checks_its_values():
    with pytest.raises(MgdepthError, match="scale_per"):
        ScalePolicy(1.3, scale_per="video")
    with pytest.raises(MgdepthError, match="sequence_scale"):
        ScalePolicy(1.3, sequence_scale="lidar")
    with pytest.raises(MgdepthError):
        ScalePolicy(-1.0)


def _trajectory(length_factor, image_length_factor) -> MetricTrajectory:
    return MetricTrajectory(
        poses=np.tile(np.eye(4), (3, 1, 1)), relative=np.tile(np.eye(4), (2, 1, 1)), scale=4.0,
        translation="sequence", length_factor=length_factor, step_factors=np.array([1.1, np.nan]),
        camera_height=1.65, image_length_factor=image_length_factor, frame_scales=[4.0, 4.0],
        applied_length_factor=length_factor,
    )


def test_the_parallax_scale_of_a_trajectory_and_its_record():
    assert parallax_depth_scale(4.0, 1.1, 0.8) == pytest.approx(5.5)
    assert parallax_depth_scale(4.0, None, 0.8) is None and parallax_depth_scale(4.0, 1.1, None) is None
    found = ParallaxScale.of_trajectory(_trajectory(1.1, 0.8), refine_steps=30)
    assert found.scale == pytest.approx(5.5) == _trajectory(1.1, 0.8).parallax_depth_scale
    assert found.record() == {
        "road_plane_scale": 4.0, "scale": pytest.approx(5.5), "refine_steps": 30, "length_factor": 1.1,
        "image_length_factor": 0.8, "steps_with_factor": 1, "steps": 2,
    }
    assert list(found.record()) == ["road_plane_scale", "scale", "refine_steps", "length_factor",
                                    "image_length_factor", "steps_with_factor", "steps"]
    at_rest = ParallaxScale.of_trajectory(_trajectory(None, None), refine_steps=0)
    assert at_rest.scale is None and at_rest.record()["reason"] == NO_LENGTH_REASON
