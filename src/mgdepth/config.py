"""One typed configuration with the paper's defaults (Section IV-A) and one preset per Table 1 row.

A config is built as: defaults -> preset (or YAML/JSON file, which may name a preset under
``preset:``) -> ``key=value`` overrides. Unknown keys and invalid values raise :class:`MgdepthError`
naming the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mgdepth.errors import MgdepthError
from mgdepth.limits import LIMITS
from mgdepth.safe_paths import MAX_CONFIG_BYTES, parse_json, parse_yaml, read_regular_text, shown

log = logging.getLogger(__name__)

MASK_PROCESSING = ("none", "float", "boolean")
DEVICE_PATTERN = re.compile(r"auto|cpu|mps|cuda(:[0-9]{1,3})?")
FINETUNE_LR_MODES = ("auto", "config")  # or a number: finetune_lr_value


def key(
    default: Any,
    help: str = "",
    equation: str | None = None,
    choices: tuple | None = None,
    architecture: int = 0,
    resume_safe: bool = False,
    rule: str | None = None,
    term: str | dict | None = None,
    variant: str | None = None,
) -> Any:
    """A Config field with what the rest of the package needs to know about it, in its metadata:
    ``help`` (``--list-keys``), the paper ``equation`` it sets, its ``choices`` (checked by
    :meth:`Config.validate`; ``rule`` words the error), ``architecture`` (> 0: it decides which tensors
    exist, and its place in a checkpoint's architecture string) and ``resume_safe`` (a resumed run may
    change it and still follow the uninterrupted run's trajectory); ``term`` is Table 1's name for what
the key turns on (a dict: per value), read by the ablation's row labels. ``variant`` marks a switch that
is not in the paper (its default is the paper's behaviour): one line saying whose recipe it is and
where it was measured (``--list-keys`` lists these keys apart; docs/training.md tables them)."""
    meta = {
        "help": help,
        "equation": equation,
        "choices": choices,
        "architecture": architecture,
        "resume_safe": resume_safe,
        "rule": rule,
        "term": term,
        "variant": variant,
    }
    return dataclasses.field(default=default, metadata=meta)


@dataclass
class Config:
    # ---- loss weights, Eq. (1), Eq. (2), Eq. (4), Eq. (6) and the Boolean threshold of Eq. (12)
    alpha: float = key(1.0, "weight of L_basic in Eq. (1)", "Eq. (1)")
    alpha1: float = key(1.0, "reconstruction weight, Eq. (2) and Eq. (9)", "Eq. (2)")
    alpha2: float = key(0.5, "smoothness weight, Eq. (2) and Eq. (9)", "Eq. (2)")
    alpha3: float = key(0.85, "SSIM vs L1 balance of the reconstruction loss, Eq. (4)", "Eq. (4)")
    alpha4: float = key(0.2, "SSIM vs L1 balance of the scale-consistency loss, Eq. (6)", "Eq. (6)")
    phi: float = key(0.5, "weight of L_scale, Eq. (1)", "Eq. (1)")
    beta: float = key(0.3, "weight of L_mask, Eq. (1)", "Eq. (1)")
    gamma: float = key(1e-4, "weight of L_GAN, Eq. (1)", "Eq. (1)")
    theta: float = key(0.9, "Boolean mask threshold, Eq. (12)", "Eq. (12)")
    # ---- which terms are on (Table 1 rows)
    use_scale: bool = key(True, "the scale-consistency loss L_scale, Eq. (6)", "Eq. (6)", term="L_scale")
    use_gan: bool = key(True, "the discriminator and L_GAN, Eq. (11)", "Eq. (11)", architecture=7)
    use_mask: bool = key(
        True, "MaskNet: masked reconstruction Eq. (8) and Eq. (9) and L_mask", "Eq. (8)", architecture=5,
        term={True: ("L^m_basic", "L_mask"), False: ("L_basic", None)},
    )
    mask_processing: str = key(
        "boolean",
        "none: Eq. (11) | float: Eq. (16) and Eq. (17) | boolean: Eq. (12) to Eq. (15)",
        "Eq. (15)",
        choices=MASK_PROCESSING,
        term={"none": "L_GAN", "float": "L^Mf_GAN", "boolean": "L^Mb_GAN"},
    )
    num_scales: int = key(4, "scales of the losses (DepthNet outputs used)", architecture=3)
    scale_depth_norm: str = key(
        "mean", "normalisation of depth before Eq. (6): mean | none (docs/method.md)", "Eq. (6)",
        choices=("mean", "none"),
    )
    smooth_target: str = key(
        "disparity", "Eq. (5) acts on mean-normalised disparity | depth", "Eq. (5)",
        choices=("disparity", "depth"),
    )
    rec_valid_mask: str = key(
        "auto",
        "out-of-view pixels in L_rec: auto (dropped when MaskNet is off) | always | never | max_error",
        "Eq. (4)",
        choices=("auto", "always", "never", "max_error"),
        variant="SC-SfMLearner (always) and the shipped model (max_error); docs/method.md",
    )
    smooth_order: int = key(
        2, "Eq. (5) is second-order (paper); 1 = SC-SfMLearner/monodepth2's first order", "Eq. (5)",
        choices=(1, 2),
        variant="SC-SfMLearner's and monodepth2's first order; the sc-sfmlearner preset",
    )
    disc_valid_mask: bool = key(
        False, "not in the paper: also zero out-of-view pixels in both D inputs",
        variant="not measured",
    )
    bidirectional: bool = key(
        False, "not in the paper: also reconstruct each source from the target (SC)",
        variant="SC-SfMLearner; not measured",
    )
    source_reduction: str = key(
        "mean", "Eq. (4) and Eq. (8) over sources: mean (paper) | min (monodepth2, per pixel)", "Eq. (8)",
        choices=("mean", "min"),
        variant="monodepth2; docs/experiments/near_objects.md: no gain",
    )
    auto_mask: bool = key(
        False, "not in the paper: monodepth2's auto-mask (drop what the unwarped source fits)",
        variant="monodepth2; docs/experiments/auto_mask.md",
    )
    auto_mask_from_step: int = key(
        0, "not in the paper: the auto-mask joins after this many steps",
        variant="the shipped model's 1,000; docs/experiments/auto_mask.md",
    )
    auto_mask_reduction: str = key(
        "kept",
        "auto-mask's Eq. (8): mean over the kept pixels | all (monodepth2: every pixel, the unwarped"
        " error in place of the dropped ones)",
        "Eq. (8)",
        choices=("kept", "all"),
        variant="monodepth2 (all); docs/experiments/auto_mask.md",
    )
    photometric_space: str = key(
        "unit", "Eq. (4) and Eq. (5) on images in [0, 1] (paper) | normalized (SC-SfMLearner's)", "Eq. (4)",
        choices=("unit", "normalized"),
        variant="SC-SfMLearner; docs/experiments/what_made_it_learn.md",
    )
    # ---- networks
    depth_encoder: str = key(
        "resnet50", "DispResNet encoder | resnet18 for small machines", choices=("resnet50", "resnet18"),
        architecture=1,
        variant="ResNet-18 for small machines (the shipped model); docs/shipped_model.md",
    )
    depth_decoder: str = key(
        "auto", "geonet (GeoNet's disp_net_res50) | sc-sfmlearner; auto: geonet on resnet50",
        choices=("auto", "geonet", "sc-sfmlearner"), architecture=2,
        variant="SC-SfMLearner's DispResNet decoder; docs/experiments/what_made_it_learn.md",
    )
    max_disparity: float = key(
        10.01, "DepthNet output 0.01 + (max - 0.01) sigmoid, SC-SfMLearner's (method.md)"
    )
    init_disparity: float = key(0.0, "initial disparity everywhere; 0 = the sigmoid midpoint")
    mask_skips: bool = key(
        True, "the paper's encoder->decoder skips; False = SfMLearner's PoseExpNet", architecture=6,
        term={False: "Mask network ([2]) (BMP, no skips)"},
    )
    pose_encoder: str = key(
        "posexpnet", "PoseNet+MaskNet: posexpnet (paper) | resnet18 (SC-SfMLearner's PoseResNet, pairs)",
        choices=("posexpnet", "resnet18"), architecture=9,
        variant="SC-SfMLearner's PoseResNet; docs/experiments/what_made_it_learn.md",
    )
    rotation_mode: str = key(
        "euler", "pose vector rotation: euler | axisangle", choices=("euler", "axisangle")
    )
    # ---- the peers' layers, so their trained models run exactly (mgdepth convert; docs/peer_models.md)
    depth_decoder_widths: str = key(
        "auto", "sc-sfmlearner decoder widths: auto (halved on resnet18) | full (16..256, the peers')",
        choices=("auto", "full"), architecture=10,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    depth_padding: str = key(
        "zeros", "sc-sfmlearner decoder 3x3 padding: zeros | reflect (SC-SfMLearner, monodepth2, SC-Depth)",
        choices=("zeros", "reflect"), architecture=11,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    depth_upsample: str = key(
        "nearest", "sc-sfmlearner decoder x2 upsampling: nearest | bilinear (SC-Depth)",
        choices=("nearest", "bilinear"), architecture=12,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    depth_input_norm: str = key(
        "imagenet", "DepthNet input normalisation: imagenet (mean/std) | sc ((x - 0.45) / 0.225) | none",
        choices=("imagenet", "sc", "none"), architecture=13,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    pose_decoder: str = key(
        "sc-sfmlearner",
        "resnet18 PoseNet's pose head: sc-sfmlearner ((target, source), t + Euler) | monodepth2 (pairs in "
        "temporal order, axis-angle + t, rotation_mode=axisangle)",
        choices=("sc-sfmlearner", "monodepth2"), architecture=14,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    input_resize: str = key(
        "bilinear",
        "how inference brings a photo to the network size: bilinear (antialiased) | imresize (SciPy 1.2 "
        "misc.imresize: SC-SfMLearner's run_inference) | lanczos (PIL, monodepth2's test_simple) | linear "
        "(cv2 INTER_LINEAR on the float image, SC-Depth's inference)",
        choices=("bilinear", "imresize", "lanczos", "linear"), resume_safe=True,
        variant="the peers' layers, for their converted models (mgdepth convert); docs/peer_models.md",
    )
    depth_encoder_init: str = key(
        "", "torchvision ImageNet state dict (resnet18-*.pth / resnet50-*.pth) the DepthNet encoder starts "
        "from; empty = Kaiming init", resume_safe=True,
        variant="SC-SfMLearner's and monodepth2's ImageNet start (docs/peer_models.md); not measured here",
    )
    pose_encoder_init: str = key(
        "", "torchvision ImageNet resnet18 state dict the resnet18 PoseNet encoder starts from (conv1 "
        "widened to the pair as monodepth2 does); empty = Kaiming init", resume_safe=True,
        variant="SC-SfMLearner's and monodepth2's ImageNet start (docs/peer_models.md); not measured here",
    )
    disc_base_channels: int = key(
        16, "DispNet encoder widths x 16/64; 64 = DispNet exactly (docs/method.md)", architecture=8
    )
    # ---- data
    height: int = key(128, "image height, a multiple of 32")
    width: int = key(416, "image width, a multiple of 32")
    sequence_length: int = key(
        3, "3 for pose (paper), 5 for depth", choices=(3, 5), architecture=4,
        rule="must be 3 or 5 (target in the middle)",
    )
    frame_stride: int = key(1, "frames between snippet members; 1 = consecutive (paper)")
    augment: bool = key(True, "random scale, crop and flip of each snippet (intrinsics follow)")
    # ---- optimisation (Section IV-A)
    lr: float = key(2e-4, "Adam learning rate of DepthNet and PoseNet/MaskNet")
    disc_lr: float = key(2e-4, "Adam learning rate of the discriminator")
    lr_drop_step: int = key(
        0, "from this step on both learning rates are multiplied by lr_drop_factor; 0 = constant (paper)",
        resume_safe=True,
        variant="the shipped model's 5,000; docs/experiments/lr_drop.md",
    )
    lr_drop_factor: float = key(
        0.25, "what lr_drop_step multiplies both learning rates by", resume_safe=True,
        variant="with lr_drop_step; docs/experiments/lr_drop.md",
    )
    lr_warmup_steps: int = key(
        0, "not in the paper: both learning rates rise linearly from 0 over this many steps (fine-tuning "
        "with fresh optimisers; a fine-tune uses finetune_warmup_steps); 0 = off (paper)", resume_safe=True,
        variant="fine-tuning with fresh optimisers; not measured",
    )
    # ---- fine-tuning (mgdepth train --init-from, the demo): where a trained model's lr starts
    finetune_lr: str = key(
        "auto", "lr of a fine-tune (--init-from): auto = the lr the checkpoint's run ended with (recorded "
        "in it, else derived from its config and step; a converted peer model: its published fine-tuning "
        "lr and schedule), constant | config = this config's lr and lr_drop_step | a number (constant)",
        resume_safe=True,
        variant="fine-tuning where the model is; docs/experiments/demo_finetune.md",
    )
    finetune_warmup_steps: int = key(
        100, "a fine-tune's warm-up: both learning rates rise linearly over this many steps (its Adam "
        "moments start at zero); it replaces lr_warmup_steps there; 0 = none", resume_safe=True,
        variant="fine-tuning with fresh Adam moments; docs/experiments/demo_finetune.md",
    )
    finetune_batchnorm: str = key(
        "update", "a fine-tune's BatchNorm running statistics (the layers still normalise each training "
        "batch by its own): update = they follow the fine-tune's batches (PyTorch's momentum 0.1, the "
        "peers'), keep = the checkpoint's stay, for the networks loaded from it (a small fine-tune set "
        "estimates them worse than the checkpoint's run did)",
        choices=("update", "keep"),
        variant="fine-tuning on few frames; docs/experiments/demo_finetune.md",
    )
    finetune_optimizer_state: bool = key(
        False, "a fine-tune also loads the checkpoint's Adam state (moments and step counts) when it has "
        "one (a run's checkpoint; packaged and converted models keep weights only)", resume_safe=True,
        variant="not measured",
    )
    freeze_pose: bool = key(
        False, "not in the paper: PoseNet and its MaskNet stay as loaded (no gradient, BatchNorm in eval "
        "mode); only the DepthNet and the discriminator train (a DepthNet fine-tune on --init-from's "
        "PoseNet)",
        variant="a depth fine-tune that keeps its PoseNet; docs/experiments/frozen_posenet.md",
    )
    adam_beta1: float = key(0.9, "Adam beta1")
    adam_beta2: float = key(0.999, "Adam beta2")
    weight_decay: float = key(0.0, "Adam weight decay")
    epochs: int = key(50, "epochs to train", resume_safe=True)
    epoch_size: int = key(0, "steps per epoch; 0 = one pass over the training snippets")
    batch_size: int = key(4, "snippets per step")
    max_steps: int = key(0, "stop after this many steps in total; 0 = no limit", resume_safe=True)
    gan_warmup_steps: int = key(
        0, "generator-only steps before the discriminator joins",
        variant="not measured",
    )
    grad_clip: float = key(0.0, "gradient norm clip; 0 = none", variant="not measured")
    max_bad_steps: int = key(50, "NaN/Inf steps tolerated before the run stops", resume_safe=True)
    skip_bad_frames: bool = key(True, "an unreadable frame mid-run is logged and its snippet replaced")
    # ---- validation and checkpoints
    val_batches: int = key(10, "the paper validates on 10 random batches per epoch")
    val_draw: str = key(
        "epoch", "a new random draw each epoch (paper) | fixed: the same batches every epoch",
        choices=("epoch", "fixed"),
    )
    best_metric: str = key(
        "abs_rel", "abs_rel (needs ground truth) | photometric", choices=("abs_rel", "photometric")
    )
    checkpoint_every: int = key(
        0, "also save 'last' every N steps; 0 = at epoch ends only", resume_safe=True
    )
    keep_every: int = key(
        0, "also keep a copy of the checkpoint every N steps, checkpoints/step_NNNNNNN (held-out "
        "learning curves, choosing a step); 0 = none", resume_safe=True,
    )
    # ---- runtime
    seed: int = key(0, "seed of the data order, augmentation and initial weights")
    device: str = key("auto", "auto, cpu, cuda[:N] or mps", resume_safe=True)
    num_workers: int = key(2, "DataLoader worker processes", resume_safe=True)
    amp: str = key("none", "none | bf16 | fp16 (CUDA autocast)", choices=("none", "bf16", "fp16"))
    channels_last: bool = key(False, "channels-last memory format")
    compile: bool = key(False, "torch.compile the networks", resume_safe=True)
    deterministic: bool = key(False, "deterministic kernels (slower)")
    log_every: int = key(10, "steps between log records", resume_safe=True)
    image_log_every: int = key(200, "steps between TensorBoard images", resume_safe=True)

    def validate(self) -> Config:
        def need(cond: bool, key: str, why: str) -> None:
            if not cond:
                raise MgdepthError(f"config key {key!r} = {shown(getattr(self, key))} is invalid: {why}.")

        for key in (
            "alpha",
            "alpha1",
            "alpha2",
            "phi",
            "beta",
            "gamma",
            "lr",
            "disc_lr",
            "weight_decay",
            "grad_clip",
        ):
            need(getattr(self, key) >= 0 and getattr(self, key) == getattr(self, key), key, "must be >= 0")
        need(0.0 < self.lr_drop_factor <= 1.0, "lr_drop_factor", "must be in (0, 1]")
        need(finetune_lr_value(self.finetune_lr) is not None or self.finetune_lr in FINETUNE_LR_MODES,
             "finetune_lr", "choose auto, config or a learning rate > 0 (e.g. 5e-5)")
        for key in ("alpha3", "alpha4", "theta"):
            need(0.0 <= getattr(self, key) <= 1.0, key, "must be in [0, 1]")
        for key in ("adam_beta1", "adam_beta2"):
            need(0.0 <= getattr(self, key) < 1.0, key, "must be in [0, 1)")
        for f in dataclasses.fields(self):  # the declared choices (key(..., choices=...))
            choices = f.metadata["choices"]
            if choices is not None:
                need(getattr(self, f.name) in choices, f.name, f.metadata["rule"] or choice_rule(choices))
        need(1 <= self.num_scales <= 4, "num_scales", "must be 1..4")
        need(self.height % 32 == 0 and self.height >= 32, "height", "must be a positive multiple of 32")
        need(self.width % 32 == 0 and self.width >= 32, "width", "must be a positive multiple of 32")
        for key in ("epochs", "batch_size", "frame_stride"):
            need(getattr(self, key) >= 1, key, "must be >= 1")
        for key in (
            "epoch_size",
            "max_steps",
            "num_workers",
            "val_batches",
            "checkpoint_every",
            "keep_every",
            "gan_warmup_steps",
            "auto_mask_from_step",
            "max_bad_steps",
            "lr_drop_step",
            "lr_warmup_steps",
            "finetune_warmup_steps",
            "log_every",
            "image_log_every",
        ):
            need(getattr(self, key) >= 0, key, "must be >= 0")
        need(self.disc_base_channels >= 1, "disc_base_channels", "must be >= 1")
        # Upper bounds: a user value (or a crafted checkpoint's config) must not allocate terabytes.
        for key, top in LIMITS.items():
            if hasattr(self, key):
                need(getattr(self, key) <= top, key, f"must be <= {top} (the limit of this key)")
        need(0 <= self.seed < 2**63, "seed", "must be in [0, 2**63)")
        need(DEVICE_PATTERN.fullmatch(self.device) is not None, "device", "choose auto, cpu, cuda[:N] or mps")
        need(self.max_disparity > 0.01, "max_disparity", "must be > 0.01 (the minimum disparity)")
        need(self.init_disparity == 0 or 0.01 < self.init_disparity < self.max_disparity, "init_disparity",
             "must be 0 (default) or lie between 0.01 and max_disparity")
        if self.use_mask is False and self.mask_processing != "none" and self.use_gan:
            raise MgdepthError(
                "config: mask_processing needs the MaskNet; set use_mask=true or mask_processing=none."
            )
        self._validate_peer_layers()
        return self

    def _validate_peer_layers(self) -> None:
        """The peers' layer options only exist where the peers' networks do (docs/peer_models.md)."""
        sc_decoder = self.depth_decoder == "sc-sfmlearner" or (
            self.depth_decoder == "auto" and self.depth_encoder != "resnet50"
        )
        for key, default in (("depth_padding", "zeros"), ("depth_upsample", "nearest"),
                             ("depth_decoder_widths", "auto")):
            if getattr(self, key) != default and not sc_decoder:
                raise MgdepthError(
                    f"config key {key!r} = {getattr(self, key)!r} is an option of the sc-sfmlearner depth "
                    f"decoder; this config has depth_decoder={self.depth_decoder!r} on "
                    f"{self.depth_encoder}: set depth_decoder=sc-sfmlearner."
                )
        if self.depth_padding == "reflect" and min(self.height, self.width) < 64:
            # ReflectionPad2d(1) needs 2 pixels: the 1/32 feature map must be at least 2x2.
            raise MgdepthError(
                f"config key 'depth_padding' = 'reflect' needs height and width of at least 64 (the decoder "
                f"reflects at 1/32 of the size, which must be 2 pixels or more); this config has "
                f"{self.width}x{self.height}."
            )
        if self.pose_decoder == "monodepth2" and (self.pose_encoder != "resnet18" or self.rotation_mode
                                                  != "axisangle"):
            raise MgdepthError(
                "config key 'pose_decoder' = 'monodepth2' needs pose_encoder=resnet18 and "
                f"rotation_mode=axisangle (monodepth2's axis-angle poses); got pose_encoder="
                f"{self.pose_encoder!r}, rotation_mode={self.rotation_mode!r}."
            )
        if self.pose_encoder_init and self.pose_encoder != "resnet18":
            raise MgdepthError(
                "config key 'pose_encoder_init' initialises the resnet18 PoseNet's encoder; this config has "
                f"pose_encoder={self.pose_encoder!r} (no ResNet): set pose_encoder=resnet18 or drop the key."
            )
        if self.depth_encoder_init and self.depth_input_norm != "imagenet":
            raise MgdepthError(
                "config key 'depth_encoder_init' starts the DepthNet encoder from ImageNet weights, which "
                "expect ImageNet-normalised images; this config has depth_input_norm="
                f"{self.depth_input_norm!r}: set depth_input_norm=imagenet (the default) or drop "
                "depth_encoder_init."
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def finetune_lr_value(text: str) -> float | None:
    """``finetune_lr`` as a learning rate when it is one (a finite number > 0), else None."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None


def learning_rates(cfg: Config, step: int) -> tuple[float, float]:
    """(generator, discriminator) learning rate for the step that follows ``step`` steps: constant as in
    the paper, or multiplied by ``lr_drop_factor`` from ``lr_drop_step`` on (one step drop, not in the
    paper: docs/method.md), and ramped up linearly over the first ``lr_warmup_steps`` (not in the paper)."""
    factor = cfg.lr_drop_factor if cfg.lr_drop_step and step >= cfg.lr_drop_step else 1.0
    if cfg.lr_warmup_steps and step < cfg.lr_warmup_steps:
        factor *= (step + 1) / cfg.lr_warmup_steps
    return cfg.lr * factor, cfg.disc_lr * factor


def choice_rule(choices: tuple) -> str:
    """How an error words a key's choices: "choose a, b or c" (strings), "must be 1 or 2" (numbers)."""
    words = [str(c) for c in choices]
    listed = words[0] if len(words) == 1 else f"{', '.join(words[:-1])} or {words[-1]}"
    return f"choose {listed}" if all(isinstance(c, str) for c in choices) else f"must be {listed}"


def architecture_keys() -> tuple[str, ...]:
    """The keys that decide which tensors exist and their shapes, in architecture-string order."""
    ranked = [(f.metadata["architecture"], f.name) for f in dataclasses.fields(Config)]
    return tuple(name for rank, name in sorted(ranked) if rank > 0)


def resume_safe_keys() -> frozenset[str]:
    """The keys a resumed run may change without leaving the uninterrupted run's trajectory."""
    return frozenset(f.name for f in dataclasses.fields(Config) if f.metadata["resume_safe"])


def key_help(name: str) -> str:
    """A key's help text (``--list-keys``)."""
    return Config.__dataclass_fields__[name].metadata["help"]


def key_term(name: str) -> Any:
    """Table 1's name for what a key turns on (see :func:`key`), or None."""
    return Config.__dataclass_fields__[name].metadata["term"]


def variant_keys() -> tuple[str, ...]:
    """The switches that are not in the paper (``key(..., variant=...)``), in declaration order."""
    return tuple(f.name for f in dataclasses.fields(Config) if f.metadata["variant"])


def key_variant(name: str) -> str | None:
    """Whose recipe a variant key is and where it was measured, or None for the paper's keys."""
    return Config.__dataclass_fields__[name].metadata["variant"]


def key_equation(name: str) -> str | None:
    """The paper equation a key sets, e.g. ``"Eq. (12)"``, or None."""
    return Config.__dataclass_fields__[name].metadata["equation"]


# Each preset is a set of overrides on the defaults (the defaults are the full paper model).
_TABLE1 = {
    "basic": dict(use_scale=False, use_gan=False, use_mask=False, mask_processing="none"),
    "basic+scale": dict(use_gan=False, use_mask=False, mask_processing="none"),
    "basic+scale+gan": dict(use_mask=False, mask_processing="none"),
    "masked+scale+gan+mask": dict(mask_processing="none"),
    "fmp": dict(mask_processing="float"),
    "bmp": dict(),
    "masknet-noskip": dict(mask_skips=False),
}
# Small enough to train on a 2-core CPU: a ResNet-18 DepthNet at 224x64 (divisible by 32) with a wide
# disparity range started at 1 (docs/method.md), batch 4 (the default).
_SMALL_WORLD = dict(
    depth_encoder="resnet18", height=64, width=224, num_workers=1, max_disparity=100.0, init_disparity=1.0
)
PRESETS: dict[str, dict[str, Any]] = {
    **_TABLE1,
    # SC-SfMLearner's recipe in this framework (Bian et al., their train.py defaults): the basic+scale row
    # with first-order edge-aware smoothness at 0.1, Eq. (6) at 0.5, one scale, out-of-view pixels dropped,
    # their PoseResNet and their normalised images in the loss (docs/training.md: both measured gains).
    # Two of their train.py's masks stay off: --with-auto-mask (default 0 there) and --with-mask (default 1;
    # measured to change nothing at 933 steps, docs/experiments/what_made_it_learn.md E16, and retired).
    "sc-sfmlearner": dict(
        use_gan=False,
        use_mask=False,
        mask_processing="none",
        num_scales=1,
        smooth_order=1,
        alpha2=0.1,
        phi=0.5,
        rec_valid_mask="always",
        depth_decoder="sc-sfmlearner",  # SC-SfMLearner's DispResNet decoder, not GeoNet's
        pose_encoder="resnet18",
        photometric_space="normalized",
    ),
    "gamma-1e-2": dict(gamma=1e-2),
    "gamma-1e-3": dict(gamma=1e-3),
    "gamma-1e-4": dict(gamma=1e-4),
    "gamma-1e-5": dict(gamma=1e-5),
    "beta-0.4": dict(beta=0.4),
    "beta-0.3": dict(beta=0.3),
    "beta-0.25": dict(beta=0.25),
    "416x128": dict(height=128, width=416),
    "640x192": dict(height=192, width=640),
    # The shipped model's recipe (docs/shipped_model.md, issue 11): the paper's full objective at 224x64,
    # one stage from random weights, 6,000 steps, with the documented switches (docs/method.md): out-of-view
    # pixels given the largest error, SC-SfMLearner's PoseResNet, the loss on normalised images, monodepth2's
    # auto-mask from step 1,000 (from step 0 it stalls the start), and lr / 4 for the last 1,000 steps (at
    # the paper's constant lr PoseNet's rotations swing from one copy to the next).
    "shipped": dict(
        **_SMALL_WORLD,
        epochs=24,
        epoch_size=250,
        val_batches=8,
        val_draw="fixed",
        checkpoint_every=250,
        keep_every=500,
        rec_valid_mask="max_error",
        pose_encoder="resnet18",
        photometric_space="normalized",
        auto_mask=True,
        auto_mask_from_step=1000,
        lr_drop_step=5000,
    ),
    # Out-of-view pixels left out of Eq. (8) and the auto-mask from step 0: the demo's --from-scratch recipe.
    "cpu-small": dict(
        **_SMALL_WORLD,
        epochs=20,
        epoch_size=200,
        val_batches=4,
        log_every=10,
        rec_valid_mask="always",
        auto_mask=True,
    ),
}
TABLE1_PRESETS = list(_TABLE1)


# ---- retired switches
# Switches that no preset used and that measured no gain, removed on 2026-12-23 (issue 35). Their
# measurements stay in docs/experiments/; the code is in the repository's history at RETIRED_AT. A stored
# config (a checkpoint's, a run folder's config.yaml) still holds them: at the old default the key is
# dropped, as it changed nothing; any other value asked for a behaviour that no longer exists, and is
# refused naming the key.
RETIRED_ON = "2026-12-23"
RETIRED_AT = "a3e88b1"  # the last commit that has them


@dataclass(frozen=True)
class Retired:
    default: Any  # the value that ran the paper's path, which a stored config may still hold
    record: str  # where the measurement that retired it is kept


RETIRED: dict[str, Retired] = {
    "freeze_depth": Retired(False, "docs/experiments/posenet_rotations.md"),
    "loss_resolution": Retired("scale", "docs/experiments/full_resolution_losses.md"),
    "rotation_augment_deg": Retired(0.0, "docs/experiments/rotation_augment_frame_stride.md"),
    "frame_stride_max": Retired(0, "docs/experiments/rotation_augment_frame_stride.md"),
    "self_discovered_mask": Retired(False, "docs/experiments/what_made_it_learn.md"),
    "disc_real_resample": Retired("none", "docs/experiments/blur_free_discriminator.md"),
}


def _check_retired(key: str, raw: Any, source: str) -> None:
    """Accept a retired key at its old default (it is dropped); refuse any other value, naming it."""
    retired = RETIRED[key]
    if _coerce(key, raw, type(retired.default)) == retired.default:
        log.debug("config key %r in %s was retired on %s; its default is dropped", key, source, RETIRED_ON)
        return
    raise MgdepthError(
        f"config key {key!r} = {shown(raw)} in {source}: this switch was retired on {RETIRED_ON} (no preset "
        f"used it and it measured no gain, {retired.record}); only {key}={retired.default} (the paper's "
        f"behaviour) is left. Remove the key, or check out commit {RETIRED_AT} to rerun with it."
    )


def _coerce(key: str, raw: Any, typ: type) -> Any:
    if isinstance(raw, typ) and not (typ is int and isinstance(raw, bool)):
        if typ is float and not math.isfinite(raw):  # YAML .inf/.nan and JSON Infinity/NaN arrive as floats
            raise MgdepthError(f"config key {key!r}: {shown(raw)} is not a finite number.")
        return raw
    if isinstance(raw, str):
        text = raw.strip()
        try:
            if typ is bool:
                low = text.lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if typ is int:
                return int(text)
            if typ is float:
                value = float(text)
                if value != value or value in (float("inf"), float("-inf")):
                    raise ValueError
                return value
            return text
        except ValueError:
            raise MgdepthError(f"config key {key!r}: cannot read {shown(raw)} as {typ.__name__}.") from None
    if typ is str and isinstance(raw, int | float) and not isinstance(raw, bool):
        return _coerce(key, repr(raw), str)  # finetune_lr: 0.0001 in a YAML file is a float there
    if typ is float and isinstance(raw, int) and not isinstance(raw, bool):
        try:
            return float(raw)
        except OverflowError:
            raise MgdepthError(f"config key {key!r}: {shown(raw)} is too large for a float.") from None
    raise MgdepthError(f"config key {key!r}: expected {typ.__name__}, got {type(raw).__name__} {shown(raw)}.")


_TYPES = {
    f.name: {"float": float, "int": int, "bool": bool, "str": str}[f.type] for f in dataclasses.fields(Config)
}


def apply_overrides(cfg: Config, overrides: dict[str, Any], source: str = "override") -> Config:
    values = cfg.to_dict()
    for key, raw in overrides.items():
        if key in RETIRED:
            _check_retired(key, raw, source)
            continue
        if key not in _TYPES:
            close = difflib.get_close_matches(key, _TYPES, n=3) if len(key) <= 100 else []
            hint = f" Did you mean {', '.join(close)}?" if close else " See `mgdepth train --list-keys`."
            raise MgdepthError(f"unknown config key {shown(key)} in {source}.{hint}")
        values[key] = _coerce(key, raw, _TYPES[key])
    return Config(**values)


def parse_overrides(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise MgdepthError(f"override {shown(item)} must look like key=value (e.g. batch_size=8).")
        key, value = item.split("=", 1)
        out[key.strip()] = value
    return out


def preset(name: str) -> Config:
    if name not in PRESETS:
        close = difflib.get_close_matches(name, PRESETS, n=3)
        raise MgdepthError(
            f"unknown preset {name!r}. Presets: {', '.join(PRESETS)}."
            + (f" Did you mean {', '.join(close)}?" if close else "")
        )
    return apply_overrides(Config(), PRESETS[name], source=f"preset {name}").validate()


def load_config_file(path: str | Path) -> Config:
    """YAML or JSON mapping of config keys; an optional ``preset:`` key names the base preset."""
    path = Path(path)
    try:
        text = read_regular_text(path, "config file", MAX_CONFIG_BYTES)  # no FIFO, no /dev/zero
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read config file {path}: {err}") from err
    # Both refuse a key given twice (the parsers keep the last one silently), YAML aliases and deep nesting.
    advice = "fix it or use a preset"
    if path.suffix == ".json":
        data = parse_json(text, f"config file {path}", advice, finite=False)  # NaN: named by its key below
    else:
        data = parse_yaml(text, f"config file {path}", advice=advice)
    if data is None:
        data = {}
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise MgdepthError(f"config file {path} must hold a mapping of key: value pairs.")
    data = dict(data)
    try:
        base = preset(str(data.pop("preset"))) if "preset" in data else Config()
        return apply_overrides(base, data, source=str(path)).validate()
    except MgdepthError as err:
        if str(path) in str(err):
            raise
        raise MgdepthError(f"config file {path}: {err}") from None  # say which file holds the bad value


def resolve_config(spec: str | None, overrides: list[str] | dict[str, Any] | None = None) -> Config:
    """``spec`` is a preset name or a config file path (None = the paper defaults)."""
    if spec is None:
        cfg = Config()
    elif spec in PRESETS:
        cfg = preset(spec)
    elif Path(spec).suffix in (".yaml", ".yml", ".json") or Path(spec).is_file():
        cfg = load_config_file(spec)
    else:
        preset(spec)  # raises the unknown-preset message
        raise AssertionError
    if overrides:
        ov = parse_overrides(overrides) if isinstance(overrides, list) else overrides
        cfg = apply_overrides(cfg, ov)
    return cfg.validate()


__all__ = [
    "Config",
    "architecture_keys",
    "key_equation",
    "key_help",
    "key_term",
    "key_variant",
    "resume_safe_keys",
    "PRESETS",
    "TABLE1_PRESETS",
    "apply_overrides",
    "finetune_lr_value",
    "learning_rates",
    "load_config_file",
    "parse_overrides",
    "preset",
    "resolve_config",
    "variant_keys",
]
