"""What a command was given to read: input planning for the commands that take files, folders and videos.

* ``predict-depth``: image files, folders of images and videos, each with collision-free output names
  (:func:`plan_inputs`), streamed frame by frame (:func:`frames_of`);
* ``predict-trajectory``: one prepared scene, folder of frames or video (:func:`open_sequence`), every
  N-th frame of it (:func:`subsample`);
* ``eval-depth``: the test samples of a protocol (:func:`depth_samples`).

Torch-free (``mgdepth --help`` imports the command modules); the readers are imported where they are used.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mgdepth.errors import MgdepthError

if TYPE_CHECKING:
    from mgdepth.evaluation.samples import DepthSample

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")


# --------------------------------------------------------------------------- predict-depth: many inputs


def natural_key(path: Path) -> list[object]:
    """frame2 < frame10: digit runs compare as numbers."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", path.name)]


def unique_name(path: Path, taken: set[str]) -> str:
    """The output name of ``path``: its stem; on a clash its stem and suffix (``img_jpg``); then ``-2``,
    ``-3``... Deterministic for a given input order, so reruns find their outputs again."""
    folder = path.is_dir()
    raw = path.resolve().name if folder else path.stem
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", raw).strip(".") or "input"
    suffix = "" if folder else path.suffix.lstrip(".").lower()
    candidates = [stem, f"{stem}_{suffix}" if suffix else stem]
    for name in candidates:
        if name not in taken:
            taken.add(name)
            return name
    k = 2
    while f"{candidates[-1]}-{k}" in taken:
        k += 1
    taken.add(f"{candidates[-1]}-{k}")
    return f"{candidates[-1]}-{k}"


@dataclass
class InputPlan:
    """One INPUT: ``kind`` image | folder | video, where its outputs go."""

    path: Path
    kind: str
    out_dir: Path
    name: str = ""  # output name of a single image
    files: list[Path] | None = None  # a folder's images, in natural order


def list_images(folder: Path) -> list[Path]:
    files = sorted(
        (
            p
            for p in folder.iterdir()
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
        ),
        key=natural_key,
    )
    if not files:
        raise MgdepthError(
            f"folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)}); give image files, a folder of "
            "images or a video."
        )
    return files


def plan_inputs(inputs: list[Path], out: Path) -> list[InputPlan]:
    """Check every INPUT and give each one collision-free output names: single images go to ``out``,
    a folder or video ``X`` to ``out/X/``."""
    taken: set[str] = set()
    plans = []
    for path in inputs:
        if path.is_dir():
            plans.append(InputPlan(path, "folder", out / unique_name(path, taken), files=list_images(path)))
        elif not path.exists():
            raise MgdepthError(f"input {path} does not exist; give image files, folders of images or videos.")
        elif path.suffix.lower() in VIDEO_SUFFIXES:
            plans.append(InputPlan(path, "video", out / unique_name(path, taken)))
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            plans.append(InputPlan(path, "image", out, name=unique_name(path, taken)))
        else:
            raise MgdepthError(
                f"input {path} is neither an image ({', '.join(IMAGE_SUFFIXES)}) nor a video "
                f"({', '.join(VIDEO_SUFFIXES)}) nor a folder."
            )
    return plans


def frames_of(plans: list[InputPlan]) -> Iterator[tuple[Path, Callable[[], np.ndarray], Path | None]]:
    """(output base, image loader, image file or None for a video frame) of every frame; videos are
    decoded one frame at a time."""
    from mgdepth.data.video import open_video
    from mgdepth.io import read_image

    for plan in plans:
        if plan.kind == "image":
            yield plan.out_dir / plan.name, (lambda p=plan.path: read_image(p)), plan.path
        elif plan.kind == "folder":
            taken: set[str] = set()
            for file in plan.files or []:
                yield plan.out_dir / unique_name(file, taken), (lambda p=file: read_image(p)), file
        else:
            source = open_video(plan.path)
            try:
                yield plan.out_dir / "000000", (lambda f=source.first: f), None
                for index, frame in enumerate(source.frames, start=1):
                    yield plan.out_dir / f"{index:06d}", (lambda f=frame: f), None
            finally:
                source.close()


def known_frame_count(plans: list[InputPlan]) -> int | None:
    """How many frames the plans hold, or None when a video's length is not known before decoding."""
    if any(p.kind == "video" for p in plans):
        return None
    return sum(1 if p.kind == "image" else len(p.files or []) for p in plans)


# --------------------------------------------------------------------------- predict-trajectory: one input


@dataclass
class FrameSequence:
    """Frames of the input plus what is known about them."""

    name: str
    frames: Iterator[np.ndarray]
    total: int | None
    fps: float | None
    gt: np.ndarray | None  # (N,4,4) one per input frame (prepared scene's poses.txt)
    close: Callable[[], None]
    intrinsics: np.ndarray | None = None  # 3x3 at the frames' size (prepared scene's cam.txt)


def open_sequence(path: Path) -> FrameSequence:
    from mgdepth.data.prepared import is_prepared_scene, load_scene
    from mgdepth.data.video import open_input
    from mgdepth.io import read_image

    if is_prepared_scene(path):
        scene = load_scene(path)
        return FrameSequence(
            scene.name,
            (read_image(f) for f in scene.frames),
            len(scene.frames),
            None,
            scene.poses,
            lambda: None,
            scene.intrinsics,
        )
    source = open_input(path)  # a folder of frames or a video; errors name the path

    def frames() -> Iterator[np.ndarray]:
        yield source.first
        yield from source.frames

    name = path.resolve().name if path.is_dir() else path.stem
    return FrameSequence(name, frames(), source.total, source.fps, None, source.close)


def subsample(frames: Iterator[np.ndarray], every: int, kept: list[int]) -> Iterator[np.ndarray]:
    """Every ``every``-th frame; the input index of each one kept is appended to ``kept``."""
    for index, frame in enumerate(frames):
        if index % every == 0:
            kept.append(index)
            yield frame


# --------------------------------------------------------------------------- eval-depth: test samples


def depth_samples(
    protocol: str,
    data: Path,
    split: Path | None,
    gt_depth: Path | None = None,
    allow_pickle: bool = False,
    velodyne_depth: str = "lidar-x",
) -> Iterable[DepthSample]:
    """The test samples of ``protocol`` (kitti: lazily, from a split list; make3d; generic: a prepared
    folder's scenes)."""
    from mgdepth.evaluation.samples import generic_samples, kitti_samples, make3d_samples

    if protocol == "kitti":
        if split is None:
            raise MgdepthError("--protocol kitti needs --split (e.g. the Eigen test_files.txt)")
        return kitti_samples(data, split, gt_depth, allow_pickle, velodyne_depth)
    if protocol == "make3d":
        return make3d_samples(data)
    return generic_samples(data, split)
