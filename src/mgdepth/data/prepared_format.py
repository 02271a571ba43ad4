"""The prepared on-disk format (SfMLearner / SC-SfMLearner convention) and its resumable writer.

    DIR/<scene>/<frame>.png|jpg        frames, all of one scene at one resolution
    DIR/<scene>/cam.txt                3x3 intrinsics at that resolution (9 numbers)
    DIR/<scene>/poses.txt              optional, one KITTI pose (12 numbers, camera-to-world) a frame
    DIR/<scene>/depth/<frame>.npy      optional, float32 metres, 0 = invalid
    DIR/<scene>/classes/<frame>.png    optional, uint8 class ids (mgdepth.data.classes; built-in world)
    DIR/train.txt, DIR/val.txt         scene names, one a line (DIR/test.txt optional)

and the writer's own bookkeeping, which readers do not require:

    DIR/<scene>/.mgdepth-scene         written first and kept: the folder was made by a preparer
    DIR/<scene>/.in_progress           written first, removed last: the scene is unfinished
    DIR/<scene>/.complete              frame count, written before .in_progress is removed

Every file is written atomically. An interrupted preparation is resumed by rerunning the same command:
scenes with ``.complete`` and no ``.in_progress`` are skipped, the others rewritten from the start.
Readers (:func:`mgdepth.data.prepared.load_scene`) refuse a scene with ``.in_progress`` and accept one
without any marker, so folders written by SfmLearner-Pytorch's or SC-SfMLearner's
``prepare_train_data.py`` (frames, ``cam.txt``, optional ``poses.txt`` and ``<frame>.npy`` depth beside
the frames) are read as they are.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_save_image, atomic_save_npy, atomic_write_text
from mgdepth.poses import format_kitti_poses
from mgdepth.safe_paths import write_marker

COMPLETE_MARKER = ".complete"
IN_PROGRESS_MARKER = ".in_progress"
# Written first into every scene folder a preparer creates and kept: only a folder holding it (or a
# .complete marker, or nothing) is ever removed as unfinished, so a preparer never deletes a folder it
# did not make (an input).
OWNER_MARKER = ".mgdepth-scene"
SPLIT_FILES = ("train.txt", "val.txt", "test.txt")


@dataclass
class Frame:
    """One frame to write: uint8 RGB image, optional depth (metres, 0 invalid), optional 4x4 pose."""

    image: np.ndarray
    depth: np.ndarray | None = None
    pose: np.ndarray | None = None  # camera-to-world, 4x4 or 3x4
    classes: np.ndarray | None = None  # (H,W) uint8 class ids, mgdepth.data.classes


def frame_name(index: int) -> str:
    return f"{index:06d}"


def scene_is_complete(scene_dir: Path) -> bool:
    """Whether mgdepth's writer finished this scene (its resume test; readers use
    :func:`scene_is_interrupted` instead, as other preparers write no marker)."""
    scene_dir = Path(scene_dir)
    return (scene_dir / COMPLETE_MARKER).is_file() and not scene_is_interrupted(scene_dir)


def scene_is_interrupted(scene_dir: Path) -> bool:
    """Whether an mgdepth preparation of this scene started and did not finish."""
    return (Path(scene_dir) / IN_PROGRESS_MARKER).exists()


def format_intrinsics(K: np.ndarray) -> str:
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    return "\n".join(" ".join(f"{v:.8g}" for v in row) for row in K) + "\n"


def write_scene(
    out_dir: str | Path,
    scene: str,
    frames: Iterable[Frame],
    intrinsics: np.ndarray,
    image_ext: str = "png",
    overwrite: bool = False,
) -> bool:
    """Write one scene; returns False (and writes nothing) if it is already complete.

    ``frames`` may be a generator: frames are written as they come, so a scene never sits in memory.
    """
    if image_ext not in ("png", "jpg"):
        raise MgdepthError(f"image_ext must be png or jpg, got {image_ext!r}")
    scene_dir = Path(out_dir) / scene
    if scene_is_complete(scene_dir) and not overwrite:
        return False
    remove_unfinished_scene(scene_dir)  # unfinished: start it again rather than trust partial files
    scene_dir.mkdir(parents=True)
    write_marker(scene_dir / OWNER_MARKER, "", "scene marker")  # O_EXCL | O_NOFOLLOW: never through a link
    atomic_write_text(scene_dir / IN_PROGRESS_MARKER, "mgdepth is writing this scene\n")
    poses: list[np.ndarray] = []
    shape = None
    count = 0
    for i, frame in enumerate(frames):
        image = np.asarray(frame.image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise MgdepthError(
                f"scene {scene} frame {i}: expected uint8 HxWx3 image, got {image.dtype} {image.shape}"
            )
        if shape is None:
            shape = image.shape
        elif image.shape != shape:
            raise MgdepthError(f"scene {scene} frame {i}: size {image.shape[:2]} differs from {shape[:2]}")
        atomic_save_image(scene_dir / f"{frame_name(i)}.{image_ext}", image)
        if frame.depth is not None:
            depth = np.asarray(frame.depth, dtype=np.float32)
            if depth.shape != image.shape[:2]:
                raise MgdepthError(f"scene {scene} frame {i}: depth {depth.shape} != image {image.shape[:2]}")
            atomic_save_npy(
                scene_dir / "depth" / f"{frame_name(i)}.npy", np.nan_to_num(depth, nan=0.0, posinf=0.0)
            )
        if frame.classes is not None:
            cls = np.asarray(frame.classes)
            if cls.shape != image.shape[:2] or cls.dtype != np.uint8:
                raise MgdepthError(f"scene {scene} frame {i}: class map must be uint8 {image.shape[:2]}")
            atomic_save_image(scene_dir / "classes" / f"{frame_name(i)}.png", cls)
        if frame.pose is not None:
            poses.append(np.asarray(frame.pose, dtype=np.float64))
        count += 1
    if count == 0:
        raise MgdepthError(f"scene {scene} has no frames; nothing was written")
    if poses and len(poses) != count:
        raise MgdepthError(f"scene {scene}: {len(poses)} poses for {count} frames")
    atomic_write_text(scene_dir / "cam.txt", format_intrinsics(intrinsics))
    if poses:
        atomic_write_text(scene_dir / "poses.txt", format_kitti_poses(np.stack([p[:3, :4] for p in poses])))
    atomic_write_text(scene_dir / COMPLETE_MARKER, f"{count}\n")
    (scene_dir / IN_PROGRESS_MARKER).unlink()
    return True


def remove_unfinished_scene(scene_dir: str | Path) -> None:
    """Delete ``scene_dir`` if a preparer made it (it holds :data:`OWNER_MARKER` or a complete marker
    being redone) or it is empty; any other folder is refused, never deleted.

    The deletion can be interrupted at any file and still leaves nothing that looks complete or foreign:
    :data:`IN_PROGRESS_MARKER` is written and :data:`COMPLETE_MARKER` removed first, and the markers that
    make the folder the preparer's go last."""
    scene_dir = Path(scene_dir)
    if not scene_dir.exists() and not scene_dir.is_symlink():
        return
    if scene_dir.is_symlink() or not scene_dir.is_dir():
        raise MgdepthError(
            f"{scene_dir} is in the way of the scene and is not a folder mgdepth made (a file or a link); "
            "nothing was deleted. Move it or choose another --out."
        )
    ours = any((scene_dir / m).is_file() for m in (OWNER_MARKER, COMPLETE_MARKER, IN_PROGRESS_MARKER))
    if not ours and any(scene_dir.iterdir()):
        raise MgdepthError(
            f"{scene_dir} exists and was not made by an mgdepth preparer (no {OWNER_MARKER} or "
            f"{COMPLETE_MARKER} in it); it is never deleted to make room. Move it, give another --scene "
            "name, or choose another --out."
        )
    if ours:
        atomic_write_text(scene_dir / IN_PROGRESS_MARKER, "mgdepth is removing this unfinished scene\n")
        (scene_dir / COMPLETE_MARKER).unlink(missing_ok=True)
    markers = (IN_PROGRESS_MARKER, OWNER_MARKER)
    for path in sorted(scene_dir.iterdir()):
        if path.name in markers:
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    for marker in markers:
        (scene_dir / marker).unlink(missing_ok=True)
    scene_dir.rmdir()


def write_split_files(out_dir: str | Path, splits: dict[str, list[str]]) -> None:
    """Write ``train.txt``/``val.txt``/``test.txt`` listing scene names; ``train.txt`` last, so a
    dataset whose train.txt exists (what readers require) has all its lists, even after a kill."""
    for name in splits:
        if f"{name}.txt" not in SPLIT_FILES:
            raise MgdepthError(f"unknown split {name!r}; use train, val or test")
    for name in sorted(splits, key=lambda n: n == "train"):  # stable: the others keep their order
        atomic_write_text(Path(out_dir) / f"{name}.txt", "".join(f"{s}\n" for s in splits[name]))
