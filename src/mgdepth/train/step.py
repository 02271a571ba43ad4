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
from mgdepth.config import Config
from mgdepth.geometry import (
    depth_consistency_pair,
    pose_vec_to_mat,
    sample,
    scale_intrinsics_torch,
    source_coordinates,
)
from mgdepth.train.ddp import all_finite


@dataclass
class Optimizers:
    gen: torch.optim.Optimizer
    disc: torch.optim.Optimizer | None


def make_optimizers(nets, cfg: Config) -> Optimizers:
    """Adam for generator (DepthNet + PoseNet/MaskNet) and discriminator, Section IV-A."""
    betas = (cfg.adam_beta1, cfg.adam_beta2)
    gen = torch.optim.Adam(nets.generator_parameters(), lr=cfg.lr, betas=betas, weight_decay=cfg.weight_decay)
    disc = None
    if nets.disc is not None:
        disc = torch.optim.Adam(
            nets.disc.parameters(), lr=cfg.disc_lr, betas=betas, weight_decay=cfg.weight_decay
        )
    return Optimizers(gen=gen, disc=disc)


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

    def step(self, opt: torch.optim.Optimizer, params, grad_clip: float) -> None:
        if grad_clip > 0:
            if self.scaler:
                self.scaler.unscale_(opt)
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


def forward_generator(nets, batch: dict[str, torch.Tensor], cfg: Config) -> GeneratorOutput:
    """DepthNet, PoseNet and MaskNet on one batch, and the per-scale loss terms of Eq. (2)-(9)."""
    tgt, srcs, K = batch["tgt"], batch["srcs"], batch["K"].float()
    depth_input = torch.cat([tgt.unsqueeze(1), srcs], 1).flatten(0, 1) if cfg.use_scale else tgt
    disps = nets.depth(depth_input)
    poses, masks = nets.pose(tgt, srcs)
    # Geometry and losses run in float32 even under autocast: in bf16 a pixel coordinate near 200 is
    # only good to about one pixel, which would blur every warp.
    with torch.autocast(device_type=tgt.device.type, enabled=False):
        return _generator_terms(tgt, srcs, K, disps, poses, masks, cfg)


def _generator_terms(tgt, srcs, K, disps, poses, masks, cfg: Config) -> GeneratorOutput:
    B, S, C, H, W = srcs.shape
    with_src_depth = cfg.use_scale
    T = pose_vec_to_mat(poses.float(), cfg.rotation_mode).flatten(0, 1)  # (B*S,4,4)
    use_valid = use_valid_mask_in_rec(cfg)

    sums: dict[str, torch.Tensor] = {}
    tgt_disps: list[torch.Tensor] = []
    synthesized = valid0 = None
    full = cfg.loss_resolution == "full"
    for s in range(cfg.num_scales):
        disp = disps[s].float()
        smooth_disp = disp
        if full and disp.shape[-2:] != (H, W):
            # monodepth2: every scale's disparity is upsampled and warps the full-size images.
            disp = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
        h, w = disp.shape[-2:]
        if with_src_depth:
            disp = disp.reshape(B, 1 + S, 1, h, w)
            disp_t, disp_s = disp[:, 0], disp[:, 1:].flatten(0, 1)
        else:
            disp_t, disp_s = disp, None
        tgt_disps.append(disp_t)
        tgt_s = _resize(tgt, (h, w)).float()
        srcs_s = _resize(srcs.flatten(0, 1), (h, w)).float()
        K_s = scale_intrinsics_torch(K, w / W).repeat_interleave(S, 0)
        depth_t = (1.0 / disp_t).repeat_interleave(S, 0)
        coords = source_coordinates(depth_t, T, K_s)
        grid, _, valid = coords
        synth = sample(srcs_s, grid)
        tgt_rep = tgt_s.repeat_interleave(S, 0)
        error = losses.reconstruction_error(tgt_rep, synth, cfg.alpha3)  # Eq. (4)
        rec_weight = valid if use_valid else None
        if cfg.auto_mask:
            # Pixels that the unwarped source already explains better (objects moving with the camera,
            # a standing camera) carry no depth information; monodepth2 leaves them out.
            identity = losses.reconstruction_error(tgt_rep, srcs_s, cfg.alpha3)
            keep = (error.detach() < identity).to(error.dtype)
            rec_weight = keep if rec_weight is None else rec_weight * keep
        if cfg.use_mask:
            mask = masks[s].float().flatten(0, 1).unsqueeze(1)
            if mask.shape[-2:] != (h, w):  # loss_resolution=full: the scale's mask covers the full size
                mask = F.interpolate(mask, size=(h, w), mode="bilinear", align_corners=False)
            rec = losses.masked_reconstruction_loss(error, mask, rec_weight)  # Eq. (8)
            sums["mask"] = sums.get("mask", 0) + losses.mask_regularization(mask)
        else:
            rec = losses.reconstruction_loss(error, rec_weight)  # Eq. (4)
        # Smoothness stays at the scale's own size in both modes (as monodepth2 does).
        smooth_t = (
            smooth_disp.reshape(B, 1 + S, 1, *smooth_disp.shape[-2:])[:, 0] if with_src_depth else smooth_disp
        )
        smooth_map = smooth_t if cfg.smooth_target == "disparity" else 1.0 / smooth_t
        smooth_img = _resize(tgt, smooth_t.shape[-2:]).float()
        smooth = losses.smoothness_loss(smooth_map, smooth_img) / (2**s)  # Eq. (5), GeoNet's per-scale decay
        sums["rec"] = sums.get("rec", 0) + rec
        sums["smooth"] = sums.get("smooth", 0) + smooth
        if with_src_depth:
            d_ts, d_ss, v_scale = depth_consistency_pair(
                depth_t, 1.0 / disp_s, T, K_s, coords=coords
            )  # Eq. (7)
            sums["scale"] = sums.get("scale", 0) + losses.scale_consistency_loss(  # Eq. (6)
                d_ts, d_ss, v_scale, cfg.alpha4, cfg.scale_depth_norm
            )
        if s == 0:
            synthesized = synth.reshape(B, S, C, h, w)
            valid0 = valid.reshape(B, S, 1, h, w)
    terms = {k: v / cfg.num_scales for k, v in sums.items()}
    return GeneratorOutput(tgt_disps, poses, masks, synthesized, valid0, terms)


