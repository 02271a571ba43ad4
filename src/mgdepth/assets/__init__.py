"""Files shipped inside the package: the model trained on the built-in world.

``world_r18_64x224/`` is a checkpoint folder (safetensors weights + manifest, no training state) of a
``mgdepth train --config cpu-small`` run on the built-in world at 224x64. :func:`shipped_checkpoint`
is the one place that knows where it lies.
"""

from __future__ import annotations

from pathlib import Path

from mgdepth.checkpoint import read_manifest
from mgdepth.errors import MgdepthError

SHIPPED_MODEL = "world_r18_64x224"
ASSETS_DIR = Path(__file__).resolve().parent


def shipped_checkpoint() -> Path:
    """The shipped model's checkpoint folder; :class:`MgdepthError` if it is missing or incomplete."""
    folder = ASSETS_DIR / SHIPPED_MODEL
    if read_manifest(folder) is None:
        state = "is incomplete (no valid manifest.json)" if folder.is_dir() else "is missing"
        raise MgdepthError(
            f"the shipped model {folder} {state}: this installation lacks the packaged weights. "
            "Reinstall mgdepth from a complete checkout, pass --checkpoint CKPT, or train a model "
            "from scratch with --from-scratch."
        )
    return folder


__all__ = ["ASSETS_DIR", "SHIPPED_MODEL", "shipped_checkpoint"]
