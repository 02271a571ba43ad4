"""Bringing a photo to the network's size, as the model's own project does it (``Config.input_resize``).

A converted peer model was trained and published with its project's preprocessing; its depth on a
photo of another size matches the peer's only when the photo is resized the same way:

* ``bilinear``: mgdepth's own (antialiased bilinear on the image in [0, 1], what its preparers use);
* ``imresize``: SciPy 1.2's ``misc.imresize``, SC-SfMLearner's ``run_inference.py``: the float image is
  byte-scaled from its min..max to 0..255, then PIL's BILINEAR resize of that uint8 image;
* ``lanczos``: PIL's LANCZOS on the uint8 image, monodepth2's ``test_simple.py``;
* ``linear``: ``cv2.resize(INTER_LINEAR)`` on the float image, SC-Depth's ``inference.py``: bilinear with
  half-pixel centres and no antialiasing (re-derived in torch; the fixtures check it against OpenCV).

Convention: images are uint8 (H, W, 3) RGB; the result is (1, 3, h, w) float32 in [0, 1].
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from mgdepth.errors import MgdepthError

METHODS = ("bilinear", "imresize", "lanczos", "linear")


def bytescale(image: np.ndarray) -> np.ndarray:
    """SciPy 1.2 ``misc.bytescale`` with its defaults: min..max of the whole array -> 0..255, rounded."""
    data = image.astype(np.float32)
    low, high = float(data.min()), float(data.max())
    span = high - low if high > low else 1.0
    return (np.clip((data - low) * (255.0 / span), 0, 255) + 0.5).astype(np.uint8)


def _pil(image: np.ndarray, hw: tuple[int, int], resample: int) -> torch.Tensor:
    out = np.asarray(Image.fromarray(image).resize((hw[1], hw[0]), resample=resample))
    return torch.from_numpy(np.array(out)).permute(2, 0, 1)[None].float().div_(255.0)


def resize_image(image: np.ndarray, hw: tuple[int, int], method: str, device: torch.device) -> torch.Tensor:
    """uint8 (H, W, 3) -> (1, 3, h, w) float in [0, 1] on ``device`` by ``method`` (see the module)."""
    if method not in METHODS:
        raise MgdepthError(f"unknown input_resize {method!r}; choose {', '.join(METHODS)}")
    same = tuple(image.shape[:2]) == tuple(hw)
    if method == "lanczos" and not same:
        return _pil(image, hw, Image.Resampling.LANCZOS).to(device)
    if method == "imresize" and not same:
        return _pil(bytescale(image), hw, Image.Resampling.BILINEAR).to(device)
    if not (image.flags.writeable and image.flags.c_contiguous):
        image = np.array(image)  # torch wants a writable, contiguous buffer (PIL's arrays are read-only)
    x = torch.from_numpy(image).to(device).permute(2, 0, 1)[None].float()
    if same:
        return x.div_(255.0)
    if method == "linear":
        return F.interpolate(x, size=hw, mode="bilinear", align_corners=False).div_(255.0)
    x = x.div_(255.0)  # in place: 1.2 GB at 100 Mpx
    return F.interpolate(x, size=hw, mode="bilinear", align_corners=False, antialias=True)
