from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from mgdepth.config import resolve_config
from mgdepth.geometry import pose_vec_to_mat, sample, source_coordinates
from mgdepth.networks import build_networks
from mgdepth.train.step import adversarial_inputs, forward_generator, make_optimizers, train_step


def _batch(B, S, H, W):
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.58 * W, 0, (W - 1) / 2], [0, 1.9 * H, (H - 1) / 2], [0, 0, 1]])
    return {
        "tgt": torch.rand(B, 3, H, W, generator=g),
        "srcs": torch.rand(B, S, 3, H, W, generator=g),
        "K": K.expand(B, 3, 3).clone(),
    }


def test_full_objective_forward_backward_at_416x128_with_the_paper_model():
    torch.manual_seed(0)
    cfg = resolve_config("bmp")  # ResNet-50 DispResNet, all terms, Boolean mask processing
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    before = {k: v.clone() for k, v in nets.disc.state_dict().items()}
    depth_before = next(nets.depth.parameters()).clone()
    result = train_step(nets, opts, _batch(1, 2, 128, 416), cfg, step=0)
    assert not result.skipped
    assert set(result.losses) >= {"rec", "smooth", "scale", "mask", "gan", "disc", "total"}
    assert all(torch.isfinite(torch.tensor(v)) for v in result.losses.values())
    assert any(not torch.equal(before[k], v) for k, v in nets.disc.state_dict().items())
    assert not torch.equal(depth_before, next(nets.depth.parameters()))
    for name, p in [*nets.depth.named_parameters(), *nets.pose.named_parameters()]:
        assert p.grad is None or torch.isfinite(p.grad).all(), name


def test_generator_outputs_shapes_and_mask_processing_inputs():
    cfg = resolve_config("bmp", ["depth_encoder=resnet18", "height=64", "width=96", "sequence_length=5"])
    nets = build_networks(cfg)
    batch = _batch(2, 4, 64, 96)
    out = forward_generator(nets, batch, cfg)
    assert out.synthesized.shape == (2, 4, 3, 64, 96) and out.valid.shape == (2, 4, 1, 64, 96)
    assert [d.shape[-2:] for d in out.tgt_disps] == [(64, 96), (32, 48), (16, 24), (8, 12)]
    assert out.poses.shape == (2, 4, 6)
    real, fake = adversarial_inputs(out, batch, cfg)
    mb = out.masks[0].flatten(0, 1).unsqueeze(1) > cfg.theta
    assert real.shape == fake.shape == (8, 3, 64, 96)
    assert bool((real * ~mb == 0).all()) and bool((fake * ~mb == 0).all())


def test_non_finite_loss_skips_the_update():
    cfg = resolve_config("basic", ["depth_encoder=resnet18", "height=32", "width=64"])
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    batch = _batch(1, 2, 32, 64)
    batch["tgt"][0, 0, 0, 0] = float("nan")
    before = next(nets.depth.parameters()).clone()
    result = train_step(nets, opts, batch, cfg, step=0)
    assert result.skipped
    assert torch.equal(before, next(nets.depth.parameters()))


def test_a_non_finite_gradient_under_a_finite_loss_skips_the_update():
    cfg = resolve_config("basic", ["depth_encoder=resnet18", "height=32", "width=64"])
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    for value in (float("inf"), float("nan")):
        last = list(nets.pose.parameters())[-1]
        hook = last.register_hook(lambda g, value=value: torch.full_like(g, value))
        before = [p.detach().clone() for p in nets.generator_parameters()]
        result = train_step(nets, opts, _batch(1, 2, 32, 64), cfg, step=0)
        hook.remove()
        assert result.skipped and all(torch.isfinite(torch.tensor(v)) for v in result.losses.values())
        assert all(torch.equal(a, b) for a, b in zip(before, nets.generator_parameters(), strict=True))


