"""DepthNet: DispResNet (the paper's Sec. IV-A names GeoNet's, Yin & Shi 2018), two decoders.

A ResNet encoder (torchvision layout: features at 1/2 ... 1/32) and one of two skip-connected decoders
(``decoder``; docs/networks.md):

* ``geonet``: GeoNet's ``disp_net_res50`` decoder (``geonet_nets.py`` ``build_resnet50``). Each level
  upsamples x2 (nearest) and convolves (``upconv``), concatenates the encoder skip of the new resolution
  and, from 1/4 on, the coarser level's disparity upsampled x2 (nearest), and convolves again
  (``iconv``); 3x3 convolutions with batch norm and ReLU; widths 512, 256, 128, 64, 32, 16 from 1/32
  to 1/1; disparities at 1/8, 1/4, 1/2 and 1/1 (all four are computed: each feeds the next).
* ``sc-sfmlearner``: SC-SfMLearner's ``DispResNet`` decoder (monodepth2's ``DepthDecoder``): each level
  convolves at the coarse resolution, upsamples, concatenates the skip and convolves again (ELU, no batch
  norm); coarser disparities do not feed finer levels. The peers' own layers are options, so that their
  trained models run here exactly (docs/peer_models.md): ``widths`` (``full``: their 16-256, where the
  shipped ResNet-18 halves them), ``padding`` (``reflect``: their 3x3 convolutions pad by reflection),
  ``upsample`` (``bilinear``: SC-Depth's decoder) and ``input_norm`` (``sc``: (x - 0.45) / 0.225, what
  they were trained with; ``imagenet``: torchvision's ImageNet statistics).

Disparity = (max_disparity - 0.01) * sigmoid(x) + 0.01; the default max_disparity 10.01 is
SC-SfMLearner's (alpha 10, beta 0.01); GeoNet's ResNet-50 uses 5.01 (DISP_SCALING_RESNET50 = 5).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from mgdepth.errors import MgdepthError
from mgdepth.networks.resnet import ResNetEncoder, check_image_batch

DISP_SCALING = 10.0  # SC-SfMLearner's alpha (GeoNet's VGG DISP_SCALING); GeoNet's ResNet-50 uses 5
MIN_DISP = 0.01
MAX_SCALES = 4
DECODERS = ("geonet", "sc-sfmlearner")
# GeoNet's iconv widths, finest (1/1) first, to 1/32.
GEONET_CHANNELS = (16, 32, 64, 128, 256, 512)

# ImageNet statistics: the usual input normalisation for ResNet encoders.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Input normalisations (mean, std per channel) on images in [0, 1]: torchvision's ImageNet statistics;
# SC-SfMLearner's, monodepth2's and SC-Depth's (x - 0.45) / 0.225; none.
INPUT_NORMS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "imagenet": (IMAGENET_MEAN, IMAGENET_STD),
    "sc": ((0.45,) * 3, (0.225,) * 3),
    "none": ((0.0,) * 3, (1.0,) * 3),
}
PADDINGS = ("zeros", "reflect")
UPSAMPLES = ("nearest", "bilinear")

# Decoder widths, finest level first. ResNet-50 uses the monodepth2 / SC-SfMLearner widths. The ResNet-18
# variant (for small machines) halves every level except the finest one: the decoder then costs
# 1.3 instead of 3.1 GFLOPs per 416x128 image, which is what makes CPU inference reach its target
# (docs/networks.md lists the measured trade-off).
DECODER_CHANNELS: dict[str, tuple[int, int, int, int, int]] = {
    "resnet50": (16, 32, 64, 128, 256),
    "resnet18": (16, 16, 32, 64, 128),
}


def conv3x3(cin: int, cout: int, padding: str = "zeros") -> nn.Conv2d:
    """3x3, stride 1, bias; ``padding="reflect"`` is the peers' ``Conv3x3(use_refl=True)``
    (ReflectionPad2d(1) then an unpadded convolution: the same numbers, the same tensor names)."""
    return nn.Conv2d(cin, cout, 3, padding=1, padding_mode=padding)


def _choice(value: str, allowed, what: str) -> str:
    if value not in allowed:
        raise MgdepthError(f"unknown DispResNet {what} {value!r}; choose {' or '.join(allowed)}")
    return value


def resolve_decoder(decoder: str, encoder: str) -> str:
    """``auto`` is GeoNet's decoder on ResNet-50 (the paper's DepthNet) and SC-SfMLearner's on ResNet-18
    (the small-machine variant, the shipped model's)."""
    if decoder == "auto":
        return "geonet" if encoder == "resnet50" else "sc-sfmlearner"
    if decoder not in DECODERS:
        raise MgdepthError(f"unknown depth decoder {decoder!r}; choose auto, {' or '.join(DECODERS)}")
    return decoder


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    """GeoNet's ``conv`` (slim.conv2d under its batch-norm arg_scope: no bias, BN, ReLU), 3x3 stride 1."""
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True))


