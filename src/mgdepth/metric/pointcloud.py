"""Coloured point clouds from a depth map: binary PLY that MeshLab, Open3D and CloudCompare open.

Points are in the camera frame of the image (x right, y down, z forward; OpenCV's convention), in
the depth's units (metres when the depth is metric): ``X = depth * K^-1 [u, v, 1]``, one point per
pixel with a positive, finite depth (optionally at most ``max_depth``), coloured by that pixel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_write_bytes
from mgdepth.metric.road_plane import backproject


def depth_to_points(
    depth: np.ndarray, K: np.ndarray, image: np.ndarray, max_depth: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(xyz float32 (N, 3), rgb uint8 (N, 3)) of the pixels with a valid depth."""
    depth = np.asarray(depth, dtype=np.float64)
    image = np.asarray(image)
    if image.shape[:2] != depth.shape or image.ndim != 3 or image.shape[2] != 3:
        raise MgdepthError(
            f"the colour image {image.shape} must be HxWx3 at the depth's size {depth.shape}"
        )
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        valid &= depth <= max_depth
    xyz = backproject(np.where(valid, depth, 0.0), K)[valid].astype(np.float32)
    return xyz, np.asarray(image, dtype=np.uint8)[valid]


def ply_bytes(xyz: np.ndarray, rgb: np.ndarray, comment: str | None = None) -> bytes:
    """A binary little-endian PLY: vertices with float x, y, z and uchar red, green, blue."""
    xyz = np.asarray(xyz, dtype="<f4").reshape(-1, 3)
    rgb = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise MgdepthError(f"{len(xyz)} points but {len(rgb)} colours")
    vertex = np.empty(
        len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    vertex["x"], vertex["y"], vertex["z"] = xyz.T
    vertex["r"], vertex["g"], vertex["b"] = rgb.T
    lines = ["ply", "format binary_little_endian 1.0"]
    if comment:
        lines += [f"comment {line}" for line in comment.replace("\r", "").splitlines()]
    lines += [
        f"element vertex {len(xyz)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "end_header",
    ]
    return ("\n".join(lines) + "\n").encode("ascii", errors="replace") + vertex.tobytes()


def write_point_cloud(
    path: str | Path,
    depth: np.ndarray,
    K: np.ndarray,
    image: np.ndarray,
    max_depth: float | None = None,
    comment: str | None = None,
) -> int:
    """Write the coloured point cloud of ``depth`` to ``path`` (atomically); returns the point count."""
    xyz, rgb = depth_to_points(depth, K, image, max_depth)
    atomic_write_bytes(path, ply_bytes(xyz, rgb, comment))
    return len(xyz)


__all__ = ["depth_to_points", "ply_bytes", "write_point_cloud"]
