"""Pose files: every pose format mgdepth reads or writes. The numpy SE(3) they use is mgdepth.poses.se3;
torch's batched pose maths is mgdepth.geometry.

Formats (strict readers, exact writers):

KITTI: one pose a line, 12 numbers = the row-major 3x4 camera-to-world matrix [R | t]; or 13 numbers
with a leading integer frame index (kitti-odom-eval's format for predictions that skip frames).
TUM:   ``timestamp tx ty tz qx qy qz qw`` a line (Hamilton quaternion, scalar last).
Lines starting with ``#`` and blank lines are ignored in both.
A prepared scene's ``poses.txt`` (:func:`read_poses`) is a 12-column KITTI file with one pose a frame,
written by :func:`write_kitti_poses`'s formatter.

Readers refuse anything that would silently change a metric: wrong column counts, NaN/Inf, rotations
that are not orthonormal (beyond a tolerance), non-increasing frame indices, empty files, and time
stamps outside mgdepth.limits.RANGES (seconds; a frame's strictly increasing, a ground-truth pose's
never decreasing).
Writers print every float with Python's shortest round-trip representation, so
read -> write -> read returns bit-identical KITTI poses.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_write_text
from mgdepth.limits import check_timestamps
from mgdepth.poses.se3 import matrix_to_quaternion, quaternion_to_matrix
from mgdepth.safe_paths import read_regular_text

# Files store rotations with 6-9 significant digits; 1e-3 accepts any honest rounding and refuses
# matrices that are not rotations (scaled, sheared, or transposed translation columns).
ROTATION_TOLERANCE = 1e-3
# Translations beyond this (metres or network units) are no trajectory: 1e308 would give inf figures.
MAX_TRANSLATION = 1e8
QUATERNION_NORM_TOLERANCE = 1e-2
# A frame index above this is no frame of a sequence (1e19 would wrap to -9223372036854775808 in int64).
MAX_FRAME_INDEX = 10**9
# What a column count means, for the hint when a file of one format is read as the other.
_OTHER_FORMAT = {
    ("KITTI", 8): "8 numbers a line is a TUM trajectory (t tx ty tz qx qy qz qw), not KITTI: read it as TUM "
    "(eval-pose --format tum) or convert it",
    ("TUM", 12): "12 numbers a line is a KITTI pose file, not TUM: read it as KITTI (eval-pose --format "
    "kitti) or convert it",
    ("TUM", 13): "13 numbers a line is a KITTI pose file with frame indices, not TUM: read it as KITTI "
    "(eval-pose --format kitti) or convert it",
}


@dataclass
class Trajectory:
    """Poses (N,4,4) float64 camera-to-world; at most one of ``timestamps`` (TUM, seconds) or
    ``frame_indices`` (13-column KITTI files) is set; both None for a plain 12-column KITTI file."""

    poses: np.ndarray
    timestamps: np.ndarray | None = None
    frame_indices: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.poses.shape[0])


# --------------------------------------------------------------------------- parsing helpers


def _read_rows(path: Path, what: str) -> list[tuple[int, list[str]]]:
    """(line number, tokens) of every non-blank, non-comment line; errors name the file."""
    if not path.is_file():
        raise MgdepthError(f"{what} file {path} does not exist (or is not a file); check the path.")
    try:
        text = read_regular_text(path, f"{what} file")  # no FIFO or device; size-capped
    except UnicodeDecodeError as err:
        raise MgdepthError(f"{what} file {path} is not a text file ({err}); pass a .txt trajectory.") from err
    except OSError as err:
        raise MgdepthError(f"cannot read {what} file {path}: {err.strerror or err}") from err
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            rows.append((number, stripped.replace(",", " ").split()))
    if not rows:
        raise MgdepthError(f"{what} file {path} is empty (no pose lines); write one pose a line.")
    return rows


def _to_array(
    path: Path, rows: list[tuple[int, list[str]]], columns: tuple[int, ...], what: str
) -> np.ndarray:
    first_count = len(rows[0][1])
    if first_count not in columns:
        other = _OTHER_FORMAT.get((what.split()[0], first_count))
        raise MgdepthError(
            f"{what} file {path} line {rows[0][0]}: {first_count} numbers, expected "
            f"{' or '.join(map(str, columns))}" + (f"; {other}." if other else ".")
        )
    for number, tokens in rows:
        if len(tokens) != first_count:
            raise MgdepthError(
                f"{what} file {path} line {number}: {len(tokens)} numbers where the file's first pose line "
                f"has {first_count}; every line must have the same columns."
            )
    try:  # one C-level conversion of every token; the slow per-line loop only to name a bad line
        values = np.array([t for _, tokens in rows for t in tokens], dtype=np.float64)
    except ValueError as whole:
        for number, tokens in rows:
            for t in tokens:
                try:
                    np.float64(t)
                except ValueError as err:
                    raise MgdepthError(
                        f"{what} file {path} line {number}: not a number ({err}); every column must be a "
                        "number."
                    ) from err
        raise MgdepthError(f"{what} file {path}: cannot read its numbers ({whole}).") from whole
    values = values.reshape(len(rows), first_count)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise MgdepthError(
            f"{what} file {path} line {rows[row][0]}: NaN or Inf value; the trajectory is broken there, "
            "fix or regenerate the file."
        )
    return values


def check_rotations(
    R: np.ndarray, path: str | os.PathLike, line_numbers: list[int], tolerance: float = ROTATION_TOLERANCE
) -> None:
    """Refuse matrices with |R^T R - I| above ``tolerance`` or det(R) < 0, naming the line."""
    gram = np.einsum("nji,njk->nik", R, R) - np.eye(3)
    err = np.abs(gram).max(axis=(1, 2))
    err[~np.isfinite(err)] = np.inf  # huge entries overflow to inf - inf = NaN, which no comparison catches
    worst = int(np.argmax(err))
    if err[worst] > tolerance:
        raise MgdepthError(
            f"pose file {path} line {line_numbers[worst]}: rotation is not orthonormal "
            f"(max |R^T R - I| = {err[worst]:.3g} > tolerance {tolerance:g}); the 12 numbers must be a "
            "row-major 3x4 [R | t] matrix."
        )
    det = np.linalg.det(R)
    if (det < 0).any():
        row = int(np.argmax(det < 0))
        raise MgdepthError(
            f"pose file {path} line {line_numbers[row]}: rotation has determinant {det[row]:.3g} "
            "(a reflection, not a rotation)."
        )


def check_translations(t: np.ndarray, path: str | os.PathLike, line_numbers: list[int]) -> None:
    """Refuse translations above :data:`MAX_TRANSLATION` in magnitude, naming the line."""
    big = np.abs(t).max(axis=1) > MAX_TRANSLATION
    if big.any():
        row = int(np.argmax(big))
        raise MgdepthError(
            f"pose file {path} line {line_numbers[row]}: translation {np.abs(t[row]).max():.3g} is above "
            f"{MAX_TRANSLATION:g}; no trajectory is that long (an overflow or a unit mix-up). Fix the file."
        )


# --------------------------------------------------------------------------- KITTI


def read_kitti_poses(path: str | os.PathLike, rotation_tolerance: float = ROTATION_TOLERANCE) -> Trajectory:
    """Read a KITTI pose file (12 or 13 columns). 13 columns: the first is the frame index."""
    path = Path(path)
    rows = _read_rows(path, "KITTI pose")
    values = _to_array(path, rows, (12, 13), "KITTI pose")
    numbers = [n for n, _ in rows]
    indices = None
    if values.shape[1] == 13:
        raw = values[:, 0]
        bad = (raw != np.round(raw)) | (raw < 0) | (raw > MAX_FRAME_INDEX)
        if bad.any():  # checked before the int64 cast, which would wrap 1e19 with a numpy warning
            row = int(np.argmax(bad))
            raise MgdepthError(
                f"KITTI pose file {path} line {numbers[row]}: frame index {float(raw[row])!r} is not a "
                f"non-negative integer up to {MAX_FRAME_INDEX}; fix the file: the first of 13 columns must "
                "be the frame's number in the sequence."
            )
        indices = raw.astype(np.int64)
        steps = np.diff(indices)
        if np.any(steps <= 0):
            row = int(np.argmax(steps <= 0)) + 1
            raise MgdepthError(
                f"KITTI pose file {path} line {numbers[row]}: frame index {indices[row]} does not increase "
                f"(previous {indices[row - 1]}); frame indices must be strictly increasing."
            )
        values = values[:, 1:]
    poses = np.tile(np.eye(4), (values.shape[0], 1, 1))
    poses[:, :3, :4] = values.reshape(-1, 3, 4)
    check_rotations(poses[:, :3, :3], path, numbers, rotation_tolerance)
    check_translations(poses[:, :3, 3], path, numbers)
    return Trajectory(poses=poses, frame_indices=indices)


def _fmt(v: float) -> str:
    return repr(float(v))  # shortest string that parses back to the same float64


def format_kitti_poses(poses: np.ndarray, frame_indices: np.ndarray | None = None) -> str:
    poses = np.asarray(poses, dtype=np.float64)
    lines = []
    for i, pose in enumerate(poses):
        numbers = " ".join(_fmt(v) for v in pose[:3, :4].reshape(-1))
        lines.append(numbers if frame_indices is None else f"{int(frame_indices[i])} {numbers}")
    return "\n".join(lines) + "\n"


def write_kitti_poses(
    path: str | os.PathLike, poses: np.ndarray, frame_indices: np.ndarray | None = None
) -> None:
    """Write (N,4,4) or (N,3,4) poses atomically; with ``frame_indices`` the 13-column format."""
    poses = _check_pose_array(poses)
    if frame_indices is not None and len(frame_indices) != len(poses):
        raise MgdepthError(
            f"{len(frame_indices)} frame indices for {len(poses)} poses; writing {path} refused."
        )
    atomic_write_text(path, format_kitti_poses(poses, frame_indices))


# --------------------------------------------------------------------------- a prepared scene's poses.txt


def read_poses(path: str | os.PathLike, expected: int | None = None) -> np.ndarray:
    """Parse ``poses.txt`` (KITTI format: 12 numbers a line, row-major 3x4 camera-to-world) into
    (N, 4, 4). ``expected`` is the frame count the poses must match."""
    path = Path(path)
    try:
        lines = [ln for ln in read_regular_text(path, "poses").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read poses {path}: {err}. Rerun the preparer for this scene.") from err
    poses = np.zeros((len(lines), 4, 4), dtype=np.float64)
    for i, line in enumerate(lines):
        try:
            values = [float(tok) for tok in line.replace(",", " ").split()]
        except ValueError as err:
            raise MgdepthError(f"poses {path} line {i + 1} holds a non-number ({err}).") from err
        if len(values) != 12:
            raise MgdepthError(f"poses {path} line {i + 1} has {len(values)} numbers; KITTI poses have 12.")
        poses[i, :3] = np.array(values).reshape(3, 4)
        poses[i, 3, 3] = 1.0
    if not np.isfinite(poses).all():
        bad = int(np.argwhere(~np.isfinite(poses).reshape(len(lines), -1).all(1))[0, 0])
        raise MgdepthError(f"poses {path} line {bad + 1} contains NaN or Inf; rerun the preparer.")
    if len(lines):
        R = poses[:, :3, :3]
        err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
        wrong = ~(err <= 1e-2)  # NaN (overflowed entries) counts as wrong
        if wrong.any():
            bad = int(np.argmax(wrong))
            raise MgdepthError(f"poses {path} line {bad + 1}: the 3x3 part is not a rotation (R R^T != I).")
    if len(lines) and np.abs(poses[:, :3, 3]).max() > 1e8:
        bad = int(np.argmax(np.abs(poses[:, :3, 3]).max(axis=1) > 1e8))
        raise MgdepthError(f"poses {path} line {bad + 1}: a translation above 1e8 (overflow?); fix the file.")
    if expected is not None and len(lines) != expected:
        raise MgdepthError(
            f"poses {path} has {len(lines)} poses for {expected} frames; there must be one a frame. "
            "Rerun the preparer for this scene."
        )
    return poses


def _check_pose_array(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)) or poses.shape[0] == 0:
        raise MgdepthError(f"poses must be a non-empty (N,4,4) or (N,3,4) array, got shape {poses.shape}")
    if not np.isfinite(poses).all():
        raise MgdepthError("poses contain NaN or Inf; refusing to write a broken trajectory.")
    return poses


# --------------------------------------------------------------------------- TUM


def read_tum_trajectory(
    path: str | os.PathLike, quaternion_tolerance: float = QUATERNION_NORM_TOLERANCE,
    interval: str = "pose_interval",
) -> Trajectory:
    """Read a TUM file ``t tx ty tz qx qy qz qw``; quaternions must be unit within the tolerance
    (then normalised) and timestamps seconds whose steps lie in ``RANGES[interval]`` (mgdepth.limits:
    ``pose_interval``, never decreasing, for ground truth; ``frame_interval``, strictly increasing, for
    one pose a frame)."""
    path = Path(path)
    rows = _read_rows(path, "TUM trajectory")
    values = _to_array(path, rows, (8,), "TUM trajectory")
    numbers = [n for n, _ in rows]
    stamps = values[:, 0]
    check_timestamps(stamps, f"TUM trajectory file {path}", [f"line {n}" for n in numbers], interval)
    q = values[:, 4:8]
    norm_err = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    worst = int(np.argmax(norm_err))
    if norm_err[worst] > quaternion_tolerance:
        raise MgdepthError(
            f"TUM trajectory file {path} line {numbers[worst]}: quaternion norm is "
            f"{np.linalg.norm(q[worst]):.6g}, not 1 (tolerance {quaternion_tolerance:g}); columns must be "
            "t tx ty tz qx qy qz qw."
        )
    check_translations(values[:, 1:4], path, numbers)
    poses = np.tile(np.eye(4), (values.shape[0], 1, 1))
    poses[:, :3, :3] = quaternion_to_matrix(q)
    poses[:, :3, 3] = values[:, 1:4]
    return Trajectory(poses=poses, timestamps=stamps)


def read_kitti_times(path: str | os.PathLike) -> np.ndarray:
    """A KITTI ``times.txt``: one timestamp (seconds) a frame, strictly increasing -> (N,) float64
    (``RANGES['frame_interval']`` of mgdepth.limits)."""
    path = Path(path)
    rows = _read_rows(path, "KITTI times")
    stamps = _to_array(path, rows, (1,), "KITTI times")[:, 0]
    check_timestamps(stamps, f"KITTI times file {path}", [f"line {n}" for n, _ in rows], "frame_interval")
    return stamps


def format_tum_trajectory(poses: np.ndarray, timestamps: np.ndarray) -> str:
    poses = np.asarray(poses, dtype=np.float64)
    q = matrix_to_quaternion(poses[:, :3, :3])
    lines = []
    for i in range(poses.shape[0]):
        numbers = [timestamps[i], *poses[i, :3, 3], *q[i]]
        lines.append(" ".join(_fmt(v) for v in numbers))
    return "\n".join(lines) + "\n"


def write_tum_trajectory(
    path: str | os.PathLike, poses: np.ndarray, timestamps: np.ndarray, interval: str = "frame_interval"
) -> None:
    """Write poses and timestamps (seconds) as a TUM file, atomically; the stamps are checked as a
    reader would (``RANGES[interval]``), so no file is written that mgdepth would refuse to read."""
    poses = _check_pose_array(poses)
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if timestamps.shape != (poses.shape[0],):
        raise MgdepthError(
            f"{timestamps.shape} timestamps for {poses.shape[0]} poses; writing {path} refused."
        )
    positions = [f"pose {i + 1}" for i in range(len(timestamps))]
    check_timestamps(timestamps, f"TUM trajectory {path} (not written):", positions, interval)
    check_rotations(poses[:, :3, :3], path, list(range(1, poses.shape[0] + 1)))
    atomic_write_text(path, format_tum_trajectory(poses, timestamps))


# --------------------------------------------------------------------------- dispatch


def detect_format(path: str | os.PathLike) -> str:
    """'kitti' (12/13 columns) or 'tum' (8 columns), from the first pose line."""
    path = Path(path)
    count = len(_read_rows(path, "trajectory")[0][1])
    if count in (12, 13):
        return "kitti"
    if count == 8:
        return "tum"
    raise MgdepthError(
        f"trajectory file {path}: first pose line has {count} numbers; KITTI has 12 (or 13 with a frame "
        "index), TUM has 8. Pass --format or fix the file."
    )


def read_trajectory(
    path: str | os.PathLike, fmt: str | None = None, interval: str = "pose_interval"
) -> Trajectory:
    """Read a KITTI or TUM file; ``fmt`` None detects the format from the column count; ``interval``
    is the range of a TUM file's time steps (:func:`read_tum_trajectory`)."""
    fmt = fmt or detect_format(path)
    if fmt == "kitti":
        return read_kitti_poses(path)
    if fmt == "tum":
        return read_tum_trajectory(path, interval=interval)
    raise MgdepthError(f"unknown trajectory format {fmt!r}; use kitti or tum")
