"""`mgdepth train`: train the Masked GAN into a run folder; resume it; start from another run's weights.

    mgdepth train --config bmp --data DIR --out RUN_DIR [key=value ...]
    mgdepth train --resume RUN_DIR
    mgdepth train --config bmp --data KITTI --out FT --init-from CS_RUN [--init-modules depth,pose]
    torchrun --nproc_per_node 2 -m mgdepth.cli train ...     (DistributedDataParallel)

Without ``--data`` the built-in synthetic world is rendered into ``RUN_DIR/world_data`` and used.
Exit status: 0 done, 2 bad input (config, data, checkpoint), 130 stopped by SIGINT, 143 by SIGTERM
(both after saving ``last``).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from mgdepth.errors import MgdepthError

NAME = "train"
HELP = "train DepthNet, PoseNet/MaskNet and the discriminator (Masked GAN) into a run folder"
WORLD_DIR = "world_data"
RUN_FILE = "run.json"
CONFIG_FILE = "config.yaml"
COMMAND_FILE = "command.txt"
# Keys a resumed run may change without leaving the uninterrupted run's trajectory.
RESUME_SAFE_KEYS = {
    "epochs",
    "max_steps",
    "device",
    "num_workers",
    "log_every",
    "image_log_every",
    "checkpoint_every",
    "max_bad_steps",
    "compile",
}
FOLDER_OUTPUTS = ("out",)  # checked against the inputs before running (mgdepth.cli)
PATH_ARGS = ("data", "out", "resume", "init_from")  # parsed as strings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config overrides, e.g. height=64 width=224 batch_size=8 (see --list-keys)",
    )
    parser.add_argument(
        "--config",
        metavar="PRESET|FILE",
        help="a preset name (see --list-presets) or a YAML/JSON file; default: the paper's model",
    )
    parser.add_argument(
        "--data",
        metavar="DIR",
        help="prepared dataset (mgdepth prepare ...); default: render the built-in world into "
        f"RUN_DIR/{WORLD_DIR}",
    )
    parser.add_argument("--out", metavar="RUN_DIR", help="new run folder (must not hold a run already)")
    parser.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue the run in RUN_DIR exactly where it stopped (overrides still apply)",
    )
    parser.add_argument(
        "--init-from",
        metavar="CKPT",
        help="start from the weights of a checkpoint or run folder, with fresh optimisers "
        "(e.g. Cityscapes pre-training, then KITTI fine-tuning)",
    )
    parser.add_argument(
        "--init-modules",
        metavar="LIST",
        help="networks to take from --init-from, comma-separated from depth,pose,disc "
        "(default: all the checkpoint and the model both have)",
    )
    parser.add_argument(
        "--world-scenes",
        metavar="TRAIN,VAL,TEST",
        default="4,1,1",
        help="scenes of the built-in world when --data is not given (default 4,1,1)",
    )
    parser.add_argument(
        "--world-frames", metavar="N", type=int, default=60, help="frames per world scene (default 60)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (logs still written)")
    parser.add_argument("--list-presets", action="store_true", help="print the presets and exit")
    parser.add_argument(
        "--list-keys", action="store_true", help="print every config key with its default and exit"
    )


# --------------------------------------------------------------------------- listings


def _key_comments() -> dict[str, str]:
    """The ``# comment`` after each Config field, read from the source so the listing stays in sync."""
    import inspect

    from mgdepth.config import Config

    comments = {}
    for line in inspect.getsource(Config).splitlines():
        match = re.match(r"\s+(\w+): \w+ = [^#]+#\s*(.*)$", line)
        if match:
            comments[match.group(1)] = match.group(2).strip()
    return comments


def list_keys() -> str:
    import dataclasses

    from mgdepth.config import Config

    comments = _key_comments()
    rows = [(f.name, f.type, repr(f.default), comments.get(f.name, "")) for f in dataclasses.fields(Config)]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{n:<{width}}  {t:<5}  {d:<10}  {c}".rstrip() for n, t, d, c in rows)


