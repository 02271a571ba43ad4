"""One training iteration of the Masked GAN, as plain functions with tensors in and numbers out.

Schedule per iteration (docs/method.md): generator forward; discriminator update on
(processed real I_t, processed Î_s detached); generator update on Eq. (1) with the adversarial term
computed against the just-updated discriminator. No I/O, no logging, no global state.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from mgdepth import losses
from mgdepth.config import Config, learning_rates
from mgdepth.data.classes import CLASS_GROUPS
from mgdepth.evaluation.depth import METRIC_KEYS, evaluate_depth_pair
from mgdepth.evaluation.depth_classes import evaluate_depth_by_class
from mgdepth.evaluation.object_contrast import evaluate_object_contrast
from mgdepth.evaluation.separability import separation
from mgdepth.geometry import (
    depth_consistency_pair,
    disparity_to_depth,
    half_pixel_shift,
    invert_pose,
    pose_vec_to_mat,
    sample,
    scale_intrinsics_torch,
    source_coordinates,
)
from mgdepth.networks.resnet import SC_MEAN, SC_STD
from mgdepth.train.ddp import all_finite
from mgdepth.train.optim import FusedAdam


@dataclass
class Optimizers:
    gen: torch.optim.Optimizer
    disc: torch.optim.Optimizer | None


FUSED_ADAM_DEVICES = ("cpu", "cuda")


def _adam(params, lr: float, cfg: Config) -> torch.optim.Adam:
    """Adam; the fused kernel where torch has one for the parameters' device (the same update as the
    per-parameter loop, about 4x faster on CPU), fed channels_last weights without copies
    (:class:`mgdepth.train.optim.FusedAdam`; docs/performance.md)."""
    params = list(params)
    betas = (cfg.adam_beta1, cfg.adam_beta2)
    if params and all(p.device.type in FUSED_ADAM_DEVICES for p in params):
        return FusedAdam(params, lr=lr, betas=betas, weight_decay=cfg.weight_decay)
    return torch.optim.Adam(params, lr=lr, betas=betas, weight_decay=cfg.weight_decay)


def make_optimizers(nets, cfg: Config) -> Optimizers:
    """Adam for generator (DepthNet + PoseNet/MaskNet) and discriminator, Section IV-A. Build it after
    the networks are on their device (the fused kernel is chosen by it)."""
    gen = _adam(nets.generator_parameters(), cfg.lr, cfg)
    disc = None if nets.disc is None else _adam(nets.disc.parameters(), cfg.disc_lr, cfg)
    return Optimizers(gen=gen, disc=disc)


def set_learning_rates(opts: Optimizers, cfg: Config, step: int) -> None:
    """Write :func:`learning_rates` into every parameter group (also right after a resume)."""
    gen_lr, disc_lr = learning_rates(cfg, step)
    for opt, lr in ((opts.gen, gen_lr), (opts.disc, disc_lr)):
        for group in opt.param_groups if opt is not None else []:
            group["lr"] = lr


@dataclass
class Precision:
    """Autocast settings for one device: 'none', 'bf16' or 'fp16' (fp16 uses a GradScaler)."""

    device_type: str = "cpu"
    mode: str = "none"
    scaler: torch.amp.GradScaler | None = None

    @classmethod
    def create(cls, device: torch.device, mode: str) -> Precision:
        scaler = torch.amp.GradScaler(device.type) if mode == "fp16" and device.type == "cuda" else None
        return cls(device_type=device.type, mode=mode, scaler=scaler)

    def autocast(self):
        if self.mode == "none":
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if self.mode == "bf16" else torch.float16
        return torch.autocast(device_type=self.device_type, dtype=dtype)

    def backward(self, loss: torch.Tensor) -> None:
        (self.scaler.scale(loss) if self.scaler else loss).backward()

    def unscale(self, opt: torch.optim.Optimizer) -> None:
        """Divide ``opt``'s gradients by the loss scale (fp16), once per step, before anything reads them.
        The scaler records whether they overflowed, so :meth:`update` lowers the scale even when the
        caller then skips the update."""
        if self.scaler:
            self.scaler.unscale_(opt)

    def step(self, opt: torch.optim.Optimizer, params, grad_clip: float) -> None:
        """Clip and apply the (unscaled: :meth:`unscale` first) gradients; under the scaler a step whose
        gradients overflowed is skipped by it."""
        if grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, grad_clip)
        if self.scaler:
            self.scaler.step(opt)
        else:
            opt.step()

    def update(self) -> None:
        if self.scaler:
            self.scaler.update()


@dataclass
class GeneratorOutput:
    tgt_disps: list[torch.Tensor]  # per scale, finest first, (B,1,h,w)
    poses: torch.Tensor  # (B,S,6), T_target->source
    masks: list[torch.Tensor] | None  # per scale, (B,S,h,w)
    synthesized: torch.Tensor  # finest-scale Î_s, (B,S,3,H,W)
    valid: torch.Tensor  # finest-scale geometric validity, (B,S,1,H,W)
    terms: dict[str, torch.Tensor] = field(default_factory=dict)  # rec, smooth, [scale], [mask]


def _resize(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    return x if x.shape[-2:] == hw else F.interpolate(x, size=hw, mode="area")


def use_valid_mask_in_rec(cfg: Config) -> bool:
    """Out-of-view pixels: MaskNet is meant to learn them (paper), otherwise they are dropped."""
    return cfg.rec_valid_mask == "always" or (cfg.rec_valid_mask == "auto" and not cfg.use_mask)


def auto_mask_on(cfg: Config, step: int | None) -> bool:
    """Whether the auto-mask applies at ``step`` (None: after training, as validation and probes see it)."""
    return cfg.auto_mask and (step is None or step >= cfg.auto_mask_from_step)


def needs_source_depth(cfg: Config) -> bool:
    """DepthNet also runs on the sources: for Eq. (6) and for the bidirectional variant."""
    return cfg.use_scale or cfg.bidirectional


def forward_generator(
    nets, batch: dict[str, torch.Tensor], cfg: Config, step: int | None = None
) -> GeneratorOutput:
    """DepthNet, PoseNet and MaskNet on one batch, and the per-scale loss terms of Eq. (4), Eq. (5),
    Eq. (6) and Eq. (8). ``step`` only decides whether a delayed auto-mask has joined yet."""
    tgt, srcs, K = batch["tgt"], batch["srcs"], batch["K"].float()
    depth_input = torch.cat([tgt.unsqueeze(1), srcs], 1).flatten(0, 1) if needs_source_depth(cfg) else tgt
    disps = nets.depth(depth_input)
    poses, masks = nets.pose(tgt, srcs)
    # Geometry and losses run in float32 even under autocast: in bf16 a pixel coordinate near 200 is
    # only good to about one pixel, which would blur every warp.
    with torch.autocast(device_type=tgt.device.type, enabled=False):
        return _generator_terms(tgt, srcs, K, disps, poses, masks, cfg, auto_mask_on(cfg, step))


def _generator_terms(tgt, srcs, K, disps, poses, masks, cfg: Config, auto_mask: bool) -> GeneratorOutput:
    """The paper's per-scale objective, Eq. (3) to Eq. (8), averaged over the scales. Each extension
    that is not in the paper is a named call below (docs/training.md lists the switches)."""
    B, S, C = srcs.shape[:3]
    T = pose_vec_to_mat(poses.float(), cfg.rotation_mode).flatten(0, 1)  # (B*S,4,4), T_t->s
    T_inv = invert_pose(T) if cfg.bidirectional else None
    sums: dict[str, torch.Tensor] = {}
    tgt_disps: list[torch.Tensor] = []
    for s in range(cfg.num_scales):
        x = _scale_inputs(tgt, srcs, K, disps[s].float(), cfg)
        tgt_disps.append(x.disp_t)
        coords = source_coordinates(x.depth_t, T, x.K)  # Eq. (3)
        grid, _, valid = coords
        synth = sample(x.srcs, grid)  # Î_s
        error = losses.reconstruction_error(x.tgt_rep, synth, cfg.alpha3, x.l1_clip)  # Eq. (4)
        error, weight = _out_of_view(error, valid, cfg)
        if auto_mask:
            error, weight = _auto_mask(error, weight, valid, x, cfg)
        mask = None
        if cfg.use_mask:
            mask = masks[s].float().flatten(0, 1).unsqueeze(1)  # M_s from MaskNet
            _add(sums, "mask", losses.mask_regularization(mask))  # L_mask
        if cfg.source_reduction == "min":
            error, mask, weight = _per_pixel_minimum(error, valid, mask, weight, B, S)
        if mask is not None:
            rec = losses.masked_reconstruction_loss(error, mask, weight)  # Eq. (8)
        else:
            rec = losses.reconstruction_loss(error, weight)  # Eq. (4)
        # Eq. (5), with GeoNet's per-scale decay
        smooth = losses.smoothness_loss(_smoothed(x.disp_t, cfg), x.tgt, cfg.smooth_order) / (2**s)
        if cfg.bidirectional:
            rec, smooth = _bidirectional(rec, smooth, x, T_inv, s, cfg)
        _add(sums, "rec", rec)
        _add(sums, "smooth", smooth)
        if cfg.use_scale:
            d_ts, d_ss, v = depth_consistency_pair(x.depth_t, x.depth_s, T, x.K, coords=coords)  # Eq. (7)
            scale = losses.scale_consistency_loss(d_ts, d_ss, v, cfg.alpha4, cfg.scale_depth_norm)  # Eq. (6)
            _add(sums, "scale", scale)
        if s == 0:  # the finest scale's Î_s, in [0, 1], and its validity: the discriminator's inputs
            h, w = grid.shape[1:3]
            synthesized = _unit_view(synth, grid, x, cfg).reshape(B, S, C, h, w)
            valid0 = valid.reshape(B, S, 1, h, w)
    terms = {k: v / cfg.num_scales for k, v in sums.items()}
    return GeneratorOutput(tgt_disps, poses, masks, synthesized, valid0, terms)


def _add(sums: dict[str, torch.Tensor], name: str, value: torch.Tensor) -> None:
    sums[name] = sums.get(name, 0) + value


@dataclass
class _ScaleInputs:
    """One scale's operands of the losses: I_t and I_s (in the loss's photometric space), the target
    repeated once per source, the intrinsics and the target's (and, for Eq. (6), the sources') depth."""

    tgt: torch.Tensor  # (B,3,h,w)
    srcs: torch.Tensor  # (B*S,3,h,w)
    srcs_unit: torch.Tensor  # (B*S,3,h,w), in [0, 1]
    tgt_rep: torch.Tensor  # (B*S,3,h,w)
    K: torch.Tensor  # (B*S,3,3)
    disp_t: torch.Tensor  # (B,1,h,w)
    disp_s: torch.Tensor | None  # (B*S,1,h,w)
    depth_t: torch.Tensor  # (B*S,1,h,w), the target's depth once per source
    depth_s: torch.Tensor | None  # (B*S,1,h,w)
    l1_clip: float | None


def _scale_inputs(tgt, srcs, K, disp: torch.Tensor, cfg: Config) -> _ScaleInputs:
    B, S, C, H, W = srcs.shape
    h, w = disp.shape[-2:]
    if needs_source_depth(cfg):
        disp = disp.reshape(B, 1 + S, 1, h, w)
        disp_t, disp_s = disp[:, 0], disp[:, 1:].flatten(0, 1)
    else:
        disp_t, disp_s = disp, None
    srcs_unit = _resize(srcs.flatten(0, 1), (h, w)).float()
    tgt_p, srcs_p = _photometric(_resize(tgt, (h, w)).float(), cfg), _photometric(srcs_unit, cfg)
    return _ScaleInputs(
        tgt=tgt_p,
        srcs=srcs_p,
        srcs_unit=srcs_unit,
        tgt_rep=tgt_p.repeat_interleave(S, 0),
        K=scale_intrinsics_torch(K, w / W).repeat_interleave(S, 0),
        disp_t=disp_t,
        disp_s=disp_s,
        depth_t=disparity_to_depth(disp_t).repeat_interleave(S, 0),
        depth_s=None if disp_s is None else disparity_to_depth(disp_s),
        # SC-SfMLearner clips the per-pixel L1 of its normalised images at 1 (= 0.225 in [0, 1] units).
        l1_clip=1.0 if cfg.photometric_space == "normalized" else None,
    )


def _photometric(image: torch.Tensor, cfg: Config) -> torch.Tensor:
    """The images Eq. (4) and the edge weights of Eq. (5) compare: [0, 1] (paper, monodepth2) or
    SC-SfMLearner's normalised (x - 0.45) / 0.225, where SSIM's fixed constants weigh 20x less against
    the local variances, so low-contrast texture drives the loss (docs/method.md)."""
    if cfg.photometric_space == "normalized":
        return (image - SC_MEAN) / SC_STD
    return image


def _unit_view(synth: torch.Tensor, grid: torch.Tensor, x: _ScaleInputs, cfg: Config) -> torch.Tensor:
    """Î_s in [0, 1] for the discriminator and the figures, whatever space the loss used."""
    return synth if cfg.photometric_space == "unit" else sample(x.srcs_unit, grid)


def _smoothed(disp: torch.Tensor, cfg: Config) -> torch.Tensor:
    """What Eq. (5) smooths: the disparity (``smooth_target=disparity``) or the depth."""
    return disp if cfg.smooth_target == "disparity" else disparity_to_depth(disp)


def _out_of_view(error: torch.Tensor, valid: torch.Tensor, cfg: Config):
    """Eq. (4) at pixels whose sample falls outside the source (``rec_valid_mask``): kept as they are
    for MaskNet to learn (paper), given the largest error (``max_error``) or left out. Returns
    (error, pixel weight or None)."""
    if cfg.rec_valid_mask == "max_error":
        error = losses.out_of_view_error(error, valid)
    return error, valid if use_valid_mask_in_rec(cfg) else None


def _auto_mask(error, weight, valid, x: _ScaleInputs, cfg: Config):
    """monodepth2's auto-mask (not in the paper): pixels that the unwarped source already explains
    better (objects moving with the camera, a standing camera) carry no depth information and leave
    Eq. (4). It decides in-view pixels only: out of view the unwarped source always wins, which would
    take the pixels MaskNet must learn to mask out of Eq. (8); ``rec_valid_mask`` rules them. Returns
    (error, pixel weight or None)."""
    identity = losses.reconstruction_error(x.tgt_rep, x.srcs, cfg.alpha3, x.l1_clip)
    keep = (error.detach() < identity) | (valid < 0.5)
    if cfg.auto_mask_reduction == "all":
        # monodepth2: a dropped pixel still counts, with the unwarped error (no gradient to depth or
        # pose), so Eq. (8) stays a mean over every pixel.
        return torch.where(keep, error, identity), weight
    keep = keep.to(error.dtype)
    return error, keep if weight is None else weight * keep


def _bidirectional(rec, smooth, x: _ScaleInputs, T_inv: torch.Tensor, s: int, cfg: Config):
    """SC-SfMLearner's two-way reconstruction (not in the paper): each source is also reconstructed
    from the target with its own depth, so every frame DepthNet sees is supervised, at the cost of a
    warp. Returns Eq. (4) and Eq. (5) averaged over both directions."""
    grid_r, _, valid_r = source_coordinates(x.depth_s, T_inv, x.K)  # T_s->t
    error_r = losses.reconstruction_error(x.srcs, sample(x.tgt_rep, grid_r), cfg.alpha3, x.l1_clip)
    rec = 0.5 * (rec + losses.reconstruction_loss(error_r, valid_r))
    smooth_r = losses.smoothness_loss(_smoothed(x.disp_s, cfg), x.srcs, cfg.smooth_order) / (2**s)
    return rec, 0.5 * (smooth + smooth_r)


def _per_pixel_minimum(error, valid, mask, weight, B: int, S: int):
    """monodepth2's per-pixel minimum over the sources (not in the paper): at each target pixel only
    the source that reconstructs it best counts, so a pixel occluded or out of view in one source is
    explained by the other. Out-of-view pixels lose every comparison (largest error); the MaskNet mask
    and the pixel weight of the chosen source come along. Returns (error, mask, weight) at (B,1,h,w)."""
    h, w = error.shape[-2:]
    e = losses.out_of_view_error(error, valid).reshape(B, S, 1, h, w)
    best, idx = e.min(dim=1)
    def pick(x):
        return None if x is None else x.reshape(B, S, 1, h, w).gather(1, idx[:, None]).squeeze(1)
    return best, pick(mask), pick(weight)


def gan_operands(out: GeneratorOutput, batch: dict[str, torch.Tensor], cfg: Config):
    """(target, synthesized, mask, valid) of the masked adversarial objective, one row per source view
    (:func:`mgdepth.losses.masked_gan_loss`); ``valid`` is None unless ``disc_valid_mask``."""
    B, S, C, H, W = out.synthesized.shape
    target = batch["tgt"].float().repeat_interleave(S, 0)
    synthesized = out.synthesized.flatten(0, 1)
    mask = out.masks[0].flatten(0, 1).unsqueeze(1) if out.masks is not None else None
    valid = out.valid.flatten(0, 1) if cfg.disc_valid_mask else None
    return target, synthesized, mask, valid


def adversarial_inputs(out: GeneratorOutput, batch: dict[str, torch.Tensor], cfg: Config):
    """(real, fake) discriminator inputs, one pair per source view: Eq. (11), Eq. (13) and Eq. (14), or
    Eq. (16) (:func:`mgdepth.losses.masked_gan_inputs`)."""
    target, synthesized, mask, valid = gan_operands(out, batch, cfg)
    return losses.masked_gan_inputs(target, synthesized, mask, cfg.mask_processing, cfg.theta, valid)


def _accuracy(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> float:
    """Mean of the discriminator's hit rates on real (logit > 0) and on fake (logit < 0) inputs."""
    return 0.5 * float((real_logits > 0).float().mean() + (fake_logits < 0).float().mean())


