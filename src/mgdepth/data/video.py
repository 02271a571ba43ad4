"""`mgdepth prepare video`: turn a user's own video (or a folder of frames) into one prepared scene.

Frames are streamed (never all in memory), optionally subsampled (``--every N`` or ``--fps F``),
resized to the training resolution, and frames that barely differ from the last kept one (a parked
car, a paused walk) are dropped: with no camera motion, view reconstruction (Eq. (3)) teaches nothing.
The scene goes into ``train.txt`` and ``val.txt`` of the output folder (both list it; add other scenes
to ``val.txt`` for a held-out validation). Rerunning the same command skips a complete scene.
"""

from __future__ import annotations

import collections
import math
import os
import re
import subprocess
import threading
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


# How long ffmpeg may take to open a video and report its streams before mgdepth gives up; a busy
# machine or a slow disk can take far longer than imageio-ffmpeg's fixed 10 s. MGDEPTH_FFMPEG_TIMEOUT
# (seconds) overrides it.
FFMPEG_TIMEOUT_ENV = "MGDEPTH_FFMPEG_TIMEOUT"
FFMPEG_ANSWER_S = 120.0
# ffmpeg's lines that only repeat that something failed; the cause is the line before them.
_FFMPEG_GENERIC = (
    "Error opening input", "Error opening output", "Error parsing options", "Conversion failed",
    "Exiting normally", "Input #", "Output #", "Stream mapping", "Press [q]",
)


def ffmpeg_answer_seconds() -> float:
    """:data:`FFMPEG_ANSWER_S`, or the seconds ``MGDEPTH_FFMPEG_TIMEOUT`` sets."""
    text = os.environ.get(FFMPEG_TIMEOUT_ENV)
    if text is None or not text.strip():
        return FFMPEG_ANSWER_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= 86400):
        raise MgdepthError(
            f"{FFMPEG_TIMEOUT_ENV}={text[:40]!r} is not a number of seconds in (0, 86400]; set it to, e.g., "
            f"600, or unset it for the default of {FFMPEG_ANSWER_S:g} s."
        )
    return value


def _ffmpeg_exe() -> str:
    exe = os.environ.get("IMAGEIO_FFMPEG_EXE")  # imageio-ffmpeg's own override, read at every call
    if exe:
        return exe
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as err:  # noqa: BLE001 - RuntimeError or ImportError: no binary here
        raise MgdepthError(
            f"no ffmpeg to decode videos ({err}); install imageio-ffmpeg (pip install imageio-ffmpeg) or "
            "set IMAGEIO_FFMPEG_EXE to an ffmpeg binary."
        ) from None


def ffmpeg_cause(lines: list[str]) -> str:
    """The one line of ffmpeg's log that names why it failed (no banner, no stream listing, no
    "Error opening input files" repeating it)."""
    clean = [re.sub(r"^\[[^\]]*@ ?(0x)?[0-9a-fA-F]+\]\s*", "", ln).strip() for ln in lines if ln.strip()]
    specific = [
        ln for ln, raw in zip(clean, [ln for ln in lines if ln.strip()], strict=True)
        if ln and not raw[:1].isspace() and not ln.startswith(_FFMPEG_GENERIC)
        and "misdetection possible" not in ln
    ]
    cause = specific[0] if specific else (clean[-1] if clean else "no message")
    cause = cause[:200]
    if "moov atom not found" in cause:
        cause += " (the file has no index: the recording was probably interrupted before it was finished)"
    elif "matches no streams" in cause:
        cause += " (the file holds no video stream)"
    return cause


class _FfmpegLog(threading.Thread):
    """Reads ffmpeg's stderr (so it never blocks on a full pipe): the header up to the output video
    stream, which ``ready`` announces (or the end of the log), then the last lines."""

    def __init__(self, stream):
        super().__init__(daemon=True)
        self.stream, self.ready = stream, threading.Event()
        self.header: list[str] = []
        self.tail: collections.deque[str] = collections.deque(maxlen=100)
        self.output_line: str | None = None
        self.start()

    def _line(self, line: str, in_output: list[bool]) -> None:
        if self.ready.is_set():
            self.tail.append(line)
            return
        self.header.append(line)
        if line.lstrip().startswith("Output #"):
            in_output[0] = True
        elif in_output[0] and line.lstrip().startswith("Stream") and " Video:" in line:
            self.output_line = line
            self.ready.set()

    def run(self) -> None:
        rest, in_output = b"", [False]
        try:
            for chunk in iter(lambda: self.stream.read1(65536), b""):
                *lines, rest = (rest + chunk).replace(b"\r", b"\n").split(b"\n")
                for line in lines:
                    self._line(line.decode("utf-8", "replace"), in_output)
            if rest:
                self._line(rest.decode("utf-8", "replace"), in_output)
        except (OSError, ValueError):  # the pipe broke under us (close() killed ffmpeg)
            pass
        finally:
            self.ready.set()
            self.stream.close()  # here, not in _stop: closing it there would wait for this read

    def lines(self) -> list[str]:
        return [*self.header, *self.tail]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    proc.stdout.close()  # stderr is closed by its reader, _FfmpegLog


