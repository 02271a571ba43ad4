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
import shlex
import sys
from pathlib import Path

from mgdepth.commands.paths import MAX_MODEL_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, INPUT_FILE, INPUT_FOLDER, MAX_CONFIG_BYTES, OUTPUT_FOLDER

NAME = "train"
HELP = "train DepthNet, PoseNet/MaskNet and the discriminator (Masked GAN) into a run folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config overrides, e.g. height=64 width=224 batch_size=8 (see --list-keys)",
    )
    declare(
        parser.add_argument(
            "--config",
            metavar="PRESET|FILE",
            help="a preset name (see --list-presets) or a YAML/JSON file; default: the paper's model",
        ),
        INPUT_FILE, max_bytes=MAX_CONFIG_BYTES, fmt="text", skip="names",
    )
    declare(
        parser.add_argument(
            "--data",
            metavar="DIR",
            help="prepared dataset (mgdepth prepare ...); default: render the built-in world into "
            "RUN_DIR/world_data",
        ),
        INPUT_FOLDER,
    )
    declare(
        parser.add_argument("--out", metavar="RUN_DIR", help="new run folder (must not hold a run already)"),
        OUTPUT_FOLDER,
    )
    declare(
        parser.add_argument(
            "--resume",
            metavar="RUN_DIR",
            help="continue the run in RUN_DIR exactly where it stopped (overrides still apply)",
        ),
        INPUT_FOLDER,
    )
    declare(
        parser.add_argument(
            "--init-from",
            metavar="CKPT",
            help="fine-tune the weights of a checkpoint or run folder (e.g. Cityscapes pre-training, then "
            "KITTI fine-tuning), by default at the lr its run ended with after a warm-up: keys finetune_lr, "
            "finetune_warmup_steps, finetune_optimizer_state (docs/training.md)",
        ),
        INPUT_ANY, max_bytes=MAX_MODEL_BYTES, fmt="safetensors",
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


def list_keys() -> str:
    """Every config key with its type, default and help text (mgdepth.config's field metadata): the
    paper's keys, then the variants that are not in the paper, each with whose recipe it is."""
    import dataclasses

    from mgdepth.config import Config, key_help, key_variant

    fields = dataclasses.fields(Config)
    width = max(len(f.name) for f in fields)

    def row(f, note: str) -> str:
        return f"{f.name:<{width}}  {f.type:<5}  {f.default!r:<10}  {note}".rstrip()

    paper = [row(f, key_help(f.name)) for f in fields if not key_variant(f.name)]
    variants = [row(f, f"{key_help(f.name)} [{key_variant(f.name)}]") for f in fields if key_variant(f.name)]
    variants_head = "# variants: switches not in the paper; their defaults are the paper's (docs/training.md)"
    return "\n".join(["# the paper's model, its training and the run", *paper, "", variants_head, *variants])


def list_presets() -> str:
    from mgdepth.config import PRESETS, TABLE1_PRESETS

    lines = []
    for name, values in PRESETS.items():
        shown = " ".join(f"{k}={v}" for k, v in values.items()) or "(the defaults: the full model)"
        tag = "  [Table 1]" if name in TABLE1_PRESETS else ""
        lines.append(f"{name:<22} {shown}{tag}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- run folder


def _parse_modules(text: str | None) -> list[str] | None:
    if text is None:
        return None
    from mgdepth.checkpoint import MODULE_NAMES

    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in MODULE_NAMES]
    if bad or not names:
        raise MgdepthError(
            f"--init-modules {text!r}: choose a comma-separated subset of {','.join(MODULE_NAMES)}."
        )
    return names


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


# --------------------------------------------------------------------------- the command


def run(args: argparse.Namespace) -> int:
    if args.list_presets:
        print(list_presets())
        return 0
    if args.list_keys:
        print(list_keys())
        return 0
    from mgdepth.commands.paths import check_config_paths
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
    from mgdepth.train.session import train_run

    cfg = None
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
        check_config_paths(cfg)  # the ImageNet files a key names, through the same door as the options
        run_dir = Path(args.out)
    result = train_run(
        run_dir,
        _command_line(args),
        cfg,
        overrides=args.overrides,
        data=args.data,
        world_scenes=args.world_scenes,
        world_frames=args.world_frames,
        init_from=args.init_from,
        init_modules=init_modules,
        progress=not args.no_progress,
    )
    return result.exit_code