@pytest.mark.parametrize("preset", ["basic", "bmp"])
def test_an_overflow_under_the_fp16_loss_scaler_lowers_the_scale_and_the_next_step_applies(preset):
    """fp16 (CUDA) scales the loss; a generator gradient that overflows must skip that update *and* reach
    the scaler, which lowers its scale, or every later step overflows again (and without a discriminator
    the scaler has nothing recorded to update from). The CPU scaler stands in for the CUDA one here."""
    from mgdepth.train.step import Precision

    cfg = resolve_config(preset, ["depth_encoder=resnet18", "height=32", "width=64"])
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    scaler = torch.amp.GradScaler("cpu", init_scale=2.0**16)
    precision = Precision(device_type="cpu", mode="none", scaler=scaler)
    batch = _batch(1, 2, 32, 64)
    before = [p.detach().clone() for p in nets.generator_parameters()]
    last = list(nets.pose.parameters())[-1]
    hook = last.register_hook(lambda g: torch.full_like(g, float("inf")))  # an overflow in fp16
    first = train_step(nets, opts, batch, cfg, 0, precision)
    hook.remove()
    assert first.skipped
    assert all(torch.equal(a, b) for a, b in zip(before, nets.generator_parameters(), strict=True))
    assert scaler.get_scale() == 2.0**15
    second = train_step(nets, opts, batch, cfg, 1, precision)
    assert not second.skipped and scaler.get_scale() == 2.0**15
    assert any(not torch.equal(a, b) for a, b in zip(before, nets.generator_parameters(), strict=True))


def test_fused_adam_takes_the_papers_adam_step_on_cpu():
    cfg = resolve_config("bmp", ["depth_encoder=resnet18", "height=32", "width=64", "lr=1e-3"])
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    assert opts.gen.param_groups[0]["fused"] and opts.disc.param_groups[0]["fused"]
    p = next(nets.depth.parameters())
    before, grad = p.detach().clone(), torch.randn_like(p)
    for q in nets.generator_parameters():
        q.grad = torch.zeros_like(q)
    p.grad = grad.clone()
    opts.gen.step()
    # Adam's first step by hand: m = (1-b1) g, v = (1-b2) g^2, bias-corrected to g and g^2
    expected = before - 1e-3 * grad / (grad.abs() + 1e-8)
    assert torch.allclose(p.detach(), expected, atol=1e-6)


def test_fused_adam_on_channels_last_weights_equals_torchs_adam_and_copies_none():
    from mgdepth.train.optim import FusedAdam

    g = torch.Generator().manual_seed(0)
    shapes = [(8, 4, 3, 3), (8, 4, 3, 3), (8,), (5, 7)]

    def params():
        ps = [torch.nn.Parameter(torch.randn(s, generator=torch.Generator().manual_seed(i)))
              for i, s in enumerate(shapes)]
        ps[0].data = ps[0].data.contiguous(memory_format=torch.channels_last)  # one channels_last, one not
        return ps

    ours, ref = params(), params()
    opt = FusedAdam(ours, lr=1e-2, betas=(0.9, 0.999), weight_decay=0.01)
    reference = torch.optim.Adam(ref, lr=1e-2, betas=(0.9, 0.999), weight_decay=0.01, foreach=False)
    for step in range(4):
        grads = [torch.randn(s, generator=g) for s in shapes]
        for p, q, grad in zip(ours, ref, grads, strict=True):
            # the channels_last weight gets a channels_last gradient, the other one too (a layout that
            # differs from its parameter's: torch's own fused kernel gets that case wrong)
            p.grad = grad.contiguous(memory_format=torch.channels_last) if p.dim() == 4 else grad.clone()
            q.grad = grad.clone()
        if step == 2:  # a resume in the middle: state_dict round trip
            state = opt.state_dict()
            opt = FusedAdam(ours, lr=1e-2, betas=(0.9, 0.999), weight_decay=0.01)
            opt.load_state_dict(state)
        opt.step()
        reference.step()
    for p, q in zip(ours, ref, strict=True):
        assert torch.allclose(p, q, atol=1e-6, rtol=1e-5)
    assert ours[0].is_contiguous(memory_format=torch.channels_last)  # updated in place, layout kept
    assert set(opt.state[ours[0]]) == {"step", "exp_avg", "exp_avg_sq"}
    assert float(opt.state[ours[0]]["step"]) == 4


