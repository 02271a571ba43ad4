"""The training run: epochs of :func:`mgdepth.train.step.train_step`, validation, checkpoints, logging,
signals, the NaN/Inf guard and exact resume.

Data order is a pure function of (seed, epoch): :class:`EpochBatchSampler` draws the epoch's
permutation from ``numpy.random.default_rng([seed, epoch])`` and the dataset seeds each snippet's
augmentation by (seed, epoch, index). A resumed run therefore rebuilds the interrupted epoch's order
and starts at the first batch not yet consumed, without loading the skipped ones.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mgdepth import checkpoint as ckpt
from mgdepth import perf
from mgdepth.config import Config, architecture_keys
from mgdepth.errors import MgdepthError, install_stop_handlers, restore_handlers
from mgdepth.evaluation.depth import METRIC_KEYS
from mgdepth.networks import build_networks
from mgdepth.networks.depth import resolve_decoder
from mgdepth.peers.imagenet import init_encoders
from mgdepth.run_folder import CONFIG_FILE, write_config
from mgdepth.train import ddp
from mgdepth.train.batches import (
    EpochBatchSampler,
    _loader,
    steps_per_epoch,
    to_device,
    validation_batches,
)
from mgdepth.train.finetune import keep_batchnorm_statistics, load_optimizer_state, plan_finetune
from mgdepth.train.logging import RunLogger, training_images
from mgdepth.train.step import (
    Precision,
    make_optimizers,
    set_learning_rates,
    train_step,
    validation_step,
)

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + signal number, as shells report them


# --------------------------------------------------------------------------- signals


class StopRequest:
    """SIGINT/SIGTERM set a flag: the loop finishes its step, saves ``last`` and exits. A second signal
    interrupts at once (KeyboardInterrupt); the previous checkpoint is still complete. A signal the
    process started ignoring stays ignored (a Ctrl-C meant for the shell's foreground job does not stop
    a training run started in the background from a script)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopRequest:
        self._previous = install_stop_handlers(EXIT_CODES, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        restore_handlers(self._previous)


# --------------------------------------------------------------------------- runtime settings


@contextlib.contextmanager
def determinism(cfg: Config) -> Iterator[None]:
    """``cfg.deterministic``: deterministic kernels (warn where none exists); restored afterwards."""
    import os

    was_det = torch.are_deterministic_algorithms_enabled()
    was_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    was_bench, was_cudnn_det = torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic
    if cfg.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = False, True
    else:
        torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick the fastest kernels
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(was_det, warn_only=was_warn)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = was_bench, was_cudnn_det


def seed_everything(seed: int) -> None:
    import random

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _buffers(nets) -> list[torch.Tensor]:
    return [b for m in nets.modules().values() for b in m.buffers() if b.is_floating_point()]


def _snapshot(buffers: list[torch.Tensor]) -> list[torch.Tensor]:
    """Copies of the BatchNorm statistics: a skipped (non-finite) step must not leave NaN in them, since
    the forward pass updates them before the guard in train_step can refuse the update."""
    return [b.detach().clone() for b in buffers]


def _compiled(nets):
    return dataclasses.replace(nets, **{name: torch.compile(m) for name, m in nets.modules().items()})


# --------------------------------------------------------------------------- validation


def validate(nets, dataset, cfg: Config, epoch: int, device: torch.device) -> dict[str, float]:
    """Mean of :func:`validation_step` over the epoch's validation batches (depth metrics weighted by the
    number of images with ground truth, the rest by batch size)."""
    batches = validation_batches(len(dataset), cfg, epoch)
    loader = _loader(dataset, batches, cfg, device, persistent=False)
    sums: dict[str, float] = {}
    weights: dict[str, float] = {}
    depth_keys = METRIC_KEYS
    for batch in loader:
        result = validation_step(nets, to_device(batch, device, cfg.channels_last), cfg)
        n_images = float(batch["tgt"].shape[0])
        n_depth = float(result.pop("depth_images", 0))
        for key, value in result.items():
            w = n_depth if key in depth_keys else n_images
            if w > 0 and math.isfinite(value):
                sums[key] = sums.get(key, 0.0) + value * w
                weights[key] = weights.get(key, 0.0) + w
        if n_depth:
            sums["depth_images"] = sums.get("depth_images", 0.0) + n_depth
    metrics = {k: sums[k] / weights[k] for k in weights}
    metrics["depth_images"] = int(sums.get("depth_images", 0))
    metrics["batches"] = len(batches)
    return metrics


def chosen_metric(cfg: Config, metrics: dict[str, float]) -> str:
    """``cfg.best_metric`` when validation produced it (abs_rel needs ground truth), else photometric."""
    return cfg.best_metric if cfg.best_metric in metrics else "photometric"


# --------------------------------------------------------------------------- the run


@dataclass
class TrainResult:
    progress: ckpt.Progress
    stop_reason: str  # finished | max_steps | deadline | signal
    exit_code: int
    last: Path
    best: Path | None


@dataclass
class _Run:
    """Everything one run holds; saving needs all of it."""

    cfg: Config
    ctx: ddp.DistContext
    nets: Any  # the plain networks (saved, validated)
    opts: Any
    precision: Any
    progress: ckpt.Progress
    checkpoints: Path
    logger: RunLogger
    batchnorm_kept: list[str] = dataclasses.field(default_factory=list)  # finetune_batchnorm=keep

    def train_state(self) -> dict[str, Any]:
        return {
            "optimizers": {
                "gen": self.opts.gen.state_dict(),
                **({"disc": self.opts.disc.state_dict()} if self.opts.disc is not None else {}),
            },
            "schedulers": {},  # the paper trains at a constant learning rate
            "scaler": self.precision.scaler.state_dict() if self.precision.scaler is not None else None,
            "world_size": self.ctx.world_size,
            "batchnorm_kept": list(self.batchnorm_kept),
        }

    def learning_rates(self) -> ckpt.LearningRates:
        """The optimisers' learning rates: those of the last step taken (the start's before the first)."""
        disc = self.opts.disc.param_groups[0]["lr"] if self.opts.disc is not None else None
        return ckpt.LearningRates(self.opts.gen.param_groups[0]["lr"], disc)

    def save(self, names: list[str]) -> None:
        """Called on every rank: RNG states are gathered, rank 0 writes, everyone learns the outcome."""
        self.progress.elapsed_s = self.logger.elapsed()
        rng = ddp.all_gather(self.ctx, ckpt.capture_rng_state())
        error = None
        if self.ctx.is_main:
            state = {**self.train_state(), "rng": rng}
            try:
                first = ckpt.save_checkpoint(
                    self.checkpoints / names[0], self.nets, self.cfg, self.progress, state,
                    rates=self.learning_rates(),
                )
                for name in names[1:]:  # best = the last just written
                    ckpt.copy_checkpoint(first, self.checkpoints / name)
            except MgdepthError as err:
                error = str(err)
        error = ddp.broadcast(self.ctx, error)
        if error:
            raise MgdepthError(error)


def _restore(folder: Path, nets, opts, precision, cfg: Config):
    """Load weights, optimisers and scaler of ``folder``; return its counters, stored RNG states (the
    RNG is restored last, just before training continues) and the networks whose BatchNorm statistics
    the run keeps (``finetune_batchnorm=keep``; held again here)."""
    ckpt.load_weights(nets, folder, strict=True, expected_architecture=ckpt.architecture_string(nets, cfg))
    state = ckpt.load_training_state(folder)
    try:
        opts.gen.load_state_dict(state["optimizers"]["gen"])
        if opts.disc is not None:
            opts.disc.load_state_dict(state["optimizers"]["disc"])
        if precision.scaler is not None and state.get("scaler"):
            precision.scaler.load_state_dict(state["scaler"])
    except (KeyError, ValueError, TypeError, RuntimeError) as err:
        raise MgdepthError(f"the optimiser state in {folder} does not fit these networks ({err}).") from err
    # load_state_dict restores the saved hyper-parameters too; an override given with --resume wins.
    for opt, lr in ((opts.gen, cfg.lr), (opts.disc, cfg.disc_lr)):
        for group in opt.param_groups if opt is not None else []:
            group.update(lr=lr, betas=(cfg.adam_beta1, cfg.adam_beta2), weight_decay=cfg.weight_decay)
    rng = state.get("rng")
    kept = [name for name in state.get("batchnorm_kept", []) if name in nets.modules()]
    keep_batchnorm_statistics(nets, kept)
    return ckpt.progress_from_state(state), (rng if isinstance(rng, list) else [rng]), kept


# What each network computes is decided by these keys (its tensors, or how it reads them): a checkpoint
# given with --init-from must agree with the run on those of the networks it gives. use_mask and use_gan
# are not among them: a MaskNet or discriminator the checkpoint lacks starts fresh. An architecture key
# not listed here is compared for every network.
_KEYS_OF = {
    "depth": ("depth_encoder", "depth_decoder", "num_scales", "depth_decoder_widths", "depth_padding",
              "depth_upsample", "depth_input_norm", "max_disparity"),
    "pose": ("sequence_length", "pose_encoder", "pose_decoder", "rotation_mode"),
    "disc": ("disc_base_channels",),
}
_MASK_KEYS = ("mask_skips", "num_scales")  # the MaskNet's: compared where both sides have one
_MASK_PARTS = ("up_convs", "fuse_convs", "mask_heads", "upconvs")  # PoseResNet's and PoseMaskNet's MaskNet
_FREE_KEYS = ("use_mask", "use_gan")


def _effective(cfg: Config, key: str):
    """A key's value as the networks see it (``auto`` decoders and widths resolved)."""
    if key == "depth_decoder":
        return resolve_decoder(cfg.depth_decoder, cfg.depth_encoder)
    if key == "depth_decoder_widths" and cfg.depth_encoder == "resnet50":
        return "full"  # ResNet-50's decoder has the full widths either way
    return getattr(cfg, key)


def _override(value) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def _differing(cfg: Config, stored: Config, keys: list[str]) -> list[str]:
    """The keys on which ``cfg`` and ``stored`` differ, found until the run with the checkpoint's values
    agrees: an ``auto`` key resolves by another (widths by the encoder), so one round may hide a second."""
    differ: list[str] = []
    trial = cfg
    while new := [k for k in keys if k not in differ and _effective(trial, k) != _effective(stored, k)]:
        differ += new
        trial = dataclasses.replace(trial, **{k: getattr(stored, k) for k in new})
    return differ


def _check_architecture(cfg: Config, stored: Config, modules: list[str], source: Path) -> None:
    """One error naming every key of ``modules`` on which the run's config and the checkpoint's differ."""
    listed = {k for keys in _KEYS_OF.values() for k in keys} | set(_MASK_KEYS) | set(_FREE_KEYS)
    keys = [k for k in architecture_keys() if k not in listed]
    for module in modules:
        keys += _KEYS_OF.get(module, ())
        if module == "pose" and cfg.use_mask and stored.use_mask:
            keys += _MASK_KEYS
    differ = _differing(cfg, stored, list(dict.fromkeys(keys)))
    if not differ:
        return
    listing = "; ".join(
        f"{k}: checkpoint {_override(getattr(stored, k))}, this run {_override(getattr(cfg, k))}"
        for k in differ
    )
    overrides = " ".join(f"{k}={_override(getattr(stored, k))}" for k in differ)
    raise MgdepthError(
        f"--init-from {source} has another architecture than this run's config for the networks it gives "
        f"({', '.join(modules)}): {listing}. Pass the checkpoint's values as overrides on the train command "
        f"line, e.g. `mgdepth train --config bmp --data DIR --out RUN --init-from {source} {overrides}`, or "
        "take only the networks that match with --init-modules."
    )


@dataclass
class _Finetune:
    """What ``--init-from`` loaded and where its fine-tune starts (:func:`_plan_finetune`)."""

    source: Path
    metadata: dict[str, str]
    modules: list[str]
    optimizer_state: Path | None = None


def _check_frozen_pose(cfg: Config, finetune) -> None:
    """A frozen PoseNet must be a trained one: ``--init-from`` has to give it."""
    if cfg.freeze_pose and (finetune is None or "pose" not in finetune.modules):
        raise MgdepthError("freeze_pose=true keeps the PoseNet as loaded: give --init-from a checkpoint that "
                           "has a PoseNet (and do not leave pose out of --init-modules)")


def _init_weights(nets, cfg: Config, init_from, modules: list[str] | None, ctx: ddp.DistContext):
    """``--init-from``: the named networks, or every network both the checkpoint and the model have.
    The checkpoint's config must agree with ``cfg`` on what those networks compute
    (:func:`_check_architecture`); a pose network stored without its MaskNet (a converted peer model)
    gives its encoder and pose decoder, and the MaskNet starts fresh. Returns (the checkpoint, its
    weights' metadata, the networks loaded)."""
    source = ckpt.resolve_checkpoint(init_from)
    tensors, metadata = ckpt.read_weights(source)
    stored = {key.split(".", 1)[0] for key in tensors}
    notes = []
    if modules is None:
        modules = [name for name in nets.modules() if name in stored]
        fresh = [name for name in nets.modules() if name not in stored]
        if fresh:
            notes.append(f"--init-from {source}: it has no {', '.join(fresh)}; those start from scratch.")
    _check_architecture(cfg, ckpt.config_from_metadata(metadata, str(source)), modules, source)
    if "pose" in modules and "pose" in stored:
        own = nets.pose.state_dict()
        mask = {f"pose.{k}": v for k, v in own.items() if k.split(".", 1)[0] in _MASK_PARTS}
        stored_mask = [k for k in tensors if k.startswith("pose.") and k.split(".", 2)[1] in _MASK_PARTS]
        if mask and not stored_mask:  # the run's own fresh MaskNet fills in
            tensors = {**tensors, **{k: v.detach().clone() for k, v in mask.items()}}
            notes.append(f"MaskNet starts fresh: {source} has no MaskNet")
        elif stored_mask and not mask:
            tensors = {k: v for k, v in tensors.items() if k not in stored_mask}
            notes.append(f"{source}'s MaskNet is not used: this run has use_mask=false")
    ckpt.load_weights(
        nets, source, modules=modules, expected_architecture=ckpt.architecture_string(nets, cfg),
        weights=(tensors, metadata),
    )
    if ctx.is_main:
        for note in notes:
            print(note, file=sys.stderr)
        print(f"initialised {', '.join(modules)} from {source}", file=sys.stderr)
    return _Finetune(source, metadata, modules)


def _plan_finetune(cfg: Config, run_dir: Path, finetune: _Finetune, total: int, ctx) -> Config:
    """The fine-tune's learning rates, warm-up and Adam state (:mod:`mgdepth.train.finetune`), said in the
    log; the run folder's config.yaml gets them too, as its checkpoints do."""
    plan = plan_finetune(cfg, finetune.source, finetune.metadata, total)
    finetune.optimizer_state = plan.optimizer_state
    if ctx.is_main:
        for line in plan.lines:
            print(line, file=sys.stderr)
        if (run_dir / CONFIG_FILE).is_file():
            write_config(run_dir, plan.cfg)
    return plan.cfg


def _warn_slow_bf16(cfg: Config, device: torch.device) -> None:
    """bf16 autocast on a CPU without bf16 units (AMX / AVX-512 BF16) is emulated: a 224x64 step took
    18-21x as long as fp32 on a 2-core AVX2 EPYC (docs/performance.md). Say so; run what was asked."""
    if cfg.amp == "bf16" and device.type == "cpu" and not perf.fast_bf16(device):
        print(
            "warning: amp=bf16 on this CPU, which has no bf16 units (AMX or AVX-512 BF16): torch emulates "
            "them and a training step is about 20x slower than with amp=none here (docs/performance.md).",
            file=sys.stderr,
        )


def _warn_low_disk(run: _Run, total: int) -> None:
    """Said at the start, not found out at the save that fails hours later."""
    folder = next(p for p in (run.checkpoints, *run.checkpoints.parents) if p.exists())
    every = run.cfg.keep_every
    kept = (total // every - run.progress.step // every) if every else 0
    message = ckpt.disk_room_warning(shutil.disk_usage(folder).free, ckpt.checkpoint_bytes(run.nets), kept)
    if message:
        print(message, file=sys.stderr)


def run_training(
    cfg: Config,
    run_dir: str | Path,
    train_set,
    val_set=None,
    *,
    resume: bool = False,
    init_from: str | Path | None = None,
    init_modules: list[str] | None = None,
    ctx: ddp.DistContext | None = None,
    progress_bar: bool = True,
    deadline: float | None = None,
) -> TrainResult:
    """Train ``cfg`` on ``train_set`` (items as :class:`mgdepth.data.prepared.SnippetDataset`), validating
    on ``val_set`` each epoch, writing checkpoints and logs into ``run_dir``.

    ``resume`` continues from ``run_dir/checkpoints/last`` (if there is one); ``init_from`` starts from
    another checkpoint's weights (``init_modules`` of them, default all): a fine-tune, whose learning
    rates, warm-up and Adam state the ``finetune_*`` keys choose (:mod:`mgdepth.train.finetune`).
    ``deadline`` (a :func:`time.monotonic` time) ends the run after the step that reaches it, saving
    ``last`` as ``max_steps`` does (stop reason ``deadline``), validated first when it stops inside an
    epoch: a wall-clock budget (``mgdepth demo``)."""
    run_dir = Path(run_dir)
    ctx = ctx or ddp.DistContext()
    device = ddp.device_for(ctx, cfg.device)
    checkpoints = run_dir / ckpt.CHECKPOINTS_DIR
    with determinism(cfg):
        seed_everything(cfg.seed + ctx.rank)
        nets = build_networks(cfg)
        start, finetune = None, None
        if resume:
            if ctx.is_main:
                ckpt.recover_checkpoints(checkpoints)
            ddp.barrier(ctx)
            start = ckpt.resume_point(checkpoints)  # a damaged last is refused, never restarted from 0
        if start is None:  # a fresh run: ImageNet encoders, then --init-from wins for what it gives
            for line in init_encoders(nets, cfg):
                if ctx.is_main:
                    print(line, file=sys.stderr)
            if init_from is not None:
                finetune = _init_weights(nets, cfg, init_from, init_modules, ctx)
            _check_frozen_pose(cfg, finetune)
        spe = steps_per_epoch(len(train_set), cfg, ctx.world_size)
        total = cfg.epochs * spe if not cfg.max_steps else min(cfg.epochs * spe, cfg.max_steps)
        kept: list[str] = []
        if finetune is not None:
            cfg = _plan_finetune(cfg, run_dir, finetune, total, ctx)
            kept = finetune.modules if cfg.finetune_batchnorm == "keep" else []
            keep_batchnorm_statistics(nets, kept)
        nets.to(device)
        opts = make_optimizers(nets, cfg)
        if finetune is not None and finetune.optimizer_state is not None:
            load_optimizer_state(opts, cfg, finetune.optimizer_state, finetune.modules, list(nets.modules()))
        precision = Precision.create(device, cfg.amp)
        if ctx.is_main:
            _warn_slow_bf16(cfg, device)
        progress, rng_states = ckpt.Progress(), None
        if start is not None:
            progress, rng_states, kept = _restore(start, nets, opts, precision, cfg)
        logger = RunLogger(
            run_dir, ctx.is_main, progress.step, total, progress.elapsed_s, progress=progress_bar
        )
        run = _Run(cfg, ctx, nets, opts, precision, progress, checkpoints, logger, kept)
        if ctx.is_main:
            _warn_low_disk(run, total)
        try:
            fine_tune = init_from is not None  # the starting weights compete for best
            return _train(run, train_set, val_set, device, spe, rng_states, deadline, fine_tune)
        finally:
            run.logger.close()


@contextlib.contextmanager
def _workers_closed_after(loader) -> Iterator[None]:
    """Persistent DataLoader workers end with the run, also when it fails: otherwise an in-process caller
    that keeps the exception (a notebook, a test) keeps the worker processes alive with it."""
    try:
        yield
    finally:
        iterator = getattr(loader, "_iterator", None)
        shutdown = getattr(iterator, "_shutdown_workers", None)  # torch has no public close()
        if callable(shutdown):
            shutdown()
        loader._iterator = None


def _validation_round(run: _Run, val_set, epoch: int, device: torch.device) -> list[str]:
    """Validate on the main rank; the checkpoints to save now (``last``, and ``best`` when it improved)."""
    cfg, ctx, progress, logger = run.cfg, run.ctx, run.progress, run.logger
    names = [ckpt.LAST]
    if ctx.is_main:
        metrics = validate(run.nets, val_set, cfg, epoch, device)
        logger.validation(progress.step, epoch, metrics)
        name = chosen_metric(cfg, metrics)
        value = metrics.get(name)
        if progress.best_metric_name != name:
            progress.best_metric, progress.best_metric_name = None, name
        if value is not None and (progress.best_metric is None or value < progress.best_metric):
            progress.best_metric = float(value)
            names.append(ckpt.BEST)
            logger.say(f"new best {name} = {value:.5g} at step {progress.step}")
    names = ddp.broadcast(ctx, names)
    progress.best_metric = ddp.broadcast(ctx, progress.best_metric)
    progress.best_metric_name = ddp.broadcast(ctx, progress.best_metric_name)
    return names


@dataclass
class _Window:
    """The steps since the last logged record, for its images-per-second figure."""

    start: float = dataclasses.field(default_factory=time.perf_counter)
    steps: int = 0

    def rate(self, images_per_step: int) -> float:
        """Images a second over the window, which then starts again."""
        seconds = max(time.perf_counter() - self.start, 1e-9)
        rate = self.steps * images_per_step / seconds
        self.start, self.steps = time.perf_counter(), 0
        return rate


def _skipped_step(run: _Run, epoch: int, result, buffers, saved_buffers) -> None:
    """A step with a non-finite loss or gradient: its buffer updates undone and counted; past
    ``max_bad_steps`` the run saves ``last`` and stops."""
    cfg, progress = run.cfg, run.progress
    with torch.no_grad():
        for live, saved in zip(buffers, saved_buffers, strict=True):
            live.copy_(saved)
    progress.bad_steps += 1
    run.logger.skipped(progress.step, epoch, result.losses, progress.bad_steps, cfg.max_bad_steps)
    if progress.bad_steps > cfg.max_bad_steps:
        run.save([ckpt.LAST])
        raise MgdepthError(
            f"training stopped at step {progress.step}: {progress.bad_steps} steps had a "
            f"non-finite loss or gradient (max_bad_steps={cfg.max_bad_steps}); "
            f"last losses "
            f"{result.losses}. Lower lr, set grad_clip=1 or amp=none, or check the data; "
            f"'last' holds the weights before the failure."
        )


def _after_step(run: _Run, epoch: int, batch, result, keep: bool, window: _Window) -> None:
    """The bookkeeping of a step: its log line, the scalars every ``log_every`` steps, the images."""
    cfg, progress, logger = run.cfg, run.progress, run.logger
    logger.step(progress.step, epoch, result.losses, progress.bad_steps)
    if cfg.log_every and progress.step % cfg.log_every == 0:
        rate = window.rate(cfg.batch_size * run.ctx.world_size)
        lr = run.opts.gen.param_groups[0]["lr"]
        logger.train_scalars(progress.step, epoch, result.losses, lr, rate, progress.bad_steps)
    if keep and result.output is not None:
        logger.images(progress.step, training_images(batch, result.output, cfg))


def _stop_after_step(
    run: _Run, stopper: StopRequest, deadline: float | None, device
) -> tuple[str | None, int]:
    """The one stop policy, asked after every step: (reason, signal number) or (None, 0). A signal on
    any rank, then ``max_steps``, then the deadline (any rank past it stops them all, at the same step)."""
    signum = ddp.max_int(run.ctx, stopper.signum or 0, device)
    if signum:
        return "signal", signum
    if run.cfg.max_steps and run.progress.step >= run.cfg.max_steps:
        return "max_steps", 0
    if deadline is not None and ddp.max_int(run.ctx, int(time.monotonic() >= deadline), device):
        return "deadline", 0
    return None, 0


def _train_epoch(run: _Run, run_nets, loader, epoch: int, device, stopper, deadline, window: _Window):
    """The remaining steps of ``epoch``: (stop reason or None, signal number, step of the last save or
    None)."""
    cfg, ctx, progress = run.cfg, run.ctx, run.progress
    buffers = _buffers(run.nets)
    saved = None
    for batch in loader:
        batch = to_device(batch, device, cfg.channels_last)
        keep = ctx.is_main and cfg.image_log_every > 0 and (progress.step + 1) % cfg.image_log_every == 0
        saved_buffers = _snapshot(buffers)
        set_learning_rates(run.opts, cfg, progress.step)
        result = train_step(run_nets, run.opts, batch, cfg, progress.step, run.precision, keep_output=keep)
        progress.step += 1
        progress.batch_in_epoch += 1
        window.steps += 1
        if result.skipped:
            _skipped_step(run, epoch, result, buffers, saved_buffers)
        _after_step(run, epoch, batch, result, keep, window)
        names = _periodic_saves(cfg, progress.step)  # before a stop, so a kept step is never missed
        if names:
            run.save(names)
            saved = progress.step
        reason, signum = _stop_after_step(run, stopper, deadline, device)
        if reason is not None:
            return reason, signum, saved
    return None, 0, saved


def _periodic_saves(cfg: Config, step: int) -> list[str]:
    """The checkpoints due after ``step`` inside an epoch: ``last`` every ``checkpoint_every`` steps,
    and ``last`` with a kept copy ``step_NNNNNNN`` of it every ``keep_every`` steps."""
    keep = bool(cfg.keep_every) and step % cfg.keep_every == 0
    if not keep and not (cfg.checkpoint_every and step % cfg.checkpoint_every == 0):
        return []
    return [ckpt.LAST, ckpt.kept_name(step)] if keep else [ckpt.LAST]


def _run_networks(run: _Run, device: torch.device):
    """The networks the steps run: wrapped for DDP, compiled when ``cfg.compile``."""
    run_nets = ddp.wrap_networks(run.nets, run.ctx, device)
    return _compiled(run_nets) if run.cfg.compile else run_nets


def _validation_at_start(run: _Run, val_set, device: torch.device, validate_start: bool) -> bool:
    """Whether validation runs at all (saying so when not); fine-tuning validates the start first."""
    cfg, ctx, progress = run.cfg, run.ctx, run.progress
    has_val = val_set is not None and cfg.val_batches > 0 and len(val_set) > 0
    if ctx.is_main and not has_val:
        run.logger.say(
            "no validation data (val split missing or val_batches=0): no 'best' checkpoint is kept."
        )
    if has_val and validate_start and progress.step == 0:
        # Fine-tuning: the starting weights compete for 'best', so it is never worse than the start.
        if ckpt.BEST in _validation_round(run, val_set, 0, device):
            run.save([ckpt.BEST])
    return has_val


def _restore_resumed_rng(run: _Run, rng_states) -> None:
    """Put back this rank's saved RNG states of a resumed run (none for a fresh one)."""
    if not rng_states:
        return
    ctx, progress = run.ctx, run.progress
    mine = rng_states[ctx.rank] if len(rng_states) == ctx.world_size else rng_states[0]
    ckpt.restore_rng_state(mine)
    run.logger.say(
        f"resumed at step {progress.step} (epoch {progress.epoch}, batch {progress.batch_in_epoch})."
    )


def _seed_epoch(train_set, sampler, loader, seed: int, epoch: int, batch_in_epoch: int) -> None:
    """Set the data set's, the sampler's and the loader's epoch so a resumed epoch draws the same."""
    set_epoch = getattr(train_set, "set_epoch", None)
    if callable(set_epoch):
        set_epoch(epoch)
    sampler.set_epoch(epoch, batch_in_epoch)
    loader.generator.manual_seed(seed * 100_003 + epoch)


def _close_epoch(
    run: _Run, val_set, epoch: int, device, has_val: bool, stopper, stop_reason: str, signum: int
):
    """Validate (when there is data) and save at the end of ``epoch``; a signal any rank got then stops
    the run: (stop reason, signal number)."""
    names = _validation_round(run, val_set, epoch, device) if has_val else [ckpt.LAST]
    run.progress.epoch, run.progress.batch_in_epoch = epoch + 1, 0
    run.save(names)
    if stop_reason == "finished":
        signum = ddp.max_int(run.ctx, stopper.signum or 0, device)
        stop_reason = "signal" if signum else stop_reason
    return stop_reason, signum


def _run_epochs(run: _Run, run_nets, train_set, val_set, sampler, loader, spe: int, device, stopper,
                deadline: float | None, has_val: bool):  # fmt: skip
    """The epochs from ``progress.epoch`` on, until done or stopped: (stop reason, step of the last
    save or -1, signal number)."""
    cfg, progress = run.cfg, run.progress
    stop_reason, saved_step, signum = "finished", -1, 0
    window = _Window()
    for epoch in range(progress.epoch, cfg.epochs):
        progress.epoch = epoch
        if cfg.max_steps and progress.step >= cfg.max_steps:
            stop_reason = "max_steps"
            break
        if progress.batch_in_epoch < spe:
            _seed_epoch(train_set, sampler, loader, cfg.seed, epoch, progress.batch_in_epoch)
            reason, signum, saved = _train_epoch(
                run, run_nets, loader, epoch, device, stopper, deadline, window
            )
            stop_reason = reason or stop_reason
            saved_step = saved if saved is not None else saved_step
        if progress.batch_in_epoch >= spe and stop_reason != "signal":
            stop_reason, signum = _close_epoch(
                run, val_set, epoch, device, has_val, stopper, stop_reason, signum
            )
            saved_step = progress.step
        elif stop_reason == "deadline" and has_val:  # the steps since the last round compete for best too
            run.save(_validation_round(run, val_set, epoch, device))
            saved_step = progress.step
        if stop_reason != "finished":
            break
    return stop_reason, saved_step, signum


def _train_result(run: _Run, stop_reason: str, signum: int) -> TrainResult:
    """The run's outcome; a signal stop says how to continue and exits with the signal's code."""
    if stop_reason == "signal":
        code = EXIT_CODES.get(signal.Signals(signum), 128 + signum)
        run.logger.say(
            f"stopped by signal at step {run.progress.step}; 'last' saved. Continue with --resume."
        )
    else:
        code = 0
    best = run.checkpoints / ckpt.BEST
    return TrainResult(
        run.progress, stop_reason, code, run.checkpoints / ckpt.LAST, best if best.is_dir() else None
    )


def _train(
    run: _Run,
    train_set,
    val_set,
    device: torch.device,
    spe: int,
    rng_states,
    deadline: float | None,
    validate_start: bool = False,
) -> TrainResult:
    """Train from ``run.progress`` on: set up the loader, then the epochs, then a final ``last``."""
    cfg, ctx = run.cfg, run.ctx
    run_nets = _run_networks(run, device)
    sampler = EpochBatchSampler(len(train_set), cfg.batch_size, spe, cfg.seed, ctx.rank, ctx.world_size)
    loader = _loader(train_set, sampler, cfg, device, persistent=True)
    has_val = _validation_at_start(run, val_set, device, validate_start)
    _restore_resumed_rng(run, rng_states)
    with StopRequest() as stopper, _workers_closed_after(loader):
        stop_reason, saved_step, signum = _run_epochs(
            run, run_nets, train_set, val_set, sampler, loader, spe, device, stopper, deadline, has_val
        )
        if saved_step != run.progress.step:
            run.save([ckpt.LAST])
    return _train_result(run, stop_reason, signum)
