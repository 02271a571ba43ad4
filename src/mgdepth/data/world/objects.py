"""What stands in the world and what moves: static primitives (buildings, parked cars, trees, street
lights, signs) placed beside the road, the moving cars, the camera's drive, and the assembled
:class:`World` of a seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from mgdepth.data.world.road import (
    CULL_RADIUS,
    KERB_WIDTH,
    KIND_BOX,
    KIND_CYLINDER,
    KIND_ELLIPSOID,
    LANE_WIDTH,
    LANES_HALF,
    MAX_LEAD_GAP,
    PARKING_WIDTH,
    PATH_STEP,
    ROAD_HALF,
    RoadMap,
    RoadPath,
    build_road_map,
    generate_path,
)
from mgdepth.data.world.style import DEFAULT_STYLE, WorldStyle
from mgdepth.data.world.textures import FACADE_DENSITY, ROOF_DENSITY, TextureAtlas, TextureIds, make_textures
from mgdepth.errors import MgdepthError
from mgdepth.poses.se3 import rotation_x, rotation_y, rotation_z

# --------------------------------------------------------------------------- objects


@dataclass
class Primitives:
    """Boxes, vertical cylinders and vertical-axis ellipsoids, as parallel arrays.

    ``centre``/``yaw``/``half`` give each one's oriented bounding box (yaw about the vertical axis;
    local x = right, z = forward). Textures per face class: +x, -x, +z, -z, top, bottom (cylinders and
    ellipsoids use column 0), with texels per metre along the two surface axes.
    """

    kind: np.ndarray  # (N,) int8
    centre: np.ndarray  # (N, 3) float64, internal world
    yaw: np.ndarray  # (N,)
    half: np.ndarray  # (N, 3)
    tex: np.ndarray  # (N, 6) int64
    du: np.ndarray  # (N, 6) texels per metre along the face's first axis
    dv: np.ndarray  # (N, 6)
    tint: np.ndarray  # (N, 3)
    moving: np.ndarray  # (N,) bool

    @staticmethod
    def empty() -> Primitives:
        return Primitives(
            np.zeros(0, np.int8),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 6), np.int64),
            np.zeros((0, 6)),
            np.zeros((0, 6)),
            np.zeros((0, 3)),
            np.zeros(0, bool),
        )

    def __len__(self) -> int:
        return len(self.kind)

    def take(self, idx: np.ndarray) -> Primitives:
        return Primitives(*(getattr(self, f)[idx] for f in PRIMITIVE_FIELDS))

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)] or [Primitives.empty()]
        return Primitives(*(np.concatenate([getattr(p, f) for p in parts]) for f in PRIMITIVE_FIELDS))


PRIMITIVE_FIELDS = ("kind", "centre", "yaw", "half", "tex", "du", "dv", "tint", "moving")


class PrimitiveList:
    """Collects primitives one at a time while a world is generated."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, kind, centre, yaw, half, tex, du, dv, tint, moving=False) -> None:
        self.rows.append((kind, centre, yaw, half, tex, du, dv, tint, moving))

    def build(self) -> Primitives:
        if not self.rows:
            return Primitives.empty()
        cols = list(zip(*self.rows, strict=True))
        return Primitives(
            np.array(cols[0], np.int8),
            np.array(cols[1], float).reshape(-1, 3),
            np.array(cols[2], float),
            np.array(cols[3], float).reshape(-1, 3),
            np.array(cols[4], np.int64).reshape(-1, 6),
            np.array(cols[5], float).reshape(-1, 6),
            np.array(cols[6], float).reshape(-1, 6),
            np.array(cols[7], float).reshape(-1, 3),
            np.array(cols[8], bool),
        )


