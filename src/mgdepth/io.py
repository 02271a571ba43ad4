"""File I/O shared by every module: atomic writes, robust image reading, paths kept inside a root.

Every output (checkpoints, prepared frames, predictions, reports) is written to a temporary file in
the destination folder and renamed into place, so a crash never leaves a half-written file under
the final name.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.errors import MgdepthError

# Refuse decompression bombs and absurd frames before they exhaust memory.
MAX_IMAGE_PIXELS = 100_000_000


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsynced and renamed onto ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise MgdepthError(
            f"cannot write {path}: {err.strerror or err}. Check the folder exists and is writable."
        ) from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        apply_umask(tmp_path)
        os.replace(tmp_path, path)
    except OSError as err:
        tmp_path.unlink(missing_ok=True)
        raise MgdepthError(
            f"writing {path} failed: {err.strerror or err}. The previous file (if any) was kept; "
            "free disk space or fix permissions and retry."
        ) from err
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def process_umask() -> int:
    """The process umask, read without changing it where /proc allows (os.umask can only set it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def apply_umask(path: str | os.PathLike) -> None:
    """Give ``path`` the mode open() would have (0666 & ~umask): mkstemp and safetensors create 0600
    files, which other users of a shared run folder could not read."""
    try:
        os.chmod(path, 0o666 & ~process_umask())
    except OSError:
        pass  # filesystems without POSIX modes (some network/FAT mounts): keep what they give


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def atomic_save_image(path: str | os.PathLike, array: np.ndarray) -> None:
    """Save uint8 (H,W[,3]) or uint16 (H,W) arrays; the format follows the suffix (png/jpg)."""
    from PIL import Image

    path = Path(path)
    array = np.asarray(array)
    fmt = "JPEG" if path.suffix.lower() in (".jpg", ".jpeg") else "PNG"
    if array.dtype == np.uint16:
        img = Image.fromarray(array)  # 16-bit greyscale PNG
    else:
        img = Image.fromarray(array.astype(np.uint8))
    buf = io.BytesIO()
    img.save(buf, format=fmt, **({"quality": 95} if fmt == "JPEG" else {}))
    atomic_write_bytes(path, buf.getvalue())


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as uint8 RGB (H,W,3). Greyscale, RGBA, palette and 16-bit images are converted;
    corrupt, truncated or huge files raise :class:`MgdepthError` naming the file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise MgdepthError(f"image {path} does not exist (or is not a file).")
    try:
        with Image.open(path) as img:
            if img.width * img.height > MAX_IMAGE_PIXELS:
                raise MgdepthError(
                    f"image {path} is {img.width}x{img.height}, above the {MAX_IMAGE_PIXELS} pixel limit; "
                    "resize it first."
                )
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, dtype=np.float64)
                top = max(arr.max(), 1.0)
                arr = (arr / (65535.0 if top > 255 else 255.0) * 255.0).clip(0, 255).astype(np.uint8)
                return np.repeat(arr[..., None], 3, axis=2)
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    except MgdepthError:
        raise
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise MgdepthError(f"image {path} is corrupt or truncated ({err}); re-extract or delete it.") from err
    except Image.DecompressionBombError as err:
        raise MgdepthError(
            f"image {path} is too large to decode safely ({err}); resize it first or remove it."
        ) from err


def resolve_under(root: str | os.PathLike, relative: str) -> Path:
    """Join ``relative`` (from a split list or config) onto ``root``, refusing anything that would
    escape it: absolute paths, ``..`` components that climb out, or symlinks pointing outside."""
    root_path = Path(root).resolve()
    rel = relative.strip()
    if not rel or Path(rel).is_absolute() or rel.startswith(("/", "\\")) or "\x00" in rel:
        raise MgdepthError(
            f"path {relative!r} must be relative to {root_path} (absolute or empty paths are refused)."
        )
    try:
        candidate = (root_path / rel).resolve()
    except (RuntimeError, OSError) as err:  # Python raises RuntimeError on a symlink loop
        raise MgdepthError(
            f"path {relative!r} under {root_path} cannot be resolved ({err}); remove the symlink loop."
        ) from None
    if candidate != root_path and root_path not in candidate.parents:
        raise MgdepthError(
            f"path {relative!r} escapes the dataset root {root_path}; '..' out of the root is refused."
        )
    return candidate
