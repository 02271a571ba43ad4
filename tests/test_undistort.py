"""Lens undistortion: a synthetic distorted grid (radial-tangential and fisheye) comes out straight.

The distorted images are made here with OpenCV's published models written out in the test and
inverted per pixel by fixed-point iteration, independently of mgdepth.camera.undistort."""

from __future__ import annotations

import numpy as np
import pytest

from mgdepth.camera.undistort import Undistorter

H, W = 120, 160
K = np.array([[110.0, 0, 79.5], [0, 110.0, 59.5], [0, 0, 1]])
LINES = np.linspace(-0.6, 0.6, 7)  # straight lines x = c and y = c in normalised coordinates


def opencv_distort(x, y, model, d):
    if model == "radtan":
        k1, k2, p1, p2, k3 = d
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
    k1, k2, k3, k4 = d
    r = np.hypot(x, y)
    th = np.arctan(r)
    thd = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
    s = np.where(r > 0, thd / np.maximum(r, 1e-12), 1.0)
    return x * s, y * s


def grid(x, y, width=0.04):
    """Dark lines (value 0) of half-width ``width`` at LINES, white elsewhere, smooth edges."""
    dx = np.min(np.abs(x[..., None] - LINES), axis=-1)
    dy = np.min(np.abs(y[..., None] - LINES), axis=-1)
    return np.clip(np.minimum(dx, dy) / width, 0, 1)


def distorted_grid(model, d) -> np.ndarray:
    """The grid as the distorting lens images it: for each distorted pixel find the undistorted
    normalised point (fixed-point iteration on the forward model) and shade the grid there."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    xd, yd = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(200):
        fx, fy = opencv_distort(x, y, model, d)
        x, y = x + (xd - fx), y + (yd - fy)
    fx, fy = opencv_distort(x, y, model, d)
    assert np.abs(fx - xd).max() < 1e-9 and np.abs(fy - yd).max() < 1e-9  # the inversion converged
    return (grid(x, y) * 255).round().astype(np.uint8)


@pytest.mark.parametrize(
    ("model", "coeffs"),
    [("radtan", [-0.28, 0.08, 0.002, -0.001, -0.01]), ("fisheye", [0.05, -0.02, 0.004, -0.001])],
)
def test_a_distorted_grid_is_straightened(model, coeffs):
    distorted = distorted_grid(model, coeffs)
    ideal = (grid(*np.meshgrid((np.arange(W) - K[0, 2]) / K[0, 0], (np.arange(H) - K[1, 2]) / K[1, 1]))
             * 255).round().astype(np.uint8)
    fixed = Undistorter(K, model, coeffs, (H, W))(distorted)
    inside = np.zeros((H, W), bool)
    inside[10:-10, 10:-10] = True  # away from the border the undistorted map may leave black
    before = np.abs(distorted.astype(int) - ideal)[inside].mean()
    after = np.abs(fixed.astype(int) - ideal)[inside].mean()
    assert before > 20 and after < 0.15 * before
    # Lines off the centre are curved by the lens and straight afterwards: fit each grid line x = c
    # (a column of dark pixels) with a straight line along the rows and compare the residuals.
    for c in (LINES[1], LINES[-2]):
        target = K[0, 0] * c + K[0, 2]
        for image, expect_straight in ((distorted, False), (fixed, True)):
            rows, cols = [], []
            for r in range(15, H - 15):
                band = np.arange(int(target) - 9, int(target) + 10)
                w = 255.0 - image[r, band].astype(float)
                if 100 < w.sum() and w.mean() < 0.4 * 255:  # skip where a horizontal line crosses
                    rows.append(r)
                    cols.append((w * band).sum() / w.sum())
            residual = np.abs(np.polyval(np.polyfit(rows, cols, 1), rows) - cols).max()
            if expect_straight:
                assert residual < 0.5
            else:
                assert residual > 1.0


def test_undistorter_refuses_another_size():
    from mgdepth.errors import MgdepthError

    with pytest.raises(MgdepthError, match="size"):
        Undistorter(K, "radtan", [0.1, 0, 0, 0, 0], (H, W))(np.zeros((10, 10, 3), np.uint8))
