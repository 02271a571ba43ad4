"""What the inference modules share about their inputs: image checks, the pose options, the
intrinsics, and the frames kept at the network size for the photometric passes (pose refinement,
the metric trajectory's length searches)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from mgdepth.errors import MgdepthError
from mgdepth.poses.trajectory import COMBINE_MODES


def as_uint8_image(image: np.ndarray, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
        raise MgdepthError(
            f"{what} must be a uint8 HxWx3 RGB array, got {image.dtype} {image.shape}; read files with "
            "mgdepth.io.read_image, or pass a float (B,3,H,W) tensor in [0, 1]."
        )
    return image


@dataclass
class KeptFrames:
    """Frames kept for the photometric passes: network-size uint8 (3,h,w) and the frames' own size."""

    images: list[torch.Tensor] = field(default_factory=list)
    frame_hw: tuple[int, int] = (0, 0)

    def batch(self, index) -> torch.Tensor:
        """(B,3,h,w) float in [0, 1] of the frames ``index``."""
        return torch.stack([self.images[i] for i in index]).float() / 255.0


def check_pose_options(combine: str, refine_steps: int) -> None:
    if combine not in COMBINE_MODES:
        raise MgdepthError(f"combine={combine!r} is unknown; choose one of {', '.join(COMBINE_MODES)}")
    if isinstance(refine_steps, bool) or not isinstance(refine_steps, int) or refine_steps < 0:
        raise MgdepthError(f"refine_steps must be an integer >= 0, got {refine_steps!r}")


def checked_intrinsics(
    intrinsics, needed_by: str = "pose refinement", instead: str = "refine_steps=0"
) -> np.ndarray:
    if intrinsics is None:
        raise MgdepthError(
            f"{needed_by} needs the camera intrinsics (3x3, at the frames' own size); pass intrinsics=K "
            f"or use {instead}."
        )
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise MgdepthError(f"intrinsics must be a finite 3x3 matrix with fx, fy > 0, got {K.tolist()}")
    return K
