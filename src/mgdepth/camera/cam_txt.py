"""A prepared scene's ``cam.txt``: the camera matrix as 9 numbers, or a 3x4 projection matrix."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.limits import MIN_FOCAL
from mgdepth.safe_paths import MAX_CONFIG_BYTES, read_regular_text


def _numbers(line: str) -> list[float]:
    return [float(tok) for tok in line.replace(",", " ").split()]


def read_intrinsics(path: str | Path) -> np.ndarray:
    """Parse ``cam.txt``: a 3x3 matrix as 9 numbers (any line layout), or a 3x4 projection matrix
    as 12 numbers (e.g. a KITTI ``P2:`` line; a leading ``NAME:`` label is ignored), whose left 3x3
    is returned."""
    path = Path(path)
    try:
        text = read_regular_text(path, "intrinsics", MAX_CONFIG_BYTES)  # no FIFO, no /dev/zero
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read intrinsics {path}: {err}. Rerun the preparer.") from err
    # Drop "P2:"-style labels so calibration lines can be pasted as they are.
    text = re.sub(r"^\s*[A-Za-z_][A-Za-z0-9_]*\s*:", " ", text, flags=re.MULTILINE)
    try:
        values = _numbers(text)
    except ValueError as err:
        raise MgdepthError(f"intrinsics {path} holds a non-number ({err}); expected 9 numbers.") from err
    if len(values) == 9:
        K = np.array(values, dtype=np.float64).reshape(3, 3)
    elif len(values) == 12:
        K = np.array(values, dtype=np.float64).reshape(3, 4)[:, :3]
    else:
        raise MgdepthError(
            f"intrinsics {path} has {len(values)} numbers; expected 9 (3x3 K) or 12 (3x4 projection matrix)."
        )
    if not np.isfinite(K).all():
        raise MgdepthError(f"intrinsics {path} contains NaN or Inf; rerun the preparer or fix the file.")
    if not (K[0, 0] >= MIN_FOCAL and K[1, 1] >= MIN_FOCAL):  # 0, negative, denormal: K is (near) singular
        raise MgdepthError(
            f"intrinsics {path}: focal lengths fx={K[0, 0]:g} fy={K[1, 1]:g} must be > 0, at least "
            f"{MIN_FOCAL:g} pixels (a zero or tiny focal length makes K singular); fix the file."
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6) or abs(K[1, 0]) > 1e-9:
        raise MgdepthError(
            f"intrinsics {path} is not an upper-triangular camera matrix with last row 0 0 1: {K.tolist()}"
        )
    return K
