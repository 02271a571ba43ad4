"""Discriminator: the DispNet encoder (Mayer et al. 2016) as a real/fake image classifier (Sec. IV-A).

It sees the Boolean-mask-processed real target and synthesized images (Eq. (13) and Eq. (14)) and
returns one logit per image; the masked GAN objective (Eq. (15), :func:`mgdepth.losses.masked_gan_loss`)
applies the sigmoid / BCE.
"""

from __future__ import annotations

import torch
from torch import nn

from mgdepth.errors import MgdepthError
from mgdepth.networks.resnet import check_image_batch

# DispNet encoder layers: (name, width at base 64, kernel, stride)
DISPNET_LAYERS = (
    ("conv1", 64, 7, 2),
    ("conv2", 128, 5, 2),
    ("conv3a", 256, 5, 2),
    ("conv3b", 256, 3, 1),
    ("conv4a", 512, 3, 2),
    ("conv4b", 512, 3, 1),
    ("conv5a", 512, 3, 2),
    ("conv5b", 512, 3, 1),
    ("conv6a", 1024, 3, 2),
    ("conv6b", 1024, 3, 1),
)
NEGATIVE_SLOPE = 0.2


class Discriminator(nn.Module):
    """``forward(images (B,3,H,W) in [0,1]) -> logits (B,)``; H, W multiples of 32.

    Widths are DispNet's scaled by ``base_channels / 64`` (64 gives DispNet's own widths).
    """

    def __init__(self, base_channels: int = 32) -> None:
        super().__init__()
        if base_channels < 1:
            raise MgdepthError(f"Discriminator base_channels={base_channels} is invalid; use >= 1 (e.g. 32)")
        layers: list[nn.Module] = []
        cin = 3
        for _name, width, kernel, stride in DISPNET_LAYERS:
            cout = max(1, round(width * base_channels / 64))
            layers += [nn.Conv2d(cin, cout, kernel, stride=stride, padding=(kernel - 1) // 2),
                       nn.LeakyReLU(NEGATIVE_SLOPE, inplace=True)]
            cin = cout
        self.features = nn.Sequential(*layers)
        self.classifier = nn.Linear(cin, 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, a=NEGATIVE_SLOPE, nonlinearity="leaky_relu")
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.classifier.weight, std=0.01)
        nn.init.zeros_(self.classifier.bias)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        check_image_batch(images, "Discriminator input", 3)
        x = self.features(images * 2.0 - 1.0)
        x = x.mean(dim=(2, 3))  # global average pool
        return self.classifier(x).squeeze(1)
