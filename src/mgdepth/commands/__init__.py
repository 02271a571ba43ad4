"""One module per ``mgdepth`` sub-command (see ``mgdepth.cli``), and the options several share."""

from __future__ import annotations

import argparse
from pathlib import Path

from mgdepth.commands.paths import MAX_MODEL_BYTES, declare
from mgdepth.safe_paths import INPUT_ANY


def add_checkpoint_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--checkpoint`` of the commands that run a trained model; :func:`checkpoint_or_shipped`
    turns its default into the shipped model."""
    declare(
        parser.add_argument(
            "--checkpoint",
            default=None,
            type=Path,
            help="run folder (best, else last checkpoint), checkpoint folder or .safetensors (default: the "
            "shipped model, trained on the built-in world at 224x64: docs/shipped_model.md)",
        ),
        INPUT_ANY, max_bytes=MAX_MODEL_BYTES, fmt="safetensors",
    )


def checkpoint_or_shipped(checkpoint: Path | None) -> Path:
    """``--checkpoint`` as given, or the shipped model's folder when it was left out."""
    if checkpoint is not None:
        return checkpoint
    from mgdepth.assets import shipped_checkpoint

    return shipped_checkpoint()


def warn_if_shipped(checkpoint: Path, what: str) -> None:
    """A warning on the ``mgdepth`` logger when ``checkpoint`` is the shipped model, which only ever saw
    the synthetic world: on real photos its output is not a real depth (or trajectory)."""
    import logging

    from mgdepth.assets import ASSETS_DIR, SHIPPED_MODEL

    try:
        shipped = Path(checkpoint).resolve() == (ASSETS_DIR / SHIPPED_MODEL).resolve()
    except OSError:
        return
    if shipped:
        logging.getLogger("mgdepth.commands").warning(
            f"warning: the shipped model was trained only on mgdepth's synthetic world "
            f"(docs/shipped_model.md); on real photos its {what} is not meaningful. Train on your own "
            "footage (mgdepth prepare, mgdepth train) and pass --checkpoint RUN."
        )


def add_refine_steps_argument(parser: argparse.ArgumentParser) -> None:
    """``--refine-steps`` of the commands that evaluate a trajectory (demo, report)."""
    from mgdepth.defaults import REFINE_STEPS

    parser.add_argument(
        "--refine-steps",
        type=int,
        default=REFINE_STEPS,
        metavar="N",
        help="also evaluate PoseNet's poses after N steps of photometric refinement against the "
        f"model's depth (not in the paper; default {REFINE_STEPS}, 0 = PoseNet only)",
    )