# The names of :func:`mgdepth.evaluation.separability.separation`'s figures in training's validation.
VALIDATION_SEPARATION = {
    "d_acc": "accuracy",
    "d_acc_real": "real_accuracy",
    "d_acc_fake": "fake_accuracy",
    "d_acc_no_border": "accuracy_no_border",
    "d_auc": "auc",
    "d_auc_no_border": "auc_no_border",
    "d_auc_shifted": "auc_shifted",
    "d_shifted_real": "shifted_real_called_real",
}


@torch.no_grad()
def discriminator_accuracy(disc, out: GeneratorOutput, batch: dict[str, torch.Tensor], cfg: Config):
    """D's separation of its real/fake inputs (:func:`mgdepth.evaluation.separability.separation`, the
    report's figures too): accuracy and AUC on the inputs as trained, on the same inputs with the
    out-of-view border zeroed in both, and on half-pixel-shifted real targets (``d_shifted_real``: the
    fraction it calls real; ``d_auc_shifted``: their AUC against the fakes)."""
    target, synthesized, mask, disc_valid = gan_operands(out, batch, cfg)
    mode, theta = cfg.mask_processing, cfg.theta
    real, fake = losses.masked_gan_inputs(target, synthesized, mask, mode, theta, disc_valid)
    valid = out.valid.flatten(0, 1).to(fake.dtype)
    n = real.shape[0]
    # The real target resampled half a pixel: reconstructed exactly, blurred as a warp blurs.
    shifted = half_pixel_shift(batch["tgt"].float().repeat_interleave(out.synthesized.shape[1], 0))
    shifted, _ = losses.masked_gan_inputs(shifted, synthesized, mask, mode, theta, disc_valid)
    logits = disc(torch.cat([real, fake, real * valid, fake * valid, shifted], 0)).float().reshape(-1)
    figures = separation(*logits.cpu().split(n))
    return {name: figures[key] for name, key in VALIDATION_SEPARATION.items()}


