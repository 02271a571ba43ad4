"""KITTI's velodyne scans as ground-truth depth: reading a scan, projecting it into a camera image
(the forward lidar coordinate, as monodepth2's ``export_gt_depth.py``, or the camera z) and resizing
the sparse map to a prepared size without inventing depth."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.calib import VeloToImage, read_raw_velo_to_image
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import read_regular_bytes


def load_velodyne_points(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI velodyne scan (float32 x, y, z, reflectance) as an (N, 4) array."""
    path = Path(path)
    try:
        data = read_regular_bytes(path, "velodyne file")
    except FileNotFoundError:
        raise MgdepthError(
            f"velodyne file {path} does not exist; extract velodyne_points for this drive."
        ) from None
    except OSError as err:
        raise MgdepthError(f"cannot read velodyne file {path}: {err.strerror or err}.") from err
    if len(data) % 16:
        raise MgdepthError(
            f"velodyne file {path} has {len(data)} bytes, not a multiple of 16 (float32 x,y,z,r); "
            "it is truncated."
        )
    return np.frombuffer(data, dtype="<f4").reshape(-1, 4)


VELODYNE_DEPTH = ("lidar-x", "camera-z")


def _check_value(value: str) -> None:
    if value not in VELODYNE_DEPTH:
        raise MgdepthError(f"velodyne depth must be one of {', '.join(VELODYNE_DEPTH)}, got {value!r}.")


def project_velodyne(
    points: np.ndarray,
    velo_to_image: np.ndarray,
    image_hw: tuple[int, int],
    kitti_matlab_offset: bool,
    value: str = "lidar-x",
) -> np.ndarray:
    """Sparse depth (H, W) float32, 0 invalid, from velodyne points and a 3x4 velodyne-to-pixel matrix.

    Points behind the velodyne (x < 0) or the camera (depth <= 0) and points outside the image are
    dropped; where several points hit a pixel the nearest is kept. ``value`` is what a pixel stores:
    ``lidar-x``, the point's forward coordinate in the velodyne frame (monodepth2's
    ``generate_depth_map(..., vel_depth=True)``, the ground truth of the published Eigen-split numbers),
    or ``camera-z``, its depth along the camera axis (``vel_depth=False``; about 0.27 m smaller).
    ``kitti_matlab_offset`` subtracts 1 after rounding, as monodepth2 does to reproduce the KITTI
    devkit's 1-based MATLAB indexing; without it a point goes to the pixel whose centre (integer
    coordinates) is nearest.
    """
    _check_value(value)
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts[:, :3]).all(axis=1) & (pts[:, 0] >= 0)]
    homo = np.concatenate([pts[:, :3], np.ones((len(pts), 1))], axis=1)
    proj = homo @ np.asarray(velo_to_image, dtype=np.float64).T
    z = proj[:, 2]
    front = z > 0
    proj, z = proj[front], z[front]
    stored = pts[front, 0] if value == "lidar-x" else z
    col = np.round(proj[:, 0] / z)
    row = np.round(proj[:, 1] / z)
    if kitti_matlab_offset:
        col, row = col - 1, row - 1
    height, width = image_hw
    inside = (col >= 0) & (row >= 0) & (col < width) & (row < height)
    flat = row[inside].astype(np.int64) * width + col[inside].astype(np.int64)
    stored = stored[inside]
    order = np.lexsort((stored, flat))  # by pixel, then nearest first
    pixels, first = np.unique(flat[order], return_index=True)
    depth = np.zeros(height * width, dtype=np.float32)
    depth[pixels] = stored[order][first]
    return depth.reshape(height, width)


def generate_depth_map(
    calib_dir: str | os.PathLike,
    velo_path: str | os.PathLike,
    cam: int = 2,
    image_shape: tuple[int, int] | None = None,
    value: str = "lidar-x",
) -> np.ndarray:
    """Velodyne ground-truth depth (H, W) float32 in metres, 0 invalid, for camera ``cam`` (2 or 3) of a
    KITTI raw frame: points projected by ``P_rect_0{cam} @ R_rect_00 @ [R|T]_velo_to_cam`` (the
    calibration of the date folder ``calib_dir``), image size from ``S_rect_0{cam}`` unless
    ``image_shape`` = (H, W) is given. ``value`` as in :func:`project_velodyne`: the default ``lidar-x``
    matches monodepth2's ``generate_depth_map(calib_dir, velo, cam, vel_depth=True)`` (what its
    ``export_gt_depth.py`` stores), pixel offset included, so evaluations compare with published numbers."""
    if cam not in (2, 3):
        raise MgdepthError(f"cam must be 2 or 3 (the colour cameras), got {cam!r}.")
    calib = read_raw_velo_to_image(calib_dir, cam)
    hw = tuple(image_shape) if image_shape is not None else calib.image_hw
    return depth_from_calib(calib, velo_path, hw, value)


def depth_from_calib(
    calib: VeloToImage, velo_path: str | os.PathLike, image_hw: tuple[int, int], value: str = "lidar-x"
) -> np.ndarray:
    """:func:`generate_depth_map` for an already-read calibration (raw or object format)."""
    return project_velodyne(
        load_velodyne_points(velo_path), calib.matrix(), image_hw, kitti_matlab_offset=True, value=value
    )


def resized_depth(
    calib: VeloToImage,
    velo_path: str | os.PathLike,
    full_hw: tuple[int, int],
    out_hw: tuple[int, int],
    value: str = "lidar-x",
) -> np.ndarray:
    """Depth at a training resolution: the points are projected with the rescaled projection, not the
    sparse full-size map resized (which would drop or smear points)."""

    rescale = resize_intrinsics(np.eye(3), full_hw, out_hw)  # pixel map u' = (u + 0.5) s - 0.5
    points = load_velodyne_points(velo_path)
    return project_velodyne(points, rescale @ calib.matrix(), out_hw, False, value=value)
