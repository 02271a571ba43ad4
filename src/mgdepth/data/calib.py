"""Parsers for KITTI calibration text files ("key: numbers", one key a line).

Handles the raw dataset's ``calib_cam_to_cam.txt`` / ``calib_velo_to_cam.txt`` (date folders), the
odometry ``sequences/NN/calib.txt`` (``P0:`` ... ``Tr:``) and the object format (``P2``, ``R0_rect``,
``Tr_velo_to_cam``). Values that are not numbers (``calib_time: 09-Jan-2012 13:57:47``) are skipped;
a NaN or Inf anywhere, a wrong number count or a missing key for what is used raise
:class:`MgdepthError` naming the file and the key.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.limits import MIN_FOCAL
from mgdepth.safe_paths import read_regular_text


def read_calib_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a KITTI calibration file into ``{key: float64 1-D array}``."""
    path = Path(path)
    if not path.is_file():
        raise MgdepthError(f"calibration file {path} does not exist; check the dataset root and its layout.")
    try:
        text = read_regular_text(path, "calibration file")
    except UnicodeDecodeError as err:
        raise MgdepthError(
            f"calibration file {path} is not text ({err}); re-extract it from the KITTI archive."
        ) from None
    except OSError as err:
        raise MgdepthError(f"cannot read calibration file {path}: {err.strerror or err}.") from err
    calib: dict[str, np.ndarray] = {}
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise MgdepthError(
                f"calibration file {path} line {line_no} is not 'key: values' ({raw[:60]!r}); "
                "the file is damaged or not a KITTI calibration file."
            )
        if key in calib:
            raise MgdepthError(
                f"calibration file {path} defines key {key!r} twice (line {line_no}); fix the file."
            )
        try:
            numbers = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue  # dates and other text values (calib_time) are not calibration numbers
        if not np.all(np.isfinite(numbers)):
            raise MgdepthError(
                f"calibration file {path} key {key!r} (line {line_no}) contains NaN or Inf; "
                "re-extract the file from the KITTI archive."
            )
        calib[key] = numbers
    return calib


def calib_matrix(
    calib: dict[str, np.ndarray], key: str, shape: tuple[int, ...], path: str | os.PathLike
) -> np.ndarray:
    """``calib[key]`` reshaped to ``shape``; a missing key or a wrong count names ``path`` and ``key``."""
    if key not in calib:
        raise MgdepthError(
            f"calibration file {path} has no numeric key {key!r} "
            f"(found: {', '.join(sorted(calib)) or 'none'}); "
            "use the calibration of the matching KITTI date or sequence."
        )
    values = calib[key]
    expected = int(np.prod(shape))
    if values.size != expected:
        raise MgdepthError(
            f"calibration file {path} key {key!r} has {values.size} numbers, expected {expected}; "
            "the file is damaged."
        )
    return values.reshape(shape).copy()


def rigid_4x4(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R).reshape(3, 3)
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


@dataclass
class VeloToImage:
    """The pieces of the velodyne-to-image projection ``P_rect @ R_rect @ T_velo_to_cam`` for one camera."""

    P_rect: np.ndarray  # 3x4, rectified camera projection
    R_rect: np.ndarray  # 4x4, rectifying rotation of camera 0
    velo_to_cam: np.ndarray  # 4x4, velodyne to (unrectified) camera 0
    image_hw: tuple[int, int] | None  # (H, W) of the rectified image when the file says it

    def matrix(self) -> np.ndarray:
        """3x4 matrix taking homogeneous velodyne points to homogeneous pixels (u z, v z, z)."""
        return self.P_rect @ self.R_rect @ self.velo_to_cam


def read_raw_velo_to_image(calib_dir: str | os.PathLike, cam: int = 2) -> VeloToImage:
    """Velodyne-to-image projection from a KITTI raw date folder (calib_cam_to_cam + calib_velo_to_cam)."""
    calib_dir = Path(calib_dir)
    cam_path = calib_dir / "calib_cam_to_cam.txt"
    velo_path = calib_dir / "calib_velo_to_cam.txt"
    cam2cam = read_calib_file(cam_path)
    velo2cam = read_calib_file(velo_path)
    P_rect = calib_matrix(cam2cam, f"P_rect_0{cam}", (3, 4), cam_path)
    R_rect = np.eye(4)
    R_rect[:3, :3] = calib_matrix(cam2cam, "R_rect_00", (3, 3), cam_path)
    velo_to_cam = rigid_4x4(
        calib_matrix(velo2cam, "R", (3, 3), velo_path), calib_matrix(velo2cam, "T", (3,), velo_path)
    )
    return VeloToImage(P_rect, R_rect, velo_to_cam, read_rect_size(cam2cam, cam, cam_path))


def read_object_velo_to_image(calib_path: str | os.PathLike, cam: int = 2) -> VeloToImage:
    """Velodyne-to-image projection from a KITTI object-format calib (P2, R0_rect, Tr_velo_to_cam)."""
    calib = read_calib_file(calib_path)
    R_rect = np.eye(4)
    R_rect[:3, :3] = calib_matrix(calib, "R0_rect", (3, 3), calib_path)
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :] = calib_matrix(calib, "Tr_velo_to_cam", (3, 4), calib_path)
    return VeloToImage(calib_matrix(calib, f"P{cam}", (3, 4), calib_path), R_rect, velo_to_cam, None)


def read_rect_size(cam2cam: dict[str, np.ndarray], cam: int, path: str | os.PathLike) -> tuple[int, int]:
    """(H, W) of camera ``cam``'s rectified images from ``S_rect_0{cam}`` (stored as W H)."""
    w, h = calib_matrix(cam2cam, f"S_rect_0{cam}", (2,), path)
    if w < 1 or h < 1 or w != int(w) or h != int(h):
        raise MgdepthError(
            f"calibration file {path} key 'S_rect_0{cam}' is not a positive integer size: {w} {h}."
        )
    return int(h), int(w)


def raw_camera_intrinsics(calib_dir: str | os.PathLike, cam: int) -> tuple[np.ndarray, tuple[int, int]]:
    """(3x3 K from the left block of ``P_rect_0{cam}``, rectified (H, W)) for a KITTI raw date folder."""
    path = Path(calib_dir) / "calib_cam_to_cam.txt"
    cam2cam = read_calib_file(path)
    P = calib_matrix(cam2cam, f"P_rect_0{cam}", (3, 4), path)
    return intrinsics_from_projection(P, path, f"P_rect_0{cam}"), read_rect_size(cam2cam, cam, path)


def odometry_intrinsics(calib_path: str | os.PathLike, key: str = "P2") -> np.ndarray:
    """3x3 K of an odometry sequence from ``calib.txt`` (``P2`` is the left colour camera, image_2)."""
    calib = read_calib_file(calib_path)
    return intrinsics_from_projection(calib_matrix(calib, key, (3, 4), calib_path), calib_path, key)


def intrinsics_from_projection(P: np.ndarray, path: str | os.PathLike, key: str) -> np.ndarray:
    K = np.array(P, dtype=np.float64)[:, :3].copy()
    if not (K[0, 0] >= MIN_FOCAL and K[1, 1] >= MIN_FOCAL) or not np.allclose(K[2], [0, 0, 1]):
        raise MgdepthError(
            f"calibration file {path} key {key!r} is not a rectified projection matrix "
            f"(focal lengths must be positive, at least {MIN_FOCAL:g} px, and the last row 0 0 1 ...)."
        )
    return K
