"""KITTI: velodyne ground-truth depth, split lists, ``gt_depths.npz``, and the raw / odometry preparers.

Preparers (``mgdepth prepare KIND``):

- ``kitti-raw``: the raw dataset (Eigen split protocol of SfMLearner) -> one scene per drive and camera.
- ``kitti-odom``: the odometry dataset, sequences 00-08 for training, 09-10 for testing.
- ``kitti-gt-depth``: velodyne ground truth for every line of a split list -> ``gt_depths.npz``.

All scene output goes through :func:`mgdepth.data.prepared_format.write_scene`, so an interrupted
preparation is resumed by running the same command again. See ``docs/datasets.md``.
"""

from __future__ import annotations

import argparse
import os
import re
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import numpy as np

from mgdepth.data.calib import (
    VeloToImage,
    odometry_intrinsics,
    raw_camera_intrinsics,
    read_raw_velo_to_image,
)
from mgdepth.data.prepared_format import (
    COMPLETE_MARKER,
    Frame,
    frame_name,
    scene_is_complete,
    write_scene,
    write_split_files,
)
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_path, check_npz_members, read_image, resolve_under
from mgdepth.safe_paths import read_regular_bytes, read_regular_text, require_regular_file

DATE_RE = re.compile(r"\d{4}_\d{2}_\d{2}")
DRIVE_RE = re.compile(r"(\d{4}_\d{2}_\d{2})_drive_\d{4}_sync")
TEST_SCENE_RE = re.compile(r"\d{4}_\d{2}_\d{2}_drive_\d{4}(_sync)?")
ODOM_TEST_SEQUENCES = ("09", "10")
ODOM_DEFAULT_SEQUENCES = "00-10"
VAL_FRACTION = 0.1

# --------------------------------------------------------------------------- split lists


class SplitEntry(NamedTuple):
    """One split-list line: ``folder`` relative to the dataset root (``<date>/<drive>`` for raw,
    the sequence number for odometry), integer ``frame`` and ``side`` ``l`` (image_02) or ``r`` (image_03)."""

    folder: str
    frame: int
    side: str


_SFM_LINE_RE = re.compile(r"(?P<folder>.+)/image_0(?P<cam>[23])/data/(?P<frame>\d+)\.(png|jpg)")


def read_split_list(path: str | os.PathLike, root: str | os.PathLike | None = None) -> list[SplitEntry]:
    """Read ``<date>/<drive> <frame> l|r`` lines (monodepth2) or ``<date>/<drive>/image_02/data/<frame>.png``
    lines (SfMLearner). Folders must stay inside ``root`` (checked with :func:`resolve_under` when
    given, lexically otherwise); a malformed line raises :class:`MgdepthError` with its number."""
    path = Path(path)
    try:
        text = read_regular_text(path, "split list")
    except FileNotFoundError:
        raise MgdepthError(f"split list {path} does not exist; pass the path of a split file.") from None
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read split list {path}: {err}.") from err
    entries = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        entry = _parse_split_line(line)
        if entry is None:
            raise MgdepthError(
                f"split list {path} line {line_no} is malformed: {raw[:80]!r}; expected "
                "'<date>/<drive> <frame> l|r' or '<date>/<drive>/image_02/data/<frame>.png'."
            )
        _check_inside(entry.folder, root, f"split list {path} line {line_no}")
        entries.append(entry)
    if not entries:
        raise MgdepthError(f"split list {path} has no entries.")
    return entries


def is_uint(text: str) -> bool:
    """ASCII digits only (``str.isdigit`` accepts characters such as '²' that ``int`` refuses)."""
    return text.isascii() and text.isdigit()


def _parse_split_line(line: str) -> SplitEntry | None:
    fields = line.split()
    if len(fields) == 3 and is_uint(fields[1]) and fields[2] in ("l", "r"):
        return SplitEntry(fields[0].rstrip("/"), int(fields[1]), fields[2])
    if len(fields) == 1 and (m := _SFM_LINE_RE.fullmatch(fields[0])):
        return SplitEntry(m["folder"], int(m["frame"]), "l" if m["cam"] == "2" else "r")
    return None


