"""Sequences and datasets of the world: the KITTI-like intrinsics, a lazily rendered drive of a seed,
scene seeds disjoint per split, the prepared-format dataset ``mgdepth prepare world`` writes, and
the held-out world that ``mgdepth demo`` and ``mgdepth report`` evaluate on."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mgdepth.data.prepared_format import (
    SPLIT_FILES,
    Frame,
    scene_is_complete,
    write_scene,
    write_split_files,
)
from mgdepth.data.world.objects import World, build_world
from mgdepth.data.world.rendering import RenderedFrame, render_frame
from mgdepth.data.world.road import FX_OVER_WIDTH
from mgdepth.data.world.style import DEFAULT_STYLE, StyleRanges, WorldStyle, draw_style, variant_ranges
from mgdepth.defaults import HELD_OUT_FRAMES, HELD_OUT_TEST_FRAMES
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_write_json
from mgdepth.limits import LIMITS
from mgdepth.safe_paths import MAX_CONFIG_BYTES, read_json, read_regular_text

# Seeds of scenes: disjoint ranges per split, so test scenes are held out from training ones.
SPLIT_SEED_OFFSET = {"train": 0, "val": 20_000, "test": 50_000}
SEEDS_PER_BASE = 100_000


# --------------------------------------------------------------------------- public API


def world_intrinsics(height: int, width: int, fx_over_width: float = FX_OVER_WIDTH) -> np.ndarray:
    """KITTI-like pinhole intrinsics: square pixels, fx = 0.58 W (a style's own ratio), principal point at
    the centre."""
    f = fx_over_width * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass
class WorldSequence:
    """A lazily rendered drive through one generated world."""

    intrinsics: np.ndarray
    num_frames: int
    height: int
    width: int
    world: World = field(repr=False)

    def render(self, index: int) -> RenderedFrame:
        if not 0 <= index < self.num_frames:
            raise MgdepthError(f"frame index {index} is outside 0..{self.num_frames - 1}")
        return render_frame(self.world, index, self.intrinsics, self.height, self.width)

    def frames(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            r = self.render(i)
            yield Frame(image=r.image, depth=r.depth, pose=r.pose, classes=r.classes)


def render_sequence(
    seed: int,
    num_frames: int,
    height: int,
    width: int,
    traffic: bool = True,
    style: WorldStyle = DEFAULT_STYLE,
    stopped_cars: bool = False,
) -> WorldSequence:
    """Generate the world of ``seed`` and a drive of ``num_frames`` frames; frames render on demand.
    ``traffic=False``: the same world without its moving cars; ``style``: its look and camera mounting;
    ``stopped_cars``: standing queues in the oncoming lane (with ``traffic=False``)."""
    if int(seed) < 0:
        raise MgdepthError(f"seed must be >= 0, got {seed}")
    if num_frames < 1:
        raise MgdepthError(f"num_frames must be >= 1, got {num_frames}")
    if height < 8 or width < 8:
        raise MgdepthError(f"image size {height}x{width} is too small; use at least 8x8 (default 128x416)")
    world = build_world(int(seed), int(num_frames), traffic=bool(traffic), style=style,
                        stopped_cars=bool(stopped_cars))
    K = world_intrinsics(height, width, style.fx_over_width)
    return WorldSequence(K, int(num_frames), int(height), int(width), world)


def scene_seed(seed: int, split: str, index: int) -> int:
    """Seed of scene ``index`` of ``split``: disjoint ranges per split, so test worlds are held out."""
    return int(seed) * SEEDS_PER_BASE + SPLIT_SEED_OFFSET[split] + index


WORLD_VERSION = 1  # bump when the generator changes, so stale folders are not silently mixed in
SETTINGS_FILE = "world.json"
# Settings added after folders were written: a folder without one was rendered with this value.
SETTING_DEFAULTS = {"traffic": True, "style": "default", "stopped_cars": False}
STYLES_FILE = "styles.json"  # each scene's drawn style (camera height, mounting, ...), for evaluation


def scene_style(ranges: StyleRanges, seed: int, split: str, index: int) -> WorldStyle:
    """The style of scene ``index`` of ``split``: drawn with the scene's own seed."""
    return draw_style(ranges, scene_seed(seed, split, index))


def read_scene_styles(folder: str | Path) -> dict[str, dict]:
    """Scene name -> style values of a world folder (empty for a default-style world)."""
    path = Path(folder) / STYLES_FILE
    return read_json(path, "world styles") if path.is_file() else {}


def _check_or_write_settings(out: Path, settings: dict) -> None:
    """Refuse to resume a folder rendered with other settings (its complete scenes would be kept)."""
    path = out / SETTINGS_FILE
    if path.is_file():
        try:
            previous = json.loads(read_regular_text(path, "world settings", MAX_CONFIG_BYTES))
        except (OSError, ValueError, RecursionError) as err:
            raise MgdepthError(f"{path} is unreadable ({err}); delete it or choose another --out") from err
        if not isinstance(previous, dict):
            raise MgdepthError(f"{path} is not a settings mapping; delete it or choose another --out")
        before = {k: previous.get(k, SETTING_DEFAULTS.get(k)) for k in settings}
        changed = {k: (before[k], v) for k, v in settings.items() if before[k] != v}
        if changed:
            listed = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items())
            raise MgdepthError(
                f"{out} holds a world rendered with other settings ({listed}); use another --out, "
                "rerun with the same settings to resume, or delete the folder"
            )
    else:
        others = [name for name in SPLIT_FILES if (out / name).exists()]
        if others:  # its split lists would be replaced and its scenes dropped from them
            raise MgdepthError(
                f"{out} already holds a prepared dataset ({', '.join(others)}) that is not a built-in world "
                f"(no {SETTINGS_FILE}); nothing was written. Choose an empty or new --out."
            )
        atomic_write_json(path, settings)


