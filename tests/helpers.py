"""Helpers the test modules share: tiny configs, networks, run folders and datasets, images and
trajectories, and the command-line arguments that use them. Fixtures are in conftest.py."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mgdepth.config import resolve_config
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.geometry import axis_angle_to_matrix

# --------------------------------------------------------------------------- training


# Tiny, CPU-only, deterministic settings shared by the tests of this package.
TINY = dict(
    height=32,
    width=64,
    depth_encoder="resnet18",
    batch_size=2,
    disc_base_channels=8,
    num_workers=0,
    log_every=1,
    image_log_every=0,
    val_batches=1,
    device="cpu",
    deterministic=True,
)


def tiny_config(preset: str = "bmp", **overrides):
    """A preset at the training tests' tiny, CPU-only, deterministic settings (TINY)."""
    return resolve_config(preset, {**TINY, **overrides})


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Smooth random colour texture (sum of a few sinusoids), wide enough to pan across."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w, 3))
    for c in range(3):
        for _ in range(4):
            fx, fy, ph = rng.uniform(0.05, 0.4), rng.uniform(0.05, 0.4), rng.uniform(0, 2 * np.pi)
            img[..., c] += np.sin(fx * x + fy * y + ph)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def write_tiny_dataset(
    root: Path,
    train_scenes: int = 2,
    frames: int = 6,
    val_scenes: int = 1,
    seed: int = 0,
    static: bool = False,
    height: int = 40,
    width: int = 80,
) -> Path:
    """Prepared-format scenes of a panning random texture with constant depth (so metrics exist)."""
    rng = np.random.default_rng(seed)
    K = np.array([[0.6 * width, 0, width / 2], [0, 0.6 * width, height / 2], [0, 0, 1]])
    names = {"train": [f"tr{i}" for i in range(train_scenes)], "val": [f"va{i}" for i in range(val_scenes)]}
    for scene in names["train"] + names["val"]:
        if static:
            flat = np.full((height, width, 3), 128, np.uint8)
            images = [flat] * frames
        else:
            big = _texture(rng, height, width + 3 * frames)
            images = [np.ascontiguousarray(big[:, 3 * i : 3 * i + width]) for i in range(frames)]
        depth = np.full((height, width), 10.0, np.float32)
        write_scene(root, scene, (Frame(img, depth=depth) for img in images), K)
    write_split_files(root, names)
    return root


def tiny_train_args() -> list[str]:
    """TINY as ``key=value`` overrides of ``mgdepth train``."""
    return [f"{k}={v}" for k, v in TINY.items()]


def plane_batch(batch_size: int = 2, height: int = 32, width: int = 64) -> dict[str, torch.Tensor]:
    """A fixed batch with real geometry: a textured plane seen from a target and two moved sources."""
    from tests.plane_scene import two_views

    tgts, srcs = [], []
    for b in range(batch_size):
        views = [
            two_views(height, width, motion=(s * (0.3 + 0.1 * b), 0.0, s * 0.2, 0, s * 0.01, 0))
            for s in (-1.0, 1.0)
        ]
        tgts.append(views[0]["img_t"][0])
        srcs.append(torch.stack([v["img_s"][0] for v in views]))
    K = views[0]["K"][0].float()
    return {
        "tgt": torch.stack(tgts).float().clamp(0, 1),
        "srcs": torch.stack(srcs).float().clamp(0, 1),
        "K": K.expand(batch_size, 3, 3).clone(),
    }


# --------------------------------------------------------------------------- inference


HW = (32, 96)  # the inference tests' network size


def tiny_model_config(**overrides):
    """The inference tests' config: cpu-small at 32x96 without the discriminator, two scales."""
    values = {"height": HW[0], "width": HW[1], "use_gan": False, "num_scales": 2, **overrides}
    return resolve_config("cpu-small", values)


def build_tiny_networks(cfg, seed: int = 0):
    """Real networks of ``cfg`` with non-trivial BN statistics and a pose head scaled up, so depth
    varies over the image and the poses are far from identity (random init gives ~1e-5)."""
    from mgdepth.networks import build_networks

    torch.manual_seed(seed)
    nets = build_networks(cfg)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in nets.depth.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(0.1 * torch.randn(m.num_features, generator=gen))
                m.running_var.copy_(0.5 + torch.rand(m.num_features, generator=gen))
                m.weight.copy_(0.5 + torch.rand(m.num_features, generator=gen))
        nets.pose.pose_pred.weight.mul_(300.0)
        nets.pose.pose_pred.bias.copy_(0.2 * torch.randn(nets.pose.pose_pred.bias.shape, generator=gen))
    return nets.eval()


def save_tiny_run(run_dir: Path, cfg=None, nets=None) -> Path:
    """A run folder holding checkpoints/last, written with the project's checkpoint writer."""
    from mgdepth.checkpoint import Progress, save_checkpoint

    cfg = cfg or tiny_model_config()
    nets = nets or build_tiny_networks(cfg)
    save_checkpoint(run_dir / "checkpoints" / "last", nets, cfg, Progress(step=3))
    return run_dir


def smooth_image(hw: tuple[int, int], seed: int) -> np.ndarray:
    """A structured uint8 RGB image (gradients + a few blobs), different for each seed."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0 : hw[0], 0 : hw[1]] / np.array(hw, dtype=np.float64).reshape(2, 1, 1)
    chans = []
    for c in range(3):
        a, b, p = rng.uniform(1, 6, 3)
        chans.append(0.5 + 0.5 * np.sin(a * xx * 6.28 + b * yy * 3.14 + p + c))
    return (np.stack(chans, -1) * 255).astype(np.uint8)


def random_trajectory(n: int, seed: int) -> np.ndarray:
    """Camera-to-world poses with real rotation and translation between frames."""
    rng = np.random.default_rng(seed)
    poses = [np.eye(4)]
    for _ in range(n - 1):
        step = np.eye(4)
        step[:3, :3] = axis_angle_to_matrix(torch.from_numpy(rng.normal(0, 0.1, 3))).numpy()
        step[:3, 3] = rng.normal(0, 1.0, 3)
        poses.append(poses[-1] @ step)
    return np.stack(poses)


# --------------------------------------------------------------------------- checkpoints


@dataclass
class SmallNets:
    """Stand-in with the Networks interface the checkpoint code uses (fast to save many times)."""

    depth: nn.Module
    pose: nn.Module
    disc: nn.Module | None = None

    def modules(self) -> dict[str, nn.Module]:
        out = {"depth": self.depth, "pose": self.pose}
        if self.disc is not None:
            out["disc"] = self.disc
        return out


def small_nets(width: int = 4) -> SmallNets:
    return SmallNets(
        nn.Sequential(nn.Conv2d(3, width, 3), nn.BatchNorm2d(width)), nn.Linear(width, 6), nn.Linear(3, 1)
    )
