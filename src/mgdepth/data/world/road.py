"""The world's road: the constants of the street (metres), the curved centre line, road
coordinates (along s, across d) and the gridded road map ray hits are looked up in."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.spatial import cKDTree

# --------------------------------------------------------------------------- world constants (metres)

CAMERA_HEIGHT = 1.65
FX_OVER_WIDTH = 0.58  # KITTI: 721.5 px / 1242 px
LANE_WIDTH = 3.5  # one driving lane each way, centre line at d = 0
LANES_HALF = LANE_WIDTH  # edge lines at d = +-3.5
PARKING_WIDTH = 2.0
ROAD_HALF = LANES_HALF + PARKING_WIDTH  # kerb at d = +-5.5
KERB_WIDTH = 0.25
PATH_STEP = 0.2  # centre-line sampling
CULL_RADIUS = 150.0  # objects farther than this are not drawn
NEAR = 0.05  # near plane for hits and screen-rectangle clipping
MAX_LEAD_GAP = 40.0

KIND_BOX, KIND_CYLINDER, KIND_ELLIPSOID = 0, 1, 2
SKY_ID, GROUND_ID = -2, -1


# --------------------------------------------------------------------------- the road


@dataclass
class RoadPath:
    """Dense centre line: arc length s, position (x, z), heading (0 = +z, positive turns right)."""

    s: np.ndarray
    x: np.ndarray
    z: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    tree: cKDTree

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position and heading at arc lengths ``s`` (linear interpolation, clamped to the ends)."""
        return np.interp(s, self.s, self.x), np.interp(s, self.s, self.z), np.interp(s, self.s, self.heading)

    def offset_point(self, s, d):
        """World (x, z) at arc length ``s`` and signed lateral offset ``d`` (positive = right)."""
        x, z, h = self.at(s)
        return x + d * np.cos(h), z - d * np.sin(h), h


def generate_path(rng: np.random.Generator, min_length: float) -> RoadPath:
    """Straights, gentle curves and 90 degree turns, heading kept within +-90 deg of the start.

    Bounding the heading makes z monotonic, so the road never crosses itself.
    """
    kappa: list[np.ndarray] = [np.zeros(int(30 / PATH_STEP))]  # start straight
    heading = 0.0
    total = 30.0
    limit = np.pi / 2
    while total < min_length:
        kind = rng.choice(3, p=[0.45, 0.4, 0.15])
        if kind == 0:
            length, angle = rng.uniform(30, 140), 0.0
        else:
            if kind == 1:
                radius, angle = rng.uniform(60, 250), rng.uniform(np.deg2rad(8), np.deg2rad(40))
            else:
                radius, angle = rng.uniform(15, 24), np.pi / 2
            sign = rng.choice([-1.0, 1.0])
            if abs(heading + sign * angle) > limit + 1e-9:
                sign = -sign  # |heading| <= 90 deg and angle <= 90 deg, so the other way always fits
            angle *= sign
            length = abs(angle) * radius
        n = max(int(length / PATH_STEP), 1)
        kappa.append(np.full(n, angle / (n * PATH_STEP)))
        heading += angle
        total += n * PATH_STEP
    k = np.concatenate(kappa + [np.zeros(int(30 / PATH_STEP))])
    # Ease curvature in and out (clothoid-like) so yaw rate is smooth; preserves each turn's angle.
    win = int(8 / PATH_STEP)
    k = uniform_filter1d(uniform_filter1d(k, win, mode="nearest"), win, mode="nearest")
    theta = np.concatenate([[0.0], np.cumsum(k[:-1] * PATH_STEP)])
    mid = theta + 0.5 * k * PATH_STEP
    x = np.concatenate([[0.0], np.cumsum(np.sin(mid[:-1]) * PATH_STEP)])
    z = np.concatenate([[0.0], np.cumsum(np.cos(mid[:-1]) * PATH_STEP)])
    s = np.arange(len(k)) * PATH_STEP
    return RoadPath(s, x, z, theta, k, cKDTree(np.stack([x, z], 1)))


