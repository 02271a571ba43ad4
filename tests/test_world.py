"""The built-in synthetic world: determinism, formats, depth sanity, geometric consistency, dataset layout."""

from __future__ import annotations

import argparse
import importlib
import json

import numpy as np
import pytest
import torch

from mgdepth.data import world as W
from mgdepth.data.classes import MOVING_CAR
from mgdepth.errors import MgdepthError
from mgdepth.geometry import inverse_warp

H, WIDTH = 64, 96
FRAMES = 12


@pytest.fixture(scope="module")
def sequence() -> W.WorldSequence:
    return W.render_sequence(seed=1, num_frames=FRAMES, height=H, width=WIDTH)


@pytest.fixture(scope="module")
def rendered(sequence) -> list[W.RenderedFrame]:
    return [sequence.render(i) for i in range(FRAMES)]


def test_same_seed_gives_identical_frames(rendered):
    again = W.render_sequence(seed=1, num_frames=FRAMES, height=H, width=WIDTH)
    for i in (0, 7):
        frame = again.render(i)
        np.testing.assert_array_equal(frame.image, rendered[i].image)
        np.testing.assert_array_equal(frame.depth, rendered[i].depth)
        np.testing.assert_array_equal(frame.pose, rendered[i].pose)
    other = W.render_sequence(seed=2, num_frames=2, height=H, width=WIDTH).render(0)
    assert np.abs(other.image.astype(int) - rendered[0].image.astype(int)).mean() > 5


