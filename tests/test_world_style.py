"""World styles (domain randomisation and the held-out variants): seeded, inside their ranges, the
default world untouched, and the camera the frames show is the camera the style says."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgdepth.data import world as W
from mgdepth.data.classes import GROUND
from mgdepth.data.world.style import (
    DEFAULT_STYLE,
    RANDOMISED,
    VARIANTS,
    StyleRanges,
    draw_style,
    variant_ranges,
)
from mgdepth.errors import MgdepthError
from tests.test_world import _photometric_errors

H, WIDTH = 48, 160
SCALARS = [
    f.name for f in fields(StyleRanges) if f.name not in ("sun_elevation_deg", "brightness", "colour_jitter")
]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**40), name=st.sampled_from(sorted(VARIANTS)))
def test_drawn_styles_stay_inside_their_ranges(seed, name):
    ranges = VARIANTS[name]
    style = draw_style(ranges, seed)
    for key in SCALARS:
        lo, hi = getattr(ranges, key)
        assert lo <= getattr(style, key) <= hi, (name, key, getattr(style, key))
    lo, hi = ranges.sun_elevation_deg
    assert lo <= style.sun_elevation_deg[0] <= hi
    b_lo, b_hi = ranges.brightness
    for gain in [*style.texture_gain.values(), style.car_palette_gain, style.wall_palette_gain]:
        assert all(b_lo * (1 - ranges.colour_jitter) - 1e-12 <= g <= b_hi * (1 + ranges.colour_jitter) + 1e-12
                   for g in gain)  # fmt: skip
    assert draw_style(ranges, seed) == style  # same seed, same style


def test_default_ranges_are_the_default_world_and_variants_differ():
    assert draw_style(StyleRanges(), 123) is DEFAULT_STYLE
    assert DEFAULT_STYLE.camera_height == W.CAMERA_HEIGHT
    assert VARIANTS["default"].is_default()
    drawn = [draw_style(RANDOMISED, s) for s in range(20)]
    heights = [s.camera_height for s in drawn]
    assert len(set(heights)) == 20 and 1.2 <= min(heights) and max(heights) <= 2.0
    assert max(heights) - min(heights) > 0.4  # the range is used, not a corner of it
    with pytest.raises(MgdepthError, match="unknown world variant"):
        variant_ranges("mars")
    with pytest.raises(MgdepthError, match="lo <= hi"):
        StyleRanges(camera_height=(2.0, 1.0))


def _plane_height_and_tilt(frame: W.RenderedFrame, K: np.ndarray) -> tuple[float, float]:
    """Camera height above the road and the road normal's tilt towards the optical axis (degrees,
    > 0 when the camera looks down), from the exact depth of the ground pixels."""
    v, u = np.nonzero((frame.classes == GROUND) & (frame.depth > 0) & (frame.depth < 25))
    rays = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    points = (rays * frame.depth[v, u]).T
    centre = points.mean(0)
    normal = np.linalg.svd(points - centre)[2][-1]
    normal = normal if normal[1] > 0 else -normal  # pointing down, to the road
    return float(normal @ centre), float(np.degrees(np.arcsin(normal[2])))


@pytest.mark.parametrize("seed", [3, 11])
def test_the_frames_show_the_drawn_camera(seed):
    """Road plane height and tilt from the exact depth equal the style's height and mounting pitch (up to
    the drive's sway: 1 cm and 0.4 degrees); the intrinsics carry its field of view."""
    style = draw_style(RANDOMISED, seed)
    seq = W.render_sequence(seed, 6, H, WIDTH, style=style)
    assert seq.intrinsics[0, 0] == pytest.approx(style.fx_over_width * WIDTH)
    height, tilt = _plane_height_and_tilt(seq.render(0), seq.intrinsics)
    assert height == pytest.approx(style.camera_height, abs=0.03)
    assert tilt == pytest.approx(style.mount_pitch_deg, abs=0.6)


def test_a_randomised_scene_keeps_brightness_constancy():
    """Exposure, tints and scales change the look, not the physics: the true pose still reconstructs."""
    style = draw_style(VARIANTS["dusk_clutter"], 5)
    seq = W.render_sequence(5, 6, H, WIDTH, style=style)
    rendered = [seq.render(i) for i in range(6)]
    T = np.linalg.inv(rendered[2].pose) @ rendered[1].pose
    exact_smooth = _photometric_errors(seq, rendered, 1, T)[1]
    ident_smooth = _photometric_errors(seq, rendered, 1, np.eye(4))[1]
    assert exact_smooth < 0.02 and exact_smooth < 0.3 * ident_smooth


def test_style_changes_the_look_but_not_the_seed_s_streets():
    plain = W.build_world(8, 5)
    styled = W.build_world(8, 5, style=draw_style(RANDOMISED, 8))
    assert np.array_equal(plain.path.s, styled.path.s)  # the same road: styles draw from their own stream
    assert not np.array_equal(plain.atlas.texels, styled.atlas.texels)


def test_prepare_world_with_a_style_is_seeded_and_records_the_styles(tmp_path):
    kwargs = dict(height=16, width=32, train_scenes=1, val_scenes=1, test_scenes=1, frames_per_scene=3,
                  seed=4, progress=False, style="randomised")  # fmt: skip
    a = W.render_world_dataset(tmp_path / "a", **kwargs)
    b = W.render_world_dataset(tmp_path / "b", **kwargs)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    styles = json.loads((a / "styles.json").read_text())
    assert set(styles) == {"world_train_000", "world_val_000", "world_test_000"}
    drawn = W.scene_style(RANDOMISED, 4, "test", 0)
    assert styles["world_test_000"]["camera_height"] == drawn.camera_height
    with pytest.raises(MgdepthError, match="other settings"):
        W.render_world_dataset(tmp_path / "a", **(kwargs | {"style": "default"}))


def test_held_out_variant_world(tmp_path):
    splits = W.render_held_out_world(tmp_path, 16, 32, scenes=(0, 0, 1), frames=3, test_frames=5,
                                     variant="low_wide")  # fmt: skip
    styles = W.read_scene_styles(tmp_path)
    assert list(styles) == splits["test"]
    assert 1.15 <= styles[splits["test"][0]]["camera_height"] <= 1.3


def test_prepare_world_offers_every_variant():
    """The parser lists the styles by hand (building it must stay light); they must be the variants."""
    import argparse

    from mgdepth.commands.prepare import world as prepare_world

    parser = argparse.ArgumentParser()
    prepare_world.add_arguments(parser)
    style = next(a for a in parser._actions if a.dest == "style")
    assert tuple(style.choices) == tuple(VARIANTS)
