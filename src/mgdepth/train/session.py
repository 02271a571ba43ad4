"""One training session into a run folder: a new run or a resumed one, with the run files written and
the folder locked meanwhile. ``mgdepth train`` and the ablation (:mod:`mgdepth.train.ablation`) both
train through :func:`train_run`."""

from __future__ import annotations

import os
import sys
from contextlib import nullcontext
from pathlib import Path

from mgdepth.checkpoint import LAST, read_config, recover_checkpoints, resume_point
from mgdepth.config import Config, apply_overrides, load_config_file, parse_overrides, resume_safe_keys
from mgdepth.data.world import render_world_dataset
from mgdepth.errors import MgdepthError
from mgdepth.run_folder import (
    CHECKPOINTS_DIR,
    CONFIG_FILE,
    WORLD_DIR,
    DataSource,
    run_exists,
    stored_source,
    write_run_files,
)
from mgdepth.run_lock import run_folder_lock
from mgdepth.train import ddp
from mgdepth.train.batches import build_datasets
from mgdepth.train.loop import TrainResult, run_training


def resume_config(run_dir: Path, overrides: list[str]) -> Config:
    """The config a resumed run continues with: the last checkpoint's (or config.yaml if the run died
    before its first checkpoint), then the command line's overrides."""
    if not run_dir.is_dir():
        raise MgdepthError(f"--resume {run_dir}: no such run folder.")
    recover_checkpoints(run_dir / CHECKPOINTS_DIR)
    start = resume_point(run_dir / CHECKPOINTS_DIR)  # refuses a damaged last
    if start is not None:
        cfg = read_config(start)
    elif (run_dir / CONFIG_FILE).is_file():
        cfg = load_config_file(run_dir / CONFIG_FILE)
    else:
        raise MgdepthError(
            f"--resume {run_dir}: no checkpoints/{LAST} and no {CONFIG_FILE}; it is not a run folder. "
            "Start a new run with --out."
        )
    if overrides:
        changes = parse_overrides(overrides)
        cfg = apply_overrides(cfg, changes).validate()
        training = sorted(set(changes) - resume_safe_keys())
        if training:
            print(
                f"warning: --resume with {', '.join(training)} changed: the run goes on, but no longer as an "
                "uninterrupted run would.",
                file=sys.stderr,
            )
    return cfg


def refuse_existing_run(run_dir: Path) -> None:
    if run_exists(run_dir):
        raise MgdepthError(
            f"{run_dir} already holds a run (checkpoints/ or metrics.jsonl); continue it with "
            f"--resume {run_dir}, or choose another --out."
        )


def parse_world_counts(text: str) -> tuple[int, int, int]:
    """``TRAIN,VAL,TEST`` scene counts of the built-in world (``--world-scenes``)."""
    try:
        counts = tuple(int(t) for t in text.split(","))
    except ValueError:
        counts = ()
    if len(counts) != 3 or counts[0] < 1 or min(counts) < 0:
        raise MgdepthError(
            f"--world-scenes {text!r} must be TRAIN,VAL,TEST scene counts, e.g. 4,1,1 (TRAIN >= 1)."
        )
    return counts  # type: ignore[return-value]


def data_source(
    run_dir: Path,
    data: str | Path | None,
    resume: bool,
    world_scenes: tuple[int, int, int] | str = (4, 1, 1),
    world_frames: int = 60,
) -> DataSource:
    """``data`` when given; else, resuming, the run's stored data; else the built-in world rendered into
    the run (``world_scenes`` as counts or their ``TRAIN,VAL,TEST`` text)."""
    if data is not None:
        if not Path(data).is_dir():
            raise MgdepthError(
                f"--data {data} is not a folder; prepare a dataset first (mgdepth prepare ...)."
            )
        return DataSource(Path(data), False)
    stored = stored_source(run_dir) if resume else None
    if stored is not None:
        return stored
    counts = parse_world_counts(world_scenes) if isinstance(world_scenes, str) else tuple(world_scenes)
    return DataSource(run_dir / WORLD_DIR, True, counts, world_frames)


def train_run(
    run_dir: Path,
    command: str,
    cfg: Config | None = None,
    overrides: list[str] | None = None,
    data: str | Path | None = None,
    world_scenes: tuple[int, int, int] | str = (4, 1, 1),
    world_frames: int = 60,
    init_from: str | Path | None = None,
    init_modules: list[str] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train into ``run_dir``: a new run with ``cfg``, or (``cfg`` None) resume the run there with its
    own config plus ``overrides``. The data is :func:`data_source`'s. ``command`` is appended to
    ``command.txt``. The folder is locked meanwhile (under torchrun only rank 0 holds the lock)."""
    resume = cfg is None
    if resume and not run_dir.is_dir():
        raise MgdepthError(f"--resume {run_dir}: no such run folder.")
    if not resume:
        refuse_existing_run(run_dir)
    lock = run_folder_lock(run_dir, "train") if os.environ.get("RANK", "0") == "0" else nullcontext()
    with lock:
        if resume:
            cfg = resume_config(run_dir, overrides or [])
        else:
            refuse_existing_run(run_dir)  # again: another process may have started it meanwhile
        source = data_source(run_dir, data, resume, world_scenes, world_frames)
        return _train(cfg, run_dir, source, command, resume, init_from, init_modules, progress)


def _train(cfg, run_dir, source: DataSource, command, resume, init_from, init_modules, progress):
    ctx = ddp.init_distributed(cfg.device)
    try:
        data = source.path
        if source.world and ctx.is_main:
            train_n, val_n, test_n = source.scenes
            print(
                f"built-in world: {train_n}/{val_n}/{test_n} train/val/test scenes x {source.frames} "
                f"frames at {cfg.width}x{cfg.height} in {data}",
                file=sys.stderr,
            )
            render_world_dataset(
                data,
                cfg.height,
                cfg.width,
                train_n,
                val_n,
                test_n,
                frames_per_scene=source.frames,
                seed=cfg.seed,
                progress=progress,
            )
        ddp.barrier(ctx)
        train_set, val_set = build_datasets(cfg, data)
        if ctx.is_main:  # only once the data is known good: a bad --data must not rewrite run.json
            write_run_files(run_dir, cfg, command, source.to_json())
        result = run_training(
            cfg,
            run_dir,
            train_set,
            val_set,
            resume=resume,
            init_from=init_from,
            init_modules=init_modules,
            ctx=ctx,
            progress_bar=progress,
        )
    finally:
        ddp.shutdown(ctx)
    if ctx.is_main:
        print(summary_line(result, cfg), file=sys.stderr)
    return result


def summary_line(result: TrainResult, cfg: Config) -> str:
    """How the session ended: why, at which step, and where its checkpoints are; at a configured limit,
    which key set it, so that a user extending the run knows what to raise on ``--resume``."""
    p = result.progress
    best = f"; best {p.best_metric_name}={p.best_metric:.5g} in {result.best}" if result.best else ""
    line = f"{result.stop_reason} at step {p.step} (epoch {p.epoch}): last checkpoint {result.last}{best}"
    if result.stop_reason in ("finished", "max_steps"):
        key = "epochs" if result.stop_reason == "finished" else "max_steps"
        line += f". Its {key}={getattr(cfg, key)} is reached: to train on, --resume it with a larger {key}="
        if key == "epochs" and cfg.max_steps and cfg.max_steps <= p.step:  # it would stop the run next
            line += " (and max_steps=)"
    return line
