"""ImageNet initialisation of the ResNet encoders from a torchvision state-dict file the user has.

SC-SfMLearner and monodepth2 start their encoders from torchvision's ImageNet weights
(``resnet18-f37072fd.pth``, ``resnet50-0676ba61.pth`` or older ``resnet50-19c8e357.pth``). mgdepth's
:class:`~mgdepth.networks.resnet.ResNetEncoder` uses torchvision's tensor names (``conv1``, ``bn1``,
``layer1.0.conv1``, ..., ``downsample.0/1``), so such a file loads name for name once its classifier
(``fc.*``) is dropped. The file is read with :func:`mgdepth.peers.reader.read_peer_file` (never
unpickled freely), checked against the encoder's names and shapes, and refused with one paragraph
naming the file and the mismatch (a ResNet-50 file for a ResNet-18 encoder, a file that holds no ResNet,
NaN/Inf weights). Very old torchvision files lack the BatchNorm ``num_batches_tracked`` counters; they
start at 0.

The resnet18 PoseNet's first convolution reads a stacked pair (6 channels): ``num_images=2`` widens
ImageNet's ``conv1.weight`` as monodepth2's ``resnet_multiimage_input`` does, the 3-channel kernel
repeated once per image and divided by their number, so a pair of equal images gives ImageNet's
response to one.

Config keys (docs/method.md): ``depth_encoder_init=FILE`` (the DepthNet must then see ImageNet-normalised
input, ``depth_input_norm=imagenet``, checked by :meth:`Config.validate`) and ``pose_encoder_init=FILE``
(the resnet18 PoseNet, which normalises its pairs with (x - 0.45) / 0.225 as monodepth2 does with the same
ImageNet weights). :func:`init_encoders` applies both to freshly built networks.
"""

from __future__ import annotations

from pathlib import Path

import torch

from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.networks import Networks, PoseResNet
from mgdepth.networks.resnet import ENCODER_SPECS, ResNetEncoder
from mgdepth.peers.reader import check_finite, check_keys, read_peer_file, state_dict_of
from mgdepth.safe_paths import PathLike

PEER = "torchvision ImageNet ResNet"
FILE_NAMES = {"resnet18": "resnet18-f37072fd.pth", "resnet50": "resnet50-0676ba61.pth"}
# torchvision's ResNets by their blocks per stage (layer1..layer4); the files say which one they are.
TORCHVISION_RESNETS = {
    ("basic", (2, 2, 2, 2)): "resnet18",
    ("basic", (3, 4, 6, 3)): "resnet34",
    ("bottleneck", (3, 4, 6, 3)): "resnet50",
    ("bottleneck", (3, 4, 23, 3)): "resnet101",
    ("bottleneck", (3, 8, 36, 3)): "resnet152",
}
_COUNTER = "num_batches_tracked"


def _encoder_shapes(encoder: str, in_channels: int) -> dict[str, tuple[int, ...]]:
    """Name -> shape of mgdepth's ResNetEncoder (built on the meta device: no memory, no init cost)."""
    with torch.device("meta"):
        module = ResNetEncoder(encoder, in_channels=in_channels)
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


def which_resnet(state: dict[str, torch.Tensor]) -> str | None:
    """The torchvision ResNet a state dict is (``resnet18`` ... ``resnet152``), from its block names;
    None when it holds no torchvision ResNet at its top level."""
    if "conv1.weight" not in state or "layer1.0.conv1.weight" not in state:
        return None
    kind = "bottleneck" if "layer1.0.conv3.weight" in state else "basic"
    blocks = tuple(
        len({k.split(".")[1] for k in state if k.startswith(f"layer{n}.")}) for n in range(1, 5)
    )
    return TORCHVISION_RESNETS.get((kind, blocks), f"a ResNet with {blocks} {kind} blocks")


def _nested_resnet(state: dict[str, torch.Tensor]) -> str | None:
    """The prefix under which a whole model holds a ResNet (``encoder.encoder.`` of SC-SfMLearner's
    DispResNet, ``encoder.`` of monodepth2's encoder.pth), or None."""
    for key in state:
        if key.endswith("layer1.0.conv1.weight") and key != "layer1.0.conv1.weight":
            return key[: -len("layer1.0.conv1.weight")]
    return None