def _unwrap(module: torch.nn.Module) -> torch.nn.Module:
    return getattr(module, "module", module)


def _grads_finite(params: list[torch.nn.Parameter]) -> bool:
    """One device sync (and, under DDP, one all-reduce) for every gradient together. A NaN or Inf makes
    the total norm NaN or Inf; the foreach norm reads each gradient once (10x faster on CPU than an
    isfinite per tensor). Gradients so large that their norm overflows float32 count as non-finite."""
    grads = [p.grad for p in params if p.grad is not None]
    return all_finite(torch.nn.utils.get_total_norm(grads)) if grads else True


@dataclass
class StepResult:
    losses: dict[str, float]
    skipped: bool  # a non-finite generator loss: no update was applied
    output: GeneratorOutput | None = None


def _gan_active(nets, opts: Optimizers, cfg: Config, step: int) -> bool:
    """Whether this step trains adversarially: a GAN config with a discriminator, past the warm-up."""
    return cfg.use_gan and nets.disc is not None and opts.disc is not None and step >= cfg.gan_warmup_steps


def _update_discriminator(nets, opts: Optimizers, precision: Precision, cfg: Config, operands, valid):
    """One discriminator update on the masked adversarial objective; returns its statistics."""

    def d_forward(x: torch.Tensor) -> torch.Tensor:
        with precision.autocast():
            return nets.disc(x).float()

    # One forward over real and fake together: one DDP reduction, one pass of the convs.
    d_loss, real_logits, fake_logits = losses.masked_gan_loss(d_forward, *operands, "discriminator", valid)
    if all_finite(d_loss):  # agreed across DDP ranks, so no rank waits in a skipped all-reduce
        opts.disc.zero_grad(set_to_none=True)
        precision.backward(d_loss)
        precision.unscale(opts.disc)
        precision.step(opts.disc, nets.disc.parameters(), cfg.grad_clip)
    return {
        "disc": float(d_loss.detach()),
        "d_real": float(torch.sigmoid(real_logits.detach()).mean()),
        "d_fake": float(torch.sigmoid(fake_logits.detach()).mean()),
        "d_acc": _accuracy(real_logits.detach(), fake_logits.detach()),
    }