def _check_inside(folder: str, root: str | os.PathLike | None, where: str) -> None:
    try:
        if root is not None:
            resolve_under(root, folder)
            return
        pure = PurePosixPath(folder)
        if pure.is_absolute() or folder.startswith("\\") or ".." in pure.parts or "\x00" in folder:
            raise MgdepthError(f"path {folder!r} is absolute or climbs out with '..'.")
    except MgdepthError as err:
        raise MgdepthError(f"{where}: {err} Split lists name folders relative to the dataset root.") from None


def side_to_cam(side: str) -> int:
    return 2 if side == "l" else 3


def velodyne_path(raw_root: str | os.PathLike, entry: SplitEntry) -> Path:
    return resolve_under(raw_root, f"{entry.folder}/velodyne_points/data/{entry.frame:010d}.bin")


# --------------------------------------------------------------------------- velodyne depth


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
    from mgdepth.geometry import resize_intrinsics

    rescale = resize_intrinsics(np.eye(3), full_hw, out_hw)  # pixel map u' = (u + 0.5) s - 0.5
    points = load_velodyne_points(velo_path)
    return project_velodyne(points, rescale @ calib.matrix(), out_hw, False, value=value)


# --------------------------------------------------------------------------- gt_depths.npz


def save_gt_depths_npz(path: str | os.PathLike, depths: Iterable[np.ndarray]) -> int:
    """Write depth maps (any sizes) to an ``.npz`` with one float32 array a key (``depth_000000``, ...),
    atomically and streaming, so it never needs pickle to read. Returns the number written."""
    count = 0
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for depth in depths:
                arr = np.ascontiguousarray(depth, dtype=np.float32)
                if arr.ndim != 2:
                    raise MgdepthError(
                        f"depth map {count} for {path} has shape {arr.shape}; expected (H, W)."
                    )
                with zf.open(f"depth_{count:06d}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, arr, allow_pickle=False)
                count += 1
    return count


def save_gt_depths_monodepth2(path: str | os.PathLike, depths: Iterable[np.ndarray]) -> int:
    """Write depth maps as monodepth2's ``export_gt_depth.py`` does: ``np.savez_compressed`` with one
    key ``data``, a 1-D object array of float32 maps (reading it needs ``allow_pickle=True``).
    Returns the number written."""
    maps = [np.asarray(d, dtype=np.float32) for d in depths]
    for i, arr in enumerate(maps):
        if arr.ndim != 2:
            raise MgdepthError(f"depth map {i} for {path} has shape {arr.shape}; expected (H, W).")
    data = np.empty(len(maps), dtype=object)  # object array even when all sizes agree
    for i, arr in enumerate(maps):
        data[i] = arr
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, data=data)
    return len(maps)


_KEY_RE = re.compile(r"depth_(\d{6,})")


def load_gt_depths_npz(path: str | os.PathLike, allow_pickle: bool = False) -> list[np.ndarray]:
    """Read ground-truth depths: our files (``depth_NNNNNN`` keys), a stacked ``data`` array, or
    monodepth2's ``export_gt_depth.py`` output (``data`` as an object array, which needs pickle:
    refused unless ``allow_pickle=True`` because unpickling can run code from the file)."""
    path = Path(path)
    if not path.is_file():
        raise MgdepthError(
            f"ground-truth file {path} does not exist; create it with `mgdepth prepare kitti-gt-depth`."
        )
    require_regular_file(path, "ground-truth file")
    try:
        check_npz_members(path, "ground-truth file", "biufO")  # objects: refused below, with the reason
        npz = np.load(path, allow_pickle=allow_pickle)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise MgdepthError(
            f"ground-truth file {path} is not a readable .npz ({err}); regenerate it."
        ) from err
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise MgdepthError(f"ground-truth file {path} is a single .npy array, not an .npz; regenerate it.")
    try:
        with npz:
            if "data" in npz.files:
                maps = _read_data_key(npz, path)
            else:
                maps = _read_depth_keys(npz, path)
    except MgdepthError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError) as err:
        # Members are read lazily: a damaged archive fails here, not in np.load.
        raise MgdepthError(
            f"ground-truth file {path} is damaged ({type(err).__name__}: {err}); regenerate it."
        ) from err
    for i, depth in enumerate(maps):
        if depth.ndim != 2 or depth.dtype.kind not in "fiu":
            raise MgdepthError(
                f"ground-truth file {path} map {i} has shape {depth.shape} / {depth.dtype}; expected (H, W)."
            )
    return [np.asarray(d, dtype=np.float32) for d in maps]


