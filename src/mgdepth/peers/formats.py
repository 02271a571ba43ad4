"""One entry for every peer format: which converter reads which files."""

from __future__ import annotations

from pathlib import Path

from mgdepth.errors import MgdepthError
from mgdepth.peers import monodepth2, sc_depth, sc_sfmlearner
from mgdepth.peers.convert import PEERS, Converted


def convert_peer(peer: str, depth: Path | None = None, pose: Path | None = None,
                 model_dir: Path | None = None, ckpt: Path | None = None, height: int | None = None,
                 width: int | None = None) -> Converted:
    """``peer`` is one of :data:`mgdepth.peers.convert.PEERS`; the files are that peer's."""
    if any(v is not None and (v < 32 or v % 32) for v in (height, width)):
        raise MgdepthError(f"--height/--width must be positive multiples of 32 (the ResNet's stride); "
                           f"got {height}x{width}.")
    if peer == "sc-sfmlearner":
        return sc_sfmlearner.convert(depth, pose, height, width)
    if peer == "monodepth2":
        return monodepth2.convert(model_dir, height, width)
    if peer == "sc-depth":
        return sc_depth.convert(ckpt, height, width)
    raise MgdepthError(f"unknown peer {peer!r}; choose {', '.join(PEERS)}")
