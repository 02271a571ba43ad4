"""Depth predictions to evaluate: saved to and read from files, or made by a checkpoint.

Saved predictions (``--save-predictions`` / ``--predictions``) are an ``.npz`` without pickles:
``depth`` float32 (N,H,W), ``names`` str (N,), and ``hw`` int32 (N,2), each prediction's own size:
predictions of different sizes are stored top-left in the (N, max H, max W) array, zero-padded.
A bare ``.npy`` of N maps in the test set's order holds disparities (monodepth2's
``--ext_disp_to_eval`` / ``--save_pred_disps`` file) or depths (SC-SfMLearner's ``predictions.npy``).
"""

from __future__ import annotations

import itertools
import struct
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.geometry import disparity_to_depth
from mgdepth.inference import model as api
from mgdepth.io import atomic_path, check_npz_member

if TYPE_CHECKING:
    from mgdepth.evaluation.samples import DepthSample


def save_predictions(path: Path, names: Sequence[str], depths: Sequence[np.ndarray]) -> None:
    """Write predictions as a pickle-free npz (see the module docstring), atomically."""

    if len(names) != len(depths) or not depths:
        raise MgdepthError(f"{len(names)} names for {len(depths)} predictions; nothing saved to {path}")
    hw = np.array([d.shape for d in depths], dtype=np.int32)
    stacked = np.zeros((len(depths), int(hw[:, 0].max()), int(hw[:, 1].max())), dtype=np.float32)
    for i, d in enumerate(depths):
        stacked[i, : d.shape[0], : d.shape[1]] = d
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, depth=stacked, names=np.asarray(list(names), dtype=str), hw=hw)


ZIP_MAGIC, NPY_MAGIC = b"PK\x03\x04", b"\x93NUMPY"


def _magic(path: Path) -> bytes:
    """The first 6 bytes of a regular file (b"" for anything else: never block on a FIFO)."""
    if not path.is_file():
        return b""
    try:
        with open(path, "rb") as f:
            return f.read(6)
    except OSError:
        return b""


def _has_member(path: Path, member: str) -> bool:
    try:
        with zipfile.ZipFile(path) as zf:
            return f"{member}.npy" in zf.namelist()
    except (zipfile.BadZipFile, OSError, ValueError):
        return True  # let _npz_member say what is wrong with the file


