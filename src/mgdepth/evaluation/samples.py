"""The test images of each depth protocol, as lazy samples: KITTI split lists (the Eigen split),
Make3D Test134 and prepared-format folders with ``depth/*.npy``. Each :class:`DepthSample` loads its
image and ground truth only when asked, so an evaluation holds one batch of images at a time."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.data import kitti
from mgdepth.data.calib import raw_camera_intrinsics
from mgdepth.data.classes import read_class_map
from mgdepth.data.make3d import make3d_pairs, read_make3d_depth
from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
from mgdepth.data.velodyne import generate_depth_map
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import make3d_crop_image
from mgdepth.io import read_image, resolve_under
from mgdepth.safe_paths import read_regular_text


@dataclass
class DepthSample:
    """One test image: its name (matches saved predictions), lazy gt and lazy image loaders."""

    name: str
    load_gt: Callable[[], np.ndarray]
    load_image: Callable[[], np.ndarray]
    load_classes: Callable[[], np.ndarray] | None = None  # class map at the gt size (built-in world)
    # (K, the image size it is for), for --scaling camera-height
    load_intrinsics: Callable[[], tuple[np.ndarray, tuple[int, int]]] | None = None


def kitti_name(folder: str, frame: int, side: str) -> str:
    """The name of a KITTI test frame: its monodepth2 split line, frame zero-padded to 10 digits."""
    return f"{folder} {frame:010d} {side}"


def kitti_samples(
    root: Path,
    split: Path,
    gt_depth: Path | None,
    allow_pickle: bool = False,
    velodyne_depth: str = "lidar-x",
) -> list[DepthSample]:
    """Frames of a KITTI split list (mgdepth.data.kitti.read_split_list formats); gt from the npz
    (split order) or projected from each frame's velodyne scan."""

    entries = kitti.read_split_list(split, root)
    if gt_depth is not None:
        gts = kitti.load_gt_depths_npz(gt_depth, allow_pickle=allow_pickle)
        if len(gts) != len(entries):
            raise MgdepthError(
                f"{gt_depth} holds {len(gts)} ground-truth maps but {split} lists {len(entries)} frames; "
                "use the gt file made for this split."
            )

    def gt_loader(i: int, e) -> Callable[[], np.ndarray]:
        if gt_depth is not None:
            return lambda: gts[i]

        def project() -> np.ndarray:
            velo = kitti.velodyne_path(root, e)
            if not velo.is_file():
                raise MgdepthError(
                    f"velodyne scan {velo} is missing; download the drive's velodyne_points "
                    "or pass --gt-depth."
                )
            calib_dir = resolve_under(root, e.folder.split("/")[0])
            cam = kitti.side_to_cam(e.side)
            return generate_depth_map(calib_dir, velo, cam=cam, value=velodyne_depth)

        return project

    def image_loader(e) -> Callable[[], np.ndarray]:
        path = f"{e.folder}/image_0{kitti.side_to_cam(e.side)}/data/{e.frame:010d}.png"
        return lambda: read_image(resolve_under(root, path))

    def intrinsics_loader(e) -> Callable[[], tuple[np.ndarray, tuple[int, int]]]:

        date = e.folder.split("/")[0]
        return lambda: raw_camera_intrinsics(resolve_under(root, date), kitti.side_to_cam(e.side))

    return [
        DepthSample(
            kitti_name(e.folder, e.frame, e.side), gt_loader(i, e), image_loader(e),
            load_intrinsics=intrinsics_loader(e),
        )
        for i, e in enumerate(entries)
    ]


def make3d_samples(root: Path) -> list[DepthSample]:
    """Test134 in name order, with mgdepth.data.make3d's pairing and readers (the pieces of its
    load_make3d_test134), but lazy: a full-size image is decoded only to predict it. The image is
    centre-cropped to 2:1 for prediction; the gt is kept whole (the protocol crops it)."""

    return [
        DepthSample(
            name,
            (lambda mat=mat: read_make3d_depth(mat)),
            (lambda img=img: make3d_crop_image(read_image(img))),
        )
        for name, img, mat in make3d_pairs(root)
    ]


def _generic_scenes(root: Path, split: Path | None) -> list[str]:

    if split is None:
        name = "test" if (root / "test.txt").is_file() else "val"
        return read_split(root, name)
    if not split.is_file():
        raise MgdepthError(f"scene list {split} does not exist; pass a file of scene names, one a line.")
    try:
        text = read_regular_text(split, "scene list")
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(
            f"cannot read scene list {split} ({err}); pass UTF-8 text, one scene a line."
        ) from None
    scenes = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    scenes = [s for s in scenes if s]
    seen: dict[Path, str] = {}
    for scene in scenes:
        folder = resolve_under(root, scene)
        if not folder.is_dir():
            raise MgdepthError(f"{split} names scene {scene!r}, but it is not a folder in {root}.")
        if folder in seen:  # 'x', './x' and 'x/' are one scene: evaluating it twice would weight it twice
            raise MgdepthError(
                f"{split} lists scene {folder} twice ({seen[folder]!r} and {scene!r}); remove one."
            )
        seen[folder] = scene
    return scenes


def generic_samples(root: Path, split: Path | None) -> list[DepthSample]:
    """Every frame with ``depth/<frame>.npy`` in the prepared-format scenes of ``split`` (default
    ``test.txt``, else ``val.txt``), read with mgdepth.data.prepared."""

    if not root.is_dir():
        raise MgdepthError(f"data folder {root} does not exist; pass a prepared-format folder with --data.")

    samples = []
    for scene_name in _generic_scenes(root, split):
        scene = load_scene(resolve_under(root, scene_name), scene_name)
        classes = scene.class_paths or [None] * len(scene.frames)
        for frame, depth, cls in zip(scene.frames, scene.depth_paths, classes, strict=True):
            if depth is None:
                continue
            samples.append(
                DepthSample(
                    f"{scene_name}/{frame.stem}",
                    (lambda d=depth, f=frame: read_depth(d, image_size(f))),
                    (lambda f=frame: read_image(f)),
                    load_classes=None
                    if cls is None
                    else (lambda c=cls, f=frame: read_class_map(c, image_size(f))),
                    load_intrinsics=(lambda K=scene.intrinsics, f=frame: (K, image_size(f))),
                )
            )
    if not samples:
        raise MgdepthError(f"no depth/*.npy ground truth in the {root} scenes evaluated")
    return samples
