"""Compact ResNet-18/50 encoders (He et al. 2016) returning the five multi-scale feature maps.

torchvision is not available here, so the standard layout is written out: 7x7/2 conv, BN, ReLU,
3x3/2 max-pool, four residual stages. There are no pretrained weights; layers use Kaiming init and the
last BN of every residual block starts at gamma = 0 so each block starts as the identity.
"""

from __future__ import annotations

import torch
from torch import nn

from mgdepth.errors import MgdepthError

# SC-SfMLearner's (and monodepth2's) image normalisation: (x - 0.45) / 0.225 on images in [0, 1].
SC_MEAN, SC_STD = 0.45, 0.225


def conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = conv3x3(cin, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        out += identity  # in place, as torchvision: saves one full-size temporary per block
        return self.relu(out)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = conv1x1(cin, width)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = conv3x3(width, width, stride)  # stride on the 3x3 (ResNet v1.5), as torchvision
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = conv1x1(width, width * self.expansion)
        self.bn3 = nn.BatchNorm2d(width * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        out += identity
        return self.relu(out)


ENCODER_SPECS: dict[str, tuple[type[BasicBlock] | type[Bottleneck], tuple[int, int, int, int]]] = {
    "resnet18": (BasicBlock, (2, 2, 2, 2)),
    "resnet50": (Bottleneck, (3, 4, 6, 3)),
}


class ResNetEncoder(nn.Module):
    """ResNet trunk without the classifier. ``forward`` returns features at strides 2, 4, 8, 16, 32.

    ``num_ch_enc`` lists their channel counts (64, 64, 128, 256, 512 for ResNet-18;
    64, 256, 512, 1024, 2048 for ResNet-50).
    """

    def __init__(self, name: str = "resnet18", in_channels: int = 3) -> None:
        super().__init__()
        if name not in ENCODER_SPECS:
            raise MgdepthError(f"unknown encoder {name!r}; choose one of {sorted(ENCODER_SPECS)}")
        block, layers = ENCODER_SPECS[name]
        self.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self._cin = 64
        self.layer1 = self._stage(block, 64, layers[0], 1)
        self.layer2 = self._stage(block, 128, layers[1], 2)
        self.layer3 = self._stage(block, 256, layers[2], 2)
        self.layer4 = self._stage(block, 512, layers[3], 2)
        self.num_ch_enc = (64, 64 * block.expansion, 128 * block.expansion, 256 * block.expansion,
                           512 * block.expansion)
        self._init_weights()

    def _stage(self, block: type[BasicBlock] | type[Bottleneck], width: int, blocks: int,
               stride: int) -> nn.Sequential:
        downsample = None
        cout = width * block.expansion
        if stride != 1 or self._cin != cout:
            downsample = nn.Sequential(conv1x1(self._cin, cout, stride), nn.BatchNorm2d(cout))
        mods = [block(self._cin, width, stride, downsample)]
        self._cin = cout
        mods += [block(cout, width) for _ in range(1, blocks)]
        return nn.Sequential(*mods)

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        # Zero-init the last BN of each residual branch: blocks start as identities (Goyal et al. 2017).
        for m in self.modules():
            if isinstance(m, Bottleneck):
                nn.init.zeros_(m.bn3.weight)
            elif isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def _nearest_multiples(value: int, multiple: int) -> str:
    lower = (value // multiple) * multiple
    upper = lower + multiple
    return f"{upper}" if lower == 0 else f"{lower} or {upper}"


def check_image_batch(x: torch.Tensor, name: str, channels: int, multiple: int = 32) -> None:
    """Raise MgdepthError unless ``x`` is (B, channels, H, W) with H and W multiples of ``multiple``.

    The encoders halve the resolution five times and the decoders concatenate skips of matching size,
    so other sizes would fail deep inside with an opaque shape error.
    """
    if torch.jit.is_tracing() or torch.jit.is_scripting():
        return  # sizes were checked on the example input; tracing must not bake in Python branches
    if x.dim() != 4 or x.shape[1] != channels:
        raise MgdepthError(f"{name} must be a (B, {channels}, H, W) tensor, got shape {tuple(x.shape)}")
    for label, value in (("height", x.shape[2]), ("width", x.shape[3])):
        if value % multiple != 0 or value == 0:
            raise MgdepthError(
                f"{name}: {label} {value} is not a multiple of {multiple}; use "
                f"{_nearest_multiples(value, multiple)} (resize or crop the images, or set "
                f"{label} in the config)"
            )


def check_snippet(target: torch.Tensor, sources: torch.Tensor, num_sources: int, name: str) -> None:
    """Raise MgdepthError unless ``target`` is (B,3,H,W) and ``sources`` is (B, num_sources, 3, H, W)."""
    check_image_batch(target, f"{name} target", 3)
    if torch.jit.is_tracing():
        return
    b, _, h, w = target.shape
    want = (b, num_sources, 3, h, w)
    if sources.dim() != 5 or tuple(sources.shape) != want:
        raise MgdepthError(
            f"{name} sources must have shape {want} (batch, num_sources, 3, H, W like the "
            f"target), got {tuple(sources.shape)}; set sequence_length = num_sources + 1"
        )
