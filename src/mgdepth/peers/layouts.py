"""Where each mgdepth tensor sits in a peer's file: one name map per peer layout.

A map takes an mgdepth state-dict name (``encoder.layer1.0.conv1.weight`` of the DepthNet, say) and
returns the peer's name for the same tensor. The converters build the mgdepth networks a peer's model
needs, ask each map for the peer name of every tensor those networks hold, and so know exactly which
names and shapes the peer's file must have (:func:`expected_layout`): nothing is guessed from the file.

The peers' layouts (read from their code; tests/fixtures/peers/*.layout.json name the lines):

* encoders: torchvision's ``ResNet`` under a prefix (SC-SfMLearner and SC-Depth ``encoder.encoder.``,
  monodepth2 ``encoder.``); its ``fc.*`` classifier is in the files and unused;
* SC-SfMLearner's and monodepth2's ``DepthDecoder``: ``decoder.<n>`` of a ModuleList built level by level
  from 1/32 to 1/1, ``upconv(i, 0)`` then ``upconv(i, 1)`` (n = 0..9), then ``dispconv(s)`` (n = 10 + s);
  ``ConvBlock`` holds ``conv.conv``, ``Conv3x3`` holds ``conv``;
* SC-Depth's ``DepthDecoder``: ``upconvs0.<k>``, ``upconvs1.<k>``, ``dispconvs.<s>``;
* SC-SfMLearner's and monodepth2's ``PoseDecoder``: ``net.0`` (squeeze), ``net.1``..``net.3``;
  SC-Depth's: ``conv_squeeze``, ``convs_pose.0``..``convs_pose.2``.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import torch
from torch import nn

NameMap = Callable[[str], str]

# mgdepth's PoseResNet.pose_decoder is Sequential(conv, ReLU, conv, ReLU, conv, ReLU, conv).
_POSE_CONV_INDEX = {"0": 0, "2": 1, "4": 2, "6": 3}
_LEVEL = re.compile(r"^(iconvs|upconvs|disp_heads)\.(\d+)\.(weight|bias)$")
_POSE = re.compile(r"^pose_decoder\.(\d+)\.(weight|bias)$")


def _depth_decoder_monodepth2(name: str) -> str:
    """iconvs[k] = upconv(4-k, 0), upconvs[k] = upconv(4-k, 1), disp_heads[s] = dispconv(s)."""
    kind, index, param = _LEVEL.match(name).groups()
    k = int(index)
    if kind == "disp_heads":
        return f"{10 + k}.conv.{param}"
    return f"{2 * k + (kind == 'upconvs')}.conv.conv.{param}"


def _depth_decoder_sc_depth(name: str) -> str:
    kind, index, param = _LEVEL.match(name).groups()
    if kind == "disp_heads":
        return f"dispconvs.{index}.conv.{param}"
    return f"{'upconvs1' if kind == 'upconvs' else 'upconvs0'}.{index}.conv.conv.{param}"


def depth_map(encoder_prefix: str, decoder_prefix: str, decoder: str) -> NameMap:
    """The DepthNet's map: ``decoder`` is ``monodepth2`` (SC-SfMLearner's and monodepth2's ModuleList)
    or ``sc-depth``."""
    decode = _depth_decoder_monodepth2 if decoder == "monodepth2" else _depth_decoder_sc_depth

    def peer_name(name: str) -> str:
        if name.startswith("encoder."):
            return encoder_prefix + name[len("encoder."):]
        return decoder_prefix + decode(name)

    return peer_name


def pose_map(encoder_prefix: str, decoder_prefix: str, decoder: str) -> NameMap:
    """The resnet18 PoseNet's map: ``decoder`` is ``monodepth2`` (``net.<n>``) or ``sc-depth``."""

    def peer_name(name: str) -> str:
        if name.startswith("encoder."):
            return encoder_prefix + name[len("encoder."):]
        index, param = _POSE.match(name).groups()
        n = _POSE_CONV_INDEX[index]  # 0 squeeze, 1..3 the pose convolutions
        if decoder == "monodepth2":
            return f"{decoder_prefix}net.{n}.{param}"
        return decoder_prefix + (f"conv_squeeze.{param}" if n == 0 else f"convs_pose.{n - 1}.{param}")

    return peer_name


def encoder_map(prefix: str = "") -> NameMap:
    """A bare ResNet encoder (torchvision's files: no prefix)."""
    return lambda name: prefix + name


def expected_layout(module: nn.Module, peer_name: NameMap) -> dict[str, tuple[str, tuple[int, ...]]]:
    """peer name -> (mgdepth name, shape) for every tensor of ``module``."""
    return {peer_name(k): (k, tuple(v.shape)) for k, v in module.state_dict().items()}


Layout = dict[str, tuple[str, tuple[int, ...]]]  # peer name -> (mgdepth name, shape)


def take(state: dict[str, torch.Tensor], layout: Layout) -> dict[str, torch.Tensor]:
    """The mgdepth state dict of the peer tensors ``layout`` names (checked beforehand)."""
    return {mg: state[peer].detach().clone().contiguous() for peer, (mg, _) in layout.items()}