def _read_data_key(npz: np.lib.npyio.NpzFile, path: Path) -> list[np.ndarray]:
    try:
        data = npz["data"]
    except ValueError as err:
        if "pickle" not in str(err):
            raise MgdepthError(f"ground-truth file {path}: cannot read 'data' ({err}).") from err
        raise MgdepthError(
            f"ground-truth file {path} stores 'data' as an object array (monodepth2's export_gt_depth.py "
            "format), which numpy can only read by unpickling; unpickling a file can run code from it, so "
            "it is refused by default. If you trust the file pass allow_pickle=True (CLI: --allow-pickle), "
            "or regenerate it pickle-free with `mgdepth prepare kitti-gt-depth`."
        ) from None
    if data.dtype == object:
        return [np.asarray(d) for d in data]
    if data.ndim == 3:
        return list(data)
    raise MgdepthError(
        f"ground-truth file {path} 'data' has shape {data.shape}; expected (N, H, W) or a list."
    )


def _read_depth_keys(npz: np.lib.npyio.NpzFile, path: Path) -> list[np.ndarray]:
    numbered = {}
    for key in npz.files:
        m = _KEY_RE.fullmatch(key)
        if m is None:
            raise MgdepthError(
                f"ground-truth file {path} has unexpected key {key!r}; expected 'data' or depth_NNNNNN."
            )
        numbered[int(m[1])] = key
    if not numbered:
        raise MgdepthError(f"ground-truth file {path} holds no depth maps.")
    if sorted(numbered) != list(range(len(numbered))):
        raise MgdepthError(f"ground-truth file {path} is missing some depth_NNNNNN keys; regenerate it.")
    return [npz[numbered[i]] for i in range(len(numbered))]


# --------------------------------------------------------------------------- shared preparer helpers


def pick_val(names: Iterable[str], fraction: float = VAL_FRACTION) -> set[str]:
    """Deterministic validation subset: of the sorted names, ``max(1, round(fraction * n))`` evenly
    spaced ones (none when fraction is 0 or there are fewer than 2 names)."""
    ordered = sorted(set(names))
    if not 0 <= fraction < 1:
        raise MgdepthError(f"validation fraction must be in [0, 1), got {fraction}.")
    if fraction == 0 or len(ordered) < 2:
        return set()
    count = max(1, round(fraction * len(ordered)))
    return {ordered[int((k + 0.5) * len(ordered) / count)] for k in range(count)}


