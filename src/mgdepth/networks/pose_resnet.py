"""PoseNet with a ResNet-18 encoder on image pairs (SC-SfMLearner's PoseResNet, monodepth2's pose decoder).

Not the paper's PoseNet (that is SfMLearner's PoseExpNet, ``networks/pose_mask.py``); a switch
(``pose_encoder=resnet18``) because issue 11 measured PoseNet's rotation as the first bottleneck of
learning from scratch (docs/training.md). Each (target, source) pair is one 6-channel image through the
encoder, so the pose of every source comes from its own pair, as in SC-SfMLearner and monodepth2.

With ``with_mask=True`` a MaskNet decoder reads the same pair features (skip-connected from the encoder
when ``skips=True``, the paper's modification) and predicts one mask per source at ``num_scales`` scales,
so the masked objective of Eq. (8) and Eq. (9) and the Boolean mask processing of Eq. (12) to Eq. (15)
work unchanged.

``decoder`` says how a pair becomes a pose, so that the peers' trained models run here exactly
(docs/peer_models.md): ``sc-sfmlearner`` (SC-SfMLearner's and SC-Depth's PoseDecoder: the pair is
(target, source), 6 outputs (t, Euler r) of T_target->source) or ``monodepth2`` (its PoseDecoder with
``num_frames_to_predict_for=2``, of which its trainer uses the first: the pair is in temporal order, the
outputs are (axis-angle, t), and a source before the target gives the inverse transform, as its trainer's
``transformation_from_parameters(..., invert=(frame_id < 0))``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from mgdepth.errors import MgdepthError
from mgdepth.geometry import axis_angle_to_matrix
from mgdepth.networks.resnet import SC_MEAN, SC_STD, ResNetEncoder, check_snippet

POSE_SCALING = 0.01  # monodepth2 / SC-SfMLearner scale the mean pose prediction by 0.01
MAX_SCALES = 4
MASK_DECODER_CHANNELS = (16, 32, 64, 128, 256)  # finest first, monodepth2's decoder widths
POSE_DECODERS = {"sc-sfmlearner": 6, "monodepth2": 12}  # outputs of the last 1x1 convolution


def _inverse_pose_vector(axis_angle: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(t', w') of the inverse of [R(w) | t]: R' = R^T = R(-w), t' = -R^T t (monodepth2's ``invert``)."""
    R = axis_angle_to_matrix(axis_angle)
    t_inv = -(R.transpose(-1, -2) @ translation.unsqueeze(-1)).squeeze(-1)
    return torch.cat([t_inv, -axis_angle], dim=-1)


