import numpy as np
import pytest
import torch

from mgdepth import geometry as g
from mgdepth.camera import intrinsics as intr
from tests.plane_scene import intrinsics, two_views


def test_identity_pose_reproduces_the_image_exactly():
    torch.manual_seed(0)
    img = torch.rand(2, 3, 16, 24)
    depth = torch.rand(2, 1, 16, 24) * 10 + 1
    K = intrinsics(16, 24, torch.float32).expand(2, 3, 3)
    warped, valid = g.inverse_warp(img, depth, torch.eye(4).expand(2, 4, 4), K)
    assert torch.allclose(warped, img, atol=1e-5)
    assert bool(valid.all())


def test_warp_with_exact_depth_and_pose_reconstructs_target():
    v = two_views()
    warped, valid = g.inverse_warp(v["img_s"], v["depth_t"], v["T_t2s"], v["K"])
    assert valid.mean() > 0.6
    err = ((warped - v["img_t"]).abs() * valid).sum() / (3 * valid.sum())
    # A wrong pose (no motion) must be far worse: the test can fail.
    wrong, wvalid = g.inverse_warp(v["img_s"], v["depth_t"], torch.eye(4, dtype=torch.float64)[None], v["K"])
    wrong_err = ((wrong - v["img_t"]).abs() * wvalid).sum() / (3 * wvalid.sum())
    assert err < 0.01
    assert wrong_err > 5 * err


def test_pixels_leaving_the_view_are_invalid():
    H, W = 8, 20
    K = intrinsics(H, W, torch.float64)[None]
    depth = torch.full((1, 1, H, W), 5.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = -0.5  # source camera to the right: target points move left by fx*0.5/5 = 1.2 px
    _, _, valid = g.source_coordinates(depth, T, K)
    shift = K[0, 0, 0] * 0.5 / 5.0
    u = torch.arange(W, dtype=torch.float64)
    expected = (u - shift) >= 0
    assert torch.equal(valid[0, 0, 0].bool(), expected)
    behind = T.clone()
    behind[0, 2, 3] = -10.0  # every point ends behind the source camera
    _, _, valid_b = g.source_coordinates(depth, behind, K)
    assert not bool(valid_b.any())


def test_pixel_centre_convention_normalisation_matches_sampling():
    img = torch.arange(12.0).reshape(1, 1, 3, 4)
    v, u = torch.meshgrid(torch.arange(3.0), torch.arange(4.0), indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)])[None]
    sampled = g.sample(img, g.pixels_to_grid(uv, 3, 4))
    assert torch.allclose(sampled, img, atol=1e-5)
    half = uv.clone()
    half[:, 0] += 0.5
    mid = g.sample(img, g.pixels_to_grid(half, 3, 4))
    assert torch.allclose(mid[0, 0, :, :3], (img[0, 0, :, :3] + img[0, 0, :, 1:]) / 2)


def test_resized_intrinsics_project_to_the_resized_pixel():
    K = np.array([[720.0, 0, 620.5], [0, 718.0, 187.0], [0, 0, 1]])
    K2 = intr.resize_intrinsics(K, (375, 1242), (128, 416))
    X = np.array([1.3, -0.4, 9.0])
    p = K @ X
    p2 = K2 @ X
    u, v = p[:2] / p[2]
    u2, v2 = p2[:2] / p2[2]
    assert u2 == pytest.approx((u + 0.5) * 416 / 1242 - 0.5)
    assert v2 == pytest.approx((v + 0.5) * 128 / 375 - 0.5)


def test_crop_and_flip_intrinsics_by_hand():
    K = np.array([[100.0, 0, 50.0], [0, 90.0, 30.0], [0, 0, 1]])
    Kc = intr.crop_intrinsics(K, top=5, left=7)
    assert Kc[0, 2] == 43.0 and Kc[1, 2] == 25.0 and Kc[0, 0] == 100.0
    Kf = intr.flip_intrinsics(K, width=120)
    assert Kf[0, 2] == 69.0
    X = np.array([0.7, 0.1, 4.0])
    u = (K @ X)[0] / X[2]
    X_flipped = X * np.array([-1, 1, 1])  # a flip mirrors the scene about the optical axis
    assert (Kf @ X_flipped)[0] / X[2] == pytest.approx(119 - u)


