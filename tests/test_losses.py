import pytest
import torch

from mgdepth import losses
from mgdepth.config import Config, preset
from mgdepth.geometry import depth_consistency_pair, inverse_warp
from tests.plane_scene import two_views


def test_ssim_of_identical_images_is_one_and_drops_with_noise():
    torch.manual_seed(0)
    x = torch.rand(2, 3, 16, 16)
    assert torch.allclose(losses.ssim_map(x, x), torch.ones(2, 3, 16, 16), atol=1e-5)
    noisy = (x + 0.2 * torch.randn_like(x)).clamp(0, 1)
    assert losses.ssim_map(x, noisy).mean() < 0.9


def test_reconstruction_error_is_zero_for_identical_and_weights_ssim_and_l1():
    torch.manual_seed(0)
    x = torch.rand(1, 3, 8, 8)
    assert float(losses.reconstruction_error(x, x, 0.85).abs().max()) < 1e-6
    y = (x + 0.1).clamp(0, 1)
    pure_l1 = losses.reconstruction_error(x, y, 0.0)
    assert torch.allclose(pure_l1, (x - y).abs().mean(1, keepdim=True))
    pure_ssim = losses.reconstruction_error(x, y, 1.0)
    assert torch.allclose(pure_ssim, ((1 - losses.ssim_map(x, y)) / 2).mean(1, keepdim=True))


def test_masked_reconstruction_weights_by_mask():
    err = torch.ones(1, 1, 4, 4)
    mask = torch.zeros(1, 1, 4, 4)
    mask[..., :2, :] = 1
    assert float(losses.masked_reconstruction_loss(err, mask)) == pytest.approx(0.5)
    assert float(losses.mask_regularization(torch.ones(1, 1, 2, 2))) < 1e-4
    assert float(losses.mask_regularization(torch.full((1, 1, 2, 2), 0.5))) == pytest.approx(0.6931, abs=1e-3)


def test_second_order_smoothness_ignores_planes_and_penalises_noise():
    H, W = 16, 16
    img = torch.zeros(1, 3, H, W)
    ramp = torch.linspace(1, 2, W).expand(1, 1, H, W)
    assert float(losses.smoothness_loss(ramp, img)) < 1e-6  # a linear ramp has no second derivative
    torch.manual_seed(0)
    bumpy = ramp + 0.1 * torch.rand(1, 1, H, W)
    flat_img = float(losses.smoothness_loss(bumpy, img))
    assert flat_img > 1e-3
    edges = torch.rand(1, 3, H, W) * 5  # strong image texture lowers the edge-aware weight
    assert float(losses.smoothness_loss(bumpy, edges)) < flat_img
    assert float(losses.smoothness_loss(bumpy * 7, img)) == pytest.approx(flat_img, rel=1e-4)


def test_scale_consistency_is_zero_for_exact_geometry_and_grows_with_rescaling():
    v = two_views()
    d_ts, d_ss, valid = depth_consistency_pair(v["depth_t"], v["depth_s"], v["T_t2s"], v["K"])
    exact = float(losses.scale_consistency_loss(d_ts, d_ss, valid, 0.2))
    assert exact < 1e-3
    d_ts2, d_ss2, valid2 = depth_consistency_pair(v["depth_t"], 1.5 * v["depth_s"], v["T_t2s"], v["K"])
    rescaled = float(losses.scale_consistency_loss(d_ts2, d_ss2, valid2, 0.2))
    assert rescaled > 0.05
    assert rescaled > 50 * exact
    # The whole scene twice as large (both depths and the translation doubled) is still consistent: as
    # small as the exact case, while the same depths with the old translation are not.
    T2 = v["T_t2s"].clone()
    T2[..., :3, 3] *= 2
    d_ts3, d_ss3, valid3 = depth_consistency_pair(2 * v["depth_t"], 2 * v["depth_s"], T2, v["K"])
    doubled = float(losses.scale_consistency_loss(d_ts3, d_ss3, valid3, 0.2))
    assert doubled < 1e-3 and doubled == pytest.approx(exact, abs=1e-4)
    d_ts4, d_ss4, valid4 = depth_consistency_pair(2 * v["depth_t"], 2 * v["depth_s"], v["T_t2s"], v["K"])
    assert float(losses.scale_consistency_loss(d_ts4, d_ss4, valid4, 0.2)) > 10 * max(doubled, 1e-4)