def resize_rgb(image: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Bilinear (area-aware when shrinking) resize of a uint8 RGB image, pixel-centre aligned."""
    from PIL import Image

    if image.shape[:2] == tuple(out_hw):
        return image
    pil = Image.fromarray(image).resize((out_hw[1], out_hw[0]), Image.Resampling.BILINEAR)
    return np.asarray(pil, dtype=np.uint8)


def check_out_size(height: int, width: int) -> tuple[int, int]:
    if height < 8 or width < 8 or height > 4096 or width > 8192:
        raise MgdepthError(
            f"output size {height}x{width} is out of range; use e.g. --height 128 --width 416."
        )
    return height, width


def numbered_frames(folder: Path, ext: str, what: str) -> list[Path]:
    """Frames ``<digits>.<ext>`` in ``folder`` sorted by number; refuses gaps (an incomplete extraction)."""
    if not folder.is_dir():
        raise MgdepthError(
            f"{what}: folder {folder} does not exist; check the dataset layout (see docs/datasets.md)."
        )
    files = sorted(folder.glob(f"*.{ext}"))
    numbers = []
    for f in files:
        if not is_uint(f.stem):
            raise MgdepthError(f"{what}: unexpected file {f} (frames are named by number); move it away.")
        numbers.append(int(f.stem))
    if not files:
        raise MgdepthError(f"{what}: no .{ext} frames in {folder}; extract the images there.")
    order = np.argsort(numbers, kind="stable")
    files = [files[i] for i in order]
    numbers = [numbers[i] for i in order]
    expected = range(numbers[0], numbers[0] + len(numbers))
    if numbers != list(expected):
        missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
        raise MgdepthError(
            f"{what}: {len(missing)} frame(s) missing in {folder} (first missing: {missing[0]}); "
            "re-extract the archive so the frames are complete."
        )
    return files


def sized_frames(
    paths: list[Path], expected_hw: tuple[int, int], out_hw: tuple[int, int]
) -> Iterator[np.ndarray]:
    """Read, size-check and resize frames one at a time."""
    for path in paths:
        image = read_image(path)
        if image.shape[:2] != tuple(expected_hw):
            raise MgdepthError(
                f"image {path} is {image.shape[1]}x{image.shape[0]}, expected "
                f"{expected_hw[1]}x{expected_hw[0]} (the calibrated size of this camera / the size of "
                "the scene's first frame); wrong calibration or a damaged file."
            )
        yield resize_rgb(image, out_hw)


def image_size(path: Path) -> tuple[int, int]:
    """(H, W) of an image from its header (no decoding)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return img.height, img.width
    except (UnidentifiedImageError, OSError) as err:
        raise MgdepthError(f"image {path} is corrupt or unreadable ({err}); re-extract it.") from err
    except Image.DecompressionBombError as err:  # a header claiming a giant size
        raise MgdepthError(f"image {path} is too large to open safely ({err}); resize or remove it.") from err


@dataclass
class SceneJob:
    """Everything needed to write one scene, planned (and validated) before anything is written."""

    name: str
    images: list[Path]
    full_hw: tuple[int, int]
    intrinsics: np.ndarray  # at full_hw
    depth: list[Path] | None = None  # velodyne scans, one per image
    velo_calib: VeloToImage | None = None
    poses: list[np.ndarray] | None = None
    depth_value: str = "lidar-x"  # what a depth pixel stores (project_velodyne)


def complete_scene_matches(scene_dir: Path, frames: int, out_hw: tuple[int, int], image_ext: str) -> bool:
    """True if ``scene_dir`` is complete with the same frame count, size and format as this run
    asks for; False if unfinished; an error if it is complete but was prepared differently."""
    if not scene_is_complete(scene_dir):
        return False
    try:
        count = int((scene_dir / COMPLETE_MARKER).read_text().split()[0])
        size = image_size(scene_dir / f"{frame_name(0)}.{image_ext}")
    except (OSError, ValueError, IndexError, MgdepthError):
        count, size = -1, None
    if count != frames or size != tuple(out_hw):
        raise MgdepthError(
            f"scene {scene_dir} is complete but was prepared differently (frames {count}, size {size}, "
            f"{image_ext} frames); this run expects {frames} {image_ext} frames of {out_hw[0]}x{out_hw[1]}. "
            "Use a new --out folder, or delete that scene to redo it."
        )
    return True


def write_jobs(
    out_dir: Path, jobs: list[SceneJob], out_hw: tuple[int, int], image_ext: str, desc: str
) -> dict:
    """Write every job's scene (complete scenes are skipped) with one progress bar over frames."""
    from tqdm import tqdm

    from mgdepth.geometry import resize_intrinsics

    written, skipped = [], []
    with tqdm(total=sum(len(j.images) for j in jobs), desc=desc, unit="frame") as bar:
        for job in jobs:
            if complete_scene_matches(out_dir / job.name, len(job.images), out_hw, image_ext):
                skipped.append(job.name)
                bar.update(len(job.images))
                continue
            K = resize_intrinsics(job.intrinsics, job.full_hw, out_hw)
            write_scene(out_dir, job.name, _job_frames(job, out_hw, bar), K, image_ext=image_ext)
            written.append(job.name)
    return {"written": written, "skipped": skipped}


def _job_frames(job: SceneJob, out_hw: tuple[int, int], bar) -> Iterator[Frame]:
    for i, image in enumerate(sized_frames(job.images, job.full_hw, out_hw)):
        depth = None
        if job.depth is not None:
            depth = resized_depth(job.velo_calib, job.depth[i], job.full_hw, out_hw, job.depth_value)
        pose = job.poses[i] if job.poses is not None else None
        yield Frame(image=image, depth=depth, pose=pose)
        bar.update(1)


def report(summary: dict, out_dir: Path, splits: dict[str, list[str]]) -> None:
    sizes = ", ".join(f"{k} {len(v)}" for k, v in splits.items())
    print(
        f"wrote {len(summary['written'])} scene(s), skipped {len(summary['skipped'])} already complete, "
        f"to {out_dir} (scenes: {sizes})"
    )


def add_size_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--height", type=int, default=128, help="output frame height (default 128)")
    parser.add_argument("--width", type=int, default=416, help="output frame width (default 416)")
    parser.add_argument("--image-ext", choices=("png", "jpg"), default="png", help="output image format")


# --------------------------------------------------------------------------- kitti-raw


def read_static_frames(path: str | os.PathLike) -> dict[str, set[int]]:
    """SfMLearner's static_frames.txt: ``<date> <drive> <frame>`` lines -> {drive: {frame, ...}}."""
    static: dict[str, set[int]] = {}
    for line_no, fields in _text_lines(path, "static-frames file"):
        if len(fields) != 3 or not is_uint(fields[2]) or not fields[1].startswith(fields[0]):
            raise MgdepthError(
                f"static-frames file {path} line {line_no} is malformed ({' '.join(fields)!r}); expected "
                "'<date> <date>_drive_NNNN_sync <frame>' as in SfMLearner's static_frames.txt."
            )
        static.setdefault(fields[1], set()).add(int(fields[2]))
    return static


def read_test_scenes(path: str | os.PathLike) -> set[str]:
    """SfMLearner's test_scenes_eigen.txt: ``<date>_drive_NNNN`` lines -> set of drive names (no _sync)."""
    scenes = set()
    for line_no, fields in _text_lines(path, "test-scenes file"):
        if len(fields) != 1 or not TEST_SCENE_RE.fullmatch(fields[0]):
            raise MgdepthError(
                f"test-scenes file {path} line {line_no} is malformed ({' '.join(fields)!r}); expected "
                "'<date>_drive_NNNN' as in SfMLearner's test_scenes_eigen.txt."
            )
        scenes.add(fields[0].removesuffix("_sync"))
    return scenes


def _text_lines(path: str | os.PathLike, what: str) -> Iterator[tuple[int, list[str]]]:
    try:
        text = read_regular_text(path, what)
    except FileNotFoundError:
        raise MgdepthError(f"{what} {path} does not exist.") from None
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(f"cannot read {what} {path}: {err}.") from err
    for line_no, raw in enumerate(text.splitlines(), start=1):
        if raw.strip() and not raw.lstrip().startswith("#"):
            yield line_no, raw.split()


def find_raw_drives(root: Path) -> list[Path]:
    """Drive folders ``ROOT/<date>/<date>_drive_NNNN_sync``, sorted."""
    if not root.is_dir():
        raise MgdepthError(f"KITTI raw root {root} does not exist or is not a folder.")
    drives = []
    for date_dir in sorted(p for p in root.iterdir() if p.is_dir() and DATE_RE.fullmatch(p.name)):
        for drive in sorted(date_dir.iterdir()):
            m = DRIVE_RE.fullmatch(drive.name)
            if drive.is_dir() and m and m[1] == date_dir.name:
                drives.append(drive)
    if not drives:
        raise MgdepthError(
            f"no drives found under {root}; expected ROOT/<date>/<date>_drive_NNNN_sync/image_02/data/*.png "
            "(the KITTI raw 'synced+rectified' archives extracted in place)."
        )
    return drives


def plan_raw_scenes(
    root: Path,
    cams: list[int],
    static: dict[str, set[int]],
    test_scenes: set[str],
    with_depth: bool,
    depth_value: str = "lidar-x",
) -> tuple[list[SceneJob], list[str]]:
    """(jobs for the training drives, names of the excluded test drives); validates all inputs."""
    jobs, excluded = [], []
    for drive in find_raw_drives(root):
        if drive.name.removesuffix("_sync") in test_scenes:
            excluded.append(drive.name)
            continue
        date_dir = drive.parent
        for cam in cams:
            K, full_hw = raw_camera_intrinsics(date_dir, cam)
            what = f"drive {drive.name} camera 0{cam}"
            frames = numbered_frames(drive / f"image_0{cam}" / "data", "png", what)
            removed = static.get(drive.name, set())
            frames = [f for f in frames if int(f.stem) not in removed]
            if not frames:
                print(f"note: {what} has only static frames; left out")
                continue
            job = SceneJob(f"{drive.name}_0{cam}", frames, full_hw, K)
            if with_depth:
                job.velo_calib = read_raw_velo_to_image(date_dir, cam)
                job.depth_value = depth_value
                job.depth = [drive / "velodyne_points" / "data" / f"{f.stem}.bin" for f in frames]
                missing = [p for p in job.depth if not p.is_file()]
                if missing:
                    raise MgdepthError(
                        f"{what}: {len(missing)} velodyne file(s) missing, first {missing[0]}; extract the "
                        "drive's velodyne_points or drop --with-depth."
                    )
            jobs.append(job)
    return jobs, excluded


def _cams(value: str) -> list[int]:
    return {"02": [2], "03": [3], "both": [2, 3]}[value]


def add_raw_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--raw", required=True, type=Path, help="KITTI raw root (holds the <date> folders)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)")
    add_size_arguments(parser)
    parser.add_argument("--static-frames", type=Path, help="SfMLearner static_frames.txt: frames to remove")
    parser.add_argument(
        "--test-scenes", type=Path, help="SfMLearner test_scenes_eigen.txt: drives to exclude"
    )
    parser.add_argument("--cam", choices=("02", "03", "both"), default="both", help="colour camera(s) to use")
    parser.add_argument("--with-depth", action="store_true", help="also write velodyne depth per frame")
    add_velodyne_depth_argument(parser)
    parser.add_argument(
        "--val-fraction", type=float, default=VAL_FRACTION, help="share of drives for val.txt"
    )


