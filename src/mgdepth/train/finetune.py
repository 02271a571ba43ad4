"""Where a fine-tune (``mgdepth train --init-from``, the demo) starts: its learning rates, its warm-up and
its Adam state, chosen by the ``finetune_*`` keys, each choice said in one line of the run's log.

A trained model sits where its run's last steps left it, at the lr it ended with (a quarter of the
recipe's for the shipped model); restarting at the recipe's full lr with fresh Adam moments undoes it in the
first steps (docs/experiments/demo_finetune.md). So by default a fine-tune continues at the lr the
checkpoint's run ended with (a converted peer model: the peer's published fine-tuning lr and schedule),
after a short linear warm-up, since its Adam moments start at zero.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from mgdepth import checkpoint as ckpt
from mgdepth.config import Config, finetune_lr_value
from mgdepth.errors import MgdepthError
from mgdepth.peers.recipes import published_recipe


@dataclass
class FinetunePlan:
    """The run's config with ``lr``, ``disc_lr``, ``lr_drop_step``, ``lr_drop_factor`` and
    ``lr_warmup_steps`` set for the fine-tune; the log's lines; the checkpoint whose Adam state to load."""

    cfg: Config
    lines: list[str]
    optimizer_state: Path | None


def plan_finetune(cfg: Config, source: Path, metadata: dict[str, str], total_steps: int) -> FinetunePlan:
    """The fine-tune of ``source`` (its weights' ``metadata``) by ``cfg`` over ``total_steps`` steps."""
    changes, lr_line = _learning_rates(cfg, source, metadata, total_steps)
    changes["lr_warmup_steps"] = cfg.finetune_warmup_steps
    state, state_line = _optimizer_state(cfg, source)
    lines = [lr_line, _warmup_line(cfg.finetune_warmup_steps, state is not None), state_line]
    carried, carried_line = _switches_carried(cfg, _step(metadata))
    if carried_line:
        lines.append(carried_line)
    lines.append(_batchnorm_line(cfg.finetune_batchnorm))
    if cfg.freeze_pose:
        lines.append(f"freeze_pose=true: the PoseNet and its MaskNet keep {source}'s weights and BatchNorm "
                     "statistics; only the DepthNet and the discriminator train")
    return FinetunePlan(dataclasses.replace(cfg, **changes, **carried).validate(), lines, state)


# Switches that join after a number of steps of a run from scratch (monodepth2's auto-mask, the
# discriminator): a model trained past them was trained with them on, and loses what it learnt with
# them if a fine-tune trains without them first (docs/experiments/demo_finetune.md).
_STEP_GATED = ("auto_mask_from_step", "gan_warmup_steps")


def _switches_carried(cfg: Config, checkpoint_step: int) -> tuple[dict, str]:
    """The step-gated switches counted on from the checkpoint's step: (changes, log line or "")."""
    changes = {k: max(0, getattr(cfg, k) - checkpoint_step) for k in _STEP_GATED
               if getattr(cfg, k) and checkpoint_step}
    if not changes:
        return {}, ""
    said = ", ".join(f"{k} {getattr(cfg, k)} -> {v}" for k, v in changes.items())
    return changes, (f"{said}: counted on from the checkpoint's step {checkpoint_step} (its model was "
                     "trained with them on)")


def _step(metadata: dict[str, str]) -> int:
    try:
        return max(int(metadata.get("step", "0")), 0)
    except ValueError:
        return 0


def _learning_rates(cfg: Config, source: Path, metadata: dict[str, str], total_steps: int):
    """(the config changes, the log line) of ``finetune_lr``."""
    if cfg.finetune_lr == "config":
        return {}, (f"finetune_lr=config: lr {cfg.lr:g}, disc_lr {cfg.disc_lr:g}{_drop_text(cfg)}, as this "
                    "run's config says")
    given = finetune_lr_value(cfg.finetune_lr)
    if given is not None:
        return _constant(cfg, given, None), f"finetune_lr={cfg.finetune_lr}: lr {given:g} (given), constant"
    origin = _origin(metadata)
    if origin is not None:
        return _peer_rates(cfg, origin, total_steps)
    stored = ckpt.config_from_metadata(metadata, str(source))
    rates, recorded = ckpt.ended_learning_rates(metadata, stored)
    how = "recorded in it" if recorded else f"derived from its config: {_derivation(stored)}"
    disc = f", disc_lr {rates.disc_lr:g}" if rates.disc_lr is not None and cfg.use_gan else ""
    return _constant(cfg, rates.lr, rates.disc_lr), (
        f"finetune_lr=auto: lr {rates.lr:g}{disc}, the lr {source}'s run ended with at its step "
        f"{metadata.get('step', '?')} ({how}); constant{_dropped(cfg)}"
    )


def _constant(cfg: Config, lr: float, disc_lr: float | None) -> dict:
    """A constant lr (the config's drop off); a discriminator the checkpoint did not train keeps the
    config's ratio of the two learning rates."""
    if disc_lr is None:
        disc_lr = cfg.disc_lr * lr / cfg.lr if cfg.lr > 0 else lr
    return {"lr": lr, "disc_lr": disc_lr, "lr_drop_step": 0}