def test_geometry_and_losses_stay_float32_under_bf16_autocast():
    """Only the networks may run in bf16: warping with bf16 pixel coordinates is off by about a pixel."""
    from mgdepth.train.step import _generator_terms

    cfg = resolve_config("bmp", ["depth_encoder=resnet18", "height=32", "width=224", "num_scales=2"])
    batch = _batch(1, 2, 32, 224)
    g = torch.Generator().manual_seed(1)
    disps = [0.05 + torch.rand(3, 1, 32 // 2**s, 224 // 2**s, generator=g) for s in range(2)]
    poses = torch.tensor([[[0.01, 0.0, 0.3, 0.002, 0.004, 0.0], [-0.01, 0.0, -0.3, -0.002, -0.004, 0.0]]])
    masks = [torch.rand(1, 2, 32 // 2**s, 224 // 2**s, generator=g) for s in range(2)]
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, masks))
    reference = forward_generator(fixed, batch, cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        guarded = forward_generator(fixed, batch, cfg)
        unguarded = _generator_terms(batch["tgt"], batch["srcs"], batch["K"], disps, poses, masks, cfg, False)
    assert torch.equal(guarded.synthesized, reference.synthesized)
    assert all(torch.equal(guarded.terms[k], reference.terms[k]) for k in reference.terms)
    # Without the guard the warp really does move: the guard is what keeps it exact.
    assert (unguarded.synthesized - reference.synthesized).abs().max() > 1e-3


def test_auto_mask_drops_pixels_the_unwarped_source_explains():
    """A standing camera (sources equal to the target): every warp is worse than no warp, so the auto-mask
    leaves nothing in Eq. (4); without it the wrong motion is penalised everywhere."""
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "use_scale=false"]
    cfg = resolve_config("basic", settings)
    batch = _batch(1, 2, 32, 64)
    batch["srcs"] = batch["tgt"][:, None].repeat(1, 2, 1, 1, 1)
    disps = [torch.full((1, 1, 32, 64), 0.5)]
    poses = torch.tensor([[[0.05, 0.0, 0.2, 0.0, 0.01, 0.0], [-0.05, 0.0, -0.2, 0.0, -0.01, 0.0]]])
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, None))
    plain = forward_generator(fixed, batch, cfg).terms["rec"]
    masked = forward_generator(fixed, batch, resolve_config("basic", [*settings, "auto_mask=true"]))
    assert float(plain) > 0.05
    assert float(masked.terms["rec"]) < 1e-6


def test_auto_mask_from_step_delays_the_auto_mask():
    """Before ``auto_mask_from_step`` the loss is the plain one; from it on, the auto-mask's (standing
    camera: nothing left)."""
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "use_scale=false"]
    batch = _batch(1, 2, 32, 64)
    batch["srcs"] = batch["tgt"][:, None].repeat(1, 2, 1, 1, 1)
    disps = [torch.full((1, 1, 32, 64), 0.5)]
    poses = torch.tensor([[[0.05, 0.0, 0.2, 0.0, 0.01, 0.0], [-0.05, 0.0, -0.2, 0.0, -0.01, 0.0]]])
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, None))
    plain = forward_generator(fixed, batch, resolve_config("basic", settings)).terms["rec"]
    delayed = resolve_config("basic", [*settings, "auto_mask=true", "auto_mask_from_step=10"])
    assert torch.equal(forward_generator(fixed, batch, delayed, step=9).terms["rec"], plain)
    assert float(forward_generator(fixed, batch, delayed, step=10).terms["rec"]) < 1e-6
    assert float(forward_generator(fixed, batch, delayed).terms["rec"]) < 1e-6  # validation: as trained