def _start_ffmpeg(path: Path) -> subprocess.Popen:
    """Start ffmpeg decoding the first video stream of ``path`` to raw RGB on its stdout."""
    cmd = [_ffmpeg_exe(), "-nostdin", "-hide_banner", "-nostats", "-i", str(path), "-map", "0:v:0",
           "-f", "image2pipe", "-pix_fmt", "rgb24", "-vcodec", "rawvideo", "-"]  # fmt: skip
    try:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    except OSError as err:
        raise MgdepthError(
            f"cannot run ffmpeg ({cmd[0]}) to read video {path}: {err.strerror or err}; install "
            "imageio-ffmpeg or set IMAGEIO_FFMPEG_EXE to a working ffmpeg."
        ) from None


def _await_output_stream(proc: subprocess.Popen, log: _FfmpegLog, path: Path) -> str:
    """Wait for ffmpeg to report its output video stream; return that line (or stop it and raise)."""
    seconds = ffmpeg_answer_seconds()
    if not log.ready.wait(seconds):
        _stop(proc)
        raise MgdepthError(
            f"ffmpeg did not answer in {seconds:g} s while opening video {path} (it had not reported the "
            f"video's streams): the machine may be busy or the file slow to read, which says nothing about "
            f"the video. Rerun, or give ffmpeg longer with {FFMPEG_TIMEOUT_ENV}=600."
        )
    if log.output_line is None:  # ffmpeg ended before it started decoding
        _stop(proc)
        log.join(5)
        raise MgdepthError(
            f"cannot read video {path}: ffmpeg says \"{ffmpeg_cause(log.lines())}\"; expected a video file "
            "ffmpeg can decode (or give a folder of frames)."
        )
    return log.output_line


def _header_fps(header: list[str]) -> float | None:
    """The input video's frame rate from ffmpeg's stream lines, or None when unknown."""
    rates = [re.search(r" (\d+(?:\.\d+)?) fps", ln) for ln in header if " Video:" in ln]
    rate = next((float(m.group(1)) for m in rates if m), 0.0)
    return rate if math.isfinite(rate) and rate > 0 else None


def _output_size(proc: subprocess.Popen, output_line: str, path: Path) -> tuple[int, int]:
    """(width, height) of the decoded frames from ffmpeg's output stream line (or stop it and raise)."""
    size = re.search(r" (\d+)x(\d+)[, ]", output_line)
    if size is None or min(int(size.group(1)), int(size.group(2))) < 1:
        _stop(proc)
        raise MgdepthError(
            f"cannot read video {path}: ffmpeg reports no frame size ({output_line.strip()[:120]}); "
            "expected a video file ffmpeg can decode (or give a folder of frames)."
        )
    return int(size.group(1)), int(size.group(2))


def _decoded_frames(
    proc: subprocess.Popen, log: _FfmpegLog, path: Path, width: int, height: int
) -> Iterator[np.ndarray]:
    """The frames ffmpeg writes to its stdout; raises if it then exits with an error."""
    nbytes = width * height * 3
    try:
        while True:
            data = proc.stdout.read(nbytes)
            if len(data) < nbytes:
                break  # the end (a partial last frame is dropped, as imageio does)
            yield np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()
        code = proc.wait()
        log.join(5)
        if code != 0:
            raise MgdepthError(
                f"decoding video {path} failed: ffmpeg says \"{ffmpeg_cause(list(log.tail))}\" (exit "
                f"{code}); check the file (re-encode or re-copy it), or give a folder of frames."
            )
    finally:
        _stop(proc)


def _first_frame(it: Iterator[np.ndarray], proc: subprocess.Popen, path: Path) -> np.ndarray:
    """Take the first decoded frame; a video with none is an error."""
    try:
        return next(it)
    except StopIteration:
        raise MgdepthError(
            f"video {path} decodes to no frames; expected a video with at least one frame (or give a folder "
            "of frames)."
        ) from None
    except BaseException:
        _stop(proc)
        raise


def open_video(path: Path) -> FrameSource:
    """Frames decoded one at a time by ffmpeg (imageio-ffmpeg's binary), never the whole video in memory.

    mgdepth runs ffmpeg itself rather than through imageio's reader: imageio gives ffmpeg a fixed 10 s
    to report the streams and then calls the file invalid, which a busy machine exceeds. Here ffmpeg
    has :func:`ffmpeg_answer_seconds`, and a failure is reported with the one line of its log that
    names the cause (``-hide_banner``: no version banner)."""
    require_regular_file(path, "video")  # ffmpeg would wait forever on a FIFO
    proc = _start_ffmpeg(path)
    log = _FfmpegLog(proc.stderr)
    output_line = _await_output_stream(proc, log, path)
    fps = _header_fps(log.header)
    width, height = _output_size(proc, output_line, path)
    it = _decoded_frames(proc, log, path, width, height)
    first = _first_frame(it, proc, path)
    return FrameSource(it, first, fps, None, lambda: (it.close(), _stop(proc)))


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