def list_presets() -> str:
    from mgdepth.config import PRESETS, TABLE1_PRESETS

    lines = []
    for name, values in PRESETS.items():
        shown = " ".join(f"{k}={v}" for k, v in values.items()) or "(the defaults: the full model)"
        tag = "  [Table 1]" if name in TABLE1_PRESETS else ""
        lines.append(f"{name:<22} {shown}{tag}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- run folder


def _run_exists(run_dir: Path) -> bool:
    checkpoints = run_dir / "checkpoints"
    return (checkpoints.is_dir() and any(checkpoints.iterdir())) or (run_dir / "metrics.jsonl").exists()


def _parse_modules(text: str | None) -> list[str] | None:
    if text is None:
        return None
    from mgdepth.train.checkpoint import MODULE_NAMES

    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in MODULE_NAMES]
    if bad or not names:
        raise MgdepthError(
            f"--init-modules {text!r}: choose a comma-separated subset of {','.join(MODULE_NAMES)}."
        )
    return names


def _world_counts(text: str) -> tuple[int, int, int]:
    try:
        counts = tuple(int(t) for t in text.split(","))
    except ValueError:
        counts = ()
    if len(counts) != 3 or counts[0] < 1 or min(counts) < 0:
        raise MgdepthError(
            f"--world-scenes {text!r} must be TRAIN,VAL,TEST scene counts, e.g. 4,1,1 (TRAIN >= 1)."
        )
    return counts  # type: ignore[return-value]


def _resume_config(run_dir: Path, overrides: list[str]):
    """The config a resumed run continues with: the last checkpoint's (or config.yaml if the run died
    before its first checkpoint), then the command line's overrides."""
    from mgdepth.config import apply_overrides, load_config_file, parse_overrides
    from mgdepth.train.checkpoint import (
        CHECKPOINTS_DIR,
        LAST,
        read_config,
        recover_checkpoints,
        resume_point,
    )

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
        training = sorted(set(changes) - RESUME_SAFE_KEYS)
        if training:
            print(
                f"warning: --resume with {', '.join(training)} changed: the run goes on, but no longer as an "
                "uninterrupted run would.",
                file=sys.stderr,
            )
    return cfg


def _command_line(args: argparse.Namespace) -> str:
    if NAME in sys.argv[1:]:
        return shlex.join(sys.argv)
    # Called as a function (mgdepth.cli.main([...])): rebuild an equivalent command.
    parts = ["mgdepth", NAME]
    for flag in ("config", "data", "out", "resume", "init_from", "init_modules"):
        value = getattr(args, flag)
        if value is not None:
            parts += [f"--{flag.replace('_', '-')}", str(value)]
    return shlex.join(parts + list(args.overrides))


@dataclass
class DataSource:
    """Where a run's snippets come from: a prepared folder, or the built-in world rendered into the run."""

    path: Path
    world: bool
    scenes: tuple[int, int, int] = (4, 1, 1)
    frames: int = 60

    def to_json(self) -> dict:
        if not self.world:
            return {"data": str(self.path.resolve()), "world": False}
        return {
            "data": WORLD_DIR,
            "world": True,
            "world_scenes": list(self.scenes),
            "world_frames": self.frames,
        }


def _stored_source(run_dir: Path) -> DataSource | None:
    """The data of an earlier session of this run (run.json), so a resume sees the same snippets."""
    from mgdepth.safe_paths import read_json

    try:
        info = read_json(run_dir / RUN_FILE, "run file")
        if info.get("world"):
            return DataSource(
                run_dir / WORLD_DIR,
                True,
                tuple(int(n) for n in info["world_scenes"]),
                int(info["world_frames"]),
            )
        return DataSource(Path(info["data"]), False)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, OverflowError, MgdepthError):
        return None


def _data_source(args: argparse.Namespace, run_dir: Path) -> DataSource:
    if args.data is not None:
        if not Path(args.data).is_dir():
            raise MgdepthError(
                f"--data {args.data} is not a folder; prepare a dataset first (mgdepth prepare ...)."
            )
        return DataSource(Path(args.data), False)
    stored = _stored_source(run_dir) if args.resume else None
    if stored is not None:
        return stored
    return DataSource(run_dir / WORLD_DIR, True, _world_counts(args.world_scenes), args.world_frames)


