"""The paper's losses, one function per equation (grep "Eq. (n)").

All functions take float tensors (B,C,H,W) and compute in float32, so they are safe under autocast.
Choices the paper leaves open are explained in docs/method.md beside the equation they concern.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from mgdepth.config import Config


def _f32(x: torch.Tensor) -> torch.Tensor:
    return x.float() if x.dtype != torch.float32 and x.is_floating_point() else x


def _masked_mean(x: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    if weight is None:
        return x.mean()
    weight = weight.expand_as(x)
    return (x * weight).sum() / weight.sum().clamp_min(1.0)


def ssim_map(x: torch.Tensor, y: torch.Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> torch.Tensor:
    """Per-pixel SSIM with 3x3 mean filters and reflection padding (SfMLearner/GeoNet/monodepth2)."""
    x, y = _f32(x), _f32(y)
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    den = (mu_x**2 + mu_y**2 + c1) * (sigma_x + sigma_y + c2)
    return (num / den).clamp(-1.0, 1.0)


def ssim_l1_map(x: torch.Tensor, y: torch.Tensor, alpha: float, l1_clip: float | None = None) -> torch.Tensor:
    """alpha (1 - SSIM)/2 + (1 - alpha) |x - y|, averaged over channels -> (B,1,H,W).

    ``l1_clip`` caps |x - y| per channel (SC-SfMLearner clamps it at 1 on its normalised images).
    """
    x, y = _f32(x), _f32(y)
    dssim = (1 - ssim_map(x, y)) / 2
    l1 = (x - y).abs() if l1_clip is None else (x - y).abs().clamp(max=l1_clip)
    return (alpha * dssim + (1 - alpha) * l1).mean(1, keepdim=True)


def reconstruction_error(target: torch.Tensor, synthesized: torch.Tensor, alpha3: float,
                         l1_clip: float | None = None) -> torch.Tensor:
    """Eq. (4), per pixel: alpha3 (1 - SSIM(I_t, Î_s))/2 + (1 - alpha3) |I_t - Î_s|  -> (B,1,H,W)."""
    return ssim_l1_map(target, synthesized, alpha3, l1_clip)


def reconstruction_loss(error: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. (4) reduced: mean of the per-pixel error over the pixels that count."""
    return _masked_mean(_f32(error), None if valid is None else _f32(valid))