def adversarial_inputs(out: GeneratorOutput, batch: dict[str, torch.Tensor], cfg: Config):
    """(real, fake) discriminator inputs, one pair per source view: Eq. (11), (13)-(14) or (16)."""
    B, S, C, H, W = out.synthesized.shape
    target = batch["tgt"].float().repeat_interleave(S, 0)
    fake = out.synthesized.flatten(0, 1)
    mask = out.masks[0].flatten(0, 1).unsqueeze(1) if out.masks is not None else None
    return losses.mask_processing(target, fake, mask, cfg.mask_processing, cfg.theta)


def _unwrap(module: torch.nn.Module) -> torch.nn.Module:
    return getattr(module, "module", module)


def _grads_finite(params: list[torch.nn.Parameter]) -> bool:
    """One device sync (and, under DDP, one all-reduce) for every gradient together."""
    flags = [torch.isfinite(p.grad).all() for p in params if p.grad is not None]
    return all_finite(torch.stack(flags)) if flags else True


@dataclass
class StepResult:
    losses: dict[str, float]
    skipped: bool  # a non-finite generator loss: no update was applied
    output: GeneratorOutput | None = None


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
        out = forward_generator(nets, batch, cfg)
    stats: dict[str, float] = {}
    gan_on = cfg.use_gan and nets.disc is not None and opts.disc is not None and step >= cfg.gan_warmup_steps
    terms = dict(out.terms)
    if gan_on:
        real, fake = adversarial_inputs(out, batch, cfg)
        n = real.shape[0]
        with precision.autocast():
            # One forward over real and fake together: one DDP reduction, one pass of the convs.
            logits = nets.disc(torch.cat([real.detach(), fake.detach()], 0)).float()
        d_loss = losses.discriminator_loss(logits[:n], logits[n:])
        if all_finite(d_loss):  # agreed across DDP ranks, so no rank waits in a skipped all-reduce
            opts.disc.zero_grad(set_to_none=True)
            precision.backward(d_loss)
            precision.step(opts.disc, nets.disc.parameters(), cfg.grad_clip)
        stats["disc"] = float(d_loss.detach())
        stats["d_real"] = float(torch.sigmoid(logits[:n].detach()).mean())
        stats["d_fake"] = float(torch.sigmoid(logits[n:].detach()).mean())
        disc = _unwrap(nets.disc)
        disc.requires_grad_(False)  # the generator's adversarial pass must not touch D's gradients
        try:
            with precision.autocast():
                terms["gan"] = losses.generator_adversarial_loss(disc(fake))
        finally:
            disc.requires_grad_(True)
    total = losses.total_generator_loss(terms, cfg)
    stats.update({k: float(v.detach()) for k, v in terms.items()})
    stats["total"] = float(total.detach())
    if not all_finite(total):
        opts.gen.zero_grad(set_to_none=True)
        precision.update()
        return StepResult(stats, skipped=True)
    opts.gen.zero_grad(set_to_none=True)
    precision.backward(total)
    params = list(nets.generator_parameters())
    if not _grads_finite(params):
        opts.gen.zero_grad(set_to_none=True)
        precision.update()
        return StepResult(stats, skipped=True)
    precision.step(opts.gen, params, cfg.grad_clip)
    precision.update()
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


@torch.no_grad()
def validation_step(nets, batch: dict[str, torch.Tensor], cfg: Config) -> dict[str, float]:
    """Photometric error (Eq. (4) on valid pixels, finest scale) and, with ground truth, the seven
    depth metrics averaged over the batch's images (median-scaled, 1e-3 < gt < 80)."""
    from mgdepth.evaluation.depth import evaluate_depth_pair

    nets.eval()
    out = forward_generator(nets, batch, cfg)
    B, S = out.synthesized.shape[:2]
    target = batch["tgt"].float().repeat_interleave(S, 0)
    error = losses.reconstruction_error(target, out.synthesized.flatten(0, 1), cfg.alpha3)
    result = {"photometric": float(losses.reconstruction_loss(error, out.valid.flatten(0, 1)))}
    result.update({f"val_{k}": float(v) for k, v in out.terms.items()})
    if "depth" in batch and "has_depth" in batch and bool(batch["has_depth"].any()):
        depth = (1.0 / out.tgt_disps[0]).cpu().numpy()[:, 0]
        gt = batch["depth"].cpu().numpy()[:, 0]
        per_image = [
            evaluate_depth_pair(depth[i], gt[i], protocol="generic")
            for i in range(B)
            if bool(batch["has_depth"][i]) and (gt[i] > 1e-3).any()
        ]
        if per_image:
            for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
                result[key] = float(sum(m[key] for m in per_image) / len(per_image))
            result["depth_images"] = len(per_image)
    return {k: v for k, v in result.items() if not (isinstance(v, float) and math.isnan(v))}
