"""`mgdepth predict-depth`, `mgdepth predict-trajectory` and `eval-depth --checkpoint` end to end on a
tiny checkpoint: written files, their values against the API, reruns that skip, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mgdepth.api import load_model
from mgdepth.cli import main
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.io import read_image
from mgdepth.poses import read_kitti_poses, read_tum_trajectory
from tests.helpers import random_trajectory, save_tiny_run, smooth_image

VIDEO_FRAMES = 5
VIDEO_FPS = 10


@pytest.fixture(scope="module")
def run_dir(module_tmp) -> Path:
    return save_tiny_run(module_tmp.mktemp("predict") / "run")


@pytest.fixture(scope="module")
def model(run_dir):
    return load_model(run_dir, device="cpu")


@pytest.fixture(scope="module")
def video(module_tmp) -> Path:
    import imageio.v2 as imageio

    path = module_tmp.mktemp("video") / "clip.mp4"
    with imageio.get_writer(path, fps=VIDEO_FPS, codec="libx264", quality=9, macro_block_size=16) as w:
        for i in range(VIDEO_FRAMES):
            w.append_data(smooth_image((64, 96), 40 + i))
    return path


def write_scene_dataset(root: Path, frames: int = 6, with_depth: bool = True) -> Path:
    """A prepared dataset with one scene ``seq`` (poses, depth) listed in test.txt."""
    poses = random_trajectory(frames, seed=3)
    rng = np.random.default_rng(0)
    items = [
        Frame(
            image=smooth_image((40, 120), i),
            depth=rng.uniform(1.0, 30.0, (40, 120)).astype(np.float32) if with_depth else None,
            pose=poses[i],
        )
        for i in range(frames)
    ]
    K = np.array([[70.0, 0, 59.5], [0, 70.0, 19.5], [0, 0, 1]])
    write_scene(root, "seq", items, K)
    write_split_files(root, {"test": ["seq"]})
    return root / "seq"


# --------------------------------------------------------------------------- predict-depth


@pytest.mark.slow
def test_predict_depth_folder_and_video_then_rerun_skips(run_dir, model, video, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    images = {"a.png": smooth_image((32, 96), 1), "b10.png": smooth_image((45, 70), 2),
              "b2.jpg": smooth_image((32, 96), 3)}
    for name, image in images.items():
        Image.fromarray(image).save(folder / name, quality=95)
    Image.fromarray(smooth_image((50, 60), 4)).save(tmp_path / "a.png")  # a single file: written to OUT/
    out = tmp_path / "out"
    args = ["predict-depth", str(folder), str(video), str(tmp_path / "a.png"), "--checkpoint", str(run_dir),
            "--out", str(out), "--format", "both", "--batch-size", "2", "--no-progress"]
    assert main(args) == 0
    assert "9 frames: 9 predicted, 0 skipped" in capsys.readouterr().out
    for name, image in images.items():
        stem = Path(name).stem
        png = np.asarray(Image.open(out / "imgs" / f"{stem}_depth.png"))
        npy = np.load(out / "imgs" / f"{stem}_depth.npy")
        colour = read_image(out / "imgs" / f"{stem}_colour.png")
        assert png.dtype == np.uint16 and png.shape == image.shape[:2] == npy.shape == colour.shape[:2]
        expected = model.predict_depth(read_image(folder / name))
        np.testing.assert_allclose(npy, expected, rtol=1e-5)
        np.testing.assert_allclose(png / 256.0, expected, atol=0.5 / 256 + 1e-6)  # KITTI-style depth*256
    assert np.load(out / "a_depth.npy").shape == (50, 60)  # the single file goes to OUT itself
    video_npys = sorted((out / "clip").glob("*_depth.npy"))
    assert [p.name for p in video_npys] == [f"{i:06d}_depth.npy" for i in range(VIDEO_FRAMES)]
    assert np.load(video_npys[0]).shape == (64, 96)

    stamp = (out / "imgs" / "a_depth.png").stat().st_mtime_ns
    assert main(args) == 0
    assert "9 frames: 0 predicted, 9 skipped" in capsys.readouterr().out
    assert (out / "imgs" / "a_depth.png").stat().st_mtime_ns == stamp
    (out / "clip" / "000003_colour.png").unlink()  # one missing output -> only that frame is redone
    assert main(args) == 0
    assert "1 predicted, 8 skipped" in capsys.readouterr().out


def test_output_names_avoid_collisions(run_dir, tmp_path):
    from mgdepth.commands.inputs import plan_inputs, unique_name

    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        Image.fromarray(smooth_image((32, 32), 0)).save(tmp_path / sub / "img.png")
    Image.fromarray(smooth_image((32, 32), 0)).save(tmp_path / "x" / "img.jpg")
    taken: set[str] = set()
    names = [unique_name(p, taken) for p in (Path("a/img.png"), Path("b/img.png"), Path("b/img.jpg"),
                                              Path("c/img.jpg"))]
    assert names == ["img", "img_png", "img_jpg", "img_jpg-2"]
    plans = plan_inputs([tmp_path / "x", tmp_path / "x"], tmp_path / "out")
    assert [p.out_dir.name for p in plans] == ["x", "x-2"]
    out = tmp_path / "out"
    assert main(["predict-depth", str(tmp_path / "x"), "--checkpoint", str(run_dir), "--out", str(out),
                 "--format", "npy", "--no-colour", "--no-progress"]) == 0
    # natural order puts img.jpg first, so it keeps the plain stem
    assert sorted(p.name for p in (out / "x").iterdir()) == ["img_depth.npy", "img_png_depth.npy"]


@pytest.mark.parametrize(
    "setup, message",
    [
        ("corrupt", "broken.png"),
        ("empty", "holds no images"),
        ("missing", "does not exist"),
        ("text", "neither an image"),
    ],
)
def test_predict_depth_bad_input(run_dir, tmp_path, capsys, setup, message):
    target = tmp_path / "in"
    target.mkdir()
    if setup == "corrupt":
        Image.fromarray(smooth_image((32, 96), 0)).save(target / "good.png")
        (target / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    elif setup == "missing":
        target = tmp_path / "nope"
    elif setup == "text":
        target = tmp_path / "notes.txt"
        target.write_text("hi")
    rc = main(["predict-depth", str(target), "--checkpoint", str(run_dir), "--out", str(tmp_path / "o"),
               "--no-progress"])
    assert rc == 2
    assert message in capsys.readouterr().err


# --------------------------------------------------------------------------- predict-trajectory


@pytest.mark.slow
def test_predict_trajectory_on_a_prepared_scene(run_dir, model, tmp_path, capsys):
    scene = write_scene_dataset(tmp_path / "data", frames=6)
    out, plot = tmp_path / "traj.txt", tmp_path / "traj.png"
    base = ["predict-trajectory", str(scene), "--checkpoint", str(run_dir), "--no-progress"]
    assert main([*base, "--out", str(out), "--plot", str(plot)]) == 0
    assert "6 poses of 6 input frames" in capsys.readouterr().out
    traj = read_kitti_poses(out)
    assert len(traj) == 6 and traj.frame_indices is None
    np.testing.assert_allclose(traj.poses[0], np.eye(4), atol=1e-12)
    frames = [read_image(p) for p in sorted(scene.glob("*.png"))]
    np.testing.assert_allclose(traj.poses, model.predict_trajectory(frames), atol=1e-9)
    with Image.open(plot) as img:
        assert img.format == "PNG" and img.width > 100

    tum = tmp_path / "traj_tum.txt"
    assert main([*base, "--out", str(tum), "--format", "tum", "--every", "2"]) == 0
    t = read_tum_trajectory(tum)
    np.testing.assert_array_equal(t.timestamps, [0.0, 2.0, 4.0])  # frame index (no frame rate known)
    every = tmp_path / "every.txt"
    assert main([*base, "--out", str(every), "--every", "2", "--plot", str(tmp_path / "e.png")]) == 0
    lines = every.read_text().splitlines()
    assert len(lines) == 3 and all(len(line.split()) == 12 for line in lines)  # what evo reads
    np.testing.assert_allclose(read_kitti_poses(every).poses, t.poses, atol=1e-9)
    indexed = tmp_path / "indexed.txt"
    assert main([*base, "--out", str(indexed), "--every", "2", "--format", "kitti-indexed"]) == 0
    sub = read_kitti_poses(indexed)
    np.testing.assert_array_equal(sub.frame_indices, [0, 2, 4])  # 13 columns: input frame index first
    np.testing.assert_allclose(sub.poses, t.poses, atol=1e-9)
    # TUM stamps from a KITTI times.txt (one per input frame) or from a frame rate.
    times = tmp_path / "times.txt"
    times.write_text("".join(f"{0.1036 * i:e}\n" for i in range(6)))
    assert main([*base, "--out", str(tum), "--format", "tum", "--every", "2", "--times", str(times)]) == 0
    np.testing.assert_allclose(read_tum_trajectory(tum).timestamps, [0.0, 0.2072, 0.4144])
    assert main([*base, "--out", str(tum), "--format", "tum", "--every", "2", "--rate", "10"]) == 0
    np.testing.assert_allclose(read_tum_trajectory(tum).timestamps, [0.0, 0.2, 0.4])
    times.write_text("0\n0.1\n0.2\n")
    assert main([*base, "--out", str(tum), "--format", "tum", "--times", str(times)]) == 2
    assert "has 3 stamps but the input has 6 frames" in capsys.readouterr().err
    assert main([*base, "--out", str(tum), "--rate", "10"]) == 2  # a rate means nothing to KITTI files


def test_predict_trajectory_on_a_video_with_gt(run_dir, video, tmp_path):
    from mgdepth.poses import write_kitti_poses

    gt = tmp_path / "gt.txt"
    write_kitti_poses(gt, random_trajectory(VIDEO_FRAMES, seed=5))
    out = tmp_path / "v.txt"
    assert main(["predict-trajectory", str(video), "--checkpoint", str(run_dir), "--format", "tum",
                 "--out", str(out), "--gt", str(gt), "--plot", str(tmp_path / "v.png"), "--no-progress"]) == 0
    t = read_tum_trajectory(out)
    np.testing.assert_allclose(t.timestamps, np.arange(VIDEO_FRAMES) / VIDEO_FPS)
    assert (tmp_path / "v.png").stat().st_size > 1000
    write_kitti_poses(gt, random_trajectory(VIDEO_FRAMES + 2, seed=5))
    assert main(["predict-trajectory", str(video), "--checkpoint", str(run_dir), "--out", str(out),
                 "--gt", str(gt), "--plot", str(tmp_path / "v.png"), "--no-progress"]) == 2


def test_predict_trajectory_bad_input(run_dir, tmp_path, capsys):
    scene = write_scene_dataset(tmp_path / "data", frames=4, with_depth=False)
    (scene / "cam.txt").write_text("70 0 59.5\n0 70 19.5\n")  # 6 numbers
    args = ["predict-trajectory", str(scene), "--checkpoint", str(run_dir), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "t.txt")]) == 2
    err = capsys.readouterr().err
    assert "cam.txt" in err and "6 numbers" in err
    short = tmp_path / "short"
    short.mkdir()
    for i in range(2):
        Image.fromarray(smooth_image((32, 96), i)).save(short / f"{i}.png")
    assert main(["predict-trajectory", str(short), "--checkpoint", str(run_dir), "--no-progress",
                 "--out", str(tmp_path / "s.txt")]) == 2
    assert "at least sequence_length=3" in capsys.readouterr().err
    from mgdepth.poses import write_kitti_poses

    write_kitti_poses(tmp_path / "gt.txt", random_trajectory(4, seed=5))  # a real file, past the one door
    assert main([*args, "--gt", str(tmp_path / "gt.txt")]) == 2
    assert "--gt is only used by --plot" in capsys.readouterr().err


# --------------------------------------------------------------------------- eval-depth --checkpoint


@pytest.mark.slow
def test_eval_depth_with_a_checkpoint_end_to_end(run_dir, model, tmp_path):
    from mgdepth.data.prepared import read_depth
    from mgdepth.evaluation.depth import aggregate, evaluate_depth_pair

    root = tmp_path / "data"
    scene = write_scene_dataset(root, frames=3)
    report = tmp_path / "eval.json"
    rc = main(["eval-depth", "--protocol", "generic", "--data", str(root), "--checkpoint", str(run_dir),
               "--device", "cpu", "--batch-size", "2", "--json", str(report)])
    assert rc == 0
    data = json.loads(report.read_text())
    assert data["n_images"] == 3
    expected = aggregate([
        evaluate_depth_pair(model.predict_depth(read_image(f)), read_depth(scene / "depth" / f"{f.stem}.npy",
                                                                            (40, 120)), "generic")
        for f in sorted(scene.glob("*.png"))
    ])
    for key in ("abs_rel", "rmse", "a1"):
        assert data[key] == pytest.approx(expected[key], rel=1e-4)


def test_predict_depth_defaults_to_the_shipped_model(tmp_path, capsys, run_dir):
    from mgdepth.assets import shipped_checkpoint

    image = tmp_path / "frame.png"
    Image.fromarray(smooth_image((64, 224), 5)).save(image)
    out = tmp_path / "pred"
    assert main(["predict-depth", str(image), "--out", str(out), "--format", "npy", "--no-progress"]) == 0
    depth = np.load(out / "frame_depth.npy")
    expected = load_model(shipped_checkpoint(), device="cpu").predict_depth(read_image(image))
    assert depth.shape == (64, 224) and np.allclose(depth, expected, rtol=1e-4)
    assert "trained only on mgdepth's synthetic world" in capsys.readouterr().err
    # The same when it is named explicitly; a model of one's own gets no such warning.
    argv = ["predict-depth", str(image), "--out", str(out), "--overwrite", "--no-progress", "--checkpoint"]
    assert main([*argv, str(shipped_checkpoint())]) == 0
    assert "synthetic world" in capsys.readouterr().err
    assert main([*argv, str(run_dir)]) == 0
    assert "synthetic world" not in capsys.readouterr().err
