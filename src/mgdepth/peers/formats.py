"""One entry for every peer format: which converter reads which files."""

from __future__ import annotations

from pathlib import Path

from mgdepth.errors import MgdepthError
from mgdepth.peers import monodepth2, sc_depth, sc_sfmlearner
from mgdepth.peers.convert import PEERS, Converted


def convert_peer(peer: str, depth: Path | None = None, pose: Path | None = None,
                 model_dir: Path | None = None, ckpt: Path | None = None, height: int | None = None,
                 width: int | None = None) -> Converted:
    """``peer`` is one of :data:`mgdepth.peers.convert.PEERS`; the files are that peer's. ``height`` and
    ``width`` are given together or not at all (then the peer's file, or its default, says)."""
    for option, value in (("--height", height), ("--width", width)):
        if value is not None and (value < 32 or value % 32):
            raise MgdepthError(f"{option} {value} is not a positive multiple of 32 (the ResNet's stride); "
                               f"{option} must be one, e.g. {max(32, (value + 16) // 32 * 32)}.")
    if (height is None) != (width is None):
        raise MgdepthError("give both --height and --width of the model, or neither (the peer's file or its "
                           "default size says).")
    if peer == "sc-sfmlearner":
        return sc_sfmlearner.convert(depth, pose, height, width)
    if peer == "monodepth2":
        return monodepth2.convert(model_dir, height, width)
    if peer == "sc-depth":
        return sc_depth.convert(ckpt, height, width)
    raise MgdepthError(f"unknown peer {peer!r}; choose {', '.join(PEERS)}")
