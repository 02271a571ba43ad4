"""`mgdepth ablate`: the paper's Table 1 on your data, every preset for the same budget."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from mgdepth.commands.paths import declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_FOLDER, OUTPUT_FOLDER

NAME = "ablate"
HELP = "train the Table 1 presets for a fixed step budget and print a Table-1-style depth table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--data",
            type=Path,
            help="prepared dataset with depth/*.npy ground truth; "
            "default: render the built-in world into OUT/world_data",
        ),
        INPUT_FOLDER,
    )
    declare(
        parser.add_argument(
            "--out", type=Path, required=True, help="folder for one run per preset and the table"
        ),
        OUTPUT_FOLDER,
    )
    parser.add_argument("--presets", nargs="+", help="default: every Table 1 row")
    parser.add_argument("--steps", type=int, default=300, help="training steps per preset (default 300)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--world-frames", type=int, default=60, help="frames per world scene (default 60)")
    parser.add_argument(
        "--no-progress", action="store_true", help="hide the per-preset lines and progress bars"
    )
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides for every preset")


def run(args: argparse.Namespace) -> int:
    from mgdepth.config import resolve_config
    from mgdepth.errors import MgdepthError
    from mgdepth.run_lock import run_folder_lock

    if args.steps < 1:
        raise MgdepthError(f"--steps must be at least 1, got {args.steps}")
    base = resolve_config(None, args.overrides)
    if args.data is not None and not args.data.is_dir():
        raise MgdepthError(
            f"--data {args.data} is not a folder; prepare a dataset first (mgdepth prepare ...)."
        )
    with run_folder_lock(args.out, "ablate"):  # a second ablate on this folder is refused
        return _ablate(args, base)


def _ablate(args: argparse.Namespace, base) -> int:
    from mgdepth.train.ablation import run_ablation, write_outputs

    data = args.data
    if data is None:
        from mgdepth.data.world import render_world_dataset

        data = render_world_dataset(
            args.out / "world_data",
            height=base.height,
            width=base.width,
            train_scenes=4,
            val_scenes=1,
            test_scenes=1,
            frames_per_scene=args.world_frames,
            seed=0,
        )
    elif not data.is_dir():
        raise MgdepthError(f"--data {data} is not a folder; prepare a dataset first (mgdepth prepare ...).")
    rows = run_ablation(
        data, args.out, args.presets, args.steps, args.overrides, args.device, progress=not args.no_progress
    )
    command = "mgdepth " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    table = write_outputs(rows, args.out, f"{base.width}x{base.height}", command)
    print(table)
    print(f"wrote {args.out / 'ablation.md'} and {args.out / 'ablation.json'}")
    return 0