CAR_COLOURS = np.array(
    [
        [0.9, 0.9, 0.88],
        [0.6, 0.62, 0.64],
        [0.12, 0.12, 0.13],
        [0.7, 0.1, 0.08],
        [0.12, 0.25, 0.6],
        [0.25, 0.4, 0.3],
        [0.8, 0.7, 0.45],
        [0.35, 0.35, 0.4],
        [0.85, 0.45, 0.1],
    ]
)
WALL_COLOURS = np.array(
    [
        [0.62, 0.3, 0.22],
        [0.72, 0.6, 0.45],
        [0.8, 0.78, 0.72],
        [0.55, 0.55, 0.58],
        [0.75, 0.68, 0.55],
        [0.6, 0.45, 0.35],
        [0.85, 0.82, 0.7],
        [0.5, 0.56, 0.62],
    ]
)


@dataclass
class CarShape:
    length: float
    width: float
    colour: np.ndarray
    height_scale: float = 1.0  # of the 1.45 m car


def random_car(rng: np.random.Generator, style: WorldStyle = DEFAULT_STYLE) -> CarShape:
    palette = CAR_COLOURS * np.asarray(style.car_palette_gain)
    colour = palette[rng.integers(len(CAR_COLOURS))] * rng.uniform(0.9, 1.05)
    length, width = rng.uniform(3.8, 4.8) * style.car_scale, rng.uniform(1.68, 1.9) * style.car_scale
    return CarShape(length, width, colour, style.car_height_scale)


def add_car(out: PrimitiveList, ids: TextureIds, car: CarShape, x, z, yaw, moving: bool) -> None:
    """A car as two boxes: body (0-1.0 m, wheels painted on) and a narrower cabin (1.0-1.45 m)."""
    L, W, h = car.length, car.width, car.height_scale
    fwd = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    base = np.array([x, 0.0, z])
    body_tex = [ids.car_side, ids.car_side, ids.car_front, ids.car_back, ids.car_top, ids.car_top]
    out.add(
        KIND_BOX,
        base + [0, -0.5 * h, 0],
        yaw,
        (W / 2, 0.5 * h, L / 2),
        body_tex,
        [128 / L, 128 / L, 64 / W, 64 / W, 64 / W, 64 / W],
        [128.0, 128.0, 64.0, 64.0, 64 / L, 64 / L],
        car.colour,
        moving,
    )
    cl, cw = 0.55 * L, 0.86 * W
    cabin_tex = [ids.cabin_side, ids.cabin_side, ids.cabin_end, ids.cabin_end, ids.car_top, ids.car_top]
    out.add(
        KIND_BOX,
        base - 0.08 * L * fwd + [0, -1.225 * h, 0],
        yaw,
        (cw / 2, 0.225 * h, cl / 2),
        cabin_tex,
        [64 / cl, 64 / cl, 64 / cw, 64 / cw, 64 / cw, 64 / cw],
        [64 / 0.45, 64 / 0.45, 64 / 0.45, 64 / 0.45, 64 / cl, 64 / cl],
        car.colour,
        moving,
    )


def _clear_of_road(path: RoadPath, xs: np.ndarray, zs: np.ndarray, clearance: float) -> bool:
    dist, _ = path.tree.query(np.stack([xs, zs], 1))
    return bool(dist.min() >= clearance)


