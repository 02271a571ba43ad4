"""`mgdepth prepare video`: turn a user's own video (or a folder of frames) into one prepared scene.

Frames are streamed (never all in memory), optionally subsampled (``--every N`` or ``--fps F``),
resized to the training resolution, and frames that barely differ from the last kept one (a parked
car, a paused walk) are dropped: with no camera motion, view reconstruction (Eq. (3)) teaches nothing.
The scene goes into ``train.txt`` and ``val.txt`` of the output folder (both list it; add other scenes
to ``val.txt`` for a held-out validation). Rerunning the same command skips a complete scene.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.camera.intrinsics import crop_intrinsics, resize_intrinsics
from mgdepth.data.augment import resize_image
from mgdepth.data.prepared_format import (
    Frame,
    write_split_files,
)
from mgdepth.errors import MgdepthError
from mgdepth.io import read_image
from mgdepth.safe_paths import require_regular_file

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
FOLDER_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MIN_FRAMES = 3  # the shortest snippet a scene must hold to be used at all
SCENE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass
class VideoStats:
    """Counts filled in while the frames stream through."""

    read: int = 0
    subsampled_out: int = 0
    static_dropped: int = 0
    kept: int = 0


@dataclass
class FrameSource:
    """Where frames come from: an iterator of uint8 HxWx3 arrays plus what is known up front."""

    frames: Iterator[np.ndarray]
    first: np.ndarray  # the first frame (already taken from ``frames``), for the input size
    fps: float | None
    total: int | None
    close: Callable[[], None]  # releases the decoder
    first_path: Path | None = None  # a folder's first image (its EXIF may give the intrinsics)


# --------------------------------------------------------------------------- reading


def _natural_key(path: Path) -> list[object]:
    """frame2 < frame10: compare digit runs as numbers."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", path.name)]


def open_folder(folder: Path) -> FrameSource:
    """Frames from a folder of images, in natural name order; all must share one size."""
    files = sorted(
        (p for p in folder.iterdir()
         if p.suffix.lower() in FOLDER_IMAGE_SUFFIXES and not p.name.startswith(".")),
        key=_natural_key,
    )
    if not files:
        raise MgdepthError(
            f"folder {folder} holds no images ({', '.join(FOLDER_IMAGE_SUFFIXES)}); point INPUT at a video "
            "file or a folder of frames."
        )
    first = read_image(files[0])

    def rest() -> Iterator[np.ndarray]:
        for path in files[1:]:
            image = read_image(path)
            if image.shape != first.shape:
                raise MgdepthError(
                    f"frame {path} is {image.shape[1]}x{image.shape[0]} but {files[0].name} is "
                    f"{first.shape[1]}x{first.shape[0]}; all frames of a folder must share one size."
                )
            yield image

    return FrameSource(rest(), first, None, len(files), lambda: None, files[0])


def open_video(path: Path) -> FrameSource:
    """Frames decoded one at a time by ffmpeg (imageio-ffmpeg), never the whole video in memory."""
    require_regular_file(path, "video")  # ffmpeg would wait forever on a FIFO
    import imageio.v2 as imageio

    try:
        reader = imageio.get_reader(str(path), format="FFMPEG")
        meta = reader.get_meta_data()
    except Exception as err:  # noqa: BLE001 - ffmpeg reports bad files through several exception types
        raise MgdepthError(
            f"cannot read video {path} ({type(err).__name__}: {err}); is it a valid video?"
        ) from err
    fps = meta.get("fps")
    fps = float(fps) if fps and np.isfinite(fps) and fps > 0 else None
    nframes = meta.get("nframes")
    known = isinstance(nframes, int | float) and np.isfinite(nframes) and nframes > 0
    total = int(nframes) if known else None

    def frames() -> Iterator[np.ndarray]:
        try:
            for frame in reader:
                yield np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[..., :3])
        except MgdepthError:
            raise
        except Exception as err:  # noqa: BLE001 - a decode failure mid-stream
            raise MgdepthError(f"decoding video {path} failed ({type(err).__name__}: {err}).") from err

    it = frames()
    try:
        first = next(it)
    except StopIteration:
        reader.close()
        raise MgdepthError(f"video {path} decodes to no frames; is it a valid video?") from None
    except MgdepthError:
        reader.close()
        raise
    return FrameSource(it, first, fps, total, reader.close)


def open_input(path: Path) -> FrameSource:
    if path.is_dir():
        return open_folder(path)
    if not path.exists():
        raise MgdepthError(f"input {path} does not exist; give a video file or a folder of frames.")
    require_regular_file(path, "input")  # a FIFO or device named .mp4 would block ffmpeg
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise MgdepthError(
            f"input {path} is not a video ({', '.join(VIDEO_SUFFIXES)}) or a folder of frames."
        )
    return open_video(path)


