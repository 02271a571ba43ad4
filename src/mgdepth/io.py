"""File I/O shared by every module: atomic writes, robust image reading, paths kept inside a root.

Every output (checkpoints, prepared frames, predictions, reports) is written to a temporary file in
the destination folder and renamed into place, so a crash never leaves a half-written file under
the final name.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import require_regular_file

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


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every float inside its dicts and lists a Python float, and every NaN or infinite one
    None (JSON has neither: an undefined figure is written as null)."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    return obj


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


def _grey_to_uint8(raw: np.ndarray, path: Path) -> np.ndarray:
    """16-bit, 32-bit integer and 32-bit float greyscale -> uint8 (PIL's own conversion clips them to
    black or white). Floats in [0, 1] span 0..255; otherwise the range the values fit decides: 8 bit,
    16 bit, else the image's own maximum. Negative values are clipped to 0."""
    is_float = raw.dtype.kind == "f"
    arr = raw.astype(np.float32)  # float32, not float64: a 100 Mpixel frame stays at 400 MB
    if not np.isfinite(arr).all():
        raise MgdepthError(f"image {path} has NaN or Inf pixels; convert it to an 8- or 16-bit image first.")
    top = float(arr.max()) if arr.size else 0.0
    if is_float and top <= 1.0:
        scale = 1.0
    else:
        scale = 255.0 if top <= 255 else 65535.0 if top <= 65535 else top
    np.multiply(arr, 255.0 / scale, out=arr)
    return np.clip(arr, 0, 255, out=arr).astype(np.uint8)


def _check_pixels(img, path: Path) -> None:
    """Refuse an image above the pixel cap before its pixels are decoded."""
    if img.width * img.height > MAX_IMAGE_PIXELS:
        raise MgdepthError(
            f"image {path} is {img.width}x{img.height}, above the {MAX_IMAGE_PIXELS} pixel limit; "
            "resize it first."
        )


def verify_image(path: str | os.PathLike) -> None:
    """Check an image file without decoding its pixels: PIL reads its header (the pixel cap applies) and
    ``verify`` walks its structure (a PNG's chunks and their CRCs up to IEND, so a cut PNG is refused);
    a JPEG cut short is refused by :func:`read_image` when its pixels are decoded."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as img:
            _check_pixels(img, path)
            img.verify()
    except MgdepthError:
        raise
    except Image.DecompressionBombError as err:
        raise MgdepthError(
            f"image {path} is too large to decode safely ({err}); resize it first or remove it."
        ) from err
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as err:
        raise MgdepthError(f"image {path} is corrupt or truncated ({err}); re-extract or delete it.") from err


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as uint8 RGB (H,W,3). Greyscale, RGBA, palette and 16-bit images are converted;
    corrupt, truncated or huge files raise :class:`MgdepthError` naming the file."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise MgdepthError(f"image {path} does not exist (or is not a file).")
    try:
        with Image.open(path) as img:
            _check_pixels(img, path)
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                grey = _grey_to_uint8(np.asarray(img), path)
                return np.repeat(grey[..., None], 3, axis=2)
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


# --------------------------------------------------------------------------- arrays read from files

# A single array read from a user's file: far above any depth map or prediction set here.
MAX_ARRAY_BYTES = 16 << 30
NUMERIC_KINDS = "biuf"  # bool, signed, unsigned, float


def read_array_header(f) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) of the ``.npy`` stream ``f`` (positioned at its start); only the
    header is read."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(f)
    return np.lib.format._read_array_header(f, version)  # noqa: SLF001 - 3.0 has no public reader


def check_array_header(
    shape: tuple[int, ...], dtype: np.dtype, available: int, what: str, kinds: str = NUMERIC_KINDS
) -> None:
    """Refuse an array header before anything is allocated: Python objects (unless ``kinds`` has 'O'),
    a dtype of another kind (strings, dates, complex), or a shape needing more bytes than the file holds
    (a damaged or crafted header claiming terabytes) or than :data:`MAX_ARRAY_BYTES`."""
    if dtype.hasobject:
        if "O" in kinds:
            return
        raise MgdepthError(f"{what} holds Python objects; only plain numeric arrays are accepted (no pickle)")
    if dtype.kind not in kinds:
        raise MgdepthError(
            f"{what} has dtype {dtype} ({dtype.kind!r}); expected numbers (bool, integer or float). "
            "Regenerate the file."
        )
    nbytes = dtype.itemsize
    for n in shape:
        nbytes *= int(n)
    if nbytes > available or nbytes > MAX_ARRAY_BYTES:
        raise MgdepthError(
            f"{what} claims shape {tuple(shape)[:8]} ({nbytes} bytes) but holds {available} bytes of data "
            f"(limit {MAX_ARRAY_BYTES}); the file is damaged or not what it claims. Regenerate it."
        )


def read_npy(path: str | os.PathLike, what: str = "array", kinds: str = NUMERIC_KINDS) -> np.ndarray:
    """A ``.npy`` file, its header checked by :func:`check_array_header` before the data is read."""
    path = require_regular_file(path, what)
    label = f"{what} {path}"
    try:
        with open(path, "rb") as f:
            shape, _, dtype = read_array_header(f)
            check_array_header(shape, dtype, os.fstat(f.fileno()).st_size - f.tell(), label, kinds)
            f.seek(0)
            return np.lib.format.read_array(f, allow_pickle=False)
    except (ValueError, EOFError, OSError) as err:
        raise MgdepthError(f"{label} is not a readable .npy file ({err}); regenerate it.") from None


def check_npz_members(path: str | os.PathLike, what: str = "archive", kinds: str = NUMERIC_KINDS) -> None:
    """:func:`check_array_header` for every ``.npy`` member of an ``.npz`` (headers only)."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if info.filename.endswith(".npy"):
                check_npz_member(zf, info, f"{what} {path} member {info.filename}", kinds)


def check_npz_member(zf, info, what: str, kinds: str = NUMERIC_KINDS) -> None:
    """:func:`check_array_header` for one member of an open ``zipfile.ZipFile``; a member that cannot be
    decompressed or whose header is unreadable -> :class:`MgdepthError`."""
    import zipfile
    import zlib

    damaged = (zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError, NotImplementedError)
    try:
        with zf.open(info) as f:
            shape, _, dtype = read_array_header(f)
    except (*damaged, RuntimeError) as err:  # RuntimeError: an encrypted member
        raise MgdepthError(f"{what} is damaged ({type(err).__name__}: {err}); regenerate the file.") from None
    check_array_header(shape, dtype, info.file_size, what, kinds)