def _generator_gan_term(nets, precision: Precision, operands, valid) -> torch.Tensor:
    """The generator's adversarial loss, through a discriminator whose gradients it leaves alone."""
    disc = _unwrap(nets.disc)
    disc.requires_grad_(False)  # the generator's adversarial pass must not touch D's gradients
    try:
        with precision.autocast():
            return losses.masked_gan_loss(disc, *operands, "generator", valid)
    finally:
        disc.requires_grad_(True)


def _adversarial_stage(nets, opts: Optimizers, out, batch, cfg: Config, precision: Precision):
    """The masked adversarial objective (Eq. (11), Eq. (15) or Eq. (17) by cfg.mask_processing): update
    the discriminator, then give the generator's term: (discriminator statistics, generator term)."""
    target, synthesized, mask, valid = gan_operands(out, batch, cfg)
    operands = (target, synthesized, mask, cfg.mask_processing, cfg.theta)
    d_stats = _update_discriminator(nets, opts, precision, cfg, operands, valid)
    return d_stats, _generator_gan_term(nets, precision, operands, valid)


def _update_generator(nets, opts: Optimizers, precision: Precision, cfg: Config, total) -> bool:
    """Step the generator on ``total``; False (no update) when the loss or a gradient is not finite."""
    if not all_finite(total):
        opts.gen.zero_grad(set_to_none=True)
        precision.update()
        return False
    opts.gen.zero_grad(set_to_none=True)
    precision.backward(total)
    params = list(nets.generator_parameters())
    precision.unscale(opts.gen)  # the check below reads true gradients, and the scaler sees an overflow
    if not _grads_finite(params):
        opts.gen.zero_grad(set_to_none=True)
        precision.update()
        return False
    precision.step(opts.gen, params, cfg.grad_clip)
    precision.update()
    return True


