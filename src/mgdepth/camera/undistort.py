"""Lens distortion removal (numpy): OpenCV's radial-tangential and fisheye models.

The models are OpenCV's, on normalised coordinates ``(x, y) = K^-1 [u, v, 1]``:

* ``radtan`` (k1, k2, p1, p2, k3): ``r^2 = x^2 + y^2``, ``x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6)
  + 2 p1 x y + p2 (r^2 + 2 x^2)``, ``y_d = y (...) + p1 (r^2 + 2 y^2) + 2 p2 x y``;
* ``fisheye`` (k1..k4, equidistant / Kannala-Brandt): ``theta = atan(r)``, ``theta_d = theta (1 + k1
  theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ``(x_d, y_d) = (theta_d / r) (x, y)``.

An undistorted image is a pinhole image with intrinsics ``K_new`` (default: the calibration's own K,
as ``cv::undistort`` and ``cv::fisheye::undistortImage`` with ``Knew = K``): every output pixel is
mapped through the distortion to the input and sampled bilinearly; pixels that fall outside the
input are black. The map is built once per camera and size (:class:`Undistorter`).
"""

from __future__ import annotations

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.limits import MIN_UNDISTORTED_INSIDE


def distort_normalized(x: np.ndarray, y: np.ndarray, model: str, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates of undistorted ones (the model's forward direction)."""
    d = np.asarray(coeffs, dtype=np.float64)
    if model == "radtan":
        k1, k2, p1, p2, k3 = np.pad(d, (0, max(0, 5 - d.size)))[:5]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd
    if model == "fisheye":
        k1, k2, k3, k4 = np.pad(d, (0, max(0, 4 - d.size)))[:4]
        r = np.hypot(x, y)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
        return x * factor, y * factor
    raise MgdepthError(f"unknown distortion model {model!r}; use radtan or fisheye")


def undistort_maps(
    K: np.ndarray, model: str, coeffs, hw: tuple[int, int], K_new: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel (v, u) of the undistorted image (size ``hw``, intrinsics ``K_new``), the
    input pixel (map_u, map_v) it comes from (float32, pixel centres at integer coordinates)."""
    K = np.asarray(K, dtype=np.float64)
    K_new = K if K_new is None else np.asarray(K_new, dtype=np.float64)
    h, w = hw
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    Kinv = np.linalg.inv(K_new)
    x = Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2]
    y = Kinv[1, 1] * v + Kinv[1, 2]
    xd, yd = distort_normalized(x, y, model, coeffs)
    map_u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    map_v = K[1, 1] * yd + K[1, 2]
    return map_u.astype(np.float32), map_v.astype(np.float32)


def remap_bilinear(image: np.ndarray, map_u: np.ndarray, map_v: np.ndarray) -> np.ndarray:
    """``image`` (H, W[, C]) sampled bilinearly at (map_u, map_v); outside the image -> 0."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    u = map_u.astype(np.float64)
    v = map_v.astype(np.float64)
    inside = (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    u = np.clip(u, 0.0, w - 1.0)
    v = np.clip(v, 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), max(w - 2, 0))
    v0 = np.minimum(np.floor(v).astype(np.int64), max(h - 2, 0))
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    fu, fv = u - u0, v - v0
    if img.ndim == 3:
        fu, fv, inside = fu[..., None], fv[..., None], inside[..., None]
    f = img.astype(np.float64)
    top = f[v0, u0] * (1 - fu) + f[v0, u1] * fu
    bottom = f[v1, u0] * (1 - fu) + f[v1, u1] * fu
    out = np.where(inside, top * (1 - fv) + bottom * fv, 0.0)
    if np.issubdtype(img.dtype, np.integer):
        info = np.iinfo(img.dtype)
        return np.clip(np.round(out), info.min, info.max).astype(img.dtype)
    return out.astype(img.dtype)


def _check_map(
    maps: tuple[np.ndarray, np.ndarray], hw: tuple[int, int], model: str, coeffs, where: str
) -> None:
    """Refuse a degenerate undistortion: most of the undistorted frame taken from outside the input
    image (black), which no real lens gives (mgdepth.limits.MIN_UNDISTORTED_INSIDE)."""
    h, w = hw
    u, v = maps
    inside = np.isfinite(u) & np.isfinite(v) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    share = float(inside.mean()) if inside.size else 0.0
    if share < MIN_UNDISTORTED_INSIDE:
        coeffs_text = " ".join(f"{float(c):.4g}" for c in np.asarray(coeffs).reshape(-1))
        raise MgdepthError(
            f"{where}: the {model} distortion {coeffs_text} maps {100 * (1 - share):.0f}% of the "
            f"undistorted {w}x{h} frame outside the image (at least {100 * MIN_UNDISTORTED_INSIDE:.0f}% "
            "must come from inside); no real lens does this. Check the distortion coefficients and that "
            "the camera matrix is for this image size."
        )


class Undistorter:
    """Removes one camera's distortion from images of one size; ``K`` is the undistorted
    images' intrinsics. Build it once and call it on every frame."""

    def __init__(
        self, K: np.ndarray, model: str, coeffs, hw: tuple[int, int], K_new=None, where: str = "the camera"
    ) -> None:
        self.K = np.asarray(K if K_new is None else K_new, dtype=np.float64).copy()
        self.hw = (int(hw[0]), int(hw[1]))
        with np.errstate(over="ignore", invalid="ignore"):
            self._maps = undistort_maps(K, model, coeffs, self.hw, self.K)
        _check_map(self._maps, self.hw, model, coeffs, where)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if tuple(image.shape[:2]) != self.hw:
            raise MgdepthError(
                f"an image of {image.shape[1]}x{image.shape[0]} given to the undistortion built for "
                f"{self.hw[1]}x{self.hw[0]}; all frames must share the calibration's size."
            )
        return remap_bilinear(image, *self._maps)


def undistorter_for(camera) -> Undistorter | None:
    """An :class:`Undistorter` for a :class:`mgdepth.camera.sources.Camera` at its size, or
    None when it has no distortion."""
    if not camera.distorted:
        return None
    if camera.hw is None:
        raise MgdepthError("undistortion needs the camera's image size; call Camera.at_size(hw) first")
    return Undistorter(camera.K, camera.model, camera.distortion, camera.hw, where=camera.source)


__all__ = ["Undistorter", "distort_normalized", "remap_bilinear", "undistort_maps", "undistorter_for"]