def _write_run_files(run_dir: Path, cfg, args: argparse.Namespace, source: DataSource) -> None:
    import yaml

    from mgdepth.io import atomic_write_json, atomic_write_text

    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / CONFIG_FILE, yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    command = run_dir / COMMAND_FILE
    history = command.read_text(encoding="utf-8") if command.is_file() else ""
    atomic_write_text(command, history + _command_line(args) + "\n")
    atomic_write_json(run_dir / RUN_FILE, source.to_json())


# --------------------------------------------------------------------------- the command


def run(args: argparse.Namespace) -> int:
    if args.list_presets:
        print(list_presets())
        return 0
    if args.list_keys:
        print(list_keys())
        return 0
    from mgdepth.config import resolve_config

    if args.resume and args.out:
        raise MgdepthError(
            "give either --out RUN_DIR (a new run) or --resume RUN_DIR (continue one), not both."
        )
    if args.resume and (args.init_from or args.config):
        raise MgdepthError(
            "--resume continues a run with its own config and weights; drop --config/--init-from."
        )
    init_modules = _parse_modules(args.init_modules)
    if init_modules is not None and not args.init_from:
        raise MgdepthError("--init-modules needs --init-from CKPT.")
    from mgdepth.run_lock import run_folder_lock

    if args.resume:
        run_dir = Path(args.resume)
        if not run_dir.is_dir():
            raise MgdepthError(f"--resume {run_dir}: no such run folder.")
    else:
        if not args.out:
            raise MgdepthError(
                "--out RUN_DIR is required for a new run (or --resume RUN_DIR to continue one)."
            )
        cfg = resolve_config(args.config, args.overrides)
        run_dir = Path(args.out)
        _refuse_existing_run(run_dir)
    # A second train/demo on this folder is refused; under torchrun only rank 0 holds the lock.
    lock = run_folder_lock(run_dir, "train") if os.environ.get("RANK", "0") == "0" else nullcontext()
    with lock:
        if args.resume:
            cfg = _resume_config(run_dir, args.overrides)
        else:
            _refuse_existing_run(run_dir)  # again: another process may have started it meanwhile
        source = _data_source(args, run_dir)
        return _train(args, cfg, run_dir, source, init_modules)


def _refuse_existing_run(run_dir: Path) -> None:
    if _run_exists(run_dir):
        raise MgdepthError(
            f"{run_dir} already holds a run (checkpoints/ or metrics.jsonl); continue it with "
            f"--resume {run_dir}, or choose another --out."
        )


def _train(args, cfg, run_dir: Path, source: DataSource, init_modules) -> int:
    from mgdepth.train import ddp
    from mgdepth.train.loop import build_datasets, run_training

    ctx = ddp.init_distributed(cfg.device)
    try:
        data = source.path
        if source.world and ctx.is_main:
            from mgdepth.data.world import render_world_dataset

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
                progress=not args.no_progress,
            )
        ddp.barrier(ctx)
        train_set, val_set = build_datasets(cfg, data)
        if ctx.is_main:  # only once the data is known good: a bad --data must not rewrite run.json
            _write_run_files(run_dir, cfg, args, source)
        result = run_training(
            cfg,
            run_dir,
            train_set,
            val_set,
            resume=bool(args.resume),
            init_from=args.init_from,
            init_modules=init_modules,
            ctx=ctx,
            progress_bar=not args.no_progress,
        )
    finally:
        ddp.shutdown(ctx)
    if ctx.is_main:
        p = result.progress
        best = f"; best {p.best_metric_name}={p.best_metric:.5g} in {result.best}" if result.best else ""
        print(
            f"{result.stop_reason} at step {p.step} (epoch {p.epoch}): last checkpoint {result.last}{best}",
            file=sys.stderr,
        )
    return result.exit_code
