"""Reading the prepared format (see :mod:`mgdepth.data.prepared_format`) and the training snippets.

A *snippet* is ``sequence_length`` consecutive frames of one scene; the middle frame is the target
I_t and the others are the sources I_s in temporal order (Section IV-A: 3 frames to train PoseNet,
5 for DepthNet). Every snippet of every scene is one dataset item.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mgdepth.camera.cam_txt import read_intrinsics
from mgdepth.data.augment import augment_snippet, sample_params
from mgdepth.data.classes import read_class_map
from mgdepth.data.prepared_format import COMPLETE_MARKER, IN_PROGRESS_MARKER, scene_is_interrupted
from mgdepth.errors import MgdepthError
from mgdepth.io import read_image, read_npy, resolve_under
from mgdepth.poses import read_poses
from mgdepth.safe_paths import read_regular_text

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
SPLITS = ("train", "val", "test")


# --------------------------------------------------------------------------- small text files




def read_split(root: str | Path, name: str) -> list[str]:
    """Scene names listed in ``root/<name>.txt`` (blank lines and ``#`` comments ignored). Every name must
    be a folder inside ``root``; names that climb out (``..``, absolute paths) are refused."""
    root = Path(root)
    list_path = root / f"{name}.txt"
    if not list_path.is_file():
        raise MgdepthError(
            f"split list {list_path} does not exist; prepare the dataset into {root} first "
            "(mgdepth prepare ...) or pick an existing split (train, val, test)."
        )
    try:
        text = read_regular_text(list_path, "split list")
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(
            f"cannot read split list {list_path} ({err}); it must be UTF-8 text, one scene name a line. "
            "Rerun the preparer or fix the file."
        ) from None
    scenes: list[str] = []
    first_line: dict[Path, int] = {}  # by resolved folder: 'x', './x' and 'x/' are one scene
    for lineno, raw in enumerate(text.splitlines(), start=1):
        scene = raw.split("#", 1)[0].strip()
        if not scene:
            continue
        try:
            scene_dir = resolve_under(root, scene)
        except MgdepthError as err:
            raise MgdepthError(f"{list_path} line {lineno}: {err}") from None
        if not scene_dir.is_dir():
            raise MgdepthError(
                f"{list_path} line {lineno} names scene {scene!r}, but {scene_dir} is not a folder; "
                "rerun the preparer or remove the line."
            )
        if scene_dir in first_line:
            raise MgdepthError(
                f"{list_path} lists scene {scene!r} twice (lines {first_line[scene_dir]} and {lineno}, "
                f"both {scene_dir}); remove one."
            )
        first_line[scene_dir] = lineno
        scenes.append(scene)
    return scenes


# --------------------------------------------------------------------------- scenes


def list_frames(scene_dir: str | Path) -> list[Path]:
    """The frames (png/jpg) of a scene folder, sorted by name (the preparers write zero-padded names)."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise MgdepthError(f"scene folder {scene_dir} does not exist; rerun the preparer.")
    return sorted(
        p for p in scene_dir.iterdir()
        if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()
    )


@dataclass
class Scene:
    name: str
    frames: list[Path]
    intrinsics: np.ndarray  # 3x3, at the resolution of the stored frames
    poses: np.ndarray | None  # (N, 4, 4) camera-to-world, or None
    depth_paths: list[Path | None]  # depth/<frame>.npy per frame, None where absent
    class_paths: list[Path | None] = field(default_factory=list)  # classes/<frame>.png, None where absent


def is_prepared_scene(path: str | Path) -> bool:
    """A folder with ``cam.txt`` whose mgdepth preparation is not in progress (any preparer's)."""
    path = Path(path)
    return path.is_dir() and (path / "cam.txt").is_file() and not scene_is_interrupted(path)


def load_scene(scene_dir: str | Path, name: str | None = None) -> Scene:
    """Read one prepared scene (frames, ``cam.txt``, optional ``poses.txt`` and depth), written by
    mgdepth or by SfmLearner-Pytorch's / SC-SfMLearner's ``prepare_train_data.py``. Depth is
    ``depth/<frame>.npy`` (mgdepth) or ``<frame>.npy`` beside the frame (theirs)."""
    scene_dir = Path(scene_dir)
    name = scene_dir.name if name is None else name
    if scene_is_interrupted(scene_dir):
        raise MgdepthError(
            f"scene {scene_dir} has an {IN_PROGRESS_MARKER} marker: its mgdepth preparation did not "
            "finish. Rerun the preparer (it resumes and redoes unfinished scenes)."
        )
    frames = list_frames(scene_dir)
    if not frames:
        raise MgdepthError(f"scene {scene_dir} holds no frames (png/jpg); rerun the preparer.")
    marker = scene_dir / COMPLETE_MARKER
    recorded = marker.read_text(encoding="utf-8", errors="replace").strip() if marker.is_file() else ""
    if recorded.isdigit() and int(recorded) != len(frames):
        raise MgdepthError(
            f"scene {scene_dir} was written with {recorded} frames but {len(frames)} are there now "
            f"(frames deleted or added); delete {scene_dir} and rerun the preparer."
        )
    cam = scene_dir / "cam.txt"
    if not cam.is_file():
        raise MgdepthError(
            f"scene {scene_dir} has no cam.txt (3x3 intrinsics): it is not a prepared scene, or its "
            "preparation was interrupted before the end (preparers write cam.txt after the frames); "
            "rerun the preparer."
        )
    intrinsics = read_intrinsics(cam)
    pose_file = scene_dir / "poses.txt"
    poses = read_poses(pose_file, expected=len(frames)) if pose_file.is_file() else None
    depth_dir = scene_dir / "depth"
    depth_paths: list[Path | None] = []
    for frame in frames:
        candidates = (depth_dir / f"{frame.stem}.npy", scene_dir / f"{frame.stem}.npy")
        depth_paths.append(next((c for c in candidates if c.is_file()), None))
    class_paths = [
        p if (p := scene_dir / "classes" / f"{frame.stem}.png").is_file() else None for frame in frames
    ]
    return Scene(name, frames, intrinsics, poses, depth_paths, class_paths)


def image_size(path: Path) -> tuple[int, int]:
    """(H, W) of an image from its header only (no decoding)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return img.height, img.width
    except (UnidentifiedImageError, OSError) as err:
        raise MgdepthError(f"image {path} is corrupt or unreadable ({err}); rerun the preparer.") from err
    except Image.DecompressionBombError as err:  # a header claiming a giant size
        raise MgdepthError(f"image {path} is too large to open safely ({err}); resize or remove it.") from err


def read_depth(path: Path, hw: tuple[int, int]) -> np.ndarray:
    """A depth map (metres, 0 invalid) that must match the frame size ``hw``."""
    try:
        depth = read_npy(path, "depth", kinds="iuf")  # header checked first: no huge shape, no strings
    except MgdepthError as err:
        raise MgdepthError(f"{err} (rerun the preparer)") from None
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.shape != tuple(hw):
        raise MgdepthError(f"depth {path} is {depth.shape} but its frame is {tuple(hw)}; rerun the preparer.")
    depth = np.nan_to_num(depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    depth[depth < 0] = 0.0
    return depth


# --------------------------------------------------------------------------- the dataset


def _check_snippet_options(
    split: str, sequence_length: int, height: int, width: int, seed: int, frame_stride: int
) -> None:
    if split not in SPLITS:
        raise MgdepthError(f"split must be one of {SPLITS}, got {split!r}")
    if sequence_length < 3 or sequence_length % 2 == 0:
        raise MgdepthError(f"sequence_length must be odd and >= 3 (middle target), not {sequence_length}")
    if height < 1 or width < 1:
        raise MgdepthError(f"height and width must be positive, got {height}x{width}")
    if seed < 0:
        raise MgdepthError(f"seed must be >= 0, got {seed}")
    if frame_stride < 1:
        raise MgdepthError(f"frame_stride must be >= 1, got {frame_stride}")


class SnippetDataset(torch.utils.data.Dataset):
    """Every run of ``sequence_length`` consecutive frames of every scene in ``root/<split>.txt``.

    Items are dicts of tensors: ``tgt`` (3,H,W) in [0,1], ``srcs`` (S,3,H,W), ``K`` (3,3) at
    (H,W), ``depth`` (1,H,W) metres (0 = invalid), ``has_depth`` and ``index``. With ``augment`` the
    snippet is flipped / scaled and cropped / colour-jittered (:mod:`mgdepth.data.augment`), drawn from
    a generator seeded by (seed, epoch, index) so the result does not depend on workers or order.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        height: int = 128,
        width: int = 416,
        sequence_length: int = 3,
        augment: bool = False,
        seed: int = 0,
        with_depth: bool = True,
        skip_unreadable: bool = False,
        frame_stride: int = 1,
    ) -> None:
        _check_snippet_options(split, sequence_length, height, width, seed, frame_stride)
        self.root = Path(root)
        # Frames of a snippet are frame_stride apart: more parallax between target and sources.
        self.frame_stride = int(frame_stride)
        self.span = (int(sequence_length) - 1) * self.frame_stride + 1
        self.split = split
        self.out_hw = (int(height), int(width))
        self.sequence_length = int(sequence_length)
        self.augment = bool(augment)
        self.seed = int(seed)
        self.with_depth = bool(with_depth)
        # Training sets this: a frame that fails to decode mid-run (damaged after preparation) is
        # logged once and its snippet replaced by a readable neighbour, instead of ending the run.
        self.skip_unreadable = bool(skip_unreadable)
        self.unreadable: set[str] = set()  # files this copy of the dataset (one per worker) has met
        # Shared memory, so set_epoch in the main process reaches persistent DataLoader workers.
        self._epoch = torch.zeros((), dtype=torch.int64).share_memory_()
        self._index_snippets()

    def _index_snippets(self) -> None:
        """Every snippet's (scene, first frame), scene by scene of the split; scenes shorter than a
        snippet are skipped (and logged)."""
        split = self.split
        self.scenes: list[Scene] = []
        self.scene_hw: list[tuple[int, int]] = []
        self.skipped_scenes: list[str] = []
        snippet_scene: list[int] = []
        snippet_start: list[int] = []
        for name in read_split(self.root, split):
            scene = load_scene(resolve_under(self.root, name), name=name)
            if len(scene.frames) < self.span:
                self.skipped_scenes.append(name)
                continue
            hw = _common_size(scene)
            n = len(scene.frames) - self.span + 1
            snippet_scene.extend([len(self.scenes)] * n)
            snippet_start.extend(range(n))
            self.scenes.append(scene)
            self.scene_hw.append(hw)
        if self.skipped_scenes:
            log.warning(
                "%s split of %s: skipped %d scene(s) with fewer than %d frames: %s",
                split, self.root, len(self.skipped_scenes), self.sequence_length,
                ", ".join(self.skipped_scenes[:10]) + (" ..." if len(self.skipped_scenes) > 10 else ""),
            )
        if not snippet_scene:
            raise MgdepthError(
                f"the {split} split of {self.root} yields no {self.sequence_length}-frame snippets "
                f"({len(self.skipped_scenes)} scene(s) too short); prepare more frames or lower "
                "sequence_length."
            )
        self.snippet_scene = np.asarray(snippet_scene, dtype=np.int64)
        self.snippet_start = np.asarray(snippet_start, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.snippet_scene)

    @property
    def epoch(self) -> int:
        return int(self._epoch.item())

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation of ``epoch``; call before iterating the loader for that epoch."""
        if epoch < 0:
            raise MgdepthError(f"epoch must be >= 0, got {epoch}")
        self._epoch.fill_(int(epoch))

    def snippet_paths(self, index: int) -> list[Path]:
        """The frame files of snippet ``index`` in temporal order (the target is the middle one)."""
        scene = self.scenes[int(self.snippet_scene[index])]
        start, stride = int(self.snippet_start[index]), self.frame_stride
        return scene.frames[start : start + (self.sequence_length - 1) * stride + 1 : stride]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"snippet {index} out of range for {len(self)} snippets")
        index = int(index) % len(self)
        if not self.skip_unreadable:
            return self._load(index)
        first_error = None
        for attempt in range(MAX_REPLACEMENTS + 1):
            # Step by a whole snippet length, so the replacement shares no frame with the bad one.
            candidate = (index + attempt * self.sequence_length) % len(self)
            try:
                return self._load(candidate)
            except UnreadableFileError as err:
                first_error = first_error or err
                if err.path not in self.unreadable:
                    self.unreadable.add(err.path)
                    log.warning("skipping snippet %d: %s (using snippet %d instead)", candidate, err,
                                (index + (attempt + 1) * self.sequence_length) % len(self))
        raise MgdepthError(
            f"{MAX_REPLACEMENTS + 1} snippets in a row around snippet {index} of {self.root} are unreadable "
            f"(first: {first_error}); the data is damaged, rerun the preparer."
        )

    def _load(self, index: int) -> dict[str, torch.Tensor]:
        scene_i = int(self.snippet_scene[index])
        scene, hw = self.scenes[scene_i], self.scene_hw[scene_i]
        start = int(self.snippet_start[index])
        mid = start + (self.sequence_length // 2) * self.frame_stride
        paths = self.snippet_paths(index)
        images = [_read(read_image, p) for p in paths]
        for path, image in zip(paths, images, strict=True):
            if image.shape[:2] != hw:
                raise MgdepthError(_mixed_size_message(scene, path, image.shape[:2], hw))
        depth_path = scene.depth_paths[mid] if self.with_depth else None
        depth = _read(read_depth, depth_path, hw) if depth_path is not None else None
        params = None
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            params = sample_params(rng, self.out_hw)
        stack, K, depth = augment_snippet(images, scene.intrinsics, depth, self.out_hw, params)
        frames = torch.from_numpy(stack)
        k = self.sequence_length // 2
        if depth is None:
            depth_t = torch.zeros(1, *self.out_hw, dtype=torch.float32)
        else:
            depth_t = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]
        # Class maps (built-in world) only where frames are used as stored: validation, no resizing.
        with_classes = self.with_depth and scene.class_paths and params is None
        class_path = scene.class_paths[mid] if with_classes else None
        if class_path is not None and hw == tuple(self.out_hw):
            classes = torch.from_numpy(_read(read_class_map, class_path, hw).astype(np.int64))[None]
            has_classes = True
        else:
            classes, has_classes = torch.zeros(1, *self.out_hw, dtype=torch.int64), False
        item = {
            "tgt": frames[k],
            "srcs": torch.cat([frames[:k], frames[k + 1 :]], 0),
            "K": torch.from_numpy(K.astype(np.float32)),
            "depth": depth_t,
            "has_depth": torch.tensor(depth is not None),
            "classes": classes,
            "has_classes": torch.tensor(has_classes),
            "index": torch.tensor(index, dtype=torch.int64),
        }
        return item


MAX_REPLACEMENTS = 8  # readable neighbours tried for one bad snippet before the run stops


class UnreadableFileError(MgdepthError):
    """A frame or depth file that exists but cannot be decoded; ``path`` names it."""

    def __init__(self, message: str, path: str | Path = "") -> None:
        super().__init__(message)  # one positional argument, so DataLoader workers can re-raise it
        self.path = str(path)


def _read(reader, path: Path, *args):
    try:
        return reader(path, *args)
    except MgdepthError as err:
        raise UnreadableFileError(str(err), path) from err


def _mixed_size_message(scene: Scene, path: Path, got: tuple[int, ...], want: tuple[int, int]) -> str:
    return (
        f"frame {path} is {got[1]}x{got[0]} but scene {scene.name!r} starts at {want[1]}x{want[0]}; all "
        "frames of a scene must share one resolution (cam.txt is for one size). Rerun the preparer."
    )


def _common_size(scene: Scene) -> tuple[int, int]:
    """The one (H, W) of a scene's frames, read from the image headers."""
    hw = image_size(scene.frames[0])
    for path in scene.frames[1:]:
        other = image_size(path)
        if other != hw:
            raise MgdepthError(_mixed_size_message(scene, path, other, hw))
    return hw