@pytest.mark.parametrize("mode", ["euler", "axisangle"])
def test_pose_round_trip_and_inverse(mode):
    torch.manual_seed(1)
    vec = torch.randn(16, 6, dtype=torch.float64) * torch.tensor(
        [1, 1, 1, 0.4, 0.4, 0.4], dtype=torch.float64
    )
    T = g.pose_vec_to_mat(vec, mode)
    assert torch.allclose(g.mat_to_pose_vec(T, mode), vec, atol=1e-9)
    eye = torch.eye(4, dtype=torch.float64).expand(16, 4, 4)
    assert torch.allclose(T @ g.invert_pose(T), eye, atol=1e-12)
    assert torch.allclose(g.invert_pose(T) @ T, eye, atol=1e-12)
    R = T[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), eye[:, :3, :3], atol=1e-12)


def test_axis_angle_near_zero_is_stable():
    w = torch.tensor([[1e-9, -2e-9, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    R = g.axis_angle_to_matrix(w)
    R.sum().backward()
    assert torch.isfinite(w.grad).all()
    assert torch.allclose(R[1], torch.eye(3, dtype=torch.float64))


def test_warp_gradcheck_float64():
    torch.manual_seed(2)
    H, W = 4, 5
    img = torch.rand(1, 2, H, W, dtype=torch.float64, requires_grad=True)
    depth = (torch.rand(1, 1, H, W, dtype=torch.float64) * 2 + 4).requires_grad_()
    pose = (torch.randn(1, 6, dtype=torch.float64) * 0.02).requires_grad_()
    K = intrinsics(H, W)[None]

    def f(image, d, p):
        return g.inverse_warp(image, d, g.pose_vec_to_mat(p), K)[0]

    assert torch.autograd.gradcheck(f, (img, depth, pose), eps=1e-6, atol=1e-4)


def test_low_precision_inputs_are_projected_in_float32():
    v = two_views(dtype=torch.float32)
    grid, z, valid = g.source_coordinates(v["depth_t"].bfloat16(), v["T_t2s"].float(), v["K"].float())
    assert grid.dtype == torch.float32 and z.dtype == torch.float32
    warped, _ = g.inverse_warp(
        v["img_s"].bfloat16(), v["depth_t"].bfloat16(), v["T_t2s"].float(), v["K"].float()
    )
    assert warped.dtype == torch.bfloat16 and torch.isfinite(warped.float()).all()


def test_depth_consistency_pair_is_exact_for_true_depths():
    v = two_views()
    d_ts, d_ss, valid = g.depth_consistency_pair(v["depth_t"], v["depth_s"], v["T_t2s"], v["K"])
    rel = ((d_ts - d_ss).abs() / d_ss.clamp_min(1e-6) * valid).sum() / valid.sum()
    assert valid.mean() > 0.6
    assert rel < 1e-3


def _shifted_grid(h, w, du, dv):
    """A grid_sample grid that samples every pixel at (u + du, v + dv)."""
    rows, cols = torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64)
    v, u = torch.meshgrid(rows, cols, indexing="ij")
    uv = torch.stack([u + du, v + dv], -1)[None]
    return (2 * uv + 1) / torch.tensor([w, h], dtype=torch.float64) - 1


def test_half_pixel_shift_is_the_bilinear_sample_half_a_pixel_on():
    image = torch.rand(2, 3, 6, 9, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    shifted = g.half_pixel_shift(image)
    inner = g.sample(image, _shifted_grid(6, 9, 0.5, 0.5).expand(2, -1, -1, -1))
    assert torch.allclose(shifted[..., :-1, :-1], inner[..., :-1, :-1])
    assert torch.allclose(shifted[..., 0, 0], image[..., :2, :2].mean((-1, -2)))
