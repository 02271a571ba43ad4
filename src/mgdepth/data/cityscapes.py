"""Cityscapes video snippets (``leftImg8bit_sequence``) -> prepared scenes, for pre-training (CS+K).

Layout read::

    ROOT/leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png
    ROOT/camera/<split>/<city>/<city>_<seq>_<frame>_camera.json     (intrinsic.fx, fy, u0, v0)

Every contiguous run of frames of one ``<city>_<seq>`` (a 30-frame snippet) becomes a scene. The
bottom quarter of each frame (the ego car's bonnet and the Mercedes star) is cut off: rows
``[0, int(0.75 H))`` are kept, 768 of 1024, as SfMLearner and SC-SfMLearner do; then the frames are
resized to the training size with the intrinsics adjusted to match. ``mgdepth prepare cityscapes`` is
:mod:`mgdepth.commands.prepare.cityscapes`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.camera.intrinsics import crop_intrinsics, resize_intrinsics
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.data.preparers import complete_scene_matches, pick_val, resize_rgb
from mgdepth.errors import MgdepthError
from mgdepth.io import read_image
from mgdepth.limits import MIN_FOCAL
from mgdepth.safe_paths import MAX_CONFIG_BYTES, read_regular_text

KEEP_TOP_FRACTION = 0.75  # rows kept from the top; the rest is the car bonnet
FRAME_RE = re.compile(r"(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit")


def crop_rows(height: int) -> int:
    """Rows kept from the top of a frame ``height`` rows high (768 for 1024)."""
    return int(height * KEEP_TOP_FRACTION)


@dataclass
class Snippet:
    city: str
    seq: str
    frames: list[Path]
    first: int  # frame number of the first frame
    name: str = ""


def find_snippets(root: Path, split: str) -> list[Snippet]:
    """Group the split's frames into contiguous runs of one ``<city>_<seq>``, sorted by name."""
    image_root = root / "leftImg8bit_sequence" / split
    if not image_root.is_dir():
        raise MgdepthError(
            f"Cityscapes folder {image_root} does not exist; expected "
            f"ROOT/leftImg8bit_sequence/{split}/<city>/<city>_<seq>_<frame>_leftImg8bit.png."
        )
    groups: dict[str, list[tuple[int, Path]]] = {}
    for path in sorted(image_root.glob("*/*_leftImg8bit.png")):
        m = FRAME_RE.fullmatch(path.stem)
        if m is None or m["city"] != path.parent.name:
            raise MgdepthError(
                f"unexpected file name {path}; expected <city>_<seq>_<frame>_leftImg8bit.png in <city>/."
            )
        groups.setdefault(f"{m['city']}_{m['seq']}", []).append((int(m["frame"]), path))
    if not groups:
        raise MgdepthError(
            f"no *_leftImg8bit.png frames under {image_root}/<city>/; extract leftImg8bit_sequence."
        )
    snippets = []
    for key in sorted(groups):
        city, seq = key.rsplit("_", 1)
        runs = _contiguous_runs(sorted(groups[key]))
        for first, paths in runs:
            name = key if len(runs) == 1 else f"{key}_{first:06d}"
            snippets.append(Snippet(city, seq, paths, first, name))
    return snippets


def _contiguous_runs(numbered: list[tuple[int, Path]]) -> list[tuple[int, list[Path]]]:
    runs: list[tuple[int, list[Path]]] = []
    previous = None
    for number, path in numbered:
        if previous is None or number != previous + 1:
            runs.append((number, []))
        runs[-1][1].append(path)
        previous = number
    return runs


def read_camera_json(path: Path) -> np.ndarray:
    """3x3 intrinsics from a Cityscapes ``*_camera.json`` (``intrinsic``: fx, fy, u0, v0)."""
    try:
        data = json.loads(read_regular_text(path, "camera file", MAX_CONFIG_BYTES))
        intr = data["intrinsic"]
        fx, fy, u0, v0 = (float(intr[k]) for k in ("fx", "fy", "u0", "v0"))
    except FileNotFoundError:
        raise MgdepthError(f"camera file {path} does not exist; extract camera_trainvaltest.") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MgdepthError(f"camera file {path} is not readable JSON ({err}); re-extract it.") from err
    except (KeyError, TypeError, ValueError, OverflowError) as err:
        raise MgdepthError(f"camera file {path} lacks numeric intrinsic fx, fy, u0, v0 ({err}).") from err
    if not all(np.isfinite([fx, fy, u0, v0])) or not (fx >= MIN_FOCAL and fy >= MIN_FOCAL):
        raise MgdepthError(f"camera file {path} has invalid intrinsics fx={fx} fy={fy} u0={u0} v0={v0}.")
    return np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])


def snippet_camera_file(root: Path, split: str, snippet: Snippet) -> Path:
    """The snippet's camera file: the one of a frame inside the run if there is one (the official
    release has one per snippet, for its annotated 20th frame), else any of the same sequence."""
    folder = root / "camera" / split / snippet.city
    candidates = sorted(folder.glob(f"{snippet.city}_{snippet.seq}_*_camera.json"))
    if not candidates:
        raise MgdepthError(
            f"no camera file for {snippet.name}: expected "
            f"{folder}/{snippet.city}_{snippet.seq}_<frame>_camera.json "
            "(extract camera_trainvaltest)."
        )
    last = snippet.first + len(snippet.frames) - 1
    inside = [c for c in candidates if snippet.first <= int(c.name.split("_")[-2]) <= last]
    return (inside or candidates)[0]


def snippet_frames(paths: list[Path], full_hw: tuple[int, int], out_hw: tuple[int, int]) -> Iterator[Frame]:
    keep = crop_rows(full_hw[0])
    for path in paths:
        image = read_image(path)
        if image.shape[:2] != full_hw:
            raise MgdepthError(
                f"image {path} is {image.shape[1]}x{image.shape[0]}, unlike its snippet's first frame."
            )
        yield Frame(image=resize_rgb(np.ascontiguousarray(image[:keep]), out_hw))


def _counted(frames: Iterator[Frame], bar) -> Iterator[Frame]:
    for frame in frames:
        yield frame
        bar.update(1)


def prepare_cityscapes(
    root: Path, out: Path, split: str, out_hw: tuple[int, int], image_ext: str, val_fraction: float
) -> tuple[dict, dict[str, list[str]]]:
    from tqdm import tqdm


    snippets = find_snippets(root, split)
    cameras = {s.name: snippet_camera_file(root, split, s) for s in snippets}  # check all before writing
    intrinsics = {s.name: read_camera_json(cameras[s.name]) for s in snippets}
    val = pick_val([s.name for s in snippets], val_fraction)
    splits = {"train": [s.name for s in snippets if s.name not in val], "val": sorted(val)}
    summary: dict[str, list[str]] = {"written": [], "skipped": []}
    with tqdm(total=sum(len(s.frames) for s in snippets), desc="cityscapes", unit="frame") as bar:
        for s in snippets:
            if complete_scene_matches(out / s.name, len(s.frames), out_hw, image_ext):
                summary["skipped"].append(s.name)
                bar.update(len(s.frames))
                continue
            full_hw = read_image(s.frames[0]).shape[:2]
            keep = crop_rows(full_hw[0])
            K = resize_intrinsics(
                crop_intrinsics(intrinsics[s.name], top=0, left=0), (keep, full_hw[1]), out_hw
            )
            write_scene(
                out, s.name, _counted(snippet_frames(s.frames, full_hw, out_hw), bar), K, image_ext=image_ext
            )
            summary["written"].append(s.name)
    write_split_files(out, splits)
    return summary, splits
