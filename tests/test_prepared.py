"""The prepared-format reader and the snippet dataset / loader, on tiny folders built with write_scene."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.prepared import (
    SnippetDataset,
    build_loader,
    list_frames,
    load_scene,
    read_intrinsics,
    read_split,
    set_loader_epoch,
)
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_save_image, atomic_write_text
from mgdepth.poses import read_poses

SHARED = Path(__file__).resolve().parents[2] / "shared"
H0, W0 = 24, 32  # stored frame size
K_STORED = np.array([[30.0, 0.0, 15.5], [0.0, 28.0, 11.5], [0.0, 0.0, 1.0]])


def make_scene(root: Path, name: str, n: int, offset: int = 0, depth: bool = False, poses: bool = False,
               textured: bool = False) -> None:
    """Frame i is filled with grey level 10 * i + offset (depth i + 1 m), so items reveal their frames."""
    rng = np.random.default_rng(len(name) + n)

    def frames():
        for i in range(n):
            image = np.full((H0, W0, 3), 10 * i + offset, np.uint8)
            if textured:
                image = np.clip(image.astype(int) + rng.integers(-5, 6, image.shape), 0, 255).astype(np.uint8)
            pose = np.eye(4)
            pose[2, 3] = 0.5 * i
            yield Frame(image=image, depth=np.full((H0, W0), i + 1.0, np.float32) if depth else None,
                        pose=pose if poses else None)

    write_scene(root, name, frames(), K_STORED)


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    make_scene(tmp_path, "a", 6, depth=True, poses=True)
    make_scene(tmp_path, "b", 3, offset=100)
    make_scene(tmp_path, "short", 2, offset=200)
    write_split_files(tmp_path, {"train": ["a", "b", "short"], "val": ["a"]})
    return tmp_path


def grey_level(t: torch.Tensor) -> float:
    return float(t.mean() * 255)


# --------------------------------------------------------------------------- snippets


def test_snippets_are_consecutive_with_middle_target(root: Path, caplog):
    with caplog.at_level(logging.WARNING):
        ds = SnippetDataset(root, "train", height=16, width=24, sequence_length=3, augment=False)
    # scene a: 6 frames -> 4 snippets, b: 3 -> 1, short (2 frames) skipped and reported
    assert len(ds) == 5
    assert ds.skipped_scenes == ["short"]
    assert "short" in caplog.text and "skipped 1 scene" in caplog.text
    for i in range(4):
        item = ds[i]
        assert grey_level(item["tgt"]) == pytest.approx(10 * (i + 1), abs=0.01)
        assert [grey_level(s) for s in item["srcs"]] == pytest.approx([10 * i, 10 * (i + 2)], abs=0.01)
        assert [p.name for p in ds.snippet_paths(i)] == [f"{j:06d}.png" for j in range(i, i + 3)]
        assert int(item["index"]) == i
    last = ds[4]  # scene b: snippets never cross a scene boundary
    assert grey_level(last["tgt"]) == pytest.approx(110, abs=0.01)
    assert [grey_level(s) for s in last["srcs"]] == pytest.approx([100, 120], abs=0.01)


def test_five_frame_snippets(root: Path):
    ds = SnippetDataset(root, "train", height=16, width=24, sequence_length=5, augment=False)
    assert len(ds) == 2 and ds.skipped_scenes == ["b", "short"]
    item = ds[1]
    assert item["srcs"].shape == (4, 3, 16, 24)
    assert grey_level(item["tgt"]) == pytest.approx(30, abs=0.01)
    assert [grey_level(s) for s in item["srcs"]] == pytest.approx([10, 20, 40, 50], abs=0.01)


def test_fixed_frame_stride(tmp_path: Path):
    make_scene(tmp_path, "long", 9, depth=True)
    write_split_files(tmp_path, {"train": ["long"]})
    ds = SnippetDataset(tmp_path, "train", height=16, width=24, frame_stride=2)
    assert len(ds) == 5  # spans of 5 frames in 9
    item = ds[1]
    assert grey_level(item["tgt"]) == pytest.approx(30, abs=0.01)
    assert [grey_level(s) for s in item["srcs"]] == pytest.approx([10, 50], abs=0.01)
    assert torch.all(item["depth"] == 4.0)  # the middle frame's depth


def test_item_shapes_intrinsics_and_depth(root: Path):
    ds = SnippetDataset(root, "train", height=16, width=24, sequence_length=3, augment=False)
    item = ds[2]
    assert item["tgt"].shape == (3, 16, 24) and item["tgt"].dtype == torch.float32
    assert item["srcs"].shape == (2, 3, 16, 24)
    assert 0.0 <= float(item["tgt"].min()) and float(item["tgt"].max()) <= 1.0
    # 32x24 -> 24x16: sx = 0.75, sy = 2/3; c' = (c + 0.5) s - 0.5
    expected = np.array([[22.5, 0.0, 11.5], [0.0, 28 * 2 / 3, 12 * 2 / 3 - 0.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(item["K"].numpy(), expected, rtol=1e-6)
    np.testing.assert_allclose(item["K"].numpy(), resize_intrinsics(K_STORED, (H0, W0), (16, 24)), rtol=1e-6)
    assert "K_inv" not in item  # the warp inverts K itself (mgdepth.geometry.source_coordinates)
    # target of snippet 2 is frame 3, whose depth is 4 m
    assert item["depth"].shape == (1, 16, 24) and bool(item["has_depth"])
    assert torch.all(item["depth"] == 4.0)
    no_depth = ds[4]  # scene b has no depth
    assert not bool(no_depth["has_depth"]) and torch.all(no_depth["depth"] == 0)
    ds_off = SnippetDataset(root, "train", height=16, width=24, augment=False, with_depth=False)
    assert not bool(ds_off[2]["has_depth"]) and torch.all(ds_off[2]["depth"] == 0)


def test_load_scene_reads_poses_and_depth_paths(root: Path):
    scene = load_scene(root / "a")
    assert scene.name == "a" and len(scene.frames) == 6
    assert scene.poses.shape == (6, 4, 4)
    np.testing.assert_allclose(scene.poses[3, 2, 3], 1.5)
    np.testing.assert_allclose(scene.poses[:, 3], np.tile([0, 0, 0, 1.0], (6, 1)))
    assert [p.name for p in scene.depth_paths] == [f.stem + ".npy" for f in scene.frames]
    np.testing.assert_allclose(scene.intrinsics, K_STORED)
    b = load_scene(root / "b")
    assert b.poses is None and b.depth_paths == [None] * 3


def test_list_frames_sorted_and_ignores_other_files(root: Path):
    (root / "a" / "notes.txt").write_text("x")
    atomic_save_image(root / "a" / ".hidden.png", np.zeros((H0, W0, 3), np.uint8))
    names = [p.name for p in list_frames(root / "a")]
    assert names == [f"{i:06d}.png" for i in range(6)]


# --------------------------------------------------------------------------- augmentation


def test_augmentation_reproducible_per_seed_epoch_index(root: Path):
    make_scene(root, "tex", 5, textured=True)
    write_split_files(root, {"train": ["tex"]})
    ds = SnippetDataset(root, "train", height=16, width=24, augment=True, seed=7)
    again = SnippetDataset(root, "train", height=16, width=24, augment=True, seed=7)
    for i in range(len(ds)):
        a, b = ds[i], again[i]
        for key in ("tgt", "srcs", "K"):
            assert torch.equal(a[key], b[key])
    epoch0 = [ds[i] for i in range(len(ds))]
    ds.set_epoch(1)
    epoch1 = [ds[i] for i in range(len(ds))]
    assert ds.epoch == 1
    assert any(not torch.equal(x["tgt"], y["tgt"]) for x, y in zip(epoch0, epoch1, strict=True))
    other_seed = SnippetDataset(root, "train", height=16, width=24, augment=True, seed=8)
    assert any(not torch.equal(other_seed[i]["K"], epoch0[i]["K"]) for i in range(len(ds)))
    plain = SnippetDataset(root, "train", height=16, width=24, augment=False)
    assert torch.equal(plain[0]["tgt"], plain[0]["tgt"])
    assert any(not torch.equal(plain[i]["tgt"], epoch0[i]["tgt"]) for i in range(len(ds)))


def test_loader_batches_identical_for_0_and_2_workers_and_epochs_reach_workers(root: Path):
    make_scene(root, "tex", 7, textured=True)
    write_split_files(root, {"train": ["tex"]})
    ds = SnippetDataset(root, "train", height=16, width=24, augment=True, seed=3)

    def epoch_batches(loader, epoch):
        set_loader_epoch(loader, epoch)
        return [b["tgt"] for b in loader]

    serial = build_loader(ds, batch_size=2, shuffle=False, num_workers=0, seed=0, drop_last=False)
    workers = build_loader(ds, batch_size=2, shuffle=False, num_workers=2, seed=0, drop_last=False)
    assert workers.persistent_workers and not serial.persistent_workers
    s0, w0 = epoch_batches(serial, 0), epoch_batches(workers, 0)
    s1, w1 = epoch_batches(serial, 1), epoch_batches(workers, 1)  # same persistent workers, new epoch
    assert len(s0) == 3 and s0[0].shape == (2, 3, 16, 24) and s0[-1].shape == (1, 3, 16, 24)
    for a, b in zip(s0 + s1, w0 + w1, strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(s0[0], s1[0])


def test_loader_shuffle_is_seeded(root: Path):
    ds = SnippetDataset(root, "train", height=16, width=24, augment=False)

    def order(seed):
        loader = build_loader(ds, batch_size=1, shuffle=True, num_workers=0, seed=seed, drop_last=False)
        return [int(b["index"]) for b in loader]

    assert order(5) == order(5)
    assert sorted(order(5)) == list(range(len(ds)))
    assert any(order(5) != order(s) for s in range(6, 12))
    with pytest.raises(MgdepthError, match="fewer than one batch"):
        build_loader(ds, batch_size=99, shuffle=True, num_workers=0, seed=0, drop_last=True)


def test_distributed_loader_uses_distributed_sampler(root: Path, tmp_path_factory):
    import torch.distributed as dist

    ds = SnippetDataset(root, "train", height=16, width=24, augment=False)
    init = tmp_path_factory.mktemp("dist") / "init"
    dist.init_process_group("gloo", init_method=f"file://{init}", rank=0, world_size=1)
    try:
        loader = build_loader(ds, batch_size=2, shuffle=True, num_workers=0, seed=4, drop_last=False,
                              distributed=True)
        assert isinstance(loader.sampler, torch.utils.data.DistributedSampler)
        set_loader_epoch(loader, 3)
        assert loader.sampler.epoch == 3 and ds.epoch == 3
        assert sorted(int(i) for b in loader for i in b["index"]) == list(range(len(ds)))
    finally:
        dist.destroy_process_group()


# --------------------------------------------------------------------------- bad input


def test_empty_dataset_refused(root: Path):
    write_split_files(root, {"val": ["short"]})
    with pytest.raises(MgdepthError, match="no 3-frame snippets"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)
    write_split_files(root, {"val": []})
    with pytest.raises(MgdepthError, match="no 3-frame snippets"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)
    with pytest.raises(MgdepthError, match="test.txt does not exist"):
        SnippetDataset(root, "test", height=16, width=24, augment=False)


def test_split_list_comments_and_path_escape(root: Path, tmp_path_factory):
    atomic_write_text(root / "train.txt", "# scenes\n\na  # the long one\n  b\n")
    assert read_split(root, "train") == ["a", "b"]
    outside = tmp_path_factory.mktemp("outside")
    make_scene(outside, "evil", 3)
    rel = f"../{outside.name}/evil"
    assert (root / rel).is_dir()  # the folder exists, so only the escape check can refuse it
    for bad in (rel, str(outside / "evil")):
        atomic_write_text(root / "train.txt", f"a\n{bad}\n")
        with pytest.raises(MgdepthError, match="train.txt line 2"):
            read_split(root, "train")
    atomic_write_text(root / "train.txt", "a\nmissing_scene\n")
    with pytest.raises(MgdepthError, match=r"train\.txt line 2 names scene 'missing_scene'"):
        read_split(root, "train")
    atomic_write_text(root / "train.txt", "a\nb\na\n")
    with pytest.raises(MgdepthError, match="twice"):
        read_split(root, "train")


def test_read_intrinsics_formats_and_errors(tmp_path: Path):
    cam = tmp_path / "cam.txt"
    cam.write_text("700 0 600\n0 710 180\n0 0 1\n")
    np.testing.assert_allclose(read_intrinsics(cam), [[700, 0, 600], [0, 710, 180], [0, 0, 1]])
    cam.write_text("P2: 721.5 0 609.5 44.8 0 721.5 172.8 0.21 0 0 1 0.0027\n")
    np.testing.assert_allclose(read_intrinsics(cam), [[721.5, 0, 609.5], [0, 721.5, 172.8], [0, 0, 1]])
    cases = {
        "700 0 600 0 710 180 0 0\n": "8 numbers",
        "700 0 600\n0 nan 180\n0 0 1\n": "NaN or Inf",
        "700 0 600\n0 710 inf\n0 0 1\n": "NaN or Inf",
        "700 0 600\n0 710 180\n0 0 abc\n": "non-number",
        "-700 0 600\n0 710 180\n0 0 1\n": "must be > 0",
        "700 0 600\n0 710 180\n0 0 2\n": "last row 0 0 1",
    }
    for text, message in cases.items():
        cam.write_text(text)
        with pytest.raises(MgdepthError, match=message) as err:
            read_intrinsics(cam)
        assert str(cam) in str(err.value)


def test_read_poses_errors(tmp_path: Path):
    path = tmp_path / "poses.txt"
    good = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.5 0 1 0 0 0 0 1 2\n"
    path.write_text(good)
    poses = read_poses(path, expected=2)
    assert poses.shape == (2, 4, 4) and poses[1, 2, 3] == 2.0 and poses[1, 3, 3] == 1.0
    cases = [
        (good, 3, "2 poses for 3 frames"),
        ("1 0 0 0 0 1 0 0 0 0 1\n", None, "has 11 numbers"),
        ("1 0 0 nan 0 1 0 0 0 0 1 0\n", None, "line 1 contains NaN"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n", None, "line 2: the 3x3 part is not a rot"),
    ]
    for text, expected, message in cases:
        path.write_text(text)
        with pytest.raises(MgdepthError, match=message) as err:
            read_poses(path, expected=expected)
        assert str(path) in str(err.value)


def test_malformed_scene_files_refused_by_dataset(root: Path):
    (root / "a" / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(MgdepthError, match="1 poses for 6 frames"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)
    (root / "a" / "poses.txt").unlink()
    (root / "a" / "cam.txt").write_text("1 2 3\n")
    with pytest.raises(MgdepthError, match="cam.txt has 3 numbers"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)


def test_interrupted_scene_refused(root: Path):
    def frames_then_crash():
        for i in range(4):
            if i == 3:
                raise KeyboardInterrupt  # the preparer stopped after three frames
            yield Frame(image=np.full((H0, W0, 3), 10 * i, np.uint8))

    with pytest.raises(KeyboardInterrupt):
        write_scene(root, "a", frames_then_crash(), K_STORED, overwrite=True)
    assert len(list_frames(root / "a")) == 3 and not (root / "a" / ".complete").exists()
    with pytest.raises(MgdepthError, match="did not finish. Rerun the preparer"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)
    make_scene(root, "a", 6)  # the rerun redoes it; the finished scene has no in-progress marker
    assert not (root / "a" / ".in_progress").exists() and (root / "a" / ".complete").is_file()
    assert len(SnippetDataset(root, "val", height=16, width=24, augment=False)) == 4


def sc_sfmlearner_folder(root: Path, frames: int = 5) -> Path:
    """The layout SC-SfMLearner's / SfmLearner-Pytorch's prepare_train_data.py writes: per scene
    <frame>.jpg (KITTI raw frame ids), cam.txt by np.savetxt, poses.txt by np.savetxt(fmt='%.6e'),
    <frame>.npy depth beside the frames; train.txt / val.txt; no marker of any kind."""
    rng = np.random.default_rng(3)
    for scene in ("2011_09_26_drive_0001_sync_02", "2011_09_26_drive_0002_sync_02"):
        d = root / scene
        d.mkdir(parents=True)
        np.savetxt(d / "cam.txt", K_STORED)
        poses = []
        for i in range(frames):
            atomic_save_image(d / f"{i:010d}.jpg", rng.integers(0, 255, (H0, W0, 3), dtype=np.uint8))
            np.save(d / f"{i:010d}.npy", np.full((H0, W0), 5.0 + i, np.float32))
            pose = np.eye(4)[:3]
            pose[2, 3] = 0.8 * i
            poses.append(pose.reshape(-1))
        np.savetxt(d / "poses.txt", np.array(poses), fmt="%.6e")
    (root / "train.txt").write_text("2011_09_26_drive_0001_sync_02\n")
    (root / "val.txt").write_text("2011_09_26_drive_0002_sync_02\n")
    return root


def test_sc_sfmlearner_layout_without_markers_is_read(tmp_path: Path):
    root = sc_sfmlearner_folder(tmp_path / "dump")
    scene = load_scene(root / "2011_09_26_drive_0001_sync_02")
    assert [f.name for f in scene.frames][:2] == ["0000000000.jpg", "0000000001.jpg"]
    np.testing.assert_allclose(scene.intrinsics, K_STORED)
    assert scene.poses.shape == (5, 4, 4) and scene.poses[4, 2, 3] == pytest.approx(3.2)
    assert [p.name for p in scene.depth_paths] == [f"{i:010d}.npy" for i in range(5)]
    ds = SnippetDataset(root, "train", height=16, width=24, sequence_length=3, augment=False)
    assert len(ds) == 3
    item = ds[0]
    assert bool(item["has_depth"]) and float(item["depth"].mean()) == pytest.approx(6.0)  # frame 1


def test_missing_frames_refused(root: Path):
    ds = SnippetDataset(root, "train", height=16, width=24, augment=False)
    (root / "b" / "000001.png").unlink()  # vanished after the dataset was built
    with pytest.raises(MgdepthError, match="000001.png does not exist"):
        ds[len(ds) - 1]
    (root / "a" / "000002.png").unlink()
    with pytest.raises(MgdepthError, match="written with 6 frames but 5"):
        load_scene(root / "a")


def test_mixed_resolution_refused_naming_the_frame(root: Path):
    atomic_save_image(root / "a" / "000004.png", np.zeros((H0 + 2, W0, 3), np.uint8))
    with pytest.raises(MgdepthError, match=r"000004\.png is 32x26 but scene 'a' starts at 32x24"):
        SnippetDataset(root, "val", height=16, width=24, augment=False)


def test_bad_depth_file_refused(root: Path):
    np.save(root / "a" / "depth" / "000001.npy", np.zeros((5, 5), np.float32))
    ds = SnippetDataset(root, "val", height=16, width=24, augment=False)
    with pytest.raises(MgdepthError, match=r"000001\.npy is \(5, 5\)"):
        ds[0]


def test_real_kitti_calibration_and_poses(tmp_path: Path):
    calib = SHARED / "data" / "kitti_sample" / "kitti_object_vis" / "training" / "calib" / "000001.txt"
    poses_file = SHARED / "data" / "kitti_odom" / "gt_poses" / "04.txt"
    if not calib.is_file() or not poses_file.is_file():
        pytest.skip(f"shared KITTI reference data not found under {SHARED}")
    p2 = next(ln for ln in calib.read_text().splitlines() if ln.startswith("P2:"))
    cam = tmp_path / "cam.txt"
    cam.write_text(p2 + "\n")
    K = read_intrinsics(cam)
    np.testing.assert_allclose(K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    poses = read_poses(poses_file, expected=271)
    assert poses.shape == (271, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_unreadable_frame_is_logged_once_and_its_snippet_replaced(tmp_path: Path, caplog):
    make_scene(tmp_path, "long", 12, textured=True)
    write_split_files(tmp_path, {"train": ["long"]})
    bad = tmp_path / "long" / "000001.png"
    _truncate(bad)  # snippets 0 and 1 hold frame 1
    strict = SnippetDataset(tmp_path, "train", height=16, width=24)
    with pytest.raises(MgdepthError, match="000001.png"):
        strict[0]
    lenient = SnippetDataset(tmp_path, "train", height=16, width=24, skip_unreadable=True)
    with caplog.at_level(logging.WARNING, logger="mgdepth"):
        first, again, fine = lenient[0], lenient[1], lenient[2]
    assert int(first["index"]) == 3 and int(again["index"]) == 4  # one snippet length further on
    assert torch.equal(first["tgt"], lenient[3]["tgt"])
    assert int(fine["index"]) == 2
    warnings = [r.getMessage() for r in caplog.records if "skipping snippet" in r.getMessage()]
    assert len(warnings) == 1 and str(bad) in warnings[0]


def test_a_run_of_unreadable_snippets_stops_with_a_clear_error(tmp_path: Path):
    make_scene(tmp_path, "bad", 5)
    write_split_files(tmp_path, {"train": ["bad"]})
    _truncate(tmp_path / "bad" / "000002.png")  # in every 3-frame snippet of a 5-frame scene
    ds = SnippetDataset(tmp_path, "train", height=16, width=24, skip_unreadable=True)
    with pytest.raises(MgdepthError, match="in a row .* unreadable.*000002.png"):
        ds[0]


def test_sc_sfmlearner_layout_trains_and_evaluates(tmp_path: Path, capsys):
    """A folder from SC-SfMLearner's prepare_train_data.py, read as it is: train a step on it, and score
    predictions on its val scene (depth <frame>.npy beside the frames) with eval-depth."""
    import json

    from mgdepth.cli import main
    from mgdepth.evaluation.predictions import save_predictions

    root = sc_sfmlearner_folder(tmp_path / "dump", frames=5)
    tiny = ["height=32", "width=32", "batch_size=2", "num_workers=0", "max_steps=1", "num_scales=1",
            "disc_base_channels=8", "val_batches=0", "log_every=1", "image_log_every=0", "device=cpu"]
    run = tmp_path / "run"
    assert main(["train", "--data", str(root), "--out", str(run), "--no-progress", *tiny]) == 0
    assert (run / "checkpoints" / "last").is_dir()
    names = [f"2011_09_26_drive_0002_sync_02/{i:010d}" for i in range(5)]
    preds = [np.full((H0, W0), 2.0 * (5.0 + i), np.float32) for i in range(5)]
    preds[0][:, : W0 // 2] *= 1.5  # one imperfect image
    save_predictions(tmp_path / "p.npz", names, preds)
    out = tmp_path / "d.json"
    argv = ["eval-depth", "--protocol", "generic", "--data", str(root), "--predictions",
            str(tmp_path / "p.npz"), "--json", str(out)]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["n_images"] == 5
    # Median scaling: four perfect images; the first's median is 2.5 gt, so its halves end at 1.2 and
    # 0.8 gt: abs rel 0.2 on every pixel.
    assert data["abs_rel"] == pytest.approx(0.2 / 5, rel=1e-5)