def train_step(
    nets,
    opts: Optimizers,
    batch: dict[str, torch.Tensor],
    cfg: Config,
    step: int,
    precision: Precision | None = None,
    keep_output: bool = False,
) -> StepResult:
    """One discriminator update followed by one generator update (Eq. (1))."""
    precision = precision or Precision()
    nets.train()
    with precision.autocast():
        out = forward_generator(nets, batch, cfg, step)
    stats: dict[str, float] = {}
    terms = dict(out.terms)
    if _gan_active(nets, opts, cfg, step):
        d_stats, terms["gan"] = _adversarial_stage(nets, opts, out, batch, cfg, precision)
        stats.update(d_stats)
    total = losses.total_generator_loss(terms, cfg)
    stats.update({k: float(v.detach()) for k, v in terms.items()})
    stats["total"] = float(total.detach())
    if not _update_generator(nets, opts, precision, cfg, total):
        return StepResult(stats, skipped=True)
    return StepResult(stats, skipped=False, output=_detach(out) if keep_output else None)


def _detach(out: GeneratorOutput) -> GeneratorOutput:
    return GeneratorOutput(
        [d.detach() for d in out.tgt_disps],
        out.poses.detach(),
        None if out.masks is None else [m.detach() for m in out.masks],
        out.synthesized.detach(),
        out.valid.detach(),
        {k: v.detach() for k, v in out.terms.items()},
    )