def test_boolean_mask_processing_zeroes_both_images_at_or_below_theta():
    target = torch.rand(1, 3, 2, 2) + 0.1
    fake = torch.rand(1, 3, 2, 2) + 0.1
    mask = torch.tensor([[[[0.95, 0.9], [0.2, 0.91]]]])
    real_p, fake_p = losses.mask_processing(target, fake, mask, "boolean", 0.9)
    keep = torch.tensor([[True, False], [False, True]])
    assert bool((real_p[0, :, ~keep] == 0).all()) and bool((fake_p[0, :, ~keep] == 0).all())
    assert torch.equal(real_p[0, :, keep], target[0, :, keep])
    assert torch.equal(fake_p[0, :, keep], fake[0, :, keep])
    real_f, fake_f = losses.mask_processing(target, fake, mask, "float", 0.9)
    assert torch.allclose(real_f, mask * target) and torch.allclose(fake_f, mask * fake)
    real_n, fake_n = losses.mask_processing(target, fake, mask, "none", 0.9)
    assert real_n is target and fake_n is fake


def test_gan_gradient_reaches_depth_and_pose_through_synthesis_not_through_the_boolean_mask():
    v = two_views(dtype=torch.float32)
    depth = v["depth_t"].float().clone().requires_grad_()
    T = v["T_t2s"].float().clone().requires_grad_()
    h, w = depth.shape[-2:]
    mask = torch.full((1, 1, h, w), 0.9)
    mask[..., :, : w // 2] = 0.2  # M_b removes the left half
    mask.requires_grad_()
    synth, _ = inverse_warp(v["img_s"].float(), depth, T, v["K"].float())
    real, fake = losses.mask_processing(v["img_t"].float(), synth, mask, "boolean", 0.5)
    disc = torch.nn.Conv2d(3, 1, 3)
    g_loss = losses.generator_adversarial_loss(disc(fake).mean((1, 2, 3)))
    g_loss.backward()
    assert mask.grad is None
    assert depth.grad is not None and float(depth.grad.abs().sum()) > 0
    assert T.grad is not None and float(T.grad.abs().sum()) > 0
    mb = (mask.detach() > 0.5)[0, 0]
    interior = torch.zeros_like(mb)
    interior[2:-2, 2:-2] = True
    # Pixels removed by M_b get no gradient (away from the 3x3 conv's reach of kept pixels).
    removed = ~mb & interior & ~torch.nn.functional.max_pool2d(mb[None, None].float(), 5, 1, 2)[0, 0].bool()
    assert int(removed.sum()) > 0.3 * h * w
    assert float(depth.grad[0, 0][removed].abs().max()) == 0.0
    assert float(depth.grad[0, 0][mb & interior].abs().sum()) > 0  # kept pixels do get a gradient


def test_discriminator_and_generator_adversarial_losses():
    confident_real = torch.full((4,), 10.0)
    confident_fake = torch.full((4,), -10.0)
    assert float(losses.discriminator_loss(confident_real, confident_fake)) < 1e-3
    assert float(losses.discriminator_loss(confident_fake, confident_real)) > 10
    assert float(losses.generator_adversarial_loss(confident_fake)) > 9
    assert float(losses.generator_adversarial_loss(torch.zeros(4))) == pytest.approx(0.6931, abs=1e-3)


def test_total_objective_uses_the_paper_weights_and_table1_switches():
    terms = {k: torch.tensor(1.0) for k in ("rec", "smooth", "scale", "mask", "gan")}
    cfg = Config()
    expected = 1.0 * (1.0 * 1 + 0.5 * 1) + 0.5 + 0.3 + 1e-4
    assert float(losses.total_generator_loss(terms, cfg)) == pytest.approx(expected)
    basic = preset("basic")
    assert float(losses.total_generator_loss(terms, basic)) == pytest.approx(1.5)
    assert float(losses.total_generator_loss(terms, preset("basic+scale"))) == pytest.approx(2.0)


def test_no_loss_pushes_the_depth_scale():
    """Monocular depth has no scale: no term may have a gradient along a joint rescaling of depth.
    (A detached normaliser once gave one, and DepthNet collapsed into its disparity ceiling.)"""
    v = two_views()
    alpha = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    d_ts, d_ss, valid = depth_consistency_pair(v["depth_t"], 1.2 * v["depth_s"], v["T_t2s"], v["K"])
    loss = losses.scale_consistency_loss(alpha * d_ts, alpha * d_ss, valid, 0.2)
    (grad,) = torch.autograd.grad(loss, alpha)
    assert float(loss.detach()) > 0.01
    assert abs(float(grad)) < 1e-6 * float(loss.detach())
    torch.manual_seed(0)
    disp = torch.rand(1, 1, 16, 16, dtype=torch.float64) + 0.5
    s = losses.smoothness_loss(alpha * disp, torch.rand(1, 3, 16, 16, dtype=torch.float64))
    (grad_s,) = torch.autograd.grad(s, alpha)
    assert abs(float(grad_s)) < 1e-6 * float(s.detach())