def _check_world_arguments(counts: dict[str, int], frames_per_scene: int, seed: int, height: int, width: int):
    """Reject scene counts, frame counts, seeds and sizes the world dataset cannot use."""
    for split, n in counts.items():
        if n < 0 or n > SPLIT_SEED_OFFSET["test"] - SPLIT_SEED_OFFSET["val"]:
            raise MgdepthError(f"--{split}-scenes must be between 0 and 20000, got {n}")
    if frames_per_scene < 3:
        raise MgdepthError(
            f"--frames-per-scene must be at least 3 (training uses 3-frame snippets), got {frames_per_scene}"
        )
    if seed < 0:
        raise MgdepthError(f"--seed must be >= 0, got {seed}")
    if height < 8 or width < 8:
        raise MgdepthError(
            f"--height/--width {height}x{width} is too small; use at least 8 (default 128x416)"
        )
    if height > LIMITS["height"] or width > LIMITS["width"]:
        raise MgdepthError(
            f"--height/--width {height}x{width} is above the {LIMITS['height']}x{LIMITS['width']} limit"
        )


def _world_folder(out_dir: str | Path) -> Path:
    """The output folder, created; a file in its place is an error."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MgdepthError(f"--out {out} exists and is not a folder; choose another path")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _write_counted_scene(out: Path, name: str, seq, tick: Callable[[int], object]) -> None:
    """Write ``seq``'s frames as scene ``name`` of ``out``, calling ``tick(1)`` after each frame."""

    def counted():
        for frame in seq.frames():
            yield frame
            tick(1)

    write_scene(out, name, counted(), seq.intrinsics)


def render_world_dataset(
    out_dir: str | Path,
    height: int = 128,
    width: int = 416,
    train_scenes: int = 8,
    val_scenes: int = 2,
    test_scenes: int = 2,
    frames_per_scene: int = 200,
    seed: int = 0,
    progress: bool = True,
    traffic: bool = True,
    style: str = "default",
    stopped_cars: bool = False,
) -> Path:
    """Write the world dataset in the prepared format; complete scenes are skipped on a rerun.
    ``traffic=False`` renders the same scenes without their moving cars (``stopped_cars``: with standing
    queues in the oncoming lane instead, near road cars a static-world loss explains); ``style`` names the
    ranges each scene's look and camera are drawn from (:data:`mgdepth.data.world.style.VARIANTS`;
    ``randomised`` for domain randomisation), and the drawn styles are written to ``styles.json``."""
    counts = {"train": train_scenes, "val": val_scenes, "test": test_scenes}
    _check_world_arguments(counts, frames_per_scene, seed, height, width)
    ranges = variant_ranges(style)
    out = _world_folder(out_dir)
    settings = {
        "height": height,
        "width": width,
        "frames_per_scene": frames_per_scene,
        "seed": seed,
        "world_version": WORLD_VERSION,
        "traffic": bool(traffic),
    }
    _check_or_write_settings(out, settings | {"style": style, "stopped_cars": bool(stopped_cars)})
    splits = {split: [f"world_{split}_{i:03d}" for i in range(n)] for split, n in counts.items()}
    total = sum(counts.values()) * frames_per_scene
    styles = {}
    with tqdm(total=total, unit="frame", disable=not progress, desc="world") as bar:
        for split, names in splits.items():
            for i, name in enumerate(names):
                look = scene_style(ranges, seed, split, i)
                styles[name] = look.as_dict()
                if scene_is_complete(out / name):  # resume: skip without building the world
                    bar.update(frames_per_scene)
                    continue
                scene = scene_seed(seed, split, i)
                seq = render_sequence(scene, frames_per_scene, height, width, traffic, look, stopped_cars)
                _write_counted_scene(out, name, seq, bar.update)
    if not ranges.is_default():
        atomic_write_json(out / STYLES_FILE, styles)
    write_split_files(out, splits)
    return out


