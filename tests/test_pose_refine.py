"""mgdepth.inference.pose_refine: photometric refinement recovers a known pose on an exactly rendered scene
(from a
perturbed start, whatever the depth scale), leaves the start alone at 0 steps, refuses bad inputs; the
API and the demo's time estimate use it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mgdepth.errors import MgdepthError
from mgdepth.geometry import pose_vec_to_mat
from mgdepth.inference.pose_refine import estimate_refine_seconds, refine_relative_poses
from tests.plane_scene import intrinsics, texture

MOTION = (0.05, 0.0, 0.5, 0.0, 0.004, 0.0)  # forward drive with a 0.23 degree yaw, as the world's


def _rotation_error_deg(A: torch.Tensor, B: torch.Tensor) -> float:
    R = A[..., :3, :3].transpose(-1, -2) @ B[..., :3, :3]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return float(torch.rad2deg(torch.arccos(cos)).max())


def _scene(scale: float = 1.0, hw=(48, 160)):
    """A source texture and a target made from it by Eq. (3) with a known pose and a depth with
    parallax (near at the bottom, far at the top, bumps across), so the true pose fits exactly. A
    single plane would not do: on it a small yaw and a sideways step look almost alike."""
    from mgdepth.geometry import inverse_warp

    H, W = hw
    yy, xx = torch.meshgrid(
        torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
    )
    src = texture(xx / 6.0, yy / 6.0)[None]
    depth = (4.0 + 30.0 * (1.0 - yy / H) ** 2 + 3.0 * torch.sin(xx / 9.0)) * scale
    K = intrinsics(H, W, torch.float32)
    truth = pose_vec_to_mat(torch.tensor([MOTION]))
    truth[:, :3, 3] *= scale
    tgt, _ = inverse_warp(src, depth[None, None], truth, K[None])
    return tgt, src, depth[None, None], truth, K


def _perturbed(truth: torch.Tensor) -> torch.Tensor:
    wrong = pose_vec_to_mat(torch.tensor([[0.0, 0.0, 0.0, 0.003, -0.004, 0.002]])) @ truth
    wrong[:, :3, 3] = truth[:, :3, 3] * 1.15 + 0.01 * truth[:, :3, 3].norm()
    return wrong


@pytest.mark.parametrize("scale", [1.0, 20.0])
def test_refinement_recovers_the_true_pose_from_a_perturbed_start(scale):
    tgt, src, depth, truth, K = _scene(scale)
    start = _perturbed(truth)
    before = _rotation_error_deg(start, truth)
    refined = refine_relative_poses(tgt, src, depth, start, K, steps=60)
    assert before > 0.3
    assert _rotation_error_deg(refined, truth) < 0.05
    t_err = float((refined[:, :3, 3] - truth[:, :3, 3]).norm() / truth[:, :3, 3].norm())
    assert t_err < 0.03, t_err  # relative: the same at every depth scale


def test_zero_steps_return_the_start_and_the_truth_stays_put():
    tgt, src, depth, truth, K = _scene()
    start = _perturbed(truth)
    assert torch.equal(refine_relative_poses(tgt, src, depth, start, K, steps=0), start)
    kept = refine_relative_poses(tgt, src, depth, truth, K, steps=20)
    assert _rotation_error_deg(kept, truth) < 0.02


def test_pairs_are_refined_independently():
    tgt, src, depth, truth, K = _scene()
    start = _perturbed(truth)
    alone = refine_relative_poses(tgt, src, depth, start, K, steps=10)
    two = refine_relative_poses(
        torch.cat([tgt, src]),
        torch.cat([src, tgt]),
        torch.cat([depth, depth]),
        torch.cat([start, start]),
        K,
        10,
    )
    assert torch.allclose(two[:1], alone, atol=1e-5)


def test_bad_inputs_are_refused():
    tgt, src, depth, truth, K = _scene()
    with pytest.raises(MgdepthError, match="steps"):
        refine_relative_poses(tgt, src, depth, truth, K, steps=-1)
    with pytest.raises(MgdepthError, match="as many"):
        refine_relative_poses(tgt, src, depth, torch.cat([truth, truth]), K, steps=1)


def test_inference_mode_inputs_can_be_refined():
    tgt, src, depth, truth, K = _scene()
    with torch.inference_mode():
        tgt, src, depth, start = tgt.clone(), src.clone(), depth.clone(), _perturbed(truth)
    refined = refine_relative_poses(tgt, src, depth, start, K, steps=5)
    assert _rotation_error_deg(refined, truth) < _rotation_error_deg(start, truth)


def test_time_estimate_is_positive_and_grows_with_the_work():
    cpu = torch.device("cpu")
    assert estimate_refine_seconds(0, 30, 32, 64, cpu) == 0.0
    assert estimate_refine_seconds(10, 0, 32, 64, cpu) == 0.0
    small = estimate_refine_seconds(10, 5, 32, 64, cpu)
    assert 0 < small < 60 and math.isfinite(small)
    assert estimate_refine_seconds(1000, 5, 32, 64, cpu) > small


# --------------------------------------------------------------------------- the API


def _frames(n: int, hw=(32, 96)) -> list[np.ndarray]:
    from tests.helpers import smooth_image

    base = smooth_image((hw[0], hw[1] + 2 * n), 1)
    return [np.ascontiguousarray(base[:, i : i + hw[1]]) for i in range(n)]


def test_api_refinement_needs_intrinsics_and_moves_the_poses(tmp_path):
    from mgdepth.api import load_model
    from tests.helpers import save_tiny_run

    model = load_model(save_tiny_run(tmp_path / "run"), device="cpu")
    frames = _frames(5)
    K = np.array([[60.0, 0, 47.5], [0, 60.0, 15.5], [0, 0, 1]])
    with pytest.raises(MgdepthError, match="intrinsics"):
        model.predict_relative_poses(frames, refine_steps=2)
    with pytest.raises(MgdepthError, match="refine_steps"):
        model.predict_relative_poses(frames, refine_steps=True, intrinsics=K)
    plain = model.predict_relative_poses(frames)
    refined = model.predict_relative_poses(iter(frames), refine_steps=3, intrinsics=K)
    assert refined.shape == plain.shape == (4, 4, 4)
    assert np.isfinite(refined).all() and not np.allclose(refined, plain)
    assert np.allclose(refined[:, :3, :3] @ np.swapaxes(refined[:, :3, :3], 1, 2), np.eye(3), atol=1e-5)
    trajectory = model.predict_trajectory(frames, refine_steps=3, intrinsics=K)
    assert np.allclose(trajectory[1:2], np.linalg.inv(refined[:1]), atol=1e-5)