# --------------------------------------------------------------------------- loaders


def build_loader(
    dataset: torch.utils.data.Dataset,
    batch_size: int,
    shuffle: bool,
    num_workers: int,
    seed: int,
    drop_last: bool,
    distributed: bool = False,
    pin_memory: bool = False,
) -> torch.utils.data.DataLoader:
    """A DataLoader with a seeded shuffle (or a DistributedSampler), persistent workers when
    ``num_workers > 0``. Call :func:`set_loader_epoch` before each epoch."""
    from torch.utils.data import DataLoader, DistributedSampler

    if batch_size < 1:
        raise MgdepthError(f"batch_size must be >= 1, got {batch_size}")
    if num_workers < 0:
        raise MgdepthError(f"num_workers must be >= 0, got {num_workers}")
    n = len(dataset)
    if drop_last and n < batch_size:
        raise MgdepthError(
            f"the dataset has {n} snippets, fewer than one batch of {batch_size} with drop_last; "
            "lower batch_size or prepare more frames."
        )
    generator = torch.Generator()
    generator.manual_seed(int(seed))
    sampler = None
    if distributed:
        sampler = DistributedSampler(dataset, shuffle=shuffle, seed=int(seed), drop_last=drop_last)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle if sampler is None else False,
        sampler=sampler,
        num_workers=num_workers,
        pin_memory=bool(pin_memory and torch.cuda.is_available()),
        drop_last=drop_last,
        generator=generator,
        persistent_workers=num_workers > 0,
    )


def set_loader_epoch(loader: torch.utils.data.DataLoader, epoch: int) -> None:
    """Set the epoch of the loader's dataset (augmentation) and of a DistributedSampler (shuffle)."""
    set_epoch = getattr(loader.dataset, "set_epoch", None)
    if callable(set_epoch):
        set_epoch(epoch)
    sampler_set_epoch = getattr(loader.sampler, "set_epoch", None)
    if callable(sampler_set_epoch):
        sampler_set_epoch(epoch)
