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
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mgdepth import checkpoint as ckpt
from mgdepth.config import Config
from mgdepth.data.prepared import SnippetDataset
from mgdepth.errors import MgdepthError
from mgdepth.networks import build_networks
from mgdepth.train import ddp
from mgdepth.train.logging import RunLogger, training_images
from mgdepth.train.step import Precision, make_optimizers, train_step, validation_step

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + signal number, as shells report them
VAL_STREAM = 0x7A1  # separates the validation draw from the training order of the same epoch


# --------------------------------------------------------------------------- signals


class StopRequest:
    """SIGINT/SIGTERM set a flag: the loop finishes its step, saves ``last`` and exits. A second signal
    interrupts at once (KeyboardInterrupt); the previous checkpoint is still complete."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in EXIT_CODES:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def build_datasets(cfg: Config, data: Path):
    """The training snippets (augmented) and, when the run validates and ``val.txt`` exists, the
    validation snippets of a prepared folder. Both skip unreadable frames when ``skip_bad_frames``."""
    common = dict(height=cfg.height, width=cfg.width, sequence_length=cfg.sequence_length, seed=cfg.seed,
                  skip_unreadable=cfg.skip_bad_frames, frame_stride=cfg.frame_stride)  # fmt: skip
    train_set = SnippetDataset(data, "train", augment=cfg.augment, **common)
    val_set = None
    if cfg.val_batches > 0 and (Path(data) / "val.txt").is_file():
        val_set = SnippetDataset(data, "val", augment=False, **common)
    return train_set, val_set


def _worker_init(worker_id: int) -> None:
    # Workers leave signals to the main process, which stops cleanly and shuts them down; a worker
    # killed by a group-wide SIGTERM would otherwise abort the step in flight.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


# --------------------------------------------------------------------------- data order


def steps_per_epoch(num_items: int, cfg: Config, world_size: int = 1) -> int:
    """``cfg.epoch_size`` if set, else one pass over the snippets in whole global batches."""
    global_batch = cfg.batch_size * world_size
    if cfg.epoch_size > 0:
        if num_items < 1:
            raise MgdepthError("the training split has no snippets; prepare data first.")
        return cfg.epoch_size
    steps = num_items // global_batch
    if steps < 1:
        raise MgdepthError(
            f"the training split has {num_items} snippets, fewer than one batch of {global_batch} "
            f"(batch_size={cfg.batch_size} x {world_size} process(es)); lower batch_size or prepare more "
            "frames."
        )
    return steps


class EpochBatchSampler(torch.utils.data.Sampler):
    """Batches of one epoch for one rank: the epoch's index stream is permutations of the dataset drawn
    from ``default_rng([seed, epoch])`` (more than one pass when ``epoch_size`` asks for it); global batch
    ``b`` is stream[b*B*W:(b+1)*B*W] and rank r takes every W-th index of it, as DistributedSampler
    shards. ``set_epoch(epoch, start)`` skips the first ``start`` batches (resume)."""

    def __init__(
        self, num_items: int, batch_size: int, steps: int, seed: int, rank: int = 0, world_size: int = 1
    ) -> None:
        self.num_items, self.batch_size, self.steps = num_items, batch_size, steps
        self.seed, self.rank, self.world_size = seed, rank, world_size
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def epoch_stream(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, self.epoch])
        need = self.steps * self.batch_size * self.world_size
        parts, have = [], 0
        while have < need:
            parts.append(rng.permutation(self.num_items))
            have += self.num_items
        return np.concatenate(parts)[:need]

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __iter__(self) -> Iterator[list[int]]:
        stream = self.epoch_stream()
        global_batch = self.batch_size * self.world_size
        for b in range(self.start, self.steps):
            chunk = stream[b * global_batch : (b + 1) * global_batch]
            yield [int(i) for i in chunk[self.rank :: self.world_size]]


def validation_batches(num_items: int, cfg: Config, epoch: int) -> list[list[int]]:
    """``cfg.val_batches`` random batches of the validation split (the paper: 10 per epoch), drawn anew
    each epoch or, with ``val_draw=fixed``, the same every epoch so that rounds compare like with like."""
    count = min(num_items, cfg.val_batches * cfg.batch_size)
    rng = np.random.default_rng([cfg.seed, epoch if cfg.val_draw == "epoch" else 0, VAL_STREAM])
    chosen = rng.choice(num_items, size=count, replace=False)
    return [[int(i) for i in chosen[s : s + cfg.batch_size]] for s in range(0, count, cfg.batch_size)]


def _loader(dataset, batch_sampler, cfg: Config, device: torch.device, persistent: bool):
    from torch.utils.data import DataLoader

    workers = cfg.num_workers
    return DataLoader(
        dataset,
        batch_sampler=batch_sampler,
        num_workers=workers,
        pin_memory=device.type == "cuda",
        persistent_workers=persistent and workers > 0,
        worker_init_fn=_worker_init if workers > 0 else None,
        generator=torch.Generator(),  # keeps the loader's base-seed draw off the global RNG (exact resume)
    )


def to_device(
    batch: dict[str, torch.Tensor], device: torch.device, channels_last: bool
) -> dict[str, torch.Tensor]:
    out = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    if channels_last:
        out["tgt"] = out["tgt"].contiguous(memory_format=torch.channels_last)
    return out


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
    depth_keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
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

    def train_state(self) -> dict[str, Any]:
        return {
            "optimizers": {
                "gen": self.opts.gen.state_dict(),
                **({"disc": self.opts.disc.state_dict()} if self.opts.disc is not None else {}),
            },
            "schedulers": {},  # the paper trains at a constant learning rate
            "scaler": self.precision.scaler.state_dict() if self.precision.scaler is not None else None,
            "world_size": self.ctx.world_size,
        }

    def save(self, names: list[str]) -> None:
        """Called on every rank: RNG states are gathered, rank 0 writes, everyone learns the outcome."""
        self.progress.elapsed_s = self.logger.elapsed()
        rng = ddp.all_gather(self.ctx, ckpt.capture_rng_state())
        error = None
        if self.ctx.is_main:
            state = {**self.train_state(), "rng": rng}
            try:
                first = ckpt.save_checkpoint(
                    self.checkpoints / names[0], self.nets, self.cfg, self.progress, state
                )
                for name in names[1:]:  # best = the last just written
                    ckpt.copy_checkpoint(first, self.checkpoints / name)
            except MgdepthError as err:
                error = str(err)
        error = ddp.broadcast(self.ctx, error)
        if error:
            raise MgdepthError(error)


def _restore(folder: Path, nets, opts, precision, cfg: Config) -> tuple[ckpt.Progress, list[dict[str, Any]]]:
    """Load weights, optimisers and scaler of ``folder``; return its counters and stored RNG states (the
    RNG is restored last, just before training continues)."""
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
    return ckpt.progress_from_state(state), (rng if isinstance(rng, list) else [rng])


def _init_weights(nets, cfg: Config, init_from, modules: list[str] | None, ctx: ddp.DistContext) -> None:
    """``--init-from``: the named networks, or every network both the checkpoint and the model have."""
    source = ckpt.resolve_checkpoint(init_from)
    if modules is None:
        stored = {key.split(".", 1)[0] for key in ckpt.read_weights(source)[0]}
        modules = [name for name in nets.modules() if name in stored]
        fresh = [name for name in nets.modules() if name not in stored]
        if fresh and ctx.is_main:
            print(
                f"--init-from {source}: it has no {', '.join(fresh)}; those start from scratch.",
                file=sys.stderr,
            )
    ckpt.load_weights(
        nets, source, modules=modules, expected_architecture=ckpt.architecture_string(nets, cfg)
    )
    if ctx.is_main:
        print(f"initialised {', '.join(modules)} from {source}", file=sys.stderr)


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
    another checkpoint's weights (``init_modules`` of them, default all) with fresh optimisers.
    ``deadline`` (a :func:`time.monotonic` time) ends the run after the step that reaches it, saving
    ``last`` as ``max_steps`` does (stop reason ``deadline``): a wall-clock budget (``mgdepth demo``)."""
    run_dir = Path(run_dir)
    ctx = ctx or ddp.DistContext()
    device = ddp.device_for(ctx, cfg.device)
    checkpoints = run_dir / ckpt.CHECKPOINTS_DIR
    with determinism(cfg):
        seed_everything(cfg.seed + ctx.rank)
        nets = build_networks(cfg)
        if init_from is not None:
            _init_weights(nets, cfg, init_from, init_modules, ctx)
        nets.to(device)
        opts = make_optimizers(nets, cfg)
        precision = Precision.create(device, cfg.amp)
        progress, rng_states = ckpt.Progress(), None
        if resume:
            if ctx.is_main:
                ckpt.recover_checkpoints(checkpoints)
            ddp.barrier(ctx)
            start = ckpt.resume_point(checkpoints)  # a damaged last is refused, never restarted from 0
            if start is not None:
                progress, rng_states = _restore(start, nets, opts, precision, cfg)
        spe = steps_per_epoch(len(train_set), cfg, ctx.world_size)
        total = cfg.epochs * spe if not cfg.max_steps else min(cfg.epochs * spe, cfg.max_steps)
        logger = RunLogger(
            run_dir, ctx.is_main, progress.step, total, progress.elapsed_s, progress=progress_bar
        )
        run = _Run(cfg, ctx, nets, opts, precision, progress, checkpoints, logger)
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
    cfg, ctx, progress, logger = run.cfg, run.ctx, run.progress, run.logger
    run_nets = ddp.wrap_networks(run.nets, ctx, device)
    if cfg.compile:
        run_nets = _compiled(run_nets)
    sampler = EpochBatchSampler(len(train_set), cfg.batch_size, spe, cfg.seed, ctx.rank, ctx.world_size)
    loader = _loader(train_set, sampler, cfg, device, persistent=True)
    has_val = val_set is not None and cfg.val_batches > 0 and len(val_set) > 0
    if ctx.is_main and not has_val:
        logger.say("no validation data (val split missing or val_batches=0): no 'best' checkpoint is kept.")
    if has_val and validate_start and progress.step == 0:
        # Fine-tuning: the starting weights compete for 'best', so it is never worse than the start.
        if ckpt.BEST in _validation_round(run, val_set, 0, device):
            run.save([ckpt.BEST])
    if rng_states:
        mine = rng_states[ctx.rank] if len(rng_states) == ctx.world_size else rng_states[0]
        ckpt.restore_rng_state(mine)
        logger.say(
            f"resumed at step {progress.step} (epoch {progress.epoch}, batch {progress.batch_in_epoch})."
        )
    stop_reason, saved_step, signum = "finished", -1, 0
    buffers = _buffers(run.nets)
    window_start, window_steps = time.perf_counter(), 0
    with StopRequest() as stopper, _workers_closed_after(loader):
        for epoch in range(progress.epoch, cfg.epochs):
            progress.epoch = epoch
            if cfg.max_steps and progress.step >= cfg.max_steps:
                stop_reason = "max_steps"
                break
            if progress.batch_in_epoch < spe:
                set_epoch = getattr(train_set, "set_epoch", None)
                if callable(set_epoch):
                    set_epoch(epoch)
                sampler.set_epoch(epoch, progress.batch_in_epoch)
                loader.generator.manual_seed(cfg.seed * 100_003 + epoch)
                for batch in loader:
                    batch = to_device(batch, device, cfg.channels_last)
                    keep = (
                        ctx.is_main
                        and cfg.image_log_every > 0
                        and (progress.step + 1) % cfg.image_log_every == 0
                    )
                    saved_buffers = _snapshot(buffers)
                    result = train_step(
                        run_nets, run.opts, batch, cfg, progress.step, run.precision, keep_output=keep
                    )
                    progress.step += 1
                    progress.batch_in_epoch += 1
                    window_steps += 1
                    if result.skipped:
                        with torch.no_grad():
                            for live, saved in zip(buffers, saved_buffers, strict=True):
                                live.copy_(saved)
                        progress.bad_steps += 1
                        logger.skipped(
                            progress.step, epoch, result.losses, progress.bad_steps, cfg.max_bad_steps
                        )
                        if progress.bad_steps > cfg.max_bad_steps:
                            run.save([ckpt.LAST])
                            raise MgdepthError(
                                f"training stopped at step {progress.step}: {progress.bad_steps} steps had a "
                                f"non-finite loss or gradient (max_bad_steps={cfg.max_bad_steps}); "
                                f"last losses "
                                f"{result.losses}. Lower lr, set grad_clip=1 or amp=none, or check the data; "
                                f"'last' holds the weights before the failure."
                            )
                    logger.step(progress.step, epoch, result.losses, progress.bad_steps)
                    if cfg.log_every and progress.step % cfg.log_every == 0:
                        seconds = max(time.perf_counter() - window_start, 1e-9)
                        rate = window_steps * cfg.batch_size * ctx.world_size / seconds
                        logger.train_scalars(
                            progress.step,
                            epoch,
                            result.losses,
                            run.opts.gen.param_groups[0]["lr"],
                            rate,
                            progress.bad_steps,
                        )
                        window_start, window_steps = time.perf_counter(), 0
                    if keep and result.output is not None:
                        logger.images(progress.step, training_images(batch, result.output, cfg))
                    signum = ddp.max_int(ctx, stopper.signum or 0, device)
                    if signum:
                        stop_reason = "signal"
                        break
                    if cfg.max_steps and progress.step >= cfg.max_steps:
                        stop_reason = "max_steps"
                        break
                    # All ranks stop at the same step: any rank past the deadline stops them all.
                    if deadline is not None and ddp.max_int(ctx, int(time.monotonic() >= deadline), device):
                        stop_reason = "deadline"
                        break
                    if cfg.checkpoint_every and progress.step % cfg.checkpoint_every == 0:
                        run.save([ckpt.LAST])
                        saved_step = progress.step
            if progress.batch_in_epoch >= spe and stop_reason != "signal":
                names = _validation_round(run, val_set, epoch, device) if has_val else [ckpt.LAST]
                progress.epoch, progress.batch_in_epoch = epoch + 1, 0
                run.save(names)
                saved_step = progress.step
                if stop_reason == "finished":
                    signum = ddp.max_int(ctx, stopper.signum or 0, device)
                    stop_reason = "signal" if signum else stop_reason
            if stop_reason != "finished":
                break
        if saved_step != progress.step:
            run.save([ckpt.LAST])
    if stop_reason == "signal":
        code = EXIT_CODES.get(signal.Signals(signum), 128 + signum)
        logger.say(f"stopped by signal at step {progress.step}; 'last' saved. Continue with --resume.")
    else:
        code = 0
    best = run.checkpoints / ckpt.BEST
    return TrainResult(
        progress, stop_reason, code, run.checkpoints / ckpt.LAST, best if best.is_dir() else None
    )