def run_raw(args: argparse.Namespace) -> int:
    out_hw = check_out_size(args.height, args.width)
    static = read_static_frames(args.static_frames) if args.static_frames else {}
    test_scenes = read_test_scenes(args.test_scenes) if args.test_scenes else set()
    if not args.test_scenes:
        print(
            "note: no --test-scenes given; every drive is used for training "
            "(pass test_scenes_eigen.txt for the Eigen split)"
        )
    jobs, excluded = plan_raw_scenes(
        Path(args.raw), _cams(args.cam), static, test_scenes, args.with_depth, args.velodyne_depth
    )
    if not jobs:
        raise MgdepthError(f"no training drives left under {args.raw} after excluding the test scenes.")
    val_drives = pick_val({j.name[:-3] for j in jobs}, args.val_fraction)
    splits = {
        "train": [j.name for j in jobs if j.name[:-3] not in val_drives],
        "val": [j.name for j in jobs if j.name[:-3] in val_drives],
    }
    out = Path(args.out)
    summary = write_jobs(out, jobs, out_hw, args.image_ext, "kitti-raw")
    write_split_files(out, splits)
    if excluded:
        print(f"excluded {len(excluded)} test drive(s)")
    report(summary, out, splits)
    return 0


# --------------------------------------------------------------------------- kitti-odom