def _monodepth2_dssim_l1(pred, target):
    """monodepth2's compute_reprojection_loss, re-derived: 0.85 clamp((1 - SSIM)/2, 0, 1) + 0.15 L1, SSIM
    with 3x3 mean filters over a reflection pad, both averaged over channels."""
    p, t = F.pad(pred, (1, 1, 1, 1), mode="reflect"), F.pad(target, (1, 1, 1, 1), mode="reflect")
    mu_p, mu_t = F.avg_pool2d(p, 3, 1), F.avg_pool2d(t, 3, 1)
    s_p = F.avg_pool2d(p**2, 3, 1) - mu_p**2
    s_t = F.avg_pool2d(t**2, 3, 1) - mu_t**2
    s_pt = F.avg_pool2d(p * t, 3, 1) - mu_p * mu_t
    c1, c2 = 0.01**2, 0.03**2
    ssim = (2 * mu_p * mu_t + c1) * (2 * s_pt + c2) / ((mu_p**2 + mu_t**2 + c1) * (s_p + s_t + c2))
    dssim = torch.clamp((1 - ssim) / 2, 0, 1).mean(1, True)
    return 0.85 * dssim + 0.15 * (target - pred).abs().mean(1, True)


def test_auto_mask_reduction_all_is_monodepth2s_minimum_over_sources_and_identities():
    """With ``source_reduction=min`` and every sample in view, ``auto_mask_reduction=all`` is monodepth2's
    compute_losses at one scale: the per-pixel minimum over the warped and the unwarped errors of all
    sources together, averaged over every pixel (its 1e-5 tie-break noise left out)."""
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "use_scale=false",
                "source_reduction=min", "auto_mask=true", "auto_mask_reduction=all", "rec_valid_mask=never"]
    cfg = resolve_config("basic", settings)
    batch = _batch(1, 2, 32, 64)
    batch["srcs"][0, 0, :, :, :24] = batch["tgt"][0, :, :, :24]  # the unwarped source 0 explains the left
    disps = [torch.full((1, 1, 32, 64), 0.5)]
    poses = torch.tensor([[[0.0, 0.0, 0.2, 0.0, 0.0, 0.0], [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]]])  # zoom out
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, None))
    out = forward_generator(fixed, batch, cfg)
    assert bool((out.valid > 0.5).all()), "the test needs every sample in view"
    tgt = batch["tgt"]
    reprojection = torch.cat([_monodepth2_dssim_l1(out.synthesized[:, s], tgt) for s in range(2)], 1)
    identity = torch.cat([_monodepth2_dssim_l1(batch["srcs"][:, s], tgt) for s in range(2)], 1)
    to_optimise, chosen = torch.cat([identity, reprojection], 1).min(1)
    assert (chosen < 2).float().mean() > 0.2, "the unwarped source should win somewhere"
    assert torch.allclose(out.terms["rec"], to_optimise.mean(), atol=1e-6)
    # The kept-pixel mean (the default) differs: it leaves the unwarped winners out of the average.
    kept = forward_generator(fixed, batch, resolve_config("basic", [*settings, "auto_mask_reduction=kept"]))
    assert float(kept.terms["rec"]) > float(out.terms["rec"]) + 1e-3


def test_auto_mask_leaves_out_of_view_pixels_to_rec_valid_mask():
    """Out of view the unwarped source always fits better than the largest error, so an auto-mask deciding
    there would drop every pixel MaskNet is meant to mask (Eq. (8) against L_mask) and MaskNet would go to
    1 everywhere; with rec_valid_mask=max_error they stay in Eq. (8) with the auto-mask on."""
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "use_scale=false",
                "use_gan=false", "rec_valid_mask=max_error"]
    batch = _batch(1, 2, 32, 64)
    batch["srcs"] = batch["tgt"][:, None].repeat(1, 2, 1, 1, 1)  # everything in view is explained unwarped
    disps = [torch.full((1, 1, 32, 64), 0.5)]
    poses = torch.tensor([[[0.4, 0.0, 0.0, 0.0, 0.0, 0.0], [-0.4, 0.0, 0.0, 0.0, 0.0, 0.0]]])  # big sideways
    masks = [torch.full((1, 2, 32, 64), 0.5, requires_grad=True)]
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, masks))
    out = forward_generator(fixed, batch, resolve_config("bmp", [*settings, "auto_mask=true"]))
    out_of_view = out.valid[0] < 0.5  # (S,1,h,w)
    assert out_of_view.float().mean() > 0.05, "the sideways move should leave part of each source's view"
    (grad,) = torch.autograd.grad(out.terms["rec"], masks[0])
    grad = grad[0].unsqueeze(1)  # (S,1,h,w), like valid
    # Eq. (8) still pulls M down where nothing of the source arrives (error 1)...
    assert (grad[out_of_view] > 0).all()
    # ...and nowhere in view, where the unwarped source wins and the auto-mask drops the pixel.
    assert torch.all(grad[~out_of_view] == 0)


