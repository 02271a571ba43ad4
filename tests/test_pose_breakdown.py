"""The split of a trajectory's drift into its rotations' and its translations' part, on drives whose
answers follow from how they are built."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mgdepth.errors import MgdepthError
from mgdepth.evaluation.pose_breakdown import pose_error_breakdown


def _chain(rotvecs_deg: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Camera-to-world poses from steps T_{i->i+1} = [R | t], written out without the library."""
    poses = [np.eye(4)]
    for r, t in zip(rotvecs_deg, translations, strict=True):
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(r, degrees=True).as_matrix()
        step[:3, 3] = t
        poses.append(poses[-1] @ np.linalg.inv(step))
    return np.stack(poses)


def _drive(n: int = 300, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A winding 300-m drive: yaw about the camera's y axis varying along it, a little pitch, steps of
    0.7-1.3 m along -z (T_{i->i+1} moves points backwards as the camera moves forwards)."""
    rng = np.random.default_rng(seed)
    i = np.arange(n - 1)
    yaw = 0.6 * np.sin(i / 25.0) + 0.05 * rng.standard_normal(n - 1)
    pitch = 0.05 * rng.standard_normal(n - 1)
    rotvecs = np.stack([pitch, yaw, np.zeros(n - 1)], axis=1)
    speed = 1.0 + 0.3 * np.sin(i / 13.0)
    translations = np.stack([np.zeros(n - 1), np.zeros(n - 1), -speed], axis=1)
    return rotvecs, translations


def test_half_size_rotations_are_measured_as_half_and_blamed():
    rotvecs, translations = _drive()
    gt = _chain(rotvecs, translations)
    pred = _chain(0.5 * rotvecs, translations)
    b = pose_error_breakdown(gt, pred)
    assert b["rotation_scale"] == pytest.approx(0.5, abs=1e-9)
    # the step rotations differ by half of each true one (common axis per step)
    true_angle = np.linalg.norm(rotvecs, axis=1)
    assert b["true_rotation_deg"] == pytest.approx(true_angle.mean(), abs=1e-9)
    assert b["rotation_error_deg"] == pytest.approx(0.5 * true_angle.mean(), abs=1e-9)
    assert b["direction_error_deg"] == pytest.approx(0.0, abs=1e-5)
    assert b["speed_slope"] == pytest.approx(1.0, abs=1e-9)
    # with the true rotations the prediction's translations are the truth: no drift at all
    assert b["true_rotations"]["t_err"] == pytest.approx(0.0, abs=1e-6)
    assert b["true_rotations"]["r_err"] == pytest.approx(0.0, abs=1e-3)  # arccos near 1: ~1e-5
    # and with its own rotations the drift is the whole prediction's
    assert b["true_translations"]["t_err"] > 1.0


def test_translation_errors_are_blamed_on_translations():
    rotvecs, translations = _drive(seed=1)
    gt = _chain(rotvecs, translations)
    # one speed for every step (a PoseNet that regresses speed to the mean) and a sideways bias
    constant = np.zeros_like(translations)
    constant[:, 2] = -np.linalg.norm(translations, axis=1).mean()
    constant[:, 0] = 0.05
    b = pose_error_breakdown(gt, _chain(rotvecs, 4.0 * constant))  # any scale: the figures are scale-free
    assert b["rotation_scale"] == pytest.approx(1.0, abs=1e-9)
    assert b["rotation_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert b["speed_slope"] == pytest.approx(0.0, abs=1e-9)
    step = np.linalg.norm(constant[0])
    assert b["direction_error_deg"] == pytest.approx(np.degrees(np.arcsin(0.05 / step)), abs=1e-6)
    assert b["true_translations"]["t_err"] == pytest.approx(0.0, abs=1e-6)
    assert b["true_rotations"]["t_err"] > 0.0


def test_rigid_motion_and_scale_of_the_prediction_change_nothing():
    rotvecs, translations = _drive(seed=2)
    gt = _chain(rotvecs, translations)
    pred = _chain(0.7 * rotvecs + 0.01, 1.1 * translations)
    moved = np.eye(4)
    moved[:3, :3] = Rotation.from_rotvec([0.3, -1.2, 0.4]).as_matrix()
    moved[:3, 3] = [5.0, -2.0, 30.0]
    scaled = pred.copy()
    scaled[:, :3, 3] *= 3.0
    a = pose_error_breakdown(gt, pred)
    b = pose_error_breakdown(gt, moved @ scaled)
    for key in ("rotation_scale", "rotation_error_deg", "direction_error_deg", "speed_slope"):
        assert b[key] == pytest.approx(a[key], abs=1e-7)
    for key in ("true_rotations", "true_translations"):
        assert b[key]["t_err"] == pytest.approx(a[key]["t_err"], abs=1e-6)


def test_mismatched_or_short_trajectories_are_refused():
    rotvecs, translations = _drive(n=10)
    gt = _chain(rotvecs, translations)
    with pytest.raises(MgdepthError, match="matched"):
        pose_error_breakdown(gt, gt[:-1])
    with pytest.raises(MgdepthError, match="at least 3"):
        pose_error_breakdown(gt[:2], gt[:2])