def parse_sequences(spec: str) -> list[str]:
    """``"00-10"`` or ``"00,02,09"`` (ranges allowed in the list) -> two-digit sequence names."""
    seqs: list[str] = []
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d{1,2})(?:-(\d{1,2}))?", part)
        if m is None:
            raise MgdepthError(f"--sequences {spec!r}: {part!r} is not a number or range like 00-10.")
        lo, hi = int(m[1]), int(m[2] or m[1])
        if hi < lo or hi > 21:
            raise MgdepthError(f"--sequences {spec!r}: range {part!r} must be ascending within 00-21.")
        seqs.extend(f"{n:02d}" for n in range(lo, hi + 1) if f"{n:02d}" not in seqs)
    return seqs


def read_kitti_poses(path: Path) -> list[np.ndarray]:
    """KITTI pose file: 12 numbers a line (row-major 3x4 camera-to-world) -> 4x4 matrices."""
    poses = []
    for line_no, fields in _text_lines(path, "pose file"):
        try:
            values = np.array([float(v) for v in fields], dtype=np.float64)
        except ValueError:
            values = np.zeros(0)
        if values.size != 12 or not np.all(np.isfinite(values)):
            raise MgdepthError(f"pose file {path} line {line_no} must hold 12 finite numbers (a 3x4 pose).")
        pose = np.eye(4)
        pose[:3] = values.reshape(3, 4)
        poses.append(pose)
    return poses


