"""KITTI: split lists, ``gt_depths.npz``, and the planning of the raw / odometry preparers.

What ``mgdepth prepare KIND`` (:mod:`mgdepth.commands.prepare.kitti`) runs:

- ``kitti-raw``: the raw dataset (Eigen split protocol of SfMLearner) -> one scene per drive and camera.
- ``kitti-odom``: the odometry dataset, sequences 00-08 for training, 09-10 for testing.
- ``kitti-gt-depth``: velodyne ground truth (:mod:`mgdepth.data.velodyne`) for every line of a split
  list -> ``gt_depths.npz``.

All scene output goes through :func:`mgdepth.data.prepared_format.write_scene`, so an interrupted
preparation is resumed by running the same command again. See ``docs/datasets.md``.
"""

from __future__ import annotations

import os
import re
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import numpy as np

from mgdepth.data.calib import (
    VeloToImage,
    odometry_intrinsics,
    raw_camera_intrinsics,
    read_raw_velo_to_image,
)
from mgdepth.data.preparers import SceneJob, image_size, is_uint, numbered_frames
from mgdepth.data.velodyne import depth_from_calib
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_path, check_npz_members, resolve_under
from mgdepth.poses import read_kitti_poses
from mgdepth.safe_paths import read_regular_text, require_regular_file

DATE_RE = re.compile(r"\d{4}_\d{2}_\d{2}")
DRIVE_RE = re.compile(r"(\d{4}_\d{2}_\d{2})_drive_\d{4}_sync")
TEST_SCENE_RE = re.compile(r"\d{4}_\d{2}_\d{2}_drive_\d{4}(_sync)?")
ODOM_TEST_SEQUENCES = ("09", "10")
ODOM_DEFAULT_SEQUENCES = "00-10"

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
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError) as err:
        # NotImplementedError: zipfile's answer to a central directory claiming a newer zip version.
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
            poses = list(read_kitti_poses(Path(poses_dir) / f"{seq}.txt").poses)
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


# --------------------------------------------------------------------------- kitti-gt-depth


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