def _npz_member(path: Path, member: str) -> np.ndarray:
    """Array ``member`` of an npz; memory-mapped when stored uncompressed (np.savez), so a large
    prediction file is read one image at a time."""

    try:
        with zipfile.ZipFile(path) as zf:
            try:
                info = zf.getinfo(f"{member}.npy")
            except KeyError as err:
                raise MgdepthError(f"{path} has no '{member}' array; keys are {zf.namelist()}") from err
            # The header first: no object, string or absurdly large array, no undecodable member.
            check_npz_member(zf, info, f"predictions file {path} '{member}'", "biufSUO")
            if info.compress_type != zipfile.ZIP_STORED:
                with zf.open(info) as f:
                    return np.lib.format.read_array(f, allow_pickle=False)
        with open(path, "rb") as f:
            f.seek(info.header_offset)
            local = f.read(30)
            if local[:4] != b"PK\x03\x04":
                raise MgdepthError(f"{path} is not a valid npz (bad zip header)")
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            f.seek(info.header_offset + 30 + name_len + extra_len)
            version = np.lib.format.read_magic(f)
            reader = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = reader(f)
            offset = f.tell()
    except (zipfile.BadZipFile, ValueError, OSError, NotImplementedError) as err:  # a newer zip version
        raise MgdepthError(
            f"predictions file {path} is not a readable npz ({err}); pass a file written by "
            "--save-predictions."
        ) from err
    if dtype.hasobject:
        raise MgdepthError(
            f"{path}: '{member}' holds Python objects; only plain arrays are accepted (no pickle)"
        )
    if int(np.prod(shape)) == 0:
        return np.zeros(shape, dtype=dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C")


class PredictionFile:
    """Read access to a saved-predictions npz: ``names`` and ``depth(i)`` (float32, own size)."""

    def __init__(self, path: Path):
        if not path.is_file():
            raise MgdepthError(
                f"predictions file {path} does not exist; pass a file written by --save-predictions."
            )
        self.path = path
        self.depths = _npz_member(path, "depth")
        if self.depths.ndim == 4 and self.depths.shape[1] == 1:
            self.depths = self.depths[:, 0]
        if self.depths.ndim != 3:
            raise MgdepthError(f"{path}: 'depth' must be (N,H,W), got shape {self.depths.shape}")
        if self.depths.dtype.kind != "f":
            raise MgdepthError(
                f"predictions file {path}: 'depth' holds {self.depths.dtype} values; expected floating-point "
                "depths (float32, as --save-predictions writes them). Regenerate the file."
            )
        if min(self.depths.shape[1:]) < 1:
            raise MgdepthError(
                f"predictions file {path}: 'depth' has shape {self.depths.shape}, maps without pixels; "
                "expected (N,H,W) with H and W at least 1. Regenerate the file."
            )
        self.names = _names(path, _npz_member(path, "names"), self.depths.shape[0])
        if len(set(self.names)) != len(self.names):
            raise MgdepthError(f"{path}: 'names' has duplicates; each prediction needs its own name")
        self.hw = _sizes(path, self.depths.shape, self.names)

    def __len__(self) -> int:
        return len(self.names)

    def depth(self, i: int) -> np.ndarray:
        h, w = self.hw[i]
        depth = np.array(self.depths[i, :h, :w], dtype=np.float32)
        _check_finite(depth, f"predictions file {self.path}: prediction {i} ({self.names[i]!r})", "depths")
        return depth


def _names(path: Path, names: np.ndarray, n: int) -> list[str]:
    """'names' as str: unicode, or byte strings in UTF-8 (numpy's 'S' arrays)."""
    if names.dtype.kind not in ("U", "S") or names.shape != (n,):
        raise MgdepthError(
            f"predictions file {path}: 'names' must be {n} strings (one per map), got {names.dtype} "
            f"{names.shape}. Regenerate the file."
        )
    if names.dtype.kind == "U":
        return [str(name) for name in np.asarray(names)]
    out = []
    for i, name in enumerate(np.asarray(names)):
        try:
            out.append(bytes(name).decode("utf-8"))
        except UnicodeDecodeError as err:
            raise MgdepthError(
                f"predictions file {path}: 'names' entry {i} ({bytes(name)[:60]!r}) is not UTF-8 text "
                f"({err.reason}); expected the test set's image names. Regenerate the file."
            ) from None
    return out


def _sizes(path: Path, shape: tuple[int, ...], names: list[str]) -> np.ndarray:
    """'hw' (N,2) integers: each map's own height and width, from 1 up to the 'depth' array's; absent,
    every map has the array's size."""
    n, height, width = shape
    if not _has_member(path, "hw"):
        return np.tile([height, width], (n, 1)).astype(np.int64)
    hw = _npz_member(path, "hw")
    if hw.dtype.kind not in ("i", "u"):
        raise MgdepthError(
            f"predictions file {path}: 'hw' holds {hw.dtype} values; expected integers (int32), each map's "
            "own height and width. Regenerate the file."
        )
    if hw.shape != (n, 2):
        raise MgdepthError(
            f"predictions file {path}: 'hw' must be ({n}, 2), one height and width per map, got {hw.shape}"
        )
    hw = np.asarray(hw)
    bad = (hw < 1).any(axis=1) | (hw[:, 0] > height) | (hw[:, 1] > width)
    if bad.any():
        i = int(np.argmax(bad))
        raise MgdepthError(
            f"predictions file {path}: 'hw' of prediction {i} ({names[i]!r}) is {int(hw[i, 0])}x"
            f"{int(hw[i, 1])} (height x width); expected a size from 1x1 to the 'depth' array's "
            f"{height}x{width}. Regenerate the file (--save-predictions writes each map's own size)."
        )
    return hw.astype(np.int64)


def _check_finite(values: np.ndarray, what: str, quantity: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        nan = int(np.isnan(values).sum())
        raise MgdepthError(
            f"{what} holds {nan} NaN and {int(bad.sum()) - nan} infinite {quantity} of {values.size}; "
            "expected finite values: the model output or the file is broken. Regenerate the file."
        )


class ArrayPredictions:
    """A bare ``.npy`` of N maps (N,H,W or N,1,H,W) in the test set's order, without names:
    disparities (monodepth2) or depths (SC-SfMLearner). ``depth(i)`` returns depth, 1 / disparity for
    disparities (resizing 1/depth later is then resizing the disparity, as monodepth2 does)."""

    names = None

    def __init__(self, path: Path, hold: str | None):
        if _magic(path)[:4] == ZIP_MAGIC:
            raise MgdepthError(
                f"predictions file {path} is an .npz archive (a zip file) named .npy; expected a bare .npy "
                "array. If --save-predictions wrote it, rename it to .npz (and drop --predictions-hold)."
            )
        if hold not in ("disparity", "depth"):
            raise MgdepthError(
                f"{path} is an .npy array without names; say what it holds with --predictions-hold "
                "disparity (monodepth2's --ext_disp_to_eval file) or --predictions-hold depth "
                "(SC-SfMLearner's predictions.npy)."
            )
        if not path.is_file():
            raise MgdepthError(f"predictions file {path} does not exist.")
        try:
            maps = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise MgdepthError(
                f"predictions file {path} is not a readable .npy of plain numbers ({err})."
            ) from err
        if not isinstance(maps, np.ndarray):  # a pickle or archive np.load still opened
            raise MgdepthError(f"predictions file {path} is not a bare .npy array; expected N (H,W) maps.")
        if maps.ndim == 4 and maps.shape[1] == 1:
            maps = maps[:, 0]
        if maps.ndim != 3 or maps.dtype.kind != "f" or min(maps.shape[1:]) < 1:
            raise MgdepthError(
                f"{path} holds {maps.dtype} {maps.shape}; expected N floating-point (H,W) maps (N,H,W)."
            )
        self.path, self.hold, self.maps = path, hold, maps

    def __len__(self) -> int:
        return len(self.maps)

    def depth(self, i: int) -> np.ndarray:
        m = np.array(self.maps[i], dtype=np.float64)
        _check_finite(m, f"predictions file {self.path} map {i}", f"{self.hold} values")
        if self.hold == "depth":
            return m
        if not (m > 0).all():
            raise MgdepthError(
                f"{self.path} map {i} has {int((m <= 0).sum())} disparities <= 0 (smallest {m.min():.3g}); "
                "cannot invert them to depth: expected positive disparities (monodepth2's sigmoid output)."
            )
        return disparity_to_depth(m)


def open_predictions(path: Path, hold: str | None) -> PredictionFile | ArrayPredictions:
    if path.suffix.lower() == ".npy":
        return ArrayPredictions(path, hold)
    if _magic(path) == NPY_MAGIC:
        raise MgdepthError(
            f"predictions file {path} is a bare .npy array, not an .npz archive; rename it to .npy and say "
            "what it holds with --predictions-hold disparity or depth."
        )
    if hold is not None:
        raise MgdepthError(
            "--predictions-hold is for an .npy array; mgdepth's .npz files hold depth and name each map."
        )
    return PredictionFile(path)


# --------------------------------------------------------------------------- predicting


def load_depth_model(checkpoint: Path, device: str):
    """The model of ``checkpoint`` (mgdepth.api.load_model) on ``device``."""
    return api.load_model(checkpoint, device=device)


def predict_with_model(model, images: list[np.ndarray], batch_size: int) -> list[np.ndarray]:
    """Depth (float32, each image's own size) for uint8 RGB images, ``batch_size`` at a time."""
    if batch_size < 1:
        raise MgdepthError(f"--batch-size must be at least 1, got {batch_size}")
    out: list[np.ndarray] = []
    for start in range(0, len(images), batch_size):
        batch = images[start : start + batch_size]
        depths = list(model.predict_depth(batch))
        if len(depths) != len(batch):
            raise MgdepthError(f"the model returned {len(depths)} depth maps for {len(batch)} images")
        out += [np.asarray(d, dtype=np.float32).squeeze() for d in depths]
    return out


def predict_depths(
    checkpoint: Path, images: list[np.ndarray], device: str, batch_size: int
) -> list[np.ndarray]:
    """Load ``checkpoint`` through mgdepth.api and predict every image's depth."""
    return predict_with_model(load_depth_model(checkpoint, device), images, batch_size)


# --------------------------------------------------------------------------- pairs to score


def predictions_for(
    samples: Iterable[DepthSample],
    predictions: Path | None,
    hold: str | None,
    protocol: str,
    checkpoint: Path | None,
    device: str,
    batch_size: int,
) -> Iterator[tuple[DepthSample, np.ndarray]]:
    """(sample, prediction) in sample order, from the saved file ``predictions`` (matched by name; an
    unnamed array by order) or else from the model of ``checkpoint`` batch by batch. Samples are
    consumed lazily, so only a batch of images is ever in memory."""
    if predictions is not None:
        yield from _saved_predictions(samples, predictions, hold, protocol)
    else:
        yield from _model_predictions(samples, load_depth_model(checkpoint, device), batch_size)


def _saved_predictions(
    samples: Iterable[DepthSample], path: Path, hold: str | None, protocol: str
) -> Iterator[tuple[DepthSample, np.ndarray]]:
    preds = open_predictions(path, hold)

    def count_error(count: int) -> MgdepthError:
        return MgdepthError(
            f"{path} holds {len(preds)} predictions but the {protocol} test set has "
            f"{count} images; predict the same split."
        )

    if isinstance(samples, list) and len(samples) != len(preds):
        raise count_error(len(samples))  # known up front: say so before evaluating anything
    if preds.names is None:  # an unnamed array: the test set's order
        count = 0
        for s in samples:
            if count == len(preds):
                raise count_error(count + 1 + sum(1 for _ in samples))
            yield s, preds.depth(count)
            count += 1
    else:
        where = {n: i for i, n in enumerate(preds.names)}
        count = 0
        for s in samples:
            if s.name not in where:
                raise MgdepthError(
                    f"{path} has no prediction named {s.name!r}; the names must be the "
                    "test set's (see docs/evaluation.md)."
                )
            count += 1
            yield s, preds.depth(where[s.name])
    if count != len(preds):
        raise count_error(count)


def _model_predictions(
    samples: Iterable[DepthSample], model, batch_size: int
) -> Iterator[tuple[DepthSample, np.ndarray]]:
    batch: list[DepthSample] = []
    for s in itertools.chain(samples, [None]):  # None flushes the last, partial batch
        if s is not None:
            batch.append(s)
        if batch and (s is None or len(batch) == batch_size):
            depths = predict_with_model(model, [b.load_image() for b in batch], batch_size)
            yield from zip(batch, depths, strict=True)
            batch = []