def _ssim_l1(x, y, alpha=0.85, l1_clip=1.0):
    """Eq. (4) per pixel, written out again: 3x3 reflect-padded SSIM, C1 = 0.01^2, C2 = 0.03^2."""
    def mu(z):
        return F.avg_pool2d(F.pad(z, (1, 1, 1, 1), mode="reflect"), 3, 1)

    sx, sy, sxy = mu(x * x) - mu(x) ** 2, mu(y * y) - mu(y) ** 2, mu(x * y) - mu(x) * mu(y)
    num = (2 * mu(x) * mu(y) + 1e-4) * (2 * sxy + 9e-4)
    ssim = num / ((mu(x) ** 2 + mu(y) ** 2 + 1e-4) * (sx + sy + 9e-4))
    l1 = (x - y).abs().clamp(max=l1_clip)
    return (alpha * (1 - ssim.clamp(-1, 1)) / 2 + (1 - alpha) * l1).mean(1, keepdim=True)


def test_normalized_photometric_space_is_sc_sfmlearners_and_keeps_the_figures_in_unit_space():
    """photometric_space=normalized compares (x - 0.45) / 0.225 images with the L1 clipped at 1, as
    SC-SfMLearner's loss does; the Î_s handed to the discriminator and the figures stays in [0, 1]."""
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "use_scale=false"]
    batch = _batch(1, 2, 32, 64)
    disps = [torch.full((1, 1, 32, 64), 0.5)]
    poses = torch.tensor([[[0.05, 0.0, 0.2, 0.0, 0.01, 0.0], [-0.05, 0.0, -0.2, 0.0, -0.01, 0.0]]])
    fixed = SimpleNamespace(depth=lambda images: disps, pose=lambda tgt, srcs: (poses, None))
    unit = forward_generator(fixed, batch, resolve_config("basic", settings))
    normalized = resolve_config("basic", [*settings, "photometric_space=normalized"])
    norm = forward_generator(fixed, batch, normalized)
    assert torch.equal(unit.synthesized, norm.synthesized)

    depth = (1.0 / disps[0]).repeat(2, 1, 1, 1)
    T = pose_vec_to_mat(poses, "euler").flatten(0, 1)
    grid, _, valid = source_coordinates(depth, T, batch["K"].repeat(2, 1, 1))
    tgt = ((batch["tgt"] - 0.45) / 0.225).repeat(2, 1, 1, 1)
    synth = sample(((batch["srcs"] - 0.45) / 0.225).flatten(0, 1), grid)
    want = (_ssim_l1(tgt, synth) * valid).sum() / valid.sum()
    assert torch.allclose(norm.terms["rec"], want, rtol=1e-4)
    assert not torch.allclose(unit.terms["rec"], want, rtol=1e-2)


def test_smooth_target_depth_smooths_the_depth_and_changes_eq_5_only():
    from mgdepth import losses
    from mgdepth.geometry import disparity_to_depth

    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1"]
    batch = _batch(1, 2, 32, 64)
    torch.manual_seed(0)
    cfg = resolve_config("basic", settings)
    nets = build_networks(cfg)
    on_disp = forward_generator(nets, batch, cfg)
    on_depth = forward_generator(nets, batch, resolve_config("basic", [*settings, "smooth_target=depth"]))
    disp = on_disp.tgt_disps[0]
    assert torch.equal(on_disp.terms["smooth"], losses.smoothness_loss(disp, batch["tgt"], cfg.smooth_order))
    want = losses.smoothness_loss(disparity_to_depth(disp), batch["tgt"], cfg.smooth_order)
    assert torch.equal(on_depth.terms["smooth"], want)
    assert not torch.allclose(on_depth.terms["smooth"], on_disp.terms["smooth"])
    assert torch.equal(on_depth.terms["rec"], on_disp.terms["rec"])


