"""Helpers every dataset preparer shares (KITTI raw and odometry, Cityscapes): the validation subset,
output sizes, numbered frame folders, image sizes from headers, and scene jobs planned (and checked)
before anything is written, then written with one progress bar."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from tqdm import tqdm

from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.calib import VeloToImage
from mgdepth.data.prepared_format import COMPLETE_MARKER, Frame, frame_name, scene_is_complete, write_scene
from mgdepth.data.velodyne import resized_depth
from mgdepth.errors import MgdepthError
from mgdepth.io import read_image

VAL_FRACTION = 0.1


def is_uint(text: str) -> bool:
    """ASCII digits only (``str.isdigit`` accepts characters such as '²' that ``int`` refuses)."""
    return text.isascii() and text.isdigit()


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
