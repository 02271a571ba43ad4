"""Metric scale from a known camera height: fit the road plane to a predicted depth map.

A monocular network's depth is right up to one unknown factor. The camera's height above the road
is known (KITTI: 1.65 m), so the factor is ``camera_height / h`` where ``h`` is the camera's distance
to the road plane in the prediction's own units.

The plane is fitted in the camera frame (x right, y down, z forward) to the back-projected pixels
``X = depth * K^-1 [u, v, 1]`` of the lower image region, written as ``q . X = 1`` with
``q = n / h`` (n the unit normal pointing down to the road). That form is linear in ``q`` and its
residual ``q . X - 1`` is exactly the relative depth error of a road pixel, whatever its distance,
so one threshold fits near and far road alike. RANSAC on three-point samples whose normal lies
within ``max_tilt_deg`` of the camera's vertical (0, 1, 0) finds the largest such plane; least
squares on its inliers, then Tukey-biweight reweighting, refine it. Frames where no plane holds
enough of the region, or whose plane is tilted past the limit, are refused with a reason (no
visible road, strong pitch or roll).

When the camera's mounting pitch (and roll) to the road is known (``camera_pitch_deg``: a car's
camera is mounted level, a robot's at a known angle), the normal is fixed and only the height is
fitted: 1-D RANSAC over the points' heights ``n . X``, then the same Tukey reweighting. A network's
road is rarely a perfect plane (its far road tends to come out too near), and a free fit turns that
curvature into a false pitch whose extrapolation to the camera biases the height (docs/metric.md).

Numpy only: no torch, usable on saved predictions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.limits import check_range

KITTI_CAMERA_HEIGHT = 1.65  # metres, KITTI's colour cameras above the road

DEFAULT_REGION = 0.5  # the lower half of the image holds the road in a forward-looking camera
DEFAULT_MAX_TILT_DEG = 15.0
DEFAULT_INLIER_THRESHOLD = 0.05  # relative depth error of a road pixel
DEFAULT_MIN_INLIER_FRACTION = 0.3
# With the normal fixed (a known mounting pitch) a network's slightly curved road spreads the level
# plane's residuals: 0.3 refused 28 of 90 held-out frames of the shipped model, 0.2 one, at the same
# scale error (docs/metric.md). A wall or sky still holds far less.
DEFAULT_MIN_INLIER_FRACTION_KNOWN_NORMAL = 0.2
DEFAULT_ITERATIONS = 200
DEFAULT_MAX_POINTS = 3000
MIN_POINTS = 50


@dataclass(frozen=True)
class GroundPlane:
    """The road plane ``normal . X = height`` in the camera frame of the depth it was fitted to."""

    normal: np.ndarray  # unit (3,), pointing from the camera down to the road
    height: float  # camera's distance to the plane, in the depth's units
    tilt_deg: float  # angle between ``normal`` and the camera's vertical (0, 1, 0)
    pitch_deg: float  # about the camera's x axis (positive: it looks down)
    roll_deg: float  # about its z axis, after the pitch (camera-to-road R = R_x(pitch) R_z(roll))
    inlier_fraction: float  # of the region's valid points, those within the threshold
    n_points: int  # valid points of the region used in the fit


@dataclass(frozen=True)
class ScaleEstimate:
    """What one frame gives: ``scale`` (multiply the depth by it) and the plane, or why not."""

    scale: float | None
    plane: GroundPlane | None
    reason: str | None = None  # set when refused

    @property
    def ok(self) -> bool:
        return self.scale is not None


class NoGroundPlaneError(MgdepthError):
    """A frame whose road plane could not be found (the message says why)."""


def check_camera_height(camera_height: float, name: str = "camera height (--camera-height)") -> float:
    """A camera height within mgdepth.limits.RANGES (0.05 to 1000 m; KITTI's is 1.65): an impossible
    height (1e308) would scale every depth to Inf."""
    return check_range("camera_height", camera_height, name)


def _checked_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise MgdepthError(f"intrinsics must be a finite 3x3 matrix with fx, fy > 0, got {K.tolist()}")
    return K


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (H, W, 3) of a depth map: ``depth * K^-1 [u, v, 1]``, pixel centres at
    integer coordinates."""
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    Kinv = np.linalg.inv(_checked_K(K))
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ Kinv.T
    return rays * depth[..., None]


def _region_points(
    depth: np.ndarray, K: np.ndarray, region: float, max_points: int, rng: np.random.Generator
) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise MgdepthError(f"depth must be a 2-D (H, W) map, got shape {depth.shape}")
    h = depth.shape[0]
    top = min(int(np.floor(h * (1.0 - region))), h - 1)
    # The crop shifts the rows: back-project with the principal point moved up by ``top``.
    Kc = _checked_K(K).copy()
    Kc[1, 2] -= top
    points = backproject(depth[top:], Kc).reshape(-1, 3)
    d = depth[top:].reshape(-1)
    points = points[np.isfinite(d) & (d > 0)]
    if len(points) > max_points:
        points = points[np.sort(rng.choice(len(points), max_points, replace=False))]
    return points


def _plane_parts(q: np.ndarray) -> tuple[np.ndarray, float, float, float, float]:
    height = 1.0 / float(np.linalg.norm(q))
    n = q * height
    tilt = float(np.degrees(np.arccos(np.clip(n[1], -1.0, 1.0))))
    # Camera-to-road rotation R = R_x(pitch) R_z(roll) (yaw is free): n = R^T (0, 1, 0).
    pitch = float(np.degrees(np.arcsin(np.clip(n[2], -1.0, 1.0))))
    roll = float(np.degrees(np.arctan2(n[0], n[1])))
    return n, height, tilt, pitch, roll


def _refine(X: np.ndarray, q: np.ndarray, threshold: float, iterations: int = 5) -> np.ndarray:
    """Least squares on the RANSAC inliers, then Tukey-biweight reweighting with the inliers' own
    spread (1.4826 MAD): outliers that happen to lie inside the threshold lose their weight, so an
    exact plane among outliers comes out exact."""
    inliers = np.abs(X @ q - 1.0) < threshold
    if np.count_nonzero(inliers) >= 3:
        q = np.linalg.lstsq(X[inliers], np.ones(int(inliers.sum())), rcond=None)[0]
    for _ in range(iterations):
        r = X @ q - 1.0
        inliers = np.abs(r) < threshold
        if np.count_nonzero(inliers) < 3:
            break
        c = max(4.685 * 1.4826 * float(np.median(np.abs(r[inliers]))), 1e-12)
        w = np.where(np.abs(r) < c, (1.0 - (r / c) ** 2) ** 2, 0.0)
        if np.count_nonzero(w) < 3:
            break
        sw = np.sqrt(w)
        q = np.linalg.lstsq(X * sw[:, None], sw, rcond=None)[0]
    return q


def fit_ground_plane(
    depth: np.ndarray,
    K: np.ndarray,
    *,
    region: float = DEFAULT_REGION,
    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG,
    inlier_threshold: float = DEFAULT_INLIER_THRESHOLD,
    min_inlier_fraction: float | None = None,
    iterations: int = DEFAULT_ITERATIONS,
    max_points: int = DEFAULT_MAX_POINTS,
    seed: int = 0,
    camera_pitch_deg: float | None = None,
    camera_roll_deg: float = 0.0,
) -> GroundPlane:
    """The road plane of one depth map (H, W) with intrinsics ``K`` at that size; raises
    :class:`NoGroundPlaneError` with the reason when there is none (see the module docstring).

    ``region``: the fraction of rows, from the bottom, searched for the road. Deterministic for a
    given ``seed``. ``camera_pitch_deg`` (positive: the camera looks down) and ``camera_roll_deg``:
    the camera's known mounting angles to the road; given a pitch, the normal is fixed by them and
    only the height is fitted (``max_tilt_deg`` then plays no part). ``min_inlier_fraction``:
    default 0.3 for a free plane, 0.2 for a known normal."""
    if not 0.0 < region <= 1.0:
        raise MgdepthError(f"region must be in (0, 1], got {region}")
    if not 0.0 < max_tilt_deg < 90.0:
        raise MgdepthError(f"max_tilt_deg must be in (0, 90), got {max_tilt_deg}")
    rng = np.random.default_rng(seed)
    X = _road_region_points(depth, K, region, max_points, rng)
    if camera_pitch_deg is not None:
        normal = known_road_normal(camera_pitch_deg, camera_roll_deg)
        if min_inlier_fraction is None:
            min_inlier_fraction = DEFAULT_MIN_INLIER_FRACTION_KNOWN_NORMAL
        return _fit_known_normal(X, normal, inlier_threshold, min_inlier_fraction, iterations, rng)
    if min_inlier_fraction is None:
        min_inlier_fraction = DEFAULT_MIN_INLIER_FRACTION
    q = _refine(X, _ransac_plane(X, max_tilt_deg, inlier_threshold, iterations, rng), inlier_threshold)
    return _accepted_plane(X, q, inlier_threshold, min_inlier_fraction, max_tilt_deg)


def _road_region_points(
    depth: np.ndarray, K: np.ndarray, region: float, max_points: int, rng: np.random.Generator
) -> np.ndarray:
    """The camera-frame points of the lower ``region`` of the image; at least MIN_POINTS of them."""
    X = _region_points(depth, K, region, max_points, rng)
    if len(X) < MIN_POINTS:
        raise NoGroundPlaneError(
            f"only {len(X)} pixels with a positive depth in the lower {region:.0%} of the image; "
            f"the road plane needs at least {MIN_POINTS}."
        )
    return X


def _ransac_plane(
    X: np.ndarray, max_tilt_deg: float, inlier_threshold: float, iterations: int, rng: np.random.Generator
) -> np.ndarray:
    """RANSAC over planes ``q . x = 1`` through three points, each within ``max_tilt_deg`` of the
    camera's vertical: the one with the most inliers."""
    cos_max = np.cos(np.radians(max_tilt_deg))
    best_q, best_count, tilted = None, 0, 0
    ones = np.ones(3)
    for _ in range(iterations):
        sample = X[rng.choice(len(X), 3, replace=False)]
        try:
            q = np.linalg.solve(sample, ones)
        except np.linalg.LinAlgError:
            continue
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm == 0:
            continue
        if q[1] / norm < cos_max:  # normal too far from the camera's vertical, or plane above
            tilted += 1
            continue
        count = int(np.count_nonzero(np.abs(X @ q - 1.0) < inlier_threshold))
        if count > best_count:
            best_q, best_count = q, count
    if best_q is None:
        raise NoGroundPlaneError(
            f"no plane through the lower image region has its normal within {max_tilt_deg:g} deg of the "
            f"camera's vertical ({tilted} of {iterations} samples were tilted more): no visible road, or a "
            "strongly pitched or rolled camera."
        )
    return best_q


def _accepted_plane(
    X: np.ndarray, q: np.ndarray, inlier_threshold: float, min_inlier_fraction: float, max_tilt_deg: float
) -> GroundPlane:
    """The refined plane ``q`` as a GroundPlane, when it holds enough of ``X`` and is not too tilted."""
    inliers = np.abs(X @ q - 1.0) < inlier_threshold
    fraction = float(inliers.mean())
    n, height, tilt, pitch, roll = _plane_parts(q)
    if fraction < min_inlier_fraction:
        raise NoGroundPlaneError(
            f"the best road plane holds only {fraction:.0%} of the lower image region's pixels (within "
            f"{inlier_threshold:.0%} depth error; at least {min_inlier_fraction:.0%} needed): no visible "
            "road, or the depth there is too noisy."
        )
    if not (np.isfinite(height) and n[1] > 0) or tilt > max_tilt_deg:
        raise NoGroundPlaneError(
            f"the fitted road plane is tilted {tilt:.1f} deg from the camera's vertical (pitch {pitch:.1f}, "
            f"roll {roll:.1f}; limit {max_tilt_deg:g}): strong pitch or roll, or no road."
        )
    return GroundPlane(n, height, tilt, pitch, roll, fraction, len(X))


def known_road_normal(pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """The road's unit normal in the camera frame of a camera mounted at ``pitch_deg`` (positive:
    looking down) and ``roll_deg``: ``n = R^T (0, 1, 0)`` with camera-to-road ``R = R_x(pitch) R_z(roll)``
    (the convention of :class:`GroundPlane`)."""
    check_range("camera_pitch", pitch_deg, "camera pitch (--camera-pitch)")
    check_range("camera_roll", roll_deg, "camera roll (--camera-roll)")
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    return np.array([np.sin(r) * np.cos(p), np.cos(r) * np.cos(p), np.sin(p)])


def _fit_known_normal(
    X: np.ndarray,
    normal: np.ndarray,
    threshold: float,
    min_inlier_fraction: float,
    iterations: int,
    rng: np.random.Generator,
) -> GroundPlane:
    """Height of the plane ``normal . X = h``: 1-D RANSAC over the points' heights (a candidate's
    inliers lie within ``threshold`` relative depth error, ``|n . X / h - 1|``), then Tukey-biweight
    reweighting with the inliers' own spread, as :func:`_refine` does for a free plane."""
    heights = X @ normal
    below = heights[heights > 0]
    if len(below) < MIN_POINTS:
        raise NoGroundPlaneError(
            f"only {len(below)} pixels of the lower image region lie below the camera for the given "
            f"pitch/roll (at least {MIN_POINTS} needed): no visible road, or a wrong mounting angle."
        )
    candidates = below[rng.choice(len(below), min(iterations, len(below)), replace=False)]
    counts = [np.count_nonzero(np.abs(heights / c - 1.0) < threshold) for c in candidates]
    h = float(candidates[int(np.argmax(counts))])
    for _ in range(5):
        r = heights / h - 1.0
        inliers = np.abs(r) < threshold
        if not inliers.any():
            break
        c = max(4.685 * 1.4826 * float(np.median(np.abs(r[inliers]))), 1e-12)
        w = np.where(np.abs(r) < c, (1.0 - (r / c) ** 2) ** 2, 0.0)
        if not np.any(w > 0):
            break
        h = float(np.sum(w * heights) / np.sum(w))
    fraction = float(np.mean(np.abs(heights / h - 1.0) < threshold))
    if fraction < min_inlier_fraction:
        raise NoGroundPlaneError(
            f"the road plane at the given pitch/roll holds only {fraction:.0%} of the lower image "
            f"region's pixels (within {threshold:.0%} depth error; at least {min_inlier_fraction:.0%} "
            "needed): no visible road, the depth there is too noisy, or the camera is not mounted at "
            "that angle."
        )
    _, _, tilt, pitch, roll = _plane_parts(normal / h)
    return GroundPlane(normal, h, tilt, pitch, roll, fraction, len(X))


def estimate_scale(depth: np.ndarray, K: np.ndarray, camera_height: float, **fit_options) -> ScaleEstimate:
    """The factor that makes the camera ``camera_height`` above the fitted road plane; a refused
    frame gives ``ScaleEstimate(None, None, reason)`` instead of raising."""
    camera_height = check_camera_height(camera_height)
    try:
        plane = fit_ground_plane(depth, K, **fit_options)
    except NoGroundPlaneError as err:
        return ScaleEstimate(None, None, str(err))
    return ScaleEstimate(camera_height / plane.height, plane)


def road_pixels(
    depth: np.ndarray,
    K: np.ndarray,
    plane: GroundPlane,
    region: float = DEFAULT_REGION,
    inlier_threshold: float = DEFAULT_INLIER_THRESHOLD,
) -> np.ndarray:
    """Boolean (H, W): the pixels of the fit's region that lie on ``plane`` within the fit's relative
    threshold (``|n . X / height - 1| < inlier_threshold``) -- the pixels whose depth the camera
    height makes metric."""
    depth = np.asarray(depth, dtype=np.float64)
    h = depth.shape[0]
    top = min(int(np.floor(h * (1.0 - region))), h - 1)
    on_plane = np.abs(backproject(depth, K) @ plane.normal / plane.height - 1.0) < inlier_threshold
    on_plane &= np.isfinite(depth) & (depth > 0)
    on_plane[:top] = False
    return on_plane


@dataclass
class SequenceScale:
    """Robust running scale of one sequence: the median of the per-frame scales accepted so far.

    One scale is valid for a whole drive because PoseNet's scale-consistency loss (Eq. (6)) keeps the
    depth's scale steady from frame to frame; the median keeps a few bad fits from moving it."""

    scales: list[float] = field(default_factory=list)
    refused: int = 0

    def add(self, estimate: ScaleEstimate) -> float | None:
        """Record one frame's estimate; return the running scale (None before any frame had one)."""
        if estimate.ok:
            self.scales.append(float(estimate.scale))
        else:
            self.refused += 1
        return self.current

    @property
    def current(self) -> float | None:
        return float(np.median(self.scales)) if self.scales else None

    def summary(self) -> dict:
        s = np.asarray(self.scales, dtype=np.float64)
        out = {"scale": self.current, "frames_with_plane": len(s), "frames_refused": self.refused}
        if len(s):
            out["std_over_median"] = float(np.std(s / np.median(s)))
        return out


__all__ = [
    "KITTI_CAMERA_HEIGHT",
    "GroundPlane",
    "NoGroundPlaneError",
    "ScaleEstimate",
    "SequenceScale",
    "backproject",
    "check_camera_height",
    "estimate_scale",
    "fit_ground_plane",
    "known_road_normal",
    "road_pixels",
]