def test_scale_depth_norm_none_compares_raw_depths_in_eq_6_and_changes_it_only():
    from mgdepth import losses

    # mean (default): Eq. (6) is the same for both depth maps scaled together; none: it is not
    g = torch.Generator().manual_seed(3)
    a, b = torch.rand(2, 1, 16, 16, generator=g) + 0.5, torch.rand(2, 1, 16, 16, generator=g) + 0.5
    v = torch.ones(2, 1, 16, 16)
    mean = [losses.scale_consistency_loss(k * a, k * b, v, 0.2, "mean") for k in (1.0, 8.0)]
    raw = [losses.scale_consistency_loss(k * a, k * b, v, 0.2, "none") for k in (1.0, 8.0)]
    assert torch.allclose(mean[0], mean[1], rtol=1e-5) and not torch.allclose(raw[0], raw[1], rtol=0.1)
    # and the step passes it to Eq. (6) and nowhere else
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1"]
    batch = _batch(1, 2, 32, 64)
    torch.manual_seed(0)
    nets = build_networks(resolve_config("basic+scale", settings))
    normed = forward_generator(nets, batch, resolve_config("basic+scale", settings)).terms
    raw_cfg = resolve_config("basic+scale", [*settings, "scale_depth_norm=none"])
    plain = forward_generator(nets, batch, raw_cfg).terms
    assert not torch.allclose(normed["scale"], plain["scale"])
    assert torch.equal(normed["rec"], plain["rec"]) and torch.equal(normed["smooth"], plain["smooth"])


def test_optimiser_keys_reach_adam_the_clip_and_the_gan_warm_up():
    from mgdepth.train.step import Precision

    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1", "adam_beta1=0.5",
                "adam_beta2=0.9", "gan_warmup_steps=2"]
    cfg = resolve_config("basic+scale+gan", settings)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    assert opts.gen.param_groups[0]["betas"] == opts.disc.param_groups[0]["betas"] == (0.5, 0.9)
    early = train_step(nets, opts, _batch(1, 2, 32, 64), cfg, step=1).losses
    late = train_step(nets, opts, _batch(1, 2, 32, 64), cfg, step=2).losses
    assert "gan" not in early and "disc" not in early and {"gan", "disc"} <= set(late)
    # grad_clip: the update is made with the gradient norm clipped to it
    p = torch.nn.Parameter(torch.zeros(4))
    p.grad = torch.full((4,), 3.0)
    Precision().step(torch.optim.SGD([p], lr=1.0), [p], grad_clip=0.5)
    assert torch.allclose(p.detach().norm(), torch.tensor(0.5))


def test_alpha3_and_alpha4_weigh_ssim_in_eq_4_and_eq_6_only():
    settings = ["depth_encoder=resnet18", "height=32", "width=64", "num_scales=1"]
    batch = _batch(1, 2, 32, 64)
    torch.manual_seed(0)
    nets = build_networks(resolve_config("basic+scale", settings))
    base = forward_generator(nets, batch, resolve_config("basic+scale", settings)).terms
    a3 = forward_generator(nets, batch, resolve_config("basic+scale", [*settings, "alpha3=0.0"])).terms
    a4 = forward_generator(nets, batch, resolve_config("basic+scale", [*settings, "alpha4=1.0"])).terms
    assert not torch.allclose(a3["rec"], base["rec"]) and torch.equal(a3["scale"], base["scale"])
    assert not torch.allclose(a4["scale"], base["scale"]) and torch.equal(a4["rec"], base["rec"])
