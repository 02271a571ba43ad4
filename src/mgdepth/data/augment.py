"""Training-time augmentation of a snippet: flip, scale-up-and-crop, colour jitter.

Every frame of a snippet gets the *same* transform, because view reconstruction (Eq. (3)) compares the
frames pixel by pixel: a per-frame transform would break the photometric constancy the losses rely on.
Each geometric change updates the intrinsics through :mod:`mgdepth.geometry`, and the target depth is
moved with nearest-neighbour sampling so it stays aligned (and sparse values are never blended).

All functions are pure: they take numpy arrays and return new ones. Randomness comes only from the
``numpy.random.Generator`` handed to :func:`sample_params`, so a snippet's augmentation is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mgdepth.camera.intrinsics import crop_intrinsics, flip_intrinsics, resize_intrinsics
from mgdepth.errors import MgdepthError

# RGB -> YIQ (NTSC); hue is a rotation of the (I, Q) chroma plane, luma Y is kept.
_RGB_TO_YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.595716, -0.274453, -0.321263], [0.211456, -0.522591, 0.311135]],
    dtype=np.float64,
)
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ)
_GREY = np.array([0.299, 0.587, 0.114], dtype=np.float64)


@dataclass(frozen=True)
class AugmentSettings:
    """Ranges of the random augmentation (mild, as in SfMLearner / GeoNet / SC-SfMLearner)."""

    flip_prob: float = 0.5
    max_scale: float = 1.15  # per-axis scale-up factor drawn from [1, max_scale], then cropped back
    brightness: float = 0.2  # factor in [1 - b, 1 + b]
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.02  # rotation of the chroma plane, in turns, drawn from [-hue, hue]
    colour_prob: float = 0.5  # probability that colour jitter is applied at all


@dataclass(frozen=True)
class AugmentParams:
    """One drawn augmentation, applied identically to every frame of a snippet."""

    flip: bool
    scaled_hw: tuple[int, int]  # size the frames are resized to before cropping (>= output size)
    top: int
    left: int
    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0


def sample_params(
    rng: np.random.Generator, out_hw: tuple[int, int], settings: AugmentSettings = AugmentSettings()
) -> AugmentParams:
    """Draw one augmentation for output size ``out_hw`` = (H, W)."""
    height, width = out_hw
    if settings.max_scale < 1.0:
        raise MgdepthError(f"augmentation max_scale must be >= 1, got {settings.max_scale}")
    flip = bool(rng.random() < settings.flip_prob)
    # Independent x/y factors, as SfMLearner's and SC-SfMLearner's random scale crop do.
    sy, sx = rng.uniform(1.0, settings.max_scale, size=2)
    scaled_h, scaled_w = max(height, int(round(height * sy))), max(width, int(round(width * sx)))
    top = int(rng.integers(0, scaled_h - height + 1))
    left = int(rng.integers(0, scaled_w - width + 1))
    colour = rng.random() < settings.colour_prob
    b, c, s = rng.uniform(-1.0, 1.0, size=3)
    h = rng.uniform(-settings.hue, settings.hue)
    if not colour:
        return AugmentParams(flip, (scaled_h, scaled_w), top, left)
    return AugmentParams(
        flip,
        (scaled_h, scaled_w),
        top,
        left,
        brightness=1.0 + settings.brightness * b,
        contrast=1.0 + settings.contrast * c,
        saturation=1.0 + settings.saturation * s,
        hue=float(h),
    )


# --------------------------------------------------------------------------- geometric pieces


def resize_image(image: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Bilinear (anti-aliased when shrinking) resize of a uint8 HxWx3 image to ``out_hw``.

    PIL maps pixel centres as u' = (u + 0.5) s - 0.5, the convention of :func:`resize_intrinsics`.
    """
    from PIL import Image

    if image.shape[:2] == tuple(out_hw):
        return image
    resized = Image.fromarray(image).resize((out_hw[1], out_hw[0]), Image.Resampling.BILINEAR)
    return np.asarray(resized)


