"""PoseNet coupled with MaskNet: SfMLearner's PoseExpNet (Zhou et al. 2017) with the paper's skips.

Sec. IV-A: a shared encoder reads the snippet [target, sources...]; the pose head regresses the 6-DoF
pose T_target->source of every source, the mask (explainability) decoder predicts one mask per source
at 4 scales. ``skips=True`` concatenates the encoder feature of the same resolution before each decoder
convolution (the paper's modification); ``skips=False`` is the original SfMLearner decoder
(Table 1, "Mask network ([2])").
"""

from __future__ import annotations

import torch
from torch import nn

from mgdepth.errors import MgdepthError
from mgdepth.networks.resnet import check_snippet

ENCODER_CHANNELS = (16, 32, 64, 128, 256)
ENCODER_KERNELS = (7, 5, 3, 3, 3)
DECODER_CHANNELS = (256, 128, 64, 32, 16)  # upconv5 .. upconv1
POSE_SCALING = 0.01  # SfMLearner scales the mean pose prediction by 0.01
MAX_SCALES = 4


def conv_relu(cin: int, cout: int, kernel: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride=stride, padding=(kernel - 1) // 2),
                         nn.ReLU(inplace=True))


def upconv_relu(cin: int, cout: int) -> nn.Sequential:
    # kernel 4, stride 2, padding 1 doubles the size exactly (SfMLearner's upconv)
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1), nn.ReLU(inplace=True))


class PoseMaskNet(nn.Module):
    """``forward(target (B,3,H,W), sources (B,S,3,H,W)) -> (poses (B,S,6), masks | None)``.

    Poses are (tx, ty, tz, r1, r2, r3) of T_target->source. Masks are ``num_scales`` tensors
    (B, S, H/2^s, W/2^s), finest first, values in (0, 1); None when ``with_mask=False``.
    """

    def __init__(self, num_sources: int = 2, with_mask: bool = True, skips: bool = True,
                 num_scales: int = 4) -> None:
        super().__init__()
        if num_sources < 1:
            raise MgdepthError(f"PoseMaskNet num_sources={num_sources} is invalid; use 2 or 4 (>= 1)")
        if not 1 <= num_scales <= MAX_SCALES:
            raise MgdepthError(f"PoseMaskNet num_scales={num_scales} is invalid; use 1..{MAX_SCALES}")
        self.num_sources = num_sources
        self.with_mask = with_mask
        self.skips = skips
        self.num_scales = num_scales
        cin = 3 * (1 + num_sources)
        convs = []
        for cout, k in zip(ENCODER_CHANNELS, ENCODER_KERNELS, strict=True):
            convs.append(conv_relu(cin, cout, k, 2))
            cin = cout
        self.encoder = nn.ModuleList(convs)
        self.conv6 = conv_relu(256, 256, 3, 2)
        self.conv7 = conv_relu(256, 256, 3, 2)
        self.pose_pred = nn.Conv2d(256, 6 * num_sources, 1)

        self.upconvs: nn.ModuleList | None = None
        self.mask_heads: nn.ModuleList | None = None
        if with_mask:
            ups, heads = [], []
            cin = ENCODER_CHANNELS[4]
            # upconv5 -> 1/16, upconv4 -> 1/8, ..., upconv1 -> 1/1; the encoder feature of the same
            # resolution is conv4 (1/16) ... conv1 (1/2); there is none at full resolution.
            for level, cout in enumerate(DECODER_CHANNELS):
                ups.append(upconv_relu(cin, cout))
                skip_index = 3 - level
                cin = cout + (ENCODER_CHANNELS[skip_index] if skips and skip_index >= 0 else 0)
                if level >= 1:  # upconv4..upconv1 outputs carry the masks at 1/8, 1/4, 1/2, 1/1
                    heads.append(nn.Conv2d(cin, num_sources, 3, padding=1))
            self.upconvs = nn.ModuleList(ups)
            heads.reverse()  # mask_heads[s] predicts scale s (finest first)
            self.mask_heads = nn.ModuleList(heads[:num_scales])
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        # Small pose output so the first warps are near identity.
        with torch.no_grad():
            self.pose_pred.weight.mul_(0.1)

    def forward(self, target: torch.Tensor,
                sources: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor] | None]:
        check_snippet(target, sources, self.num_sources, "PoseMaskNet")
        b, s = sources.shape[0], sources.shape[1]
        x = torch.cat([target, sources.flatten(1, 2)], dim=1)
        x = (x - 0.5) / 0.5  # SfMLearner's input normalisation
        feats = []
        for conv in self.encoder:
            x = conv(x)
            feats.append(x)
        p = self.pose_pred(self.conv7(self.conv6(feats[4])))
        poses = POSE_SCALING * p.mean(dim=(2, 3)).view(b, s, 6)
        if self.upconvs is None or self.mask_heads is None:
            return poses, None

        x = feats[4]
        decoded = []  # decoder features at 1/8, 1/4, 1/2, 1/1
        for level, up in enumerate(self.upconvs):
            x = up(x)
            skip_index = 3 - level
            if self.skips and skip_index >= 0:
                x = torch.cat([x, feats[skip_index]], dim=1)
            if level >= 1:
                decoded.append(x)
        decoded.reverse()
        masks = [torch.sigmoid(head(decoded[i])) for i, head in enumerate(self.mask_heads)]
        return poses, masks