def plan_odom_scenes(
    root: Path, sequences: list[str], poses_dir: Path | None, val_fraction: float
) -> tuple[list[SceneJob], dict[str, list[str]]]:
    seq_root = root / "sequences"
    if not seq_root.is_dir():
        raise MgdepthError(
            f"KITTI odometry root {root} has no sequences/ folder; expected ROOT/sequences/NN/image_2."
        )
    jobs: list[SceneJob] = []
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for seq in sequences:
        seq_dir = seq_root / seq
        frames = numbered_frames(seq_dir / "image_2", "png", f"odometry sequence {seq}")
        K = odometry_intrinsics(seq_dir / "calib.txt", "P2")
        full_hw = image_size(frames[0])
        poses = None
        if poses_dir is not None and int(seq) <= 10:  # public ground truth exists for 00-10 only
            poses = read_kitti_poses(Path(poses_dir) / f"{seq}.txt")
            if len(poses) != len(frames):
                raise MgdepthError(
                    f"pose file {Path(poses_dir) / f'{seq}.txt'} has {len(poses)} poses but "
                    f"sequence {seq} has "
                    f"{len(frames)} frames in {seq_dir / 'image_2'}; use the poses of the same sequence."
                )
        if seq in ODOM_TEST_SEQUENCES:
            jobs.append(SceneJob(seq, frames, full_hw, K, poses=poses))
            splits["test"].append(seq)
            continue
        n_val = int(round(len(frames) * val_fraction)) if len(frames) > 1 else 0
        cut = len(frames) - n_val
        jobs.append(SceneJob(seq, frames[:cut], full_hw, K, poses=poses[:cut] if poses else None))
        splits["train"].append(seq)
        if n_val:
            jobs.append(
                SceneJob(f"{seq}_val", frames[cut:], full_hw, K, poses=poses[cut:] if poses else None)
            )
            splits["val"].append(f"{seq}_val")
    return jobs, splits


def add_odom_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--odom", required=True, type=Path, help="KITTI odometry root (holds sequences/)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (prepared format)")
    add_size_arguments(parser)
    parser.add_argument(
        "--poses", type=Path, help="folder of ground-truth poses NN.txt (written as poses.txt)"
    )
    parser.add_argument(
        "--sequences",
        default=ODOM_DEFAULT_SEQUENCES,
        help="sequences to prepare, e.g. 00-10 or 00,09 (default 00-10)",
    )
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=VAL_FRACTION,
        help="last share of each training sequence written as scene NN_val for val.txt (0: none)",
    )