def resize_depth(depth: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an HxW depth map: each output pixel takes the input pixel under its
    centre, so invalid (0) and valid values are never mixed."""
    in_h, in_w = depth.shape
    out_h, out_w = out_hw
    rows = np.minimum(((np.arange(out_h) + 0.5) * in_h / out_h).astype(np.int64), in_h - 1)
    cols = np.minimum(((np.arange(out_w) + 0.5) * in_w / out_w).astype(np.int64), in_w - 1)
    return depth[rows[:, None], cols[None, :]]


def crop(array: np.ndarray, top: int, left: int, out_hw: tuple[int, int]) -> np.ndarray:
    """Crop the first two axes so that pixel (left, top) becomes (0, 0)."""
    h, w = out_hw
    if top < 0 or left < 0 or top + h > array.shape[0] or left + w > array.shape[1]:
        raise MgdepthError(f"crop {h}x{w} at ({top}, {left}) does not fit an image of {array.shape[:2]}")
    return array[top : top + h, left : left + w]


def hflip(array: np.ndarray) -> np.ndarray:
    """Mirror the second axis (u -> W - 1 - u)."""
    return array[:, ::-1]


def transform_snippet(
    images: list[np.ndarray],
    K: np.ndarray,
    depth: np.ndarray | None,
    out_hw: tuple[int, int],
    params: AugmentParams | None = None,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray | None]:
    """Resize (and, with ``params``, scale-up, crop and flip) every frame; returns the frames at
    ``out_hw``, the matching intrinsics and the target depth moved the same way.

    The images go from their stored size straight to the scaled size in one resampling.
    """
    # Imported here: mgdepth.geometry imports torch, and this module is on `mgdepth --help`'s path.

    in_hw = images[0].shape[:2]
    scaled_hw = tuple(out_hw) if params is None else params.scaled_hw
    if scaled_hw[0] < out_hw[0] or scaled_hw[1] < out_hw[1]:
        raise MgdepthError(f"scaled size {scaled_hw} is smaller than the output size {out_hw}")
    K = resize_intrinsics(K, in_hw, scaled_hw)
    images = [resize_image(im, scaled_hw) for im in images]
    if depth is not None:
        depth = resize_depth(depth, scaled_hw)
    if params is None:
        return images, K, depth
    images = [crop(im, params.top, params.left, out_hw) for im in images]
    K = crop_intrinsics(K, params.top, params.left)
    if depth is not None:
        depth = crop(depth, params.top, params.left, out_hw)
    if params.flip:
        images = [hflip(im) for im in images]
        K = flip_intrinsics(K, out_hw[1])
        if depth is not None:
            depth = hflip(depth)
    images = [np.ascontiguousarray(im) for im in images]
    return images, K, None if depth is None else np.ascontiguousarray(depth)


# --------------------------------------------------------------------------- colour


def colour_transform(params: AugmentParams, mean_grey: float) -> tuple[np.ndarray, np.ndarray]:
    """The jitter as one affine map ``rgb' = M @ rgb + o`` (brightness, contrast, saturation, hue in that
    order). ``mean_grey`` is the snippet's mean grey level: one value for all frames, so the contrast
    change is the same function of the pixel in every frame."""
    eye = np.eye(3)
    ones = np.ones((3, 1))
    M = params.brightness * eye
    o = np.zeros(3)
    # Contrast around the snippet's (brightened) mean grey level.
    m = params.brightness * mean_grey
    M, o = params.contrast * M, params.contrast * o + (1 - params.contrast) * m
    # Saturation: blend with the per-pixel grey value.
    sat = params.saturation * eye + (1 - params.saturation) * ones @ _GREY[None, :]
    M, o = sat @ M, sat @ o
    # Hue: rotate the chroma plane of YIQ.
    angle = 2 * np.pi * params.hue
    rot = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    hue = _YIQ_TO_RGB @ rot @ _RGB_TO_YIQ
    return hue @ M, hue @ o


def to_float_chw(frames: list[np.ndarray]) -> np.ndarray:
    """uint8 HxWx3 frames -> float32 (N, 3, H, W) in [0, 1], the layout the networks take."""
    stack = np.stack(frames).transpose(0, 3, 1, 2)  # transpose the uint8 data: 4x less to move
    return np.multiply(stack, np.float32(1.0 / 255.0), dtype=np.float32)


def apply_colour(images: np.ndarray, params: AugmentParams) -> np.ndarray:
    """Colour-jitter float images (..., 3, H, W) in [0, 1] (channel planes first); every frame gets the
    same map, so photometric differences between the frames are untouched."""
    if params.brightness == params.contrast == params.saturation == 1.0 and params.hue == 0.0:
        return images
    if images.ndim < 3 or images.shape[-3] != 3:
        raise MgdepthError(f"apply_colour expects (..., 3, H, W) images, got {images.shape}")
    mean_grey = float(sum(_GREY[c] * images[..., c, :, :].mean(dtype=np.float64) for c in range(3)))
    M, o = colour_transform(params, mean_grey)
    M, o = M.astype(images.dtype), o.astype(images.dtype)
    # Plane by plane: far faster than a (..., 3) @ 3x3 matmul over every pixel.
    planes = [images[..., c, :, :] for c in range(3)]
    out = np.empty_like(images)
    for c in range(3):
        out[..., c, :, :] = M[c, 0] * planes[0] + M[c, 1] * planes[1] + M[c, 2] * planes[2] + o[c]
    return np.clip(out, 0.0, 1.0, out=out)


def augment_snippet(
    images: list[np.ndarray],
    K: np.ndarray,
    depth: np.ndarray | None,
    out_hw: tuple[int, int],
    params: AugmentParams | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """uint8 HxWx3 frames at any size -> float32 (N, 3, H, W) in [0, 1] at ``out_hw``, the intrinsics
    at ``out_hw`` and the target depth (H, W) moved the same way."""
    frames, K, depth = transform_snippet(images, K, depth, out_hw, params)
    stack = to_float_chw(frames)
    if params is not None:
        stack = apply_colour(stack, params)
    return stack, K, depth
