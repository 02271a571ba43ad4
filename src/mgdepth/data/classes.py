"""Per-pixel semantic classes of the built-in world, and the pixel groups depth is broken down by.

Stored beside a scene's depth as ``classes/<frame>.png`` (8-bit greyscale, one class id a pixel). A
layout prior does well on ground and sky; car and pole/tree pixels are where geometry is needed, so
the depth metrics are reported per group as well as overall (docs/evaluation.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError

SKY, GROUND, BUILDING, CAR, OBJECT, MOVING_CAR = 0, 1, 2, 3, 4, 5
CLASS_NAMES = ("sky", "ground", "building", "car", "object", "moving car")
CLASS_DIR = "classes"

# Groups of class ids the depth metrics are reported on. "car" holds parked and moving cars;
# "objects" (cars, poles, trees, signs) are where a layout prior fails; "parked car" is what a
# static-world loss can explain, "moving car" what it cannot.
CLASS_GROUPS: dict[str, tuple[int, ...]] = {
    "ground": (GROUND,),
    "building": (BUILDING,),
    "car": (CAR, MOVING_CAR),
    "pole/tree/other": (OBJECT,),
    "objects": (CAR, MOVING_CAR, OBJECT),
    "parked car": (CAR,),
    "moving car": (MOVING_CAR,),
}


def group_masks(classes: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean (H,W) map of each group in :data:`CLASS_GROUPS`."""
    classes = np.asarray(classes)
    return {name: np.isin(classes, ids) for name, ids in CLASS_GROUPS.items()}


def read_class_map(path: Path, hw: tuple[int, int]) -> np.ndarray:
    """A class map (uint8 ids of :data:`CLASS_NAMES`) that must match the frame size ``hw``."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            classes = np.asarray(img, dtype=np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise MgdepthError(f"class map {path} is corrupt ({err}); rerun the preparer.") from err
    if classes.shape != tuple(hw):
        raise MgdepthError(
            f"class map {path} is {classes.shape} but its frame is {tuple(hw)}; rerun the preparer."
        )
    if classes.max(initial=0) >= len(CLASS_NAMES):
        raise MgdepthError(f"class map {path} holds ids above {len(CLASS_NAMES) - 1}; it is not a class map.")
    return classes
