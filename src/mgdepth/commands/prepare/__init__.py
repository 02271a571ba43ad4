"""`mgdepth prepare KIND ...`: turn a dataset or video into the prepared format.

Each module of this package defines ``PREPARERS``: a list of
``(kind, help, add_arguments(parser), run(args) -> int)``; the modules are listed here. The work itself
is plain functions of the data modules (:mod:`mgdepth.data.kitti`, :mod:`mgdepth.data.video`, ...).
"""

from __future__ import annotations

import argparse
import importlib

NAME = "prepare"
HELP = "prepare a dataset (KITTI raw/odometry, Cityscapes, a video, the built-in world) for training"

PREPARER_MODULES: list[str] = [
    "mgdepth.commands.prepare.video",
    "mgdepth.commands.prepare.kitti",
    "mgdepth.commands.prepare.cityscapes",
    "mgdepth.commands.prepare.world",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="kind", metavar="KIND", required=True)
    for name in PREPARER_MODULES:
        module = importlib.import_module(name)
        for kind, help_text, add_args, run_fn in module.PREPARERS:
            p = sub.add_parser(kind, help=help_text, description=help_text)
            add_args(p)
            p.set_defaults(_prepare=run_fn)


def run(args: argparse.Namespace) -> int:
    return int(args._prepare(args) or 0)