class GeoNetDecoder(nn.Module):
    """GeoNet's ``build_resnet50`` decoder on a torchvision-layout encoder (skips at 1/2 ... 1/32).

    GeoNet's own encoder reaches 1/64; here the deepest features are at 1/32, so its level 6
    (``iconv6``, 512 wide, at 1/32) convolves them directly instead of upsampling a 1/64 map and
    concatenating the 1/32 skip. Levels 5..1 are GeoNet's: ``upconv`` (nearest x2 + conv), concat the
    skip (none at 1/1) and, at 1/4, 1/2, 1/1, the coarser disparity upsampled x2, then ``iconv``.
    The disparity heads (3x3, no batch norm) belong to :class:`DispResNet` (``disp_heads``)."""

    def __init__(self, enc: tuple[int, ...]) -> None:
        super().__init__()
        c = GEONET_CHANNELS
        self.iconv6 = conv_bn_relu(enc[4], c[5])
        self.upconv = nn.ModuleList(conv_bn_relu(c[i + 1], c[i]) for i in range(5))  # [i]: to 1/2^i
        skips = (0, enc[0], enc[1], enc[2], enc[3])  # encoder channels at 1/1 (none) ... 1/16
        fed = (1, 1, 1, 0, 0)  # a coarser disparity is concatenated at 1/1, 1/2, 1/4
        self.iconv = nn.ModuleList(conv_bn_relu(c[i] + skips[i] + fed[i], c[i]) for i in range(5))

    def forward(self, feats: list[torch.Tensor], heads: nn.ModuleList, to_disparity) -> list[torch.Tensor]:
        """Disparities at 1/1, 1/2, 1/4, 1/8 (finest first): ``to_disparity(heads[s](features))``."""
        x = self.iconv6(feats[4])
        disps: dict[int, torch.Tensor] = {}
        for i in range(4, -1, -1):  # to resolution 1/2^i
            x = self.upconv[i](F.interpolate(x, scale_factor=2.0, mode="nearest"))
            parts = [x] + ([feats[i - 1]] if i > 0 else [])
            if i + 1 in disps:
                parts.append(F.interpolate(disps[i + 1], scale_factor=2.0, mode="nearest"))
            x = self.iconv[i](torch.cat(parts, dim=1))
            if i < MAX_SCALES:
                disps[i] = to_disparity(heads[i](x))
        return [disps[s] for s in range(MAX_SCALES)]


