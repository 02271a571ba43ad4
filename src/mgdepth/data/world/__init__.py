"""The built-in synthetic driving world: a procedurally generated street, ray cast with numpy.

Every mgdepth command can run on it with nothing downloaded, and the shipped model is trained on it.
A seed fixes the whole world: a curved road (straights, gentle curves, 90 degree turns) with lane
markings, sidewalks, building facades with window grids, parked cars, trees, street lights and signs,
plus moving cars (oncoming traffic and a lead car ahead). A KITTI-like camera (1.65 m above the road,
fx = 0.58 W) drives along the road at 0.5-1.2 m a frame.

Conventions. Camera frame: x right, y down, z forward. The internal world frame has the same axes
with the road plane at y = 0 (so "up" is -y); written poses are camera-to-world in the KITTI way,
relative to the first camera (pose 0 = identity). Depth is the camera z of the first surface hit
(metres, float32), 0 for sky. Rays are K^-1 [u, v, 1] with z = 1, so the ray parameter *is* the depth.

Appearance obeys brightness constancy: textures are functions of surface coordinates (never of
screen position), prefiltered with mipmaps by the pixel footprint, and shaded with a fixed Lambertian
sun per surface normal; the sky depends on the ray direction only. That is what makes photometric
view reconstruction between frames (Eq. (3)) exact up to occlusion and sampling.

The package follows the renderer's seams: :mod:`.road` (constants, centre line, road map),
:mod:`.textures` (the atlas), :mod:`.style` (looks, camera mounting, the held-out variants),
:mod:`.objects` (static and moving primitives, the camera's drive, the
world of a seed), :mod:`.rendering` (ray casting a frame) and :mod:`.sequences` (drives, datasets
and the held-out world). Everything a user needs is importable from ``mgdepth.data.world``.
"""

from mgdepth.data.world.objects import Primitives, World, build_world, moving_primitives
from mgdepth.data.world.rendering import RenderedFrame, render_frame
from mgdepth.data.world.road import CAMERA_HEIGHT, road_coordinates
from mgdepth.data.world.sequences import (
    HELD_OUT_SEED_BASE,
    SEEDS_PER_BASE,
    SPLIT_SEED_OFFSET,
    WORLD_VERSION,
    WorldSequence,
    held_out_seed,
    read_scene_styles,
    render_held_out_world,
    render_sequence,
    render_world_dataset,
    scene_seed,
    scene_style,
    world_intrinsics,
)
from mgdepth.data.world.style import DEFAULT_STYLE, RANDOMISED, VARIANTS, StyleRanges, WorldStyle, draw_style
from mgdepth.data.world.textures import build_atlas, sample_atlas

__all__ = [
    "CAMERA_HEIGHT",
    "DEFAULT_STYLE",
    "HELD_OUT_SEED_BASE",
    "SEEDS_PER_BASE",
    "SPLIT_SEED_OFFSET",
    "WORLD_VERSION",
    "Primitives",
    "RANDOMISED",
    "StyleRanges",
    "VARIANTS",
    "RenderedFrame",
    "World",
    "WorldSequence",
    "WorldStyle",
    "build_atlas",
    "build_world",
    "draw_style",
    "held_out_seed",
    "moving_primitives",
    "render_frame",
    "render_held_out_world",
    "render_sequence",
    "read_scene_styles",
    "render_world_dataset",
    "road_coordinates",
    "sample_atlas",
    "scene_seed",
    "scene_style",
    "world_intrinsics",
]
