"""``mgdepth prepare cityscapes``: its options and run (the work is :mod:`mgdepth.data.cityscapes`'s)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from mgdepth.commands.paths import declare
from mgdepth.commands.prepare.options import add_size_arguments, report
from mgdepth.data.cityscapes import prepare_cityscapes
from mgdepth.data.preparers import VAL_FRACTION, check_out_size
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_FOLDER, OUTPUT_FOLDER


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument(
            "--root", required=True, type=Path, help="Cityscapes root (holds leftImg8bit_sequence/, camera/)"
        ),
        INPUT_FOLDER, root=True,
    )
    declare(
        parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)"),
        OUTPUT_FOLDER,
    )
    add_size_arguments(parser)
    parser.add_argument("--split", default="train", help="Cityscapes split folder to read (default train)")
    parser.add_argument(
        "--val-fraction", type=float, default=VAL_FRACTION, help="share of snippets for val.txt"
    )


def run(args: argparse.Namespace) -> int:
    if not re.fullmatch(r"[A-Za-z0-9_]+", args.split):
        raise MgdepthError(
            f"--split {args.split!r} must be a plain folder name such as train, val or train_extra."
        )
    out_hw = check_out_size(args.height, args.width)
    out = Path(args.out)
    summary, splits = prepare_cityscapes(
        Path(args.root), out, args.split, out_hw, args.image_ext, args.val_fraction
    )
    report(summary, out, splits)
    return 0


PREPARERS = [
    (
        "cityscapes",
        "Cityscapes leftImg8bit_sequence snippets -> prepared scenes (bonnet cropped)",
        add_arguments,
        run,
    )
]