def road_coordinates(path: RoadPath, px: np.ndarray, pz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) of world ground points: arc length of the nearest centre-line point, signed offset."""
    _, i = path.tree.query(np.stack([px, pz], 1))
    n = len(path.s)
    best_s = np.zeros(len(px))
    best_d = np.zeros(len(px))
    best_e = np.full(len(px), np.inf)
    for j in (np.clip(i - 1, 0, n - 2), np.clip(i, 0, n - 2)):
        ax, az = path.x[j], path.z[j]
        tx, tz = path.x[j + 1] - ax, path.z[j + 1] - az
        seg = np.hypot(tx, tz)
        tx, tz = tx / seg, tz / seg
        wx, wz = px - ax, pz - az
        along = wx * tx + wz * tz
        clipped = np.clip(along, 0.0, seg)
        perp = wx * tz - wz * tx  # right normal is (tz, -tx)
        err = (along - clipped) ** 2 + perp**2
        better = err < best_e
        best_e = np.where(better, err, best_e)
        best_s = np.where(better, path.s[j] + clipped, best_s)
        best_d = np.where(better, perp, best_d)
    return best_s, best_d


@dataclass
class RoadMap:
    """(s, d) road coordinates precomputed on a sparse 1 m lattice within ``ROADMAP_BAND`` of the road.

    Rendering looks a ground point up by its cell and interpolates bilinearly: a fixed function of the
    world position (so frames agree exactly), far cheaper per pixel than a nearest-point search.
    """

    origin: np.ndarray  # (x0, z0) of lattice index (0, 0)
    stride: int  # key = ix * stride + iz
    keys: np.ndarray  # (C,) int64, sorted cell keys
    s: np.ndarray  # (C, 4) arc length at the corners (00, 10, 01, 11) = (ix, iz) + (0|1, 0|1)
    d: np.ndarray  # (C, 4) signed lateral offset at the corners

    def lookup(self, px: np.ndarray, pz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, d, found) for world ground points; ``found`` is False farther than the band."""
        fx = px - self.origin[0]
        fz = pz - self.origin[1]
        ix = np.floor(fx)
        iz = np.floor(fz)
        inside = (ix >= 0) & (ix < self.stride - 1) & (iz >= 0) & (iz < self.stride - 1)
        key = np.where(inside, ix * self.stride + iz, -1).astype(np.int64)
        pos = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        found = np.take(self.keys, pos) == key
        wx = (fx - ix)[:, None]
        wz = (fz - iz)[:, None]
        w = np.concatenate([(1 - wx) * (1 - wz), wx * (1 - wz), (1 - wx) * wz, wx * wz], 1)
        s = np.einsum("nk,nk->n", np.take(self.s, pos, axis=0), w)
        d = np.einsum("nk,nk->n", np.take(self.d, pos, axis=0), w)
        return s, np.where(found, d, np.inf), found


ROADMAP_BAND = 15.0  # metres either side of the centre line; beyond it the ground is verge


def build_road_map(path: RoadPath) -> RoadMap:
    x0, z0 = path.x.min() - ROADMAP_BAND - 2, path.z.min() - ROADMAP_BAND - 2
    stride = int(max(path.x.max() - x0, path.z.max() - z0) + ROADMAP_BAND + 4)
    step = max(int(1.0 / PATH_STEP), 1)
    cx = np.floor(path.x[::step] - x0).astype(np.int64)
    cz = np.floor(path.z[::step] - z0).astype(np.int64)
    r = int(ROADMAP_BAND) + 2
    off = np.arange(-r, r + 1)
    ox, oz = np.meshgrid(off, off, indexing="ij")
    # Lattice corners near the centre line, in chunks so long roads do not need a huge temporary.
    chunks = [
        np.unique(
            ((cx[i : i + 256, None] + ox.ravel()) * stride + (cz[i : i + 256, None] + oz.ravel())).ravel()
        )
        for i in range(0, len(cx), 256)
    ]
    corner_keys = np.unique(np.concatenate(chunks))
    kx, kz = corner_keys // stride, corner_keys % stride
    s, d = road_coordinates(path, kx + x0, kz + z0)
    keep = np.abs(d) <= ROADMAP_BAND + 2
    corner_keys, s, d = corner_keys[keep], s[keep], d[keep]
    # A cell is usable when all four corners are known.
    deltas = np.array([0, stride, 1, stride + 1])
    idx = np.searchsorted(corner_keys, corner_keys[:, None] + deltas)
    idx = np.minimum(idx, len(corner_keys) - 1)
    ok = (corner_keys[idx] == corner_keys[:, None] + deltas).all(1)
    cells = corner_keys[ok]
    return RoadMap(np.array([x0, z0]), stride, cells, s[idx[ok]], d[idx[ok]])