def _peer_rates(cfg: Config, origin: dict, total_steps: int):
    """A converted peer model: the peer's published fine-tuning lr and its step decay, if it has one."""
    peer = str(origin.get("peer", "?"))
    recipe = published_recipe(peer)
    if recipe is None:
        return {}, (f"finetune_lr=auto: {peer} (a converted model) has no published fine-tuning lr known "
                    f"here; lr {cfg.lr:g}{_drop_text(cfg)} of this run's config")
    changes = _constant(cfg, recipe.lr, None)
    schedule = "constant"
    if recipe.drop_at > 0:
        drop = max(1, round(recipe.drop_at * total_steps))
        changes.update(lr_drop_step=drop, lr_drop_factor=recipe.drop_factor)
        schedule = f"x {recipe.drop_factor:g} from step {drop} of {total_steps}"
    return changes, (f"finetune_lr=auto: lr {recipe.lr:g}, {peer}'s published fine-tuning lr "
                     f"({recipe.where}); {schedule}{_dropped(cfg)}")


def _origin(metadata: dict[str, str]) -> dict | None:
    """A converted peer model's ``origin`` record, or None for mgdepth's own checkpoints."""
    try:
        origin = json.loads(metadata["origin"])
    except (KeyError, ValueError, RecursionError):
        return None
    return origin if isinstance(origin, dict) else None


def _derivation(stored: Config) -> str:
    if stored.lr_drop_step:
        return f"lr {stored.lr:g} x {stored.lr_drop_factor:g} from step {stored.lr_drop_step}"
    return f"lr {stored.lr:g}, constant"


def _drop_text(cfg: Config) -> str:
    return f", x {cfg.lr_drop_factor:g} from step {cfg.lr_drop_step}" if cfg.lr_drop_step else ""


def _dropped(cfg: Config) -> str:
    if not cfg.lr_drop_step:
        return ""
    return (f" (this config's lr_drop_step={cfg.lr_drop_step} counts a run from scratch's steps and is not "
            "applied; finetune_lr=config keeps it)")


def _warmup_line(steps: int, moments_loaded: bool) -> str:
    if not steps:
        return "finetune_warmup_steps=0: no warm-up"
    why = "kept although Adam's moments are loaded" if moments_loaded else "Adam's moments start at zero"
    return (f"finetune_warmup_steps={steps}: both learning rates rise linearly over the first {steps} steps "
            f"({why})")


def _batchnorm_line(mode: str) -> str:
    if mode == "keep":
        return ("finetune_batchnorm=keep: the BatchNorm running statistics of the networks loaded stay the "
                "checkpoint's (each training batch is still normalised by its own)")
    return "finetune_batchnorm=update: the BatchNorm running statistics follow the fine-tune's batches"


def keep_batchnorm_statistics(nets, modules: list[str]) -> int:
    """Stop training from moving the running statistics of the BatchNorm layers of ``modules`` (momentum
    0: in training mode a layer still normalises by its batch's statistics). Returns the layers held."""
    held = 0
    for name in modules:
        for layer in getattr(nets, name).modules():
            if isinstance(layer, torch.nn.modules.batchnorm._BatchNorm):
                layer.momentum = 0.0
                held += 1
    return held


def _optimizer_state(cfg: Config, source: Path) -> tuple[Path | None, str]:
    """(the checkpoint whose Adam state is loaded or None, the log line)."""
    has_state = source.is_dir() and (source / ckpt.STATE_FILE).is_file()
    if not cfg.finetune_optimizer_state:
        hint = "; it has its run's, finetune_optimizer_state=true loads it" if has_state else ""
        return None, f"finetune_optimizer_state=false: Adam starts from zero moments{hint}"
    if not has_state:
        return None, (f"finetune_optimizer_state=true, but {source} keeps weights only (no "
                      f"{ckpt.STATE_FILE}: a packaged or converted model): Adam starts from zero moments")
    return source, f"finetune_optimizer_state=true: Adam's moments and step counts from {source}"


def load_optimizer_state(opts, cfg: Config, folder: Path, modules: list[str], every: list[str]) -> None:
    """The checkpoint's Adam states into ``opts`` (the run's networks all loaded from it, ``modules`` of
    ``every``), each moment checked against its parameter's shape. The learning rates are set per step."""
    if sorted(modules) != sorted(every):
        raise MgdepthError(
            f"finetune_optimizer_state=true loads {folder}'s Adam state, which belongs to all of its "
            f"networks; this fine-tune loads {', '.join(modules)} of {', '.join(every)}. Load every "
            "network (drop --init-modules) or set finetune_optimizer_state=false."
        )
    optimizers = ckpt.load_training_state(folder).get("optimizers", {})
    for name, opt in (("gen", opts.gen), ("disc", opts.disc)):
        if opt is None or name not in optimizers:
            continue
        lr = [group["lr"] for group in opt.param_groups]
        try:
            opt.load_state_dict(optimizers[name])
            _check_moments(opt)
        except (KeyError, ValueError, TypeError, RuntimeError) as err:
            raise MgdepthError(
                f"the optimiser state in {folder} does not fit this fine-tune's networks ({err}); set "
                "finetune_optimizer_state=false to start Adam from zero moments."
            ) from err
        for group, rate in zip(opt.param_groups, lr, strict=True):  # the old run's settings came back
            group.update(lr=rate, betas=(cfg.adam_beta1, cfg.adam_beta2), weight_decay=cfg.weight_decay)


def _check_moments(opt) -> None:
    for group in opt.param_groups:
        for p in group["params"]:
            moment = opt.state.get(p, {}).get("exp_avg")
            if moment is not None and moment.shape != p.shape:
                raise ValueError(f"a moment of shape {tuple(moment.shape)} for a parameter {tuple(p.shape)}")


__all__ = ["FinetunePlan", "keep_batchnorm_statistics", "load_optimizer_state", "plan_finetune"]