class PoseResNet(nn.Module):
    """``forward(target (B,3,H,W), sources (B,S,3,H,W)) -> (poses (B,S,6), masks | None)``.

    The same contract as ``PoseMaskNet``: poses are (tx, ty, tz, r1, r2, r3) of T_target->source; masks
    are ``num_scales`` tensors (B, S, H/2^s, W/2^s), finest first, values in (0, 1).
    """

    def __init__(self, num_sources: int = 2, with_mask: bool = True, skips: bool = True,
                 num_scales: int = 4, decoder: str = "sc-sfmlearner") -> None:
        super().__init__()
        if decoder not in POSE_DECODERS:
            raise MgdepthError(f"unknown PoseResNet decoder {decoder!r}; choose {' or '.join(POSE_DECODERS)}")
        self.decoder = decoder
        if num_sources < 1:
            raise MgdepthError(f"PoseResNet num_sources={num_sources} is invalid; use 2 or 4 (>= 1)")
        if not 1 <= num_scales <= MAX_SCALES:
            raise MgdepthError(f"PoseResNet num_scales={num_scales} is invalid; use 1..{MAX_SCALES}")
        self.num_sources = num_sources
        self.with_mask = with_mask
        self.skips = skips
        self.num_scales = num_scales
        self.encoder = ResNetEncoder("resnet18", in_channels=6)
        top = self.encoder.num_ch_enc[-1]
        self.pose_decoder = nn.Sequential(
            nn.Conv2d(top, 256, 1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, POSE_DECODERS[decoder], 1),
        )
        self.up_convs: nn.ModuleList | None = None
        self.fuse_convs: nn.ModuleList | None = None
        self.mask_heads: nn.ModuleList | None = None
        if with_mask:
            ups, fuses = [], []
            cin = top
            for level in range(4, -1, -1):  # 1/32 -> 1/16 ... 1/2 -> 1/1
                cout = MASK_DECODER_CHANNELS[level]
                ups.append(nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.ELU(inplace=True)))
                skip = self.encoder.num_ch_enc[level - 1] if skips and level >= 1 else 0
                fuses.append(nn.Sequential(nn.Conv2d(cout + skip, cout, 3, padding=1), nn.ELU(inplace=True)))
                cin = cout
            self.up_convs, self.fuse_convs = nn.ModuleList(ups), nn.ModuleList(fuses)
            # mask_heads[s] reads the decoder level of scale s (1/2^s), finest first.
            self.mask_heads = nn.ModuleList(
                nn.Conv2d(MASK_DECODER_CHANNELS[s], 1, 3, padding=1) for s in range(num_scales)
            )

    def forward(self, target: torch.Tensor,
                sources: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor] | None]:
        check_snippet(target, sources, self.num_sources, "PoseResNet")
        b, s = sources.shape[0], sources.shape[1]
        targets = target.unsqueeze(1).expand_as(sources)
        earlier = self._earlier(s, target.device)  # sources before the target (temporal order)
        if self.decoder == "monodepth2":  # its pairs are in temporal order
            first = torch.where(earlier[None, :, None, None, None], sources, targets)
            second = torch.where(earlier[None, :, None, None, None], targets, sources)
            pairs = torch.cat([first, second], dim=2).flatten(0, 1)
        else:
            pairs = torch.cat([targets, sources], dim=2).flatten(0, 1)
        feats = self.encoder((pairs - SC_MEAN) / SC_STD)  # strides 2, 4, 8, 16, 32
        out = POSE_SCALING * self.pose_decoder(feats[4]).mean(dim=(2, 3))
        poses = self._pose_vectors(out, earlier).view(b, s, 6)
        if self.up_convs is None or self.fuse_convs is None or self.mask_heads is None:
            return poses, None

        x = feats[4]
        by_scale: dict[int, torch.Tensor] = {}
        for up, fuse, level in zip(self.up_convs, self.fuse_convs, range(4, -1, -1), strict=True):
            x = F.interpolate(up(x), scale_factor=2.0, mode="nearest")  # now at 1/2^level
            if self.skips and level >= 1:
                x = torch.cat([x, feats[level - 1]], dim=1)
            x = fuse(x)
            by_scale[level] = x
        masks = []
        for scale, head in enumerate(self.mask_heads):
            m = torch.sigmoid(head(by_scale[scale]))  # (B*S, 1, h, w)
            masks.append(m.view(b, s, *m.shape[-2:]))
        return poses, masks

    def _earlier(self, num_sources: int, device: torch.device) -> torch.Tensor:
        """(S,) bool: which sources precede the target (the first half of a snippet's sources)."""
        return torch.arange(num_sources, device=device) < num_sources // 2

    def _pose_vectors(self, out: torch.Tensor, earlier: torch.Tensor) -> torch.Tensor:
        """(B*S, C) decoder outputs -> (B*S, 6) (t, r) of T_target->source."""
        if self.decoder == "sc-sfmlearner":
            return out
        axis_angle, translation = out[:, :3], out[:, 3:6]  # the first predicted frame
        forward = torch.cat([translation, axis_angle], dim=-1)
        flip = earlier.repeat(out.shape[0] // earlier.numel())[:, None]
        return torch.where(flip, _inverse_pose_vector(axis_angle, translation), forward)
