"""A peer's trained model as an ordinary mgdepth checkpoint folder.

Each peer module (``sc_sfmlearner``, ``monodepth2``, ``sc_depth``) reads the peer's files with
:mod:`mgdepth.peers.reader`, builds the mgdepth networks of the peer's architecture from a
:class:`~mgdepth.config.Config` (the architecture keys say which layers; docs/peer_models.md), checks the
file against the names and shapes those networks need and returns a :class:`Converted`.
:func:`write_converted` saves it like any checkpoint (safetensors + manifest); the config stored in it
records the architecture, the input normalisation, the disparity range and how inference resizes a
photo, and the ``origin`` record says where the weights came from and what the peer's outputs mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from mgdepth.checkpoint import MANIFEST_FILE, STATE_FILE, WEIGHTS_FILE, Progress, file_sha256, save_checkpoint
from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.networks import Networks, build_networks
from mgdepth.peers.layouts import NameMap, expected_layout, take
from mgdepth.peers.reader import check_finite, check_keys

PEERS = ("sc-sfmlearner", "monodepth2", "sc-depth")
# What every peer's model has (docs/peer_models.md): a DepthNet with SC-SfMLearner's decoder at its full
# widths and reflection padding on (x - 0.45) / 0.225 input, a ResNet-18 PoseNet, no MaskNet and no
# discriminator; the peer modules add what differs.
PEER_LAYERS: dict[str, Any] = dict(
    depth_decoder="sc-sfmlearner", depth_decoder_widths="full", depth_padding="reflect",
    depth_input_norm="sc", pose_encoder="resnet18", use_mask=False, use_gan=False, mask_processing="none",
    num_scales=4, sequence_length=3,
)


def peer_config(**specific: Any) -> Config:
    """A converted model's config: :data:`PEER_LAYERS` and the peer's own keys."""
    return Config(**{**PEER_LAYERS, **specific})


@dataclass
class Converted:
    """What a converter returns: the config, the networks holding the peer's weights, the networks the
    peer's files held (``depth``, ``pose``) and the origin record."""

    config: Config
    nets: Networks
    networks: tuple[str, ...]
    origin: dict[str, Any] = field(default_factory=dict)


def load_into(module: torch.nn.Module, state: dict[str, torch.Tensor], peer_name: NameMap, path: Path,
              peer: str, what: str, extra_ok: tuple[str, ...] = ()) -> None:
    """Check ``state`` (the peer's tensors) against the names and shapes ``module`` needs under
    ``peer_name``, refuse NaN/Inf, and load it. Peer tensors outside the map are unexpected unless they
    start with one of ``extra_ok`` (e.g. torchvision's unused ``fc.``)."""
    layout = expected_layout(module, peer_name)
    expected = {peer: shape for peer, (_, shape) in layout.items()}
    spare = [k for k in state if k not in expected and k.startswith(extra_ok)]
    check_keys(expected, {k: v for k, v in state.items() if k not in spare}, path, peer, what=what)
    check_finite({k: state[k] for k in expected}, path, what=what)
    module.load_state_dict(take(state, layout), strict=True)


def part_of(**modules: torch.nn.Module) -> torch.nn.Module:
    """One module holding ``modules`` under their names: the part of a network one peer file holds
    (monodepth2 keeps the encoder and the decoder in two files)."""
    view = torch.nn.Module()
    for name, module in modules.items():
        view.add_module(name, module)
    return view


def build(cfg: Config) -> Networks:
    """The networks of a converted config (validated), in eval mode."""
    return build_networks(cfg.validate()).eval()


def file_record(path: Path, holds: str) -> dict[str, Any]:
    return {"file": path.name, "holds": holds, "bytes": path.stat().st_size, "sha256": file_sha256(path)}


def check_out(out: str | Path) -> Path:
    """``out`` if a checkpoint may be written there: a new path, an empty folder or a checkpoint folder
    (replaced). Any other existing path is refused: the swap that publishes a checkpoint deletes the
    folder it replaces, and with it every file the user kept there."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise MgdepthError(f"--out {out} exists and is not a folder; choose a new checkpoint folder.")
    if out.is_dir():
        own = (WEIGHTS_FILE, STATE_FILE, MANIFEST_FILE)
        foreign = sorted(p.name for p in out.iterdir() if p.name not in own)
        if foreign:
            raise MgdepthError(
                f"--out {out} is a folder that is not a checkpoint (it holds {', '.join(foreign[:5])}"
                f"{' and more' if len(foreign) > 5 else ''}); writing the checkpoint would replace it and "
                "delete those files. Choose a new checkpoint folder."
            )
    return out


def write_converted(converted: Converted, out: str | Path) -> Path:
    """Save ``converted`` as a checkpoint folder at ``out`` (atomic, like a training checkpoint): a new
    folder, or one that :func:`check_out` allows to be replaced."""
    out = check_out(out)
    origin = dict(converted.origin, networks=list(converted.networks))
    return save_checkpoint(out, converted.nets, converted.config, Progress(), origin=origin,
                           networks=list(converted.networks))


def describe(converted: Converted) -> str:
    """One paragraph for the terminal: what was converted from what."""
    cfg = converted.config
    files = ", ".join(f["file"] for f in converted.origin.get("files", []))
    return (
        f"{converted.origin.get('peer', '?')} ({files}): {' and '.join(converted.networks)}; "
        f"DepthNet {cfg.depth_encoder} at {cfg.width}x{cfg.height}, photos resized by {cfg.input_resize}"
    )