def test_frames_have_prepared_format_types(sequence):
    frames = list(sequence.frames())
    assert len(frames) == FRAMES
    K = sequence.intrinsics
    assert K.shape == (3, 3) and K.dtype == np.float64
    assert K[0, 0] == pytest.approx(0.58 * WIDTH) and K[1, 1] == pytest.approx(K[0, 0])
    assert K[0, 2] == pytest.approx((WIDTH - 1) / 2) and K[1, 2] == pytest.approx((H - 1) / 2)
    for f in frames:
        assert f.image.shape == (H, WIDTH, 3) and f.image.dtype == np.uint8
        assert f.depth.shape == (H, WIDTH) and f.depth.dtype == np.float32
        assert f.pose.shape == (4, 4) and f.pose.dtype == np.float64
        np.testing.assert_allclose(f.pose[:3, :3] @ f.pose[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(frames[0].pose, np.eye(4), atol=1e-12)
    assert frames[0].image.std() > 20  # textured, not a flat colour


def test_camera_drives_forward_at_kitti_speed(rendered):
    centres = np.array([r.pose[:3, 3] for r in rendered])
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert np.all(steps > 0.45) and np.all(steps < 1.25)
    # Camera height stays ~1.65 m above the road: the first camera's y axis points down to the road.
    assert np.all(np.abs(centres[:, 1]) < 0.1)
    forward = rendered[-1].pose[:3, 3] @ np.array([0.0, 0.0, 1.0])
    assert forward > 0.45 * (FRAMES - 1)


def test_depth_on_road_and_zero_in_sky(rendered, sequence):
    K = sequence.intrinsics
    v = np.arange(H)[:, None]
    # Flat road seen from 1.65 m: z = h * fy / (v - cy); the bottom rows are always road in front of us.
    expected = W.CAMERA_HEIGHT * K[1, 1] / (v - K[1, 2])
    top_sky = 0
    for r in rendered:
        lower = r.depth[H // 2 + 2 :]
        assert np.all(lower > 0), "no sky below the horizon"
        bottom = r.depth[-3:, WIDTH // 3 : 2 * WIDTH // 3]
        np.testing.assert_allclose(bottom, np.broadcast_to(expected[-3:], bottom.shape), rtol=0.08)
        assert np.all(r.depth >= 0) and np.all(np.isfinite(r.depth))
        top_sky += int((r.depth[0] == 0).sum())
        sky = r.depth == 0
        assert not sky[H // 2 + 2 :].any()
    assert top_sky > 0, "the sky (depth 0) should be visible at the top of the image"


def _photometric_errors(sequence, rendered, t: int, T_t2s: np.ndarray) -> tuple[float, float]:
    """Mean |warp(I_{t+1}) - I_t| on valid static pixels, over all of them and away from depth edges."""
    target, source = rendered[t], rendered[t + 1]
    to_t = lambda img: torch.tensor(img, dtype=torch.float32).permute(2, 0, 1)[None] / 255  # noqa: E731
    depth = torch.tensor(target.depth)[None, None]
    K = torch.tensor(sequence.intrinsics, dtype=torch.float32)[None]
    warped, valid = inverse_warp(to_t(source.image), depth, torch.tensor(T_t2s, dtype=torch.float32)[None], K)
    err = (warped - to_t(target.image)).abs().mean(1)[0].numpy()
    d = target.depth
    pad = np.pad(d, 1, mode="edge")
    neighbours = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    edge = (np.abs(neighbours - d) > 0.05 * d).any(0) | (neighbours == 0).any(0)
    mask = (valid[0, 0].numpy() > 0) & (d > 0) & ~target.moving
    assert mask.mean() > 0.3
    return float(err[mask].mean()), float(err[mask & ~edge].mean())


def test_exact_depth_and_pose_reconstruct_the_next_frame(sequence, rendered):
    """Warping t+1 into t with the true depth and T_t->s = inv(pose_s) @ pose_t matches frame t."""
    exact_all, exact_smooth, ident_all, ident_smooth = [], [], [], []
    for t in (0, 4, 8):
        T = np.linalg.inv(rendered[t + 1].pose) @ rendered[t].pose
        a, b = _photometric_errors(sequence, rendered, t, T)
        exact_all.append(a)
        exact_smooth.append(b)
        a, b = _photometric_errors(sequence, rendered, t, np.eye(4))
        ident_all.append(a)
        ident_smooth.append(b)
    exact_all, exact_smooth = np.mean(exact_all), np.mean(exact_smooth)
    ident_all, ident_smooth = np.mean(ident_all), np.mean(ident_smooth)
    print(
        f"photometric L1: exact pose {exact_all:.4f} ({exact_smooth:.4f} off depth edges), "
        f"identity {ident_all:.4f} ({ident_smooth:.4f})"
    )
    assert exact_smooth < 0.02
    assert exact_smooth < 0.3 * ident_smooth
    assert exact_all < 0.5 * ident_all
    # A wrong pose (the motion of a different pair, reversed) must do clearly worse than the true one.
    wrong = np.linalg.inv(np.linalg.inv(rendered[1].pose) @ rendered[0].pose)
    assert _photometric_errors(sequence, rendered, 4, wrong)[1] > 2 * exact_smooth


def _box_sdf(points: np.ndarray, prims: W.Primitives) -> np.ndarray:
    """Signed distance (N, B) from points to each yawed box's surface (negative inside)."""
    rel = points[:, None, :] - prims.centre[None]
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    local = np.stack([rel[..., 0] * c - rel[..., 2] * s, rel[..., 1], rel[..., 0] * s + rel[..., 2] * c], -1)
    q = np.abs(local) - prims.half[None]
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def test_moving_cars_move_and_their_depth_is_exact():
    """Back-projecting moving-car pixels with the depth lands on the cars' boxes at that frame."""
    seq = W.render_sequence(seed=4, num_frames=40, height=H, width=WIDTH)
    world = seq.world
    s0 = world.cars.positions(0)[0]
    s10 = world.cars.positions(10)[0]
    assert len(s0) > 0 and np.abs(s10 - s0).max() > 4
    K_inv = np.linalg.inv(seq.intrinsics)
    seen = 0
    for f in range(0, 40, 3):
        r = seq.render(f)
        v, u = np.nonzero(r.moving)
        if u.size == 0:
            continue
        seen += u.size
        cam = (K_inv @ np.stack([u, v, np.ones_like(u)]).astype(float)) * r.depth[v, u]
        T = world.poses[f]
        points = (T[:3, :3] @ cam).T + T[:3, 3]
        movers = W.moving_primitives(world.cars, world.path, world.ids, f)
        gap = np.abs(_box_sdf(points, movers)).min(1)
        assert gap.max() < 2e-3, f"frame {f}: a moving-car pixel is {gap.max():.4f} m off its car"
        if f > 0:  # and the same points are off the cars' boxes of another frame (they moved)
            before = W.moving_primitives(world.cars, world.path, world.ids, f - 3)
            assert np.abs(_box_sdf(points, before)).min(1).mean() > 0.05
    assert seen > 20, "moving cars should be seen"


def test_without_traffic_the_same_world_has_no_moving_car():
    """traffic=False removes the moving cars and nothing else: outside the pixels the cars covered, the
    classes and the depth are the traffic world's, and behind the cars lies what they hid (road, ...)."""
    busy = W.render_sequence(seed=4, num_frames=40, height=H, width=WIDTH)
    quiet = W.render_sequence(seed=4, num_frames=40, height=H, width=WIDTH, traffic=False)
    np.testing.assert_array_equal(quiet.world.poses, busy.world.poses)
    assert len(quiet.world.cars.positions(0)[0]) == 0
    covered = 0
    for f in range(0, 40, 3):
        a, b = busy.render(f), quiet.render(f)
        assert not b.moving.any() and not (b.classes == MOVING_CAR).any()
        keep = ~a.moving
        np.testing.assert_array_equal(b.classes[keep], a.classes[keep])
        np.testing.assert_array_equal(b.depth[keep], a.depth[keep])
        if a.moving.any():  # what the car hid is further away than the car
            covered += int(a.moving.sum())
            hidden = a.moving & (b.depth > 0)
            assert (b.depth[hidden] > a.depth[hidden]).all()
    assert covered > 20, "the traffic world should show moving cars"


def test_stopped_cars_stand_in_the_oncoming_lane_and_change_nothing_else():
    """stopped_cars adds static cars (class car) centred on the oncoming lane and keeps the quiet world's
    primitives and drive; the same seed draws the same queue; with traffic it is refused (the oncoming
    cars would drive through them)."""
    from mgdepth.data.classes import CAR
    from mgdepth.data.world.road import LANE_WIDTH

    quiet = W.build_world(4, 40, traffic=False)
    stopped = W.build_world(4, 40, traffic=False, stopped_cars=True)
    n = len(quiet.static)
    np.testing.assert_array_equal(stopped.static.take(np.arange(n)).centre, quiet.static.centre)
    np.testing.assert_array_equal(stopped.poses, quiet.poses)
    added = stopped.static.take(np.arange(n, len(stopped.static)))
    assert len(added) >= 10 and not added.moving.any() and len(stopped.cars.positions(0)[0]) == 0
    _, d = W.road_coordinates(stopped.path, added.centre[:, 0], added.centre[:, 2])
    camera_side = np.sign(W.road_coordinates(stopped.path, stopped.poses[:, 0, 3], stopped.poses[:, 2, 3])[1])
    assert (camera_side == camera_side[0]).all()
    np.testing.assert_allclose(-camera_side[0] * d, LANE_WIDTH / 2, atol=0.25)  # the other lane's centre
    again = W.build_world(4, 40, traffic=False, stopped_cars=True)
    np.testing.assert_array_equal(again.static.centre, stopped.static.centre)
    assert not _inside_boxes(stopped.poses[:, :3, 3], stopped.static, margin=0.5).any()
    with pytest.raises(MgdepthError, match="traffic=False"):
        W.build_world(4, 40, stopped_cars=True)
    seq = W.render_sequence(seed=4, num_frames=40, height=H, width=WIDTH, traffic=False, stopped_cars=True)
    plain = W.render_sequence(seed=4, num_frames=40, height=H, width=WIDTH, traffic=False)
    gained = 0
    for f in range(0, 40, 8):
        a, b = seq.render(f), plain.render(f)
        assert not a.moving.any() and not (a.classes == MOVING_CAR).any()
        gained += int(((a.classes == CAR) & (b.classes != CAR)).sum())
    assert gained > 50, "the standing cars should be in view"


def test_a_folder_keeps_its_traffic_setting(tmp_path):
    kwargs = dict(train_scenes=1, val_scenes=0, test_scenes=0, frames_per_scene=3, progress=False)
    W.render_world_dataset(tmp_path / "quiet", height=16, width=24, traffic=False, **kwargs)
    with pytest.raises(MgdepthError, match="traffic False -> True"):
        W.render_world_dataset(tmp_path / "quiet", height=16, width=24, **kwargs)
    # A folder written before the setting existed was rendered with traffic and resumes as such.
    W.render_world_dataset(tmp_path / "old", height=16, width=24, **kwargs)
    settings = tmp_path / "old" / "world.json"
    old = json.loads(settings.read_text())
    del old["traffic"]
    settings.write_text(json.dumps(old))
    W.render_world_dataset(tmp_path / "old", height=16, width=24, **{**kwargs, "train_scenes": 2})
    with pytest.raises(MgdepthError, match="traffic True -> False"):
        W.render_world_dataset(tmp_path / "old", height=16, width=24, traffic=False, **kwargs)


def test_texture_sampling_is_exact_at_texels_and_averages_when_minified():
    rng = np.random.default_rng(0)
    tile = rng.random((8, 8, 4)).astype(np.float32)
    atlas = W.build_atlas([tile])
    tex = np.zeros(3, np.int64)
    u = np.array([0.5, 3.5, 8.5 + 16])  # texel centres (the last wraps around twice)
    v = np.array([0.5, 5.5, 2.5])
    out = W.sample_atlas(atlas, tex, u, v, np.ones(3))
    np.testing.assert_allclose(out, tile[[0, 5, 2], [0, 3, 0]], atol=1e-6)
    coarse = W.sample_atlas(atlas, tex[:1], u[:1], v[:1], np.array([64.0]))
    np.testing.assert_allclose(coarse[0], tile.reshape(-1, 4).mean(0), atol=1e-5)


def test_road_map_matches_exact_road_coordinates(sequence):
    world = sequence.world
    rng = np.random.default_rng(0)
    s0 = rng.uniform(10, world.path.length - 20, 200)
    d0 = rng.uniform(-12, 12, 200)
    x, z, _ = world.path.offset_point(s0, d0)
    s, d, found = world.road_map.lookup(x, z)
    assert found.all()
    exact_s, exact_d = W.road_coordinates(world.path, x, z)
    np.testing.assert_allclose(d, exact_d, atol=0.05)
    np.testing.assert_allclose(s, exact_s, atol=0.1)
    _, _, far = world.road_map.lookup(x + 1e4, z)
    assert not far.any()


def test_world_dataset_layout_splits_and_resume(tmp_path):
    out = W.render_world_dataset(
        tmp_path / "w",
        height=24,
        width=40,
        train_scenes=2,
        val_scenes=1,
        test_scenes=1,
        frames_per_scene=3,
        seed=7,
        progress=False,
    )
    assert (out / "train.txt").read_text().split() == ["world_train_000", "world_train_001"]
    assert (out / "val.txt").read_text().split() == ["world_val_000"]
    assert (out / "test.txt").read_text().split() == ["world_test_000"]
    scene = out / "world_train_001"
    assert sorted(p.name for p in scene.glob("*.png")) == ["000000.png", "000001.png", "000002.png"]
    assert len(list((scene / "depth").glob("*.npy"))) == 3
    K = np.loadtxt(scene / "cam.txt")
    np.testing.assert_allclose(K, W.world_intrinsics(24, 40), rtol=1e-7)
    poses = np.loadtxt(scene / "poses.txt")
    assert poses.shape == (3, 12)
    np.testing.assert_allclose(poses[0], np.eye(4)[:3].ravel(), atol=1e-9)
    depth = np.load(scene / "depth" / "000002.npy")
    assert depth.dtype == np.float32 and depth.shape == (24, 40)
    # Test scenes are drawn from a seed range disjoint from training ones.
    train_seeds = {W.scene_seed(7, "train", i) for i in range(1000)}
    assert W.scene_seed(7, "test", 0) not in train_seeds and W.scene_seed(7, "val", 0) not in train_seeds
    # Rerun: complete scenes are skipped (files untouched); an unfinished scene is redone.
    stamp = (scene / "000000.png").stat().st_mtime_ns
    (out / "world_val_000" / ".complete").unlink()
    W.render_world_dataset(
        tmp_path / "w",
        height=24,
        width=40,
        train_scenes=2,
        val_scenes=1,
        test_scenes=1,
        frames_per_scene=3,
        seed=7,
        progress=False,
    )
    assert (scene / "000000.png").stat().st_mtime_ns == stamp
    assert (out / "world_val_000" / ".complete").is_file()


def test_prepare_world_command(tmp_path, capsys):
    prepare = importlib.import_module("mgdepth.commands.prepare")
    assert "mgdepth.commands.prepare.world" in prepare.PREPARER_MODULES
    ((kind, _help, add_args, run),) = importlib.import_module("mgdepth.commands.prepare.world").PREPARERS
    assert kind == "world"
    parser = argparse.ArgumentParser()
    add_args(parser)
    args = parser.parse_args(
        [
            "--out",
            str(tmp_path / "o"),
            "--height",
            "16",
            "--width",
            "24",
            "--train-scenes",
            "1",
            "--val-scenes",
            "1",
            "--test-scenes",
            "0",
            "--frames-per-scene",
            "3",
            "--no-progress",
        ]
    )
    assert run(args) == 0
    printed = capsys.readouterr().out
    assert str(tmp_path / "o") in printed and "6 frames" in printed
    assert (tmp_path / "o" / "world_val_000" / ".complete").is_file()
    small = ("--height 16 --width 24 --train-scenes 1 --val-scenes 0 --test-scenes 0 "
             "--frames-per-scene 3").split()  # fmt: skip
    stopped = parser.parse_args(["--out", str(tmp_path / "s"), *small, "--stopped-cars", "--no-progress"])
    assert run(stopped) == 0 and "standing cars in the oncoming lane" in capsys.readouterr().out
    settings = json.loads((tmp_path / "s" / "world.json").read_text())
    assert (settings["traffic"], settings["stopped_cars"]) == (False, True)


@pytest.mark.parametrize(
    "kwargs",
    [dict(frames_per_scene=2), dict(seed=-1), dict(train_scenes=-1), dict(height=4)],
)
def test_bad_dataset_arguments_raise_user_errors(tmp_path, kwargs):
    with pytest.raises(MgdepthError):
        W.render_world_dataset(
            tmp_path,
            **{
                "progress": False,
                "train_scenes": 1,
                "val_scenes": 0,
                "test_scenes": 0,
                "frames_per_scene": 3,
                **kwargs,
            },
        )
    assert not list(tmp_path.glob("world_*"))


def _inside_boxes(points: np.ndarray, prims: W.Primitives, margin: float) -> np.ndarray:
    """For each point (N, 3), whether it lies within ``margin`` of any primitive's bounding box."""
    rel = points[:, None, :] - prims.centre[None]
    c, s = np.cos(prims.yaw), np.sin(prims.yaw)
    lx = rel[..., 0] * c - rel[..., 2] * s
    lz = rel[..., 0] * s + rel[..., 2] * c
    local = np.stack([lx, rel[..., 1], lz], -1)
    return (np.abs(local) < prims.half[None] + margin).all(-1).any(1)


@pytest.mark.parametrize("seed", [0, 2, 9])
def test_camera_never_drives_through_objects(seed):
    """Buildings, parked and moving cars, trees and poles stay clear of the camera's path."""
    world = W.build_world(seed, 200)
    centres = world.poses[:, :3, 3]
    assert not _inside_boxes(centres, world.static, margin=0.5).any()
    for f in range(0, 200, 5):
        movers = W.moving_primitives(world.cars, world.path, world.ids, f)
        if len(movers):
            assert not _inside_boxes(centres[f : f + 1], movers, margin=0.5).any(), f"frame {f}"


def test_resume_with_other_settings_is_refused(tmp_path):
    kwargs = dict(train_scenes=1, val_scenes=0, test_scenes=0, frames_per_scene=3, progress=False)
    W.render_world_dataset(tmp_path, height=16, width=24, **kwargs)
    with pytest.raises(MgdepthError, match="other settings"):
        W.render_world_dataset(tmp_path, height=32, width=24, **kwargs)
    # More scenes with the same settings extend the folder.
    W.render_world_dataset(tmp_path, height=16, width=24, **{**kwargs, "train_scenes": 2})
    assert (tmp_path / "train.txt").read_text().split() == ["world_train_000", "world_train_001"]
