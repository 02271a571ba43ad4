"""Options and messages the ``mgdepth prepare`` kinds share."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_size_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--height", type=int, default=128, help="output frame height (default 128)")
    parser.add_argument("--width", type=int, default=416, help="output frame width (default 416)")
    parser.add_argument("--image-ext", choices=("png", "jpg"), default="png", help="output image format")


def report(summary: dict, out_dir: Path, splits: dict[str, list[str]]) -> None:
    """The last line of a preparer: scenes written and skipped, and the split sizes."""
    sizes = ", ".join(f"{k} {len(v)}" for k, v in splits.items())
    print(
        f"wrote {len(summary['written'])} scene(s), skipped {len(summary['skipped'])} already complete, "
        f"to {out_dir} (scenes: {sizes})"
    )