# --------------------------------------------------------------------------- the held-out world

# World seeds: render_world_dataset(seed=s) draws scene seeds s * SEEDS_PER_BASE + split offset + index,
# so any base other than the training run's seed gives worlds it never saw. 9000 + --seed is far from
# the seeds runs use (0 by default).
HELD_OUT_SEED_BASE = 9000


def held_out_seed(train_seed: int, seed: int = 0) -> int:
    """World base seed for held-out scenes: ``HELD_OUT_SEED_BASE + seed``, moved on if it is the
    training run's own seed (the one base whose scenes it saw)."""
    base = HELD_OUT_SEED_BASE + int(seed)
    return base + 1 if base == int(train_seed) else base


def _check_held_out_arguments(scenes: tuple[int, int, int], frames: int, test_frames: int) -> None:
    """Reject held-out scene and frame counts the evaluation cannot use."""
    if min(scenes) < 0 or scenes[0] + scenes[2] < 1 or scenes[2] < 1:
        raise MgdepthError(f"world scenes {scenes} must be TRAIN,VAL,TEST counts with TEST >= 1")
    if frames < 3 or test_frames < 5:
        raise MgdepthError(
            f"world frames {frames}/{test_frames}: train/val scenes need >= 3 frames, test scenes >= 5"
        )


def _check_or_write_held_out_settings(out: Path, settings: dict) -> None:
    """A folder rendered with other settings is refused; otherwise create it and (re)write them."""
    settings_file = out / SETTINGS_FILE
    if settings_file.is_file():
        try:
            stored = read_json(settings_file, "world settings")
        except (OSError, MgdepthError) as err:
            raise MgdepthError(
                f"{settings_file} is unreadable ({err}); delete it or choose another --out"
            ) from err
        if stored != settings:
            raise MgdepthError(f"{out} holds a world rendered with other settings; choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(settings_file, settings)


def _render_held_out_split(out: Path, split: str, count: int, n: int, base: int, size: tuple[int, int],
                           progress: Callable[[int], None] | None,
                           ranges: StyleRanges) -> dict[str, WorldStyle]:  # fmt: skip
    """Render (or keep, when complete) the ``count`` scenes of ``split``, ``n`` frames each; their names
    and styles, in order."""
    styles = {}
    for i in range(count):
        name = f"heldout_{split}_{i:03d}"
        styles[name] = scene_style(ranges, base, split, i)
        if scene_is_complete(out / name):
            if progress:
                progress(n)
            continue
        seq = render_sequence(scene_seed(base, split, i), n, *size, style=styles[name])
        _write_counted_scene(out, name, seq, progress or _no_tick)
    return styles


def _no_tick(n: int) -> None:
    """A progress callback that reports nowhere."""


def render_held_out_world(
    out: str | Path,
    height: int,
    width: int,
    train_seed: int = 0,
    seed: int = 0,
    scenes: tuple[int, int, int] = (2, 0, 1),
    frames: int = HELD_OUT_FRAMES,
    test_frames: int = HELD_OUT_TEST_FRAMES,
    progress: Callable[[int], None] | None = None,
    variant: str = "default",
) -> dict[str, list[str]]:
    """Render train/val/test scenes of held-out world seeds (:func:`held_out_seed`) into ``out`` (the
    prepared format); the test scenes get ``test_frames`` frames (a long drive), the others ``frames``.
    Complete scenes are kept on a rerun. Returns the scene names of each split; ``progress(n)`` is
    told of every ``n`` frames done. ``variant`` draws each scene's look and camera from a held-out
    variant's ranges (:data:`mgdepth.data.world.style.VARIANTS`); its styles go to ``styles.json``."""
    _check_held_out_arguments(scenes, frames, test_frames)
    out = Path(out)
    base = held_out_seed(train_seed, seed)
    settings = {
        "height": height,
        "width": width,
        "seed": base,
        "scenes": list(scenes),
        "frames": frames,
        "test_frames": test_frames,
        "world_version": WORLD_VERSION,
    }
    ranges = variant_ranges(variant)
    if not ranges.is_default():
        settings["variant"] = variant
    _check_or_write_held_out_settings(out, settings)
    splits: dict[str, list[str]] = {}
    styles: dict[str, dict] = {}
    for split, count in zip(("train", "val", "test"), scenes, strict=True):
        n = test_frames if split == "test" else frames
        drawn = _render_held_out_split(out, split, count, n, base, (height, width), progress, ranges)
        splits[split] = list(drawn)
        styles.update({name: style.as_dict() for name, style in drawn.items()})
    if not ranges.is_default():
        atomic_write_json(out / STYLES_FILE, styles)
    write_split_files(out, {k: v for k, v in splits.items() if v})
    return splits