def _footprint(x, z, yaw, half_x, half_z, step=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points over a yawed rectangle (edges included)."""
    a = np.linspace(-half_x, half_x, max(int(2 * half_x / step), 1) + 1)
    b = np.linspace(-half_z, half_z, max(int(2 * half_z / step), 1) + 1)
    A, B = np.meshgrid(a, b)
    return x + A * np.cos(yaw) + B * np.sin(yaw), z - A * np.sin(yaw) + B * np.cos(yaw)


def place_static(
    rng: np.random.Generator, path: RoadPath, ids: TextureIds, style: WorldStyle = DEFAULT_STYLE
) -> Primitives:
    """Buildings, parked cars, trees, street lights and signs along both sides of the road."""
    out = PrimitiveList()
    end = path.length - 5.0
    for side in (1.0, -1.0):
        _place_buildings(rng, path, ids, side, end, out, style)
        _place_parked_cars(rng, path, ids, side, end, out, style)
        _place_trees_and_poles(rng, path, ids, side, end, out, style)
    return out.build()


def _place_buildings(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList,
                     look: WorldStyle):  # fmt: skip
    s = rng.uniform(-5, 10)
    sidewalk = rng.uniform(2.5, 4.0)
    while s < end:
        length = rng.uniform(8, 30)
        depth = rng.uniform(8, 16)
        height = rng.choice(
            [rng.uniform(6, 10), rng.uniform(10, 16), rng.uniform(15, 22)], p=[0.4, 0.45, 0.15]
        ) * look.building_height_scale
        front = ROAD_HALF + sidewalk + rng.uniform(0.0, 2.5)
        sc = s + length / 2
        for extra in (0.0, 3.0, 8.0):  # on the inside of bends, push the block back until clear
            d = side * (front + extra + depth / 2)
            x, z, yaw = path.offset_point(sc, d)
            fx, fz = _footprint(x, z, yaw, depth / 2, length / 2)
            if _clear_of_road(path, fx.ravel(), fz.ravel(), ROAD_HALF + sidewalk - 0.3):
                style = int(rng.integers(4))
                palette = WALL_COLOURS * np.asarray(look.wall_palette_gain)
                tint = palette[rng.integers(len(WALL_COLOURS))] * rng.uniform(0.85, 1.1)
                tex = [ids.facades[style]] * 4 + [ids.roof, ids.roof]
                out.add(
                    KIND_BOX,
                    (x, -height / 2, z),
                    yaw,
                    (depth / 2, height / 2, length / 2),
                    tex,
                    [FACADE_DENSITY * look.texture_scale] * 4 + [ROOF_DENSITY * look.texture_scale] * 2,
                    [FACADE_DENSITY * look.texture_scale] * 4 + [ROOF_DENSITY * look.texture_scale] * 2,
                    tint,
                )
                break
        s += length + (0.0 if rng.random() < 0.45 else rng.uniform(2, 12))


def _place_parked_cars(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList,
                       style: WorldStyle):  # fmt: skip
    s = rng.uniform(0, 8)
    density = min(rng.uniform(0.3, 0.8) * style.parked_density_scale, 0.97)
    while s < end:
        slot = rng.uniform(5.5, 7.5)
        if rng.random() < density:
            car = random_car(rng, style)
            d = side * (LANES_HALF + PARKING_WIDTH / 2 + rng.uniform(-0.15, 0.15))
            x, z, yaw = path.offset_point(s + slot / 2, d)
            yaw = yaw + rng.uniform(-0.04, 0.04) + (0.0 if side > 0 else np.pi)
            fx, fz = _footprint(x, z, yaw, car.width / 2, car.length / 2, step=0.5)
            if _clear_of_road(path, fx.ravel(), fz.ravel(), LANES_HALF + 0.05):
                add_car(out, ids, car, x, z, yaw, moving=False)
        s += slot


def _place_trees_and_poles(rng, path: RoadPath, ids: TextureIds, side: float, end: float, out: PrimitiveList,
                           style: WorldStyle):  # fmt: skip
    s = rng.uniform(0, 10)
    tree_prob = min(rng.uniform(0.3, 0.8) * style.tree_density_scale, 0.97)
    while s < end:
        if rng.random() < tree_prob:
            x, z, _ = path.offset_point(s, side * (ROAD_HALF + KERB_WIDTH + rng.uniform(0.6, 1.0)))
            if _clear_of_road(path, np.array([x]), np.array([z]), ROAD_HALF + 0.4):
                r = rng.uniform(0.12, 0.22) * style.tree_scale
                trunk = rng.uniform(2.8, 4.0) * style.tree_scale
                rxz, ry = rng.uniform(1.3, 2.2) * style.tree_scale, rng.uniform(1.2, 2.0) * style.tree_scale
                circ = 2 * np.pi * r
                out.add(
                    KIND_CYLINDER,
                    (x, -trunk / 2, z),
                    0.0,
                    (r, trunk / 2, r),
                    [ids.bark] * 6,
                    [128 / circ] * 6,
                    [64.0] * 6,
                    (1.0, 1.0, 1.0),
                )
                out.add(
                    KIND_ELLIPSOID,
                    (x, -(trunk + 0.5 * ry), z),
                    0.0,
                    (rxz, ry, rxz),
                    [ids.leaves] * 6,
                    [256 / (2 * np.pi * rxz)] * 6,
                    [256 / (2 * ry)] * 6,
                    (1.0, 1.0, 1.0),
                )
        s += rng.uniform(7, 15)
    s = rng.uniform(0, 20)
    while s < end:
        x, z, yaw = path.offset_point(s, side * (ROAD_HALF + KERB_WIDTH + 0.35))
        if _clear_of_road(path, np.array([x]), np.array([z]), ROAD_HALF + 0.2):
            if rng.random() < 0.6:
                _add_street_light(rng, ids, x, z, yaw, side, out)
            else:
                _add_sign(rng, ids, x, z, yaw, side, out)
        s += rng.uniform(18, 40) * style.pole_spacing_scale


def _add_street_light(rng, ids: TextureIds, x, z, yaw, side, out: PrimitiveList):
    r = rng.uniform(0.07, 0.1)
    h = rng.uniform(6.0, 8.5)
    circ = 2 * np.pi * r
    out.add(
        KIND_CYLINDER,
        (x, -h / 2, z),
        0.0,
        (r, h / 2, r),
        [ids.metal] * 6,
        [64 / circ] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )
    arm = 1.6
    # the arm reaches over the road: local -x on the right side, +x on the left
    ax, az = x - side * (arm / 2) * np.cos(yaw), z + side * (arm / 2) * np.sin(yaw)
    out.add(
        KIND_BOX,
        (ax, -(h - 0.1), az),
        yaw,
        (arm / 2 + r, 0.08, 0.12),
        [ids.metal] * 6,
        [64.0] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )


def _add_sign(rng, ids: TextureIds, x, z, yaw, side, out: PrimitiveList):
    r = 0.045
    h = rng.uniform(2.2, 2.8)
    circ = 2 * np.pi * r
    out.add(
        KIND_CYLINDER,
        (x, -h / 2, z),
        0.0,
        (r, h / 2, r),
        [ids.metal] * 6,
        [64 / circ] * 6,
        [64.0] * 6,
        (1.0, 1.0, 1.0),
    )
    size = rng.uniform(0.6, 0.8)
    # Right-side signs face oncoming camera traffic (the -z face looks back along the road).
    face_yaw = yaw if side > 0 else yaw + np.pi
    tex = [ids.metal, ids.metal, ids.metal, ids.sign, ids.metal, ids.metal]
    out.add(
        KIND_BOX,
        (x, -(h + size / 2), z),
        face_yaw,
        (size / 2, size / 2, 0.03),
        tex,
        [64 / size] * 6,
        [64 / size] * 6,
        (1.0, 1.0, 1.0),
    )


# --------------------------------------------------------------------------- moving cars and camera


@dataclass
class MovingCars:
    """Cars driving along the road, by arc length: oncoming ones at ``s0 + velocity * frame`` and at
    most one lead car at ``lead_s[frame]`` (a varying gap ahead of the camera)."""

    s0: np.ndarray  # (n,)
    velocity: np.ndarray  # (n,) metres per frame along s (negative: oncoming)
    d: np.ndarray  # (n,) lane offset
    shapes: list[CarShape]
    lead_s: np.ndarray | None  # (num_frames,) arc length of the lead car, or None
    lead_shape: CarShape | None

    def positions(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[CarShape]]:
        """Arc length, lane offset, direction (+1 with us, -1 oncoming) and shape of every car."""
        s = self.s0 + self.velocity * frame
        d, direction, shapes = self.d, np.where(self.velocity < 0, -1.0, 1.0), list(self.shapes)
        if self.lead_s is not None:
            s = np.append(s, self.lead_s[frame])
            d = np.append(d, LANE_WIDTH / 2)
            direction = np.append(direction, 1.0)
            shapes.append(self.lead_shape)
        return s, d, direction, shapes


def plan_moving_cars(
    rng: np.random.Generator, path: RoadPath, cam_s: np.ndarray, style: WorldStyle = DEFAULT_STYLE
) -> MovingCars:
    num_frames = len(cam_s)
    speed = rng.uniform(0.6, 1.3)  # one speed for all oncoming cars, so they never overlap
    s0, ds, shapes = [], [], []
    s = cam_s[0] + rng.uniform(10, 60)
    while s < path.length + speed * num_frames:
        shapes.append(random_car(rng, style))
        s0.append(s)
        ds.append(-LANE_WIDTH / 2 + rng.uniform(-0.2, 0.2))
        s += rng.uniform(15, 120) * style.traffic_gap_scale
    lead_s, lead_shape = None, None
    if rng.random() < 0.7:  # a lead car in our lane, always 10-40 m ahead
        f = np.arange(num_frames)
        p1, p2 = rng.uniform(80, 250), rng.uniform(30, 70)
        a1, a2 = rng.uniform(0, 2 * np.pi, 2)
        gap = 22 + 10 * np.sin(2 * np.pi * f / p1 + a1) + 5 * np.sin(2 * np.pi * f / p2 + a2)
        lead_s, lead_shape = cam_s + np.clip(gap, 10, MAX_LEAD_GAP), random_car(rng, style)
    return MovingCars(np.array(s0), np.full(len(s0), -speed), np.array(ds), shapes, lead_s, lead_shape)


def moving_primitives(
    cars: MovingCars, path: RoadPath, ids: TextureIds, frame: int, near: np.ndarray | None = None
) -> Primitives:
    """The moving cars' boxes at ``frame``; with ``near`` = (x, z), only cars within the cull radius."""
    s, d, direction, shapes = cars.positions(frame)
    x, z, yaw = path.offset_point(s, d)
    keep = (s > 2.5) & (s < path.length - 2.5)
    if near is not None:
        keep &= np.hypot(x - near[0], z - near[1]) < CULL_RADIUS + 5.0
    out = PrimitiveList()
    for i in np.flatnonzero(keep):
        add_car(out, ids, shapes[i], x[i], z[i], yaw[i] + (0.0 if direction[i] > 0 else np.pi), moving=True)
    return out.build()


STOPPED_STREAM = 0x570BBED  # SeedSequence salt of the standing cars' own stream


def place_stopped_cars(
    rng: np.random.Generator, path: RoadPath, ids: TextureIds, cam_s: np.ndarray,
    style: WorldStyle = DEFAULT_STYLE,
) -> Primitives:
    """Standing queues in the oncoming lane, static (class car): near cars on the road whose depth a
    static-world loss can explain, where oncoming traffic gives a warp no depth fits."""
    out = PrimitiveList()
    s = cam_s[0] + rng.uniform(5, 30)
    while s < path.length - 5.0:
        car = random_car(rng, style)
        x, z, yaw = path.offset_point(s, -LANE_WIDTH / 2 + rng.uniform(-0.2, 0.2))
        add_car(out, ids, car, x, z, yaw + np.pi + rng.uniform(-0.03, 0.03), moving=False)
        queue_gap = rng.uniform(1.0, 3.0) if rng.random() < 0.7 else rng.uniform(10, 40)
        s += car.length + queue_gap
    return out.build()


def plan_camera(
    rng: np.random.Generator, path: RoadPath, num_frames: int, style: WorldStyle = DEFAULT_STYLE
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world poses (num_frames, 4, 4) in the internal frame, and the arc length of each; the
    style's mounting (height, pitch down, roll) under the small sway of the drive."""
    f = np.arange(num_frames, dtype=np.float64)

    def wave(amplitude: float, periods: tuple[float, float]) -> np.ndarray:
        p = rng.uniform(*periods)
        return amplitude * np.sin(2 * np.pi * f / p + rng.uniform(0, 2 * np.pi))

    speed = np.clip(0.85 + wave(0.25, (150, 400)) + wave(0.1, (40, 90)), 0.5, 1.2)
    # Slow down for bends: lateral acceleration <= 0.035 m/frame^2 (3.5 m/s^2 at 10 fps).
    k = maximum_filter1d(np.abs(path.curvature), int(30 / PATH_STEP))
    k = uniform_filter1d(k, int(20 / PATH_STEP))
    vmax = np.clip(np.sqrt(0.035 / np.maximum(k, 1e-6)), 0.5, 1.2)
    s = np.empty(num_frames)
    s[0] = 8.0
    for i in range(1, num_frames):
        s[i] = s[i - 1] + min(speed[i - 1], float(np.interp(s[i - 1], path.s, vmax)))
    lateral = LANE_WIDTH / 2 + wave(0.15, (60, 200))
    x, z, heading = path.offset_point(s, lateral)
    yaw = heading + wave(np.deg2rad(0.6), (30, 90))
    pitch = wave(np.deg2rad(0.4), (15, 40)) - np.deg2rad(style.mount_pitch_deg)  # rotation_x > 0 looks up
    roll = wave(np.deg2rad(0.3), (20, 50)) + np.deg2rad(style.mount_roll_deg)
    height = style.camera_height + wave(0.01, (10, 30))
    poses = np.zeros((num_frames, 4, 4))
    for i in range(num_frames):
        poses[i, :3, :3] = rotation_y(yaw[i]) @ rotation_x(pitch[i]) @ rotation_z(roll[i])
        poses[i, :3, 3] = (x[i], -height[i], z[i])
        poses[i, 3, 3] = 1.0
    return poses, s



# --------------------------------------------------------------------------- the world


@dataclass
class World:
    path: RoadPath
    road_map: RoadMap
    atlas: TextureAtlas
    ids: TextureIds
    static: Primitives
    cars: MovingCars
    poses: np.ndarray  # (F, 4, 4) internal camera-to-world
    sun: np.ndarray  # unit vector towards the sun (internal frame, y down)
    crossings: np.ndarray  # arc lengths where zebra crossings start
    centre_dash: float  # period of the dashed centre line (m)
    style: WorldStyle = DEFAULT_STYLE


def no_traffic() -> MovingCars:
    """No moving car at all (``traffic=False``)."""
    return MovingCars(np.zeros(0), np.zeros(0), np.zeros(0), [], None, None)


def build_world(
    seed: int, num_frames: int, traffic: bool = True, style: WorldStyle = DEFAULT_STYLE,
    stopped_cars: bool = False,
) -> World:
    """The world of ``seed``. ``traffic=False`` leaves the moving cars out and changes nothing else (they
    draw from their own random stream): the same streets, parked cars, drive and light. ``style`` scales,
    tints and mounts without changing what the seed draws (:mod:`.style`). ``stopped_cars`` (needs
    ``traffic=False``) adds standing queues in the oncoming lane from a stream of their own."""
    if stopped_cars and traffic:
        raise MgdepthError("stopped cars stand in the oncoming lane: render them with traffic=False")
    root = np.random.SeedSequence(seed)
    r_tex, r_path, r_static, r_cam, r_cars, r_misc = (np.random.default_rng(s) for s in root.spawn(6))
    atlas, ids = make_textures(r_tex, style.texture_gain)
    path = generate_path(r_path, 8.0 + 1.2 * num_frames + CULL_RADIUS + 60.0)
    static = place_static(r_static, path, ids, style)
    poses, cam_s = plan_camera(r_cam, path, num_frames, style)
    cars = plan_moving_cars(r_cars, path, cam_s, style) if traffic else no_traffic()
    if stopped_cars:
        r_stopped = np.random.default_rng(np.random.SeedSequence([int(seed), STOPPED_STREAM]))
        static = Primitives.concat([static, place_stopped_cars(r_stopped, path, ids, cam_s, style)])
    low, high = np.deg2rad(style.sun_elevation_deg[0]), np.deg2rad(style.sun_elevation_deg[1])
    elevation, azimuth = r_misc.uniform(low, high), r_misc.uniform(0, 2 * np.pi)
    sun = np.array(
        [np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)]
    )
    n_cross = max(int(path.length / 150), 1)
    crossings = np.sort(r_misc.uniform(20, path.length, n_cross))
    return World(
        path,
        build_road_map(path),
        atlas,
        ids,
        static,
        cars,
        poses,
        sun,
        crossings,
        float(r_misc.choice([9.0, 12.0])),
        style,
    )