def run_odom(args: argparse.Namespace) -> int:
    out_hw = check_out_size(args.height, args.width)
    if not 0 <= args.val_fraction < 1:
        raise MgdepthError(f"--val-fraction must be in [0, 1), got {args.val_fraction}.")
    jobs, splits = plan_odom_scenes(
        Path(args.odom), parse_sequences(args.sequences), args.poses, args.val_fraction
    )
    out = Path(args.out)
    summary = write_jobs(out, jobs, out_hw, args.image_ext, "kitti-odom")
    write_split_files(out, splits)
    report(summary, out, splits)
    return 0


# --------------------------------------------------------------------------- kitti-gt-depth


def add_velodyne_depth_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--velodyne-depth",
        choices=VELODYNE_DEPTH,
        default="lidar-x",
        help="what a ground-truth pixel stores: lidar-x, the point's forward coordinate in the velodyne "
        "frame (default; monodepth2's export_gt_depth.py, vel_depth=True, the published Eigen numbers), "
        "or camera-z, its depth along the camera axis (about 0.27 m smaller)",
    )


def gt_depth_maps(
    raw_root: Path, entries: list[SplitEntry], split_path: Path, value: str = "lidar-x"
) -> Iterator[np.ndarray]:
    """Velodyne ground truth for each split entry (camera from its side), validated before the first map."""
    jobs = []
    calibs: dict[str, VeloToImage] = {}  # one read per date and camera, local to this call
    for line, entry in enumerate(entries, start=1):
        parts = PurePosixPath(entry.folder).parts
        if len(parts) != 2 or not DATE_RE.fullmatch(parts[0]):
            raise MgdepthError(
                f"split list {split_path} entry {line} ({entry.folder!r}) is not '<date>/<drive>'."
            )
        velo = velodyne_path(raw_root, entry)
        if not velo.is_file():
            raise MgdepthError(
                f"split list {split_path} entry {line} names {velo}, which does not exist; "
                "extract that drive's "
                "velodyne_points or use a split list for the drives you have."
            )
        cam = side_to_cam(entry.side)
        key = f"{parts[0]}/{cam}"
        if key not in calibs:
            calibs[key] = read_raw_velo_to_image(resolve_under(raw_root, parts[0]), cam)
        jobs.append((calibs[key], velo))
    return (depth_from_calib(calib, velo, calib.image_hw, value) for calib, velo in jobs)


def add_gt_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--raw", required=True, type=Path, help="KITTI raw root (holds the <date> folders)")
    parser.add_argument(
        "--split", required=True, type=Path, help="split list, e.g. splits/eigen/test_files.txt"
    )
    parser.add_argument("--out", required=True, type=Path, help="output .npz (e.g. gt_depths.npz)")
    add_velodyne_depth_argument(parser)
    parser.add_argument(
        "--layout",
        choices=("mgdepth", "monodepth2"),
        default="mgdepth",
        help="mgdepth: one array a map, readable without pickle (default); monodepth2: the pickled "
        "object array under key 'data' that monodepth2's evaluate_depth.py reads",
    )


def run_gt(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    raw = Path(args.raw)
    if not raw.is_dir():
        raise MgdepthError(f"KITTI raw root {raw} does not exist or is not a folder.")
    entries = read_split_list(args.split, root=raw)
    maps = gt_depth_maps(raw, entries, Path(args.split), args.velodyne_depth)
    bar = tqdm(maps, total=len(entries), desc="kitti-gt-depth", unit="frame")
    save = save_gt_depths_monodepth2 if args.layout == "monodepth2" else save_gt_depths_npz
    count = save(args.out, bar)
    print(f"wrote {count} ground-truth depth map(s) to {args.out}")
    return 0


PREPARERS = [
    (
        "kitti-raw",
        "KITTI raw (Eigen split protocol) -> prepared scenes per drive and camera",
        add_raw_arguments,
        run_raw,
    ),
    (
        "kitti-odom",
        "KITTI odometry sequences 00-08 train, 09-10 test -> prepared scenes",
        add_odom_arguments,
        run_odom,
    ),
    (
        "kitti-gt-depth",
        "velodyne ground-truth depth for a split list -> gt_depths.npz",
        add_gt_arguments,
        run_gt,
    ),
]