def _class_abs_rel(depth, gt, batch) -> dict[str, float]:
    """abs rel on object pixels (cars, poles, trees) of the batch, pooled, and the fraction of object
    instances visible as objects: the learning curves where a layout prior fails. Empty without class
    maps."""
    if "has_classes" not in batch:
        return {}
    keep = [i for i in range(len(gt)) if bool(batch["has_classes"][i]) and (gt[i] > 1e-3).any()]
    if not keep:
        return {}
    classes = batch["classes"].cpu().numpy()[:, 0]
    groups = {"objects": CLASS_GROUPS["objects"]}
    preds, gts, maps = [depth[i] for i in keep], [gt[i] for i in keep], [classes[i] for i in keep]
    by_class = evaluate_depth_by_class(preds, gts, maps, groups)
    out = {"abs_rel_objects": by_class["objects"]["abs_rel"]} if "objects" in by_class else {}
    # The fraction of object instances that stand out of their surround (docs/evaluation.md).
    contrast = evaluate_object_contrast(preds, gts, maps, groups)
    if "objects" in contrast:
        out["objects_visible"] = contrast["objects"]["visible"]
    return out


@torch.no_grad()
def validation_step(nets, batch: dict[str, torch.Tensor], cfg: Config) -> dict[str, float]:
    """Photometric error (Eq. (4) on valid pixels, finest scale) and, with ground truth, the seven
    depth metrics averaged over the batch's images (median-scaled, 1e-3 < gt < 80)."""
    nets.eval()
    out = forward_generator(nets, batch, cfg)
    B, S = out.synthesized.shape[:2]
    target = batch["tgt"].float().repeat_interleave(S, 0)
    error = losses.reconstruction_error(target, out.synthesized.flatten(0, 1), cfg.alpha3)
    result = {"photometric": float(losses.reconstruction_loss(error, out.valid.flatten(0, 1)))}
    result.update({f"val_{k}": float(v) for k, v in out.terms.items()})
    if cfg.use_gan and getattr(nets, "disc", None) is not None:
        result.update(discriminator_accuracy(nets.disc, out, batch, cfg))
    if "depth" in batch and "has_depth" in batch and bool(batch["has_depth"].any()):
        depth = disparity_to_depth(out.tgt_disps[0]).cpu().numpy()[:, 0]
        gt = batch["depth"].cpu().numpy()[:, 0]
        per_image = [
            evaluate_depth_pair(depth[i], gt[i], protocol="generic")
            for i in range(B)
            if bool(batch["has_depth"][i]) and (gt[i] > 1e-3).any()
        ]
        if per_image:
            for key in METRIC_KEYS:
                result[key] = float(sum(m[key] for m in per_image) / len(per_image))
            result["depth_images"] = len(per_image)
        result.update(_class_abs_rel(depth, gt, batch))
    return {k: v for k, v in result.items() if not (isinstance(v, float) and math.isnan(v))}
