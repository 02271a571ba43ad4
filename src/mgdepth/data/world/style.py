"""How a world looks and where its camera sits: the default world's fixed values, ranges to draw them
from (domain randomisation), and the held-out *variants* that test whether a model travels.

A :class:`WorldStyle` holds one scene's concrete values; :class:`StyleRanges` holds an interval per value
and :func:`draw_style` draws a style from it with the scene's own seed (a stream separate from the
world's, so the streets, drive and traffic of a seed stay the same whatever the style). The default
style is today's world exactly: every multiplier 1, every offset 0, KITTI's 1.65 m and fx = 0.58 W.

Conventions. Heights in metres above the road; ``mount_pitch_deg`` > 0 tilts the camera down (towards
the road), ``mount_roll_deg`` > 0 rolls it clockwise seen from behind; ``fx_over_width`` is the focal
length in pixels over the image width (KITTI 0.58). Colour gains multiply the albedo of a texture
family (RGB); ``exposure`` multiplies the final linear colour, ``ambient``/``diffuse`` set the shading.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from mgdepth.errors import MgdepthError

# The texture families whose albedo a style tints.
TEXTURE_FAMILIES = ("asphalt", "sidewalk", "kerb", "grass", "facade", "roof", "bark", "leaves")
# How much of the colour jitter a family takes: pavements stay grey, paint and walls may take any hue.
JITTER_SHARE = {"asphalt": 0.25, "sidewalk": 0.3, "kerb": 0.3, "car_palette": 0.6}
STYLE_STREAM = 0x5751E  # SeedSequence salt of the style's random stream


@dataclass(frozen=True)
class WorldStyle:
    """One scene's look and camera mounting; the defaults are the default world's."""

    camera_height: float = 1.65
    mount_pitch_deg: float = 0.0
    mount_roll_deg: float = 0.0
    fx_over_width: float = 0.58
    exposure: float = 1.0
    ambient: float = 0.5
    diffuse: float = 0.6
    sun_elevation_deg: tuple[float, float] = (30.0, 60.0)  # the range the world's own stream draws from
    sky_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    texture_gain: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    texture_scale: float = 1.0  # texels per metre of the ground and facades (pattern size)
    car_palette_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    wall_palette_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    car_scale: float = 1.0  # length and width
    car_height_scale: float = 1.0
    building_height_scale: float = 1.0
    tree_scale: float = 1.0
    parked_density_scale: float = 1.0
    tree_density_scale: float = 1.0
    pole_spacing_scale: float = 1.0  # < 1: more street lights and signs (clutter)
    traffic_gap_scale: float = 1.0  # < 1: more oncoming cars

    def as_dict(self) -> dict:
        """JSON-ready values (tuples as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


DEFAULT_STYLE = WorldStyle()

Interval = tuple[float, float]


@dataclass(frozen=True)
class StyleRanges:
    """An interval per style value; a degenerate interval (lo == hi) fixes it. ``colour_jitter`` is the
    largest per-channel deviation of a colour gain from its brightness, ``brightness`` the gain's range."""

    camera_height: Interval = (1.65, 1.65)
    mount_pitch_deg: Interval = (0.0, 0.0)
    mount_roll_deg: Interval = (0.0, 0.0)
    fx_over_width: Interval = (0.58, 0.58)
    exposure: Interval = (1.0, 1.0)
    ambient: Interval = (0.5, 0.5)
    diffuse: Interval = (0.6, 0.6)
    sun_elevation_deg: Interval = (30.0, 60.0)
    brightness: Interval = (1.0, 1.0)
    colour_jitter: float = 0.0
    texture_scale: Interval = (1.0, 1.0)
    car_scale: Interval = (1.0, 1.0)
    car_height_scale: Interval = (1.0, 1.0)
    building_height_scale: Interval = (1.0, 1.0)
    tree_scale: Interval = (1.0, 1.0)
    parked_density_scale: Interval = (1.0, 1.0)
    tree_density_scale: Interval = (1.0, 1.0)
    pole_spacing_scale: Interval = (1.0, 1.0)
    traffic_gap_scale: Interval = (1.0, 1.0)

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and not (len(value) == 2 and value[0] <= value[1]):
                raise MgdepthError(f"style range {f.name}={value} must be (lo, hi) with lo <= hi")
        if not 0.0 <= self.colour_jitter < 1.0:
            raise MgdepthError(f"style colour_jitter={self.colour_jitter} must be in [0, 1)")

    def is_default(self) -> bool:
        return self == StyleRanges()


# Domain randomisation for training: a range around every value a real street and dashcam can have.
RANDOMISED = StyleRanges(
    camera_height=(1.2, 2.0),
    mount_pitch_deg=(-3.0, 3.0),
    mount_roll_deg=(-2.0, 2.0),
    fx_over_width=(0.45, 0.75),
    exposure=(0.7, 1.3),
    ambient=(0.3, 0.6),
    diffuse=(0.4, 0.8),
    sun_elevation_deg=(15.0, 75.0),
    brightness=(0.6, 1.4),
    colour_jitter=0.25,
    texture_scale=(0.6, 1.6),
    car_scale=(0.85, 1.2),
    car_height_scale=(0.9, 1.4),
    building_height_scale=(0.6, 1.6),
    tree_scale=(0.7, 1.5),
    parked_density_scale=(0.3, 1.6),
    tree_density_scale=(0.3, 1.6),
    pole_spacing_scale=(0.35, 1.5),
    traffic_gap_scale=(0.4, 1.5),
)

# Held-out variants: other seeds and, past the training ranges, other cameras, light and clutter.
VARIANTS: dict[str, StyleRanges] = {
    "default": StyleRanges(),
    "randomised": RANDOMISED,
    "tall_narrow": replace(
        RANDOMISED, camera_height=(1.95, 2.1), fx_over_width=(0.72, 0.8), mount_pitch_deg=(1.0, 3.5)
    ),
    "low_wide": replace(
        RANDOMISED, camera_height=(1.15, 1.3), fx_over_width=(0.42, 0.48), mount_pitch_deg=(-3.5, -1.0)
    ),
    "dusk_clutter": replace(
        RANDOMISED,
        exposure=(0.55, 0.7),
        sun_elevation_deg=(8.0, 15.0),
        ambient=(0.25, 0.35),
        colour_jitter=0.35,
        parked_density_scale=(1.5, 2.0),
        tree_density_scale=(1.5, 2.0),
        pole_spacing_scale=(0.3, 0.4),
        car_scale=(1.1, 1.3),
    ),
}


def _uniform(rng: np.random.Generator, interval: Interval) -> float:
    lo, hi = interval
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def _gain(rng: np.random.Generator, ranges: StyleRanges, family: str = "") -> tuple[float, float, float]:
    b = _uniform(rng, ranges.brightness)
    amount = ranges.colour_jitter * JITTER_SHARE.get(family, 1.0)
    jitter = rng.uniform(-amount, amount, 3) if amount else np.zeros(3)
    return tuple(float(b * (1.0 + j)) for j in jitter)


def draw_style(ranges: StyleRanges, seed: int) -> WorldStyle:
    """The style of the scene of ``seed`` under ``ranges`` (the same seed gives the same style). Default
    ranges give :data:`DEFAULT_STYLE` without drawing anything."""
    if ranges.is_default():
        return DEFAULT_STYLE
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), STYLE_STREAM]))
    names = ("camera_height", "mount_pitch_deg", "mount_roll_deg", "fx_over_width", "exposure", "ambient",
             "diffuse", "texture_scale", "car_scale", "car_height_scale", "building_height_scale",
             "tree_scale", "parked_density_scale", "tree_density_scale", "pole_spacing_scale",
             "traffic_gap_scale")  # fmt: skip
    scalars = {name: _uniform(rng, getattr(ranges, name)) for name in names}
    elevation = _uniform(rng, ranges.sun_elevation_deg)
    return WorldStyle(
        **scalars,
        sun_elevation_deg=(elevation, elevation),
        sky_gain=_gain(rng, replace(ranges, brightness=(1.0, 1.0))),
        texture_gain={family: _gain(rng, ranges, family) for family in TEXTURE_FAMILIES},
        car_palette_gain=_gain(rng, ranges, "car_palette"),
        wall_palette_gain=_gain(rng, ranges),
    )


def variant_ranges(name: str) -> StyleRanges:
    """The ranges of a held-out variant by name (:data:`VARIANTS`)."""
    if name not in VARIANTS:
        raise MgdepthError(f"unknown world variant {name!r}; choose one of {', '.join(VARIANTS)}")
    return VARIANTS[name]