def masked_reconstruction_loss(
    error: torch.Tensor, mask: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. (8): L^m_rec = sum_p M L_rec, normalised by the number of pixels (SfMLearner's mean)."""
    return _masked_mean(_f32(mask) * _f32(error), None if valid is None else _f32(valid))


def mask_regularization(mask: torch.Tensor) -> torch.Tensor:
    """L_mask (after SfMLearner): cross-entropy towards 1, so MaskNet cannot zero every pixel."""
    return F.binary_cross_entropy(_f32(mask).clamp(1e-6, 1 - 1e-6), torch.ones_like(_f32(mask)))


def out_of_view_error(error: torch.Tensor, valid: torch.Tensor, value: float = 1.0) -> torch.Tensor:
    """Eq. (4) and Eq. (8) at pixels whose sample falls outside the source: the largest error, ``value``.

    Nothing of the source reaches such a pixel, so its reconstruction is as bad as it can be (DSSIM and
    L1 of images in [0, 1] are at most 1). A constant carries no depth or pose gradient, while Eq. (8)
    against L_mask gives MaskNet the equilibrium M = beta / (alpha1 value) there (docs/method.md).
    """
    error, valid = _f32(error), _f32(valid)
    return error * valid + value * (1 - valid)


def _first_order(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return x[..., :, 1:] - x[..., :, :-1], x[..., 1:, :] - x[..., :-1, :]


def _second_order(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    dxx = x[..., :, 2:] - 2 * x[..., :, 1:-1] + x[..., :, :-2]
    dyy = x[..., 2:, :] - 2 * x[..., 1:-1, :] + x[..., :-2, :]
    return dxx, dyy


def smoothness_loss(disp_or_depth: torch.Tensor, image: torch.Tensor, order: int = 2) -> torch.Tensor:
    """Eq. (5): second-order edge-aware smoothness |∇²D| exp(-|∇²I|), mean over pixels.

    The map is divided by its per-image mean first (monodepth2), so shrinking depth cannot lower it.
    ``order=1`` is the first-order |∇D| exp(-|∇I|) of SC-SfMLearner and monodepth2 (not the paper's).
    """
    if order not in (1, 2):
        raise ValueError(f"smoothness order must be 1 or 2, got {order}")
    diff = _second_order if order == 2 else _first_order
    d = _f32(disp_or_depth)
    d = d / d.mean(dim=(2, 3), keepdim=True).clamp_min(1e-7)
    dxx, dyy = diff(d)
    ixx, iyy = diff(_f32(image))
    wx = torch.exp(-ixx.abs().mean(1, keepdim=True))
    wy = torch.exp(-iyy.abs().mean(1, keepdim=True))
    return (dxx.abs() * wx).mean() + (dyy.abs() * wy).mean()


def normalise_depth_pair(
    depth_a: torch.Tensor, depth_b: torch.Tensor, valid: torch.Tensor, mode: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bring both depth maps of Eq. (6) to a unit scale: divide by their joint mean over valid pixels.

    SSIM's constants assume values in [0, 1]; raw metres would make it blind, and an un-normalised L1
    term rewards shrinking the scene. The divisor is shared, so a scale mismatch between the two maps
    still shows up in full, and the loss is exactly invariant to rescaling both maps, in value and in
    gradient.
    """
    if mode == "none":
        return depth_a, depth_b
    w = valid.expand_as(depth_a)
    total = ((depth_a + depth_b) * w).sum(dim=(1, 2, 3), keepdim=True)
    count = w.sum(dim=(1, 2, 3), keepdim=True).clamp_min(1.0)
    # Not detached: with a constant divisor the gradient would push both maps smaller (for any
    # degree-1 loss d/dα L(αa, αb) > 0), and depth collapses into DepthNet's disparity ceiling.
    scale = (total / (2 * count)).clamp_min(1e-7)
    return depth_a / scale, depth_b / scale


def scale_consistency_loss(
    projected_target_depth: torch.Tensor,
    warped_source_depth: torch.Tensor,
    valid: torch.Tensor,
    alpha4: float,
    norm: str = "mean",
) -> torch.Tensor:
    """Eq. (6): alpha4 (1 - SSIM(D^t_s, D̂^s_s))/2 + (1 - alpha4) |D^t_s - D̂^s_s|, over valid pixels.

    ``projected_target_depth`` is D^t_s of Eq. (7); ``warped_source_depth`` is D̂^s_s (see
    :func:`mgdepth.geometry.depth_consistency_pair`).
    """
    a, b, v = _f32(projected_target_depth), _f32(warped_source_depth), _f32(valid)
    a, b = normalise_depth_pair(a, b, v, norm)
    # Invalid pixels are set equal in both maps so they do not leak into the 3x3 SSIM windows.
    a = a * v + b.detach() * (1 - v)
    return _masked_mean(ssim_l1_map(a, b, alpha4), v)


def boolean_mask(mask: torch.Tensor, theta: float) -> torch.Tensor:
    """Eq. (12): M_b = 1 where |M| > theta else 0. A step function: no gradient flows through it."""
    return (mask.detach().abs() > theta).to(mask.dtype)


def mask_processing(
    target: torch.Tensor, synthesized: torch.Tensor, mask: torch.Tensor | None, mode: str, theta: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The discriminator's (real, fake) inputs.

    mode "boolean": Eq. (13) I_t^{M_b} = M_b I_t and Eq. (14) Î_s^{M_b} = M_b Î_s, M_b of Eq. (12);
    mode "float":   Eq. (16), M_f = M applied to both (M detached: the GAN must not train MaskNet);
    mode "none":    Eq. (11), the images as they are.
    Gradients reach depth and pose through Î_s only.
    """
    if mode == "none" or mask is None:
        if mode != "none":
            raise ValueError(f"mask processing {mode!r} needs a mask")
        return target, synthesized
    if mode == "boolean":
        m = boolean_mask(mask, theta)
    elif mode == "float":
        m = mask.detach()
    else:
        raise ValueError(f"unknown mask processing {mode!r}")
    return m * target, m * synthesized


def generator_adversarial_loss(fake_logits: torch.Tensor) -> torch.Tensor:
    """Generator side of the adversarial objective (Eq. (11), Eq. (15), Eq. (17)): the non-saturating
    form -log D(Î_s) (Goodfellow et al.)."""
    fake_logits = _f32(fake_logits)
    return F.binary_cross_entropy_with_logits(fake_logits, torch.ones_like(fake_logits))


def discriminator_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> torch.Tensor:
    """Discriminator side of the adversarial objective (Eq. (10), and Eq. (11), Eq. (15), Eq. (17)):
    maximise log D(real) + log(1 - D(fake)), i.e. minimise the binary cross-entropy of both."""
    real_logits, fake_logits = _f32(real_logits), _f32(fake_logits)
    real = F.binary_cross_entropy_with_logits(real_logits, torch.ones_like(real_logits))
    fake = F.binary_cross_entropy_with_logits(fake_logits, torch.zeros_like(fake_logits))
    return real + fake


def masked_gan_inputs(
    target: torch.Tensor,
    synthesized: torch.Tensor,
    mask: torch.Tensor | None,
    mode: str,
    theta: float,
    valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The (real, fake) pair the masked objective compares: :func:`mask_processing` (Eq. (13) and
    Eq. (14), Eq. (16), or the images as they are for Eq. (11)); ``valid`` (not in the paper,
    ``disc_valid_mask``) also zeroes out-of-view pixels in both."""
    real, fake = mask_processing(target, synthesized, mask, mode, theta)
    if valid is not None:
        valid = valid.to(fake.dtype)
        real, fake = real * valid, fake * valid
    return real, fake


def masked_gan_loss(
    discriminator: Callable[[torch.Tensor], torch.Tensor],
    target: torch.Tensor,
    synthesized: torch.Tensor,
    mask: torch.Tensor | None,
    mode: str,
    theta: float,
    side: str,
    valid: torch.Tensor | None = None,
):
    """The masked adversarial objective, one side at a time:

        L_GAN = min_G max_D E[log D(real)] + E[log(1 - D(fake))]

    on the images as they are (mode "none": Eq. (11)), on the Boolean-masked pair of Eq. (13) and
    Eq. (14) (mode "boolean": Eq. (15), L^{M_b}_GAN) or on the float-masked pair of Eq. (16) (mode
    "float": Eq. (17), L^{M_f}_GAN); :func:`masked_gan_inputs` makes the pair.

    ``side="discriminator"``: D's loss on the detached pair (:func:`discriminator_loss`), with one
    forward over real and fake together; returns ``(loss, real_logits, fake_logits)``.
    ``side="generator"``: the generator's non-saturating loss on the fake
    (:func:`generator_adversarial_loss`), gradients reaching depth and pose through Î_s; returns it.
    """
    real, fake = masked_gan_inputs(target, synthesized, mask, mode, theta, valid)
    if side == "discriminator":
        n = real.shape[0]
        logits = _f32(discriminator(torch.cat([real.detach(), fake.detach()], 0)))
        real_logits, fake_logits = logits[:n], logits[n:]
        return discriminator_loss(real_logits, fake_logits), real_logits, fake_logits
    if side == "generator":
        return generator_adversarial_loss(discriminator(fake))
    raise ValueError(f"side must be 'discriminator' or 'generator', got {side!r}")


def basic_loss(rec: torch.Tensor, smooth: torch.Tensor, cfg: Config) -> torch.Tensor:
    """Eq. (2) (and Eq. (9) when ``rec`` is the masked L^m_rec): alpha1 L_rec + alpha2 L_smooth."""
    return cfg.alpha1 * rec + cfg.alpha2 * smooth


def total_generator_loss(terms: dict[str, torch.Tensor], cfg: Config) -> torch.Tensor:
    """Eq. (1): L_g = alpha L_basic + phi L_scale + beta L_mask + gamma L_GAN (absent terms are 0)."""
    zero = terms["rec"].new_zeros(())
    total = cfg.alpha * basic_loss(terms["rec"], terms["smooth"], cfg)
    if cfg.use_scale:
        total = total + cfg.phi * terms.get("scale", zero)
    if cfg.use_mask:
        total = total + cfg.beta * terms.get("mask", zero)
    if cfg.use_gan:
        total = total + cfg.gamma * terms.get("gan", zero)
    return total