class DispResNet(nn.Module):
    """Single image -> ``num_scales`` disparity maps, finest (full resolution) first.

    ``forward(images)`` takes (B, 3, H, W) floats in [0, 1] (H, W multiples of 32) and returns
    ``[(B,1,H,W), (B,1,H/2,W/2), ...]`` in train and eval mode alike.
    """

    def __init__(self, encoder: str = "resnet50", num_scales: int = 4,
                 decoder_channels: tuple[int, ...] | None = None,
                 max_disparity: float = DISP_SCALING + MIN_DISP, init_disparity: float = 0.0,
                 decoder: str = "auto", padding: str = "zeros", upsample: str = "nearest",
                 input_norm: str = "imagenet") -> None:
        super().__init__()
        if not max_disparity > MIN_DISP:
            raise MgdepthError(f"max_disparity={max_disparity} must exceed the minimum {MIN_DISP}")
        if init_disparity and not MIN_DISP < init_disparity < max_disparity:
            raise MgdepthError(f"init_disparity={init_disparity} must lie in ({MIN_DISP}, {max_disparity})")
        self.disp_range = max_disparity - MIN_DISP
        if not 1 <= num_scales <= MAX_SCALES:
            raise MgdepthError(f"DispResNet num_scales={num_scales} is invalid; use 1..{MAX_SCALES}")
        if encoder not in DECODER_CHANNELS:
            raise MgdepthError(f"unknown depth encoder {encoder!r}; choose one of {sorted(DECODER_CHANNELS)}")
        self.decoder = resolve_decoder(decoder, encoder)
        self.num_scales = num_scales
        self.encoder = ResNetEncoder(encoder)
        enc = self.encoder.num_ch_enc
        mean, std = INPUT_NORMS[_choice(input_norm, tuple(INPUT_NORMS), "input_norm")]
        self.input_norm = input_norm
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        self.padding = _choice(padding, PADDINGS, "padding")
        self.upsample = _choice(upsample, UPSAMPLES, "upsample")
        if self.decoder == "geonet":
            if decoder_channels is not None or padding != "zeros" or upsample != "nearest":
                raise MgdepthError(
                    "decoder_channels, padding and upsample are options of the sc-sfmlearner decoder; "
                    "GeoNet's are fixed"
                )
            self.decoder_channels = GEONET_CHANNELS
            self.geonet = GeoNetDecoder(enc)
            # All four heads even for fewer scales: each disparity feeds the next finer level.
            self.disp_heads = nn.ModuleList(conv3x3(GEONET_CHANNELS[s], 1) for s in range(MAX_SCALES))
        else:
            dec = tuple(decoder_channels) if decoder_channels is not None else DECODER_CHANNELS[encoder]
            if len(dec) != 5 or min(dec) < 1:
                raise MgdepthError(f"decoder_channels {dec} is invalid; give 5 positive widths, finest first")
            self.decoder_channels = dec
            # Level i maps resolution 1/2^(i+1) to 1/2^i; built deepest (i = 4) first.
            self.iconvs = nn.ModuleList()
            self.upconvs = nn.ModuleList()
            cin = enc[4]
            for i in range(4, -1, -1):
                self.iconvs.append(conv3x3(cin, dec[i], padding))
                skip = enc[i - 1] if i > 0 else 0
                self.upconvs.append(conv3x3(dec[i] + skip, dec[i], padding))
                cin = dec[i]
            # disp_heads[s] predicts the disparity at scale s (resolution 1/2^s).
            self.disp_heads = nn.ModuleList(conv3x3(dec[s], 1, padding) for s in range(num_scales))
        if init_disparity:
            # Start every pixel near ``init_disparity`` instead of the sigmoid's midpoint, so the scale
            # drift of early training does not pin near structures to the disparity ceiling.
            bias = math.log((init_disparity - MIN_DISP) / (max_disparity - init_disparity))
            for head in self.disp_heads:
                nn.init.constant_(head.bias, bias)
                head.weight.data.mul_(0.1)
        self.elu = nn.ELU(inplace=True)

    def _to_disparity(self, logits: torch.Tensor) -> torch.Tensor:
        return self.disp_range * torch.sigmoid(logits) + MIN_DISP

    def _decode(self, images: torch.Tensor, num_outputs: int) -> list[torch.Tensor]:
        check_image_batch(images, "DispResNet input", 3)
        x = (images - self.mean) / self.std
        feats = self.encoder(x)
        if self.decoder == "geonet":
            return self.geonet(feats, self.disp_heads, self._to_disparity)[:num_outputs]
        x = feats[4]
        outs: list[torch.Tensor] = []
        for k, i in enumerate(range(4, -1, -1)):
            x = self.elu(self.iconvs[k](x))
            if self.upsample == "nearest":
                x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            else:  # SC-Depth's decoder
                x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
            if i > 0:
                x = torch.cat([x, feats[i - 1]], dim=1)
            x = self.elu(self.upconvs[k](x))
            if i < num_outputs:
                outs.append(self._to_disparity(self.disp_heads[i](x)))
        outs.reverse()  # finest first
        return outs

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        return self._decode(images, self.num_scales)

    def finest(self, images: torch.Tensor) -> torch.Tensor:
        """Only the full-resolution disparity (B, 1, H, W); skips the coarser heads (inference)."""
        return self._decode(images, 1)[0]
