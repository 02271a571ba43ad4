"""The three sub-networks of Sec. IV-A: DepthNet, PoseNet+MaskNet (the generator) and the discriminator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import nn

from mgdepth.networks.depth import DECODER_CHANNELS, DispResNet
from mgdepth.networks.discriminator import Discriminator
from mgdepth.networks.pose_mask import PoseMaskNet
from mgdepth.networks.pose_resnet import PoseResNet

if TYPE_CHECKING:
    from mgdepth.config import Config

__all__ = [
    "DispResNet", "Discriminator", "Networks", "PoseMaskNet", "PoseResNet", "build_networks",
    "count_parameters",
]


@dataclass
class Networks:
    depth: DispResNet
    pose: PoseMaskNet | PoseResNet
    disc: Discriminator | None = None
    # Networks a checkpoint did not hold (a converted DepthNet-only peer model: ("pose",)): built, not loaded.
    absent: tuple[str, ...] = ()

    def generator_parameters(self) -> list[nn.Parameter]:
        """Depth + pose/mask parameters the generator optimiser updates (a frozen network has none)."""
        return [p for p in (*self.depth.parameters(), *self.pose.parameters()) if p.requires_grad]

    def modules(self) -> dict[str, nn.Module]:
        """The present networks by checkpoint name: "depth", "pose" and, with the GAN, "disc"."""
        out: dict[str, nn.Module] = {"depth": self.depth, "pose": self.pose}
        if self.disc is not None:
            out["disc"] = self.disc
        return out

    def to(self, device: torch.device | str) -> Networks:
        for m in self.modules().values():
            m.to(device)
        return self

    def train(self, mode: bool = True) -> Networks:
        for m in self.modules().values():
            # A frozen network keeps eval mode: its BatchNorm statistics must not drift either.
            m.train(mode and any(p.requires_grad for p in m.parameters()))
        return self

    def eval(self) -> Networks:
        return self.train(False)


def build_networks(cfg: Config) -> Networks:
    """Networks for a config: depth encoder, scales, sources = sequence_length - 1, mask, skips, GAN."""
    widths = DECODER_CHANNELS["resnet50"] if cfg.depth_decoder_widths == "full" else None
    depth = DispResNet(cfg.depth_encoder, cfg.num_scales, decoder_channels=widths,
                       max_disparity=cfg.max_disparity, init_disparity=cfg.init_disparity,
                       decoder=cfg.depth_decoder, padding=cfg.depth_padding, upsample=cfg.depth_upsample,
                       input_norm=cfg.depth_input_norm)
    num_sources = cfg.sequence_length - 1
    if cfg.pose_encoder == "resnet18":
        pose = PoseResNet(num_sources, with_mask=cfg.use_mask, skips=cfg.mask_skips,
                          num_scales=cfg.num_scales, decoder=cfg.pose_decoder)
    else:
        pose = PoseMaskNet(num_sources, with_mask=cfg.use_mask, skips=cfg.mask_skips,
                           num_scales=cfg.num_scales)
    disc = Discriminator(cfg.disc_base_channels) if cfg.use_gan else None
    nets = Networks(depth=depth, pose=pose, disc=disc)
    if cfg.freeze_pose:
        pose.requires_grad_(False)
    if cfg.channels_last:
        for m in nets.modules().values():
            m.to(memory_format=torch.channels_last)
    return nets


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of scalar parameters (all, or only those with requires_grad)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
