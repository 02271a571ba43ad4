"""One typed configuration with the paper's defaults (Section IV-A) and one preset per Table 1 row.

A config is built as: defaults -> preset (or YAML/JSON file, which may name a preset under
``preset:``) -> ``key=value`` overrides. Unknown keys and invalid values raise :class:`MgdepthError`
naming the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mgdepth.errors import MgdepthError
from mgdepth.limits import LIMITS
from mgdepth.safe_paths import MAX_CONFIG_BYTES, read_regular_text, shown

MASK_PROCESSING = ("none", "float", "boolean")
DEVICE_PATTERN = re.compile(r"auto|cpu|mps|cuda(:[0-9]{1,3})?")


@dataclass
class Config:
    # ---- loss weights, Eq. (1), (2), (4), (6) and the Boolean threshold of Eq. (12)
    alpha: float = 1.0  # weight of L_basic in Eq. (1)
    alpha1: float = 1.0  # reconstruction weight, Eq. (2)/(9)
    alpha2: float = 0.5  # smoothness weight, Eq. (2)/(9)
    alpha3: float = 0.85  # SSIM vs L1 balance of the reconstruction loss, Eq. (4)
    alpha4: float = 0.2  # SSIM vs L1 balance of the scale-consistency loss, Eq. (6)
    phi: float = 0.5  # weight of L_scale, Eq. (1)
    beta: float = 0.3  # weight of L_mask, Eq. (1)
    gamma: float = 1e-4  # weight of L_GAN, Eq. (1)
    theta: float = 0.9  # Boolean mask threshold, Eq. (12)
    # ---- which terms are on (Table 1 rows)
    use_scale: bool = True
    use_gan: bool = True
    use_mask: bool = True  # masked reconstruction Eq. (8)-(9) and L_mask
    mask_processing: str = "boolean"  # none: Eq. (11) | float: Eq. (16)-(17) | boolean: Eq. (12)-(15)
    num_scales: int = 4
    scale_depth_norm: str = "mean"  # normalisation of depth before Eq. (6): mean | none (docs/method.md)
    smooth_target: str = "disparity"  # Eq. (5) acts on mean-normalised disparity | depth
    rec_valid_mask: str = (
        "auto"  # out-of-view pixels in L_rec: auto (dropped when MaskNet is off) | always | never | max_error
    )
    smooth_order: int = 2  # Eq. (5) is second-order (paper); 1 = SC-SfMLearner/monodepth2's first order
    disc_valid_mask: bool = False  # not in the paper: also zero out-of-view pixels in both D inputs
    bidirectional: bool = False  # not in the paper: also reconstruct each source from the target (SC)
    source_reduction: str = "mean"  # Eq. (4)/(8) over sources: mean (paper) | min (monodepth2, per pixel)
    self_discovered_mask: bool = False  # not in the paper: SC-SfMLearner's 1 - depth inconsistency weight
    auto_mask: bool = False  # not in the paper: monodepth2's auto-mask (drop what the unwarped source fits)
    photometric_space: str = "unit"  # Eq. (4)/(5) on images in [0, 1] (paper) | normalized (SC-SfMLearner's)
    loss_resolution: str = "scale"  # Eq. (4)/(6) at each scale's size (paper) | "full" (monodepth2)
    freeze_depth: bool = False  # not in the paper: train PoseNet/MaskNet only, DepthNet stays fixed
    # ---- networks
    depth_encoder: str = "resnet50"  # DispResNet encoder | resnet18 for small machines
    depth_decoder: str = "auto"  # geonet (GeoNet's disp_net_res50) | sc-sfmlearner; auto: geonet on resnet50
    max_disparity: float = 10.01  # DepthNet output 0.01 + (max - 0.01) sigmoid, SC-SfMLearner's (method.md)
    init_disparity: float = 0.0  # initial disparity everywhere; 0 = the sigmoid midpoint
    mask_skips: bool = True  # the paper's encoder->decoder skips; False = SfMLearner's PoseExpNet
    pose_encoder: str = "posexpnet"  # PoseNet+MaskNet: posexpnet (paper) | resnet18 (SC-SfMLearner's, pairs)
    rotation_mode: str = "euler"
    disc_base_channels: int = 16  # DispNet encoder widths x 16/64; 64 = DispNet exactly (docs/method.md)
    # ---- data
    height: int = 128
    width: int = 416
    sequence_length: int = 3  # 3 for pose (paper), 5 for depth
    frame_stride: int = 1  # frames between snippet members; 1 = consecutive (paper)
    augment: bool = True
    # ---- optimisation (Section IV-A)
    lr: float = 2e-4
    disc_lr: float = 2e-4
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    weight_decay: float = 0.0
    epochs: int = 50
    epoch_size: int = 0  # steps per epoch; 0 = one pass over the training snippets
    batch_size: int = 4
    max_steps: int = 0  # stop after this many steps in total; 0 = no limit
    gan_warmup_steps: int = 0  # generator-only steps before the discriminator joins
    grad_clip: float = 0.0
    max_bad_steps: int = 50  # NaN/Inf steps tolerated before the run stops
    skip_bad_frames: bool = True  # an unreadable frame mid-run is logged and its snippet replaced
    # ---- validation and checkpoints
    val_batches: int = 10  # the paper validates on 10 random batches per epoch
    val_draw: str = "epoch"  # a new random draw each epoch (paper) | "fixed": the same batches every epoch
    best_metric: str = "abs_rel"  # abs_rel (needs ground truth) | photometric
    checkpoint_every: int = 0  # also save 'last' every N steps; 0 = at epoch ends only
    # ---- runtime
    seed: int = 0
    device: str = "auto"
    num_workers: int = 2
    amp: str = "none"  # none | bf16 | fp16 (CUDA autocast)
    channels_last: bool = False
    compile: bool = False
    deterministic: bool = False
    log_every: int = 10
    image_log_every: int = 200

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
        for key in ("alpha3", "alpha4", "theta"):
            need(0.0 <= getattr(self, key) <= 1.0, key, "must be in [0, 1]")
        for key in ("adam_beta1", "adam_beta2"):
            need(0.0 <= getattr(self, key) < 1.0, key, "must be in [0, 1)")
        need(self.mask_processing in MASK_PROCESSING, "mask_processing", f"choose one of {MASK_PROCESSING}")
        need(self.scale_depth_norm in ("mean", "none"), "scale_depth_norm", "choose mean or none")
        need(self.smooth_target in ("disparity", "depth"), "smooth_target", "choose disparity or depth")
        need(self.photometric_space in ("unit", "normalized"), "photometric_space",
             "choose unit or normalized")
        need(self.loss_resolution in ("scale", "full"), "loss_resolution", "choose scale or full")
        need(
            self.rec_valid_mask in ("auto", "always", "never", "max_error"),
            "rec_valid_mask",
            "choose auto, always, never or max_error",
        )
        need(self.depth_encoder in ("resnet50", "resnet18"), "depth_encoder", "choose resnet50 or resnet18")
        need(self.depth_decoder in ("auto", "geonet", "sc-sfmlearner"), "depth_decoder",
             "choose auto, geonet or sc-sfmlearner")
        need(self.pose_encoder in ("posexpnet", "resnet18"), "pose_encoder", "choose posexpnet or resnet18")
        need(self.rotation_mode in ("euler", "axisangle"), "rotation_mode", "choose euler or axisangle")
        need(self.amp in ("none", "bf16", "fp16"), "amp", "choose none, bf16 or fp16")
        need(self.best_metric in ("abs_rel", "photometric"), "best_metric", "choose abs_rel or photometric")
        need(self.val_draw in ("epoch", "fixed"), "val_draw", "choose epoch or fixed")
        need(self.smooth_order in (1, 2), "smooth_order", "must be 1 or 2")
        need(self.source_reduction in ("mean", "min"), "source_reduction", "choose mean or min")
        need(1 <= self.num_scales <= 4, "num_scales", "must be 1..4")
        need(self.sequence_length in (3, 5), "sequence_length", "must be 3 or 5 (target in the middle)")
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
            "gan_warmup_steps",
            "max_bad_steps",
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
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
PRESETS: dict[str, dict[str, Any]] = {
    **_TABLE1,
    # SC-SfMLearner's recipe in this framework (Bian et al., their train.py defaults): the basic+scale row
    # with first-order edge-aware smoothness at 0.1, Eq. (6) at 0.5, one scale, out-of-view pixels dropped,
    # their PoseResNet and their normalised images in the loss (docs/training.md: both measured gains).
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
    # Small enough to train on a 2-core CPU: ResNet-18 DepthNet at 64x224 (divisible by 32).
    # The shipped model's recipe (docs/shipped_model.md): the paper's objective at 224x64 with a
    # ResNet-18, a wide disparity range started at 1, out-of-view pixels left out of Eq. (8) and
    # monodepth2's auto-mask (the two extensions are in docs/method.md).
    "cpu-small": dict(
        depth_encoder="resnet18",
        height=64,
        width=224,
        batch_size=4,
        num_workers=1,
        epochs=20,
        epoch_size=200,
        val_batches=4,
        log_every=10,
        max_disparity=100.0,
        init_disparity=1.0,
        rec_valid_mask="always",
        auto_mask=True,
    ),
}
TABLE1_PRESETS = list(_TABLE1)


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
    import yaml

    path = Path(path)
    try:
        text = read_regular_text(path, "config file", MAX_CONFIG_BYTES)  # no FIFO, no /dev/zero
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read config file {path}: {err}") from err
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, ValueError, TypeError, RecursionError) as err:
        # ValueError: JSON syntax, or a YAML scalar the loader cannot build (!!int x, 2001-13-01);
        # RecursionError: absurdly deep nesting.
        kind = "JSON" if path.suffix == ".json" else "YAML"
        raise MgdepthError(
            f"config file {path} is not valid {kind} ({err}); fix it or use a preset."
        ) from None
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
    "PRESETS",
    "TABLE1_PRESETS",
    "apply_overrides",
    "load_config_file",
    "parse_overrides",
    "preset",
    "resolve_config",
]