# --------------------------------------------------------------------------- frame selection


def subsample_keep(index: int, every: int, fps_in: float | None, fps_out: float | None) -> bool:
    """Whether input frame ``index`` survives temporal subsampling (``--every`` or ``--fps``)."""
    if fps_out is not None:
        if fps_in is None or fps_out >= fps_in:
            return True
        # Keep the first frame of each 1/fps_out interval.
        step = fps_out / fps_in
        return index == 0 or int(np.floor(index * step + 1e-9)) > int(np.floor((index - 1) * step + 1e-9))
    return index % every == 0


def mean_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two uint8 images, in grey levels (0..255)."""
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def aspect_crop_box(in_hw: tuple[int, int], out_hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the centred crop of ``in_hw`` with the aspect ratio of ``out_hw``."""
    h, w = in_hw
    target = out_hw[1] / out_hw[0]
    if w / h > target:
        cw = max(1, int(round(h * target)))
        return 0, (w - cw) // 2, h, cw
    ch = max(1, int(round(w / target)))
    return (h - ch) // 2, 0, ch, w


def prepared_frames(
    source: FrameSource,
    out_hw: tuple[int, int],
    crop_box: tuple[int, int, int, int] | None,
    every: int,
    fps_out: float | None,
    static_threshold: float,
    stats: VideoStats,
    progress: bool = True,
    undistort: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Iterator[Frame]:
    """Subsample, undistort, crop, resize and de-duplicate the source frames, counting each decision
    in ``stats``."""
    from tqdm import tqdm

    def all_frames() -> Iterator[np.ndarray]:
        yield source.first
        yield from source.frames

    last: np.ndarray | None = None
    bar = tqdm(all_frames(), total=source.total, unit="frame", desc="prepare video", disable=not progress)
    try:
        for index, image in enumerate(bar):
            stats.read += 1
            if image.shape != source.first.shape:
                raise MgdepthError(
                    f"input frame {index} is {image.shape[1]}x{image.shape[0]}, the first was "
                    f"{source.first.shape[1]}x{source.first.shape[0]}; the resolution must not change."
                )
            if not subsample_keep(index, every, source.fps, fps_out):
                stats.subsampled_out += 1
                continue
            if undistort is not None:
                image = undistort(image)
            if crop_box is not None:
                top, left, ch, cw = crop_box
                image = image[top : top + ch, left : left + cw]
            small = resize_image(np.ascontiguousarray(image), out_hw)
            if last is not None and mean_abs_difference(small, last) < static_threshold:
                stats.static_dropped += 1
                continue
            last = small
            stats.kept += 1
            bar.set_postfix(kept=stats.kept, static=stats.static_dropped)
            yield Frame(image=small)
    finally:
        bar.close()
    if stats.kept < MIN_FRAMES:
        raise MgdepthError(
            f"only {stats.kept} frame(s) kept of {stats.read} read ({stats.subsampled_out} subsampled out, "
            f"{stats.static_dropped} static); a scene needs at least {MIN_FRAMES}. Lower --every, "
            "raise --fps or lower --static-threshold."
        )


# --------------------------------------------------------------------------- intrinsics


def output_intrinsics(
    K_in: np.ndarray,
    in_hw: tuple[int, int],
    out_hw: tuple[int, int],
    crop_box: tuple[int, int, int, int] | None,
) -> np.ndarray:
    """Intrinsics of the written frames: the optional centre crop, then the resize."""
    K, hw = K_in, in_hw
    if crop_box is not None:
        top, left, ch, cw = crop_box
        K, hw = crop_intrinsics(K, top, left), (ch, cw)
    return resize_intrinsics(K, hw, out_hw)


# --------------------------------------------------------------------------- scenes and split lists


def default_scene_name(path: Path) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", path.stem if path.is_file() else path.name).strip("._-")
    return name or "video"


def add_split_entry(out_dir: Path, scene: str) -> None:
    """List ``scene`` in ``train.txt`` and ``val.txt``, keeping the scenes already listed there."""
    splits: dict[str, list[str]] = {}
    for split in ("train", "val"):
        path = out_dir / f"{split}.txt"
        try:
            text = path.read_text(encoding="utf-8") if path.is_file() else ""
        except (OSError, UnicodeDecodeError) as err:
            raise MgdepthError(
                f"cannot read split list {path} ({err}); fix or delete it, then rerun (the scene is kept)."
            ) from None
        names = [ln.strip() for ln in text.splitlines()]
        names = [n for n in names if n and not n.startswith("#")]
        splits[split] = names if scene in names else [*names, scene]
    write_split_files(out_dir, splits)
