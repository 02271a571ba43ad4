"""Make3D Test134 reader (the cross-dataset depth test of the paper's Table IV).

Layout read (the two official archives extracted side by side)::

    ROOT/Test134/img-<name>.jpg
    ROOT/Gridlaserdata/depth_sph_corr-<name>.mat     (Position3DGrid: (h, w, 4), channel 3 = depth in metres)

Images and depths are returned at their stored sizes (the laser grid is far coarser than the image);
the evaluation decides the crop and the resizing.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.io import read_image
from mgdepth.safe_paths import require_regular_file

IMAGE_DIR = "Test134"
DEPTH_DIR = "Gridlaserdata"
IMAGE_PREFIX = "img-"
DEPTH_PREFIX = "depth_sph_corr-"
DEPTH_KEY = "Position3DGrid"
DEPTH_CHANNEL = 3


@dataclass(frozen=True)
class Make3DSample:
    name: str
    image: np.ndarray  # uint8 RGB (H, W, 3)
    depth: np.ndarray  # float32 metres (h, w), 0 where not finite


def make3d_pairs(root: str | os.PathLike) -> list[tuple[str, Path, Path]]:
    """(name, image path, depth path) for every Test134 image, sorted by name; every image needs its
    depth file and every depth file its image."""
    root = Path(root)
    image_dir, depth_dir = root / IMAGE_DIR, root / DEPTH_DIR
    for folder in (image_dir, depth_dir):
        if not folder.is_dir():
            raise MgdepthError(
                f"Make3D folder {folder} does not exist; extract Test134.tar.gz and "
                f"Test134Depth.tar.gz into {root}."
            )
    images = {}
    for path in sorted(image_dir.glob("*.jpg")):
        if not path.stem.startswith(IMAGE_PREFIX):
            raise MgdepthError(
                f"unexpected Make3D image {path}; test images are named {IMAGE_PREFIX}<name>.jpg."
            )
        images[path.stem[len(IMAGE_PREFIX) :]] = path
    depths = {p.stem[len(DEPTH_PREFIX) :]: p for p in sorted(depth_dir.glob(f"{DEPTH_PREFIX}*.mat"))}
    if not images:
        raise MgdepthError(f"no {IMAGE_PREFIX}*.jpg images in {image_dir}.")
    no_depth = sorted(set(images) - set(depths))
    no_image = sorted(set(depths) - set(images))
    if no_depth:
        raise MgdepthError(
            f"{len(no_depth)} Make3D image(s) have no depth file, e.g. {images[no_depth[0]]} needs "
            f"{depth_dir / (DEPTH_PREFIX + no_depth[0] + '.mat')}; "
            "extract the complete Test134 depth archive."
        )
    if no_image:
        raise MgdepthError(
            f"{len(no_image)} Make3D depth file(s) have no image, e.g. {depths[no_image[0]]} needs "
            f"{image_dir / (IMAGE_PREFIX + no_image[0] + '.jpg')}; "
            "extract the complete Test134 image archive."
        )
    return [(name, images[name], depths[name]) for name in sorted(images)]


def read_make3d_depth(path: str | os.PathLike) -> np.ndarray:
    """Depth channel of ``Position3DGrid`` in a Make3D ``.mat`` file, float32 metres, non-finite -> 0."""
    from scipy.io import loadmat

    path = require_regular_file(path, "Make3D depth file")
    try:
        mat = loadmat(path, variable_names=[DEPTH_KEY])
    except Exception as err:  # scipy's decoder raises many types (IndexError, ...) on damaged files
        raise MgdepthError(
            f"Make3D depth file {path} is not a readable .mat file ({err}); re-extract it."
        ) from err
    if DEPTH_KEY not in mat:
        raise MgdepthError(
            f"Make3D depth file {path} has no {DEPTH_KEY} variable; it is not a Test134 depth file."
        )
    grid = np.asarray(mat[DEPTH_KEY])
    if grid.ndim != 3 or grid.shape[2] <= DEPTH_CHANNEL or grid.dtype.kind not in "fiu":
        raise MgdepthError(
            f"Make3D depth file {path}: {DEPTH_KEY} is {grid.dtype} {grid.shape}; expected numbers (H, W, 4)."
        )
    depth = grid[:, :, DEPTH_CHANNEL].astype(np.float32)
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def load_make3d_test134(root: str | os.PathLike) -> Iterator[Make3DSample]:
    """Iterate the Test134 samples sorted by name. Missing pairs are reported before the first sample."""
    pairs = make3d_pairs(root)
    return (Make3DSample(name, read_image(img), read_make3d_depth(mat)) for name, img, mat in pairs)