def imagenet_encoder_state(path: PathLike, encoder: str, num_images: int = 1,
                           what: str = "ImageNet encoder file") -> dict[str, torch.Tensor]:
    """mgdepth's ResNetEncoder state dict (``encoder`` ``resnet18`` or ``resnet50``, reading
    ``3 * num_images`` channels) from torchvision's ImageNet state-dict file at ``path``.

    The file is read without running code, its classifier ``fc.*`` dropped, the rest checked name for
    name and shape for shape, NaN/Inf refused; missing ``num_batches_tracked`` counters (old files)
    start at 0. For ``num_images`` > 1, ``conv1.weight`` becomes ``cat([w] * n, 1) / n``
    (monodepth2's ``resnet_multiimage_input``). ``what`` names the file in messages
    (``"depth_encoder_init"``)."""
    if encoder not in ENCODER_SPECS:
        raise MgdepthError(f"unknown encoder {encoder!r} for {what}; choose one of {sorted(ENCODER_SPECS)}")
    if num_images < 1:
        raise MgdepthError(f"num_images={num_images} for {what} is invalid; use 1 or more")
    path = Path(path)
    state = state_dict_of(read_peer_file(path, what), path, what)
    found = which_resnet(state)
    wanted = f"torchvision's {encoder} ({FILE_NAMES.get(encoder, encoder + '-*.pth')})"
    if found is None:
        nested = _nested_resnet(state)
        hint = (
            f" It holds a whole model with a ResNet under {nested!r} (a peer's trained network?): convert "
            "it with `mgdepth convert` and start from it with --init-from instead." if nested else ""
        )
        heads = sorted({k.split(".", 1)[0] for k in state})
        shown = ", ".join(heads[:10]) + (f" and {len(heads) - 10} more" if len(heads) > 10 else "")
        raise MgdepthError(
            f"{what} {path} holds no torchvision ResNet state dict ({len(state)} tensors under {shown}; no "
            f"conv1.weight and layer1.0.* at its top level); expected {wanted}, the ImageNet file "
            f"torchvision downloads.{hint}"
        )
    if found != encoder:
        change = (f"set depth_encoder={found}" if what == "depth_encoder_init" and found in ENCODER_SPECS
                  else "use an encoder of the file's kind")
        raise MgdepthError(
            f"{what} {path} is torchvision's {found}, but the encoder it should initialise is a {encoder}: "
            f"give {wanted}, or {change}."
        )
    body = {k: v for k, v in state.items() if not k.startswith("fc.")}
    expected = _encoder_shapes(encoder, 3)
    counters = [k for k in expected if k.endswith(_COUNTER)]
    check_keys(expected, body, path, PEER, what=what, optional=counters)
    check_finite(body, path, what=what)
    out = {}
    for name, shape in expected.items():
        tensor = body.get(name)
        if tensor is None:  # an old file without BatchNorm counters
            tensor = torch.zeros(shape, dtype=torch.int64)
        out[name] = tensor.detach().clone().contiguous()
    if num_images > 1:
        weight = out["conv1.weight"]
        out["conv1.weight"] = torch.cat([weight] * num_images, 1) / num_images
    return out


def init_encoders(nets: Networks, cfg: Config) -> list[str]:
    """Load ``cfg.depth_encoder_init`` into the DepthNet's encoder and ``cfg.pose_encoder_init`` into the
    resnet18 PoseNet's (conv1 widened to the pair). Returns one line per encoder initialised (for the
    run's log); nothing happens when both keys are empty."""
    lines = []
    if cfg.depth_encoder_init:
        if cfg.depth_input_norm != "imagenet":  # also refused by Config.validate
            raise MgdepthError(
                f"depth_encoder_init={cfg.depth_encoder_init} needs depth_input_norm=imagenet (ImageNet "
                f"weights expect ImageNet-normalised images); this config has "
                f"depth_input_norm={cfg.depth_input_norm}."
            )
        encoder = nets.depth.encoder
        state = imagenet_encoder_state(cfg.depth_encoder_init, cfg.depth_encoder, what="depth_encoder_init")
        encoder.load_state_dict(state, strict=True)
        lines.append(
            f"depth encoder initialised from {cfg.depth_encoder_init} (ImageNet, torchvision layout)"
        )
    if cfg.pose_encoder_init:
        if not isinstance(nets.pose, PoseResNet):
            raise MgdepthError(
                f"pose_encoder_init={cfg.pose_encoder_init} initialises the resnet18 PoseNet's encoder; this "
                f"config has pose_encoder={cfg.pose_encoder}: set pose_encoder=resnet18 or drop the key."
            )
        encoder = nets.pose.encoder
        images = encoder.conv1.weight.shape[1] // 3
        state = imagenet_encoder_state(cfg.pose_encoder_init, "resnet18", num_images=images,
                                       what="pose_encoder_init")
        encoder.load_state_dict(state, strict=True)
        lines.append(
            f"pose encoder initialised from {cfg.pose_encoder_init} (ImageNet, torchvision layout; conv1 "
            f"widened to {images} images as monodepth2 does)"
        )
    return lines
