"""`mgdepth prepare video`: subsampling, static-frame removal, intrinsics, folders, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mgdepth.camera.cam_txt import read_intrinsics
from mgdepth.cli import main
from mgdepth.data.augment import resize_image
from mgdepth.data.prepared import SnippetDataset, list_frames, read_split
from mgdepth.data.video import aspect_crop_box, subsample_keep
from mgdepth.io import atomic_save_image, read_image

IN_H, IN_W = 64, 96
# Camera motion per input frame (texture shift in 4 px steps); repeats are static frames: inputs 3, 4
# repeat input 2 and input 8 repeats input 7.
MOTION = [0, 1, 2, 2, 2, 3, 4, 5, 5, 6, 7, 8]


def synthetic_frames() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 256, size=(IN_H // 8, IN_W // 8 + 8, 3), dtype=np.uint8)
    texture = np.repeat(np.repeat(blocks, 8, axis=0), 8, axis=1)  # 8 px blocks: a 4 px shift is obvious
    return [np.ascontiguousarray(texture[:, 4 * m : 4 * m + IN_W]) for m in MOTION]


@pytest.fixture(scope="module")
def video(module_tmp) -> Path:
    import imageio.v2 as imageio

    path = module_tmp.mktemp("video") / "drive.mp4"
    with imageio.get_writer(path, fps=10, codec="libx264", quality=9, macro_block_size=16) as writer:
        for frame in synthetic_frames():
            writer.append_data(frame)
    return path


def prepare(*args: str) -> int:
    return main(["prepare", "video", *args, "--no-progress"])


def test_video_every_frame_static_removed_and_intrinsics(video: Path, tmp_path: Path, capsys):
    out = tmp_path / "prep"
    rc = prepare(str(video), "--out", str(out), "--intrinsics", "100", "90", "47.5", "31.5",
                 "--height", "32", "--width", "48", "--static-threshold", "3")
    assert rc == 0
    frames = list_frames(out / "drive")
    assert len(frames) == len(MOTION) - 3  # three repeated frames dropped
    assert "3 static dropped" in capsys.readouterr().out
    assert read_image(frames[0]).shape == (32, 48, 3)
    # 96x64 -> 48x32: f * 0.5 and c' = (c + 0.5) * 0.5 - 0.5
    K = read_intrinsics(out / "drive" / "cam.txt")
    np.testing.assert_allclose(K, [[50, 0, 23.5], [0, 45, 15.5], [0, 0, 1]])
    assert read_split(out, "train") == ["drive"] and read_split(out, "val") == ["drive"]
    ds = SnippetDataset(out, "train", height=32, width=48, augment=False)
    assert len(ds) == len(frames) - 2


@pytest.mark.parametrize("step", [["--every", "2"], ["--fps", "5"]])
def test_video_subsampling_then_static_removal(video: Path, tmp_path: Path, step: list[str], capsys):
    out = tmp_path / "prep"
    rc = prepare(str(video), "--out", str(out), "--hfov", "90", "--height", "32", "--width", "48",
                 "--static-threshold", "3", "--scene", "sub", *step)
    assert rc == 0
    # inputs 0, 2, 4, 6, 8, 10 kept by subsampling (motion 0, 2, 2, 4, 5, 7); input 4 is static
    assert len(list_frames(out / "sub")) == 5
    assert "6 subsampled out, 1 static dropped" in capsys.readouterr().out
    # hfov 90 at 96 px: f = 48, c = (47.5, 31.5); then halved into 48x32
    K = read_intrinsics(out / "sub" / "cam.txt")
    np.testing.assert_allclose(K, [[24, 0, 23.5], [0, 24, 15.5], [0, 0, 1]])


def test_rerun_skips_complete_scene_and_second_video_is_added(video: Path, tmp_path: Path, capsys):
    out = tmp_path / "prep"
    args = ["--out", str(out), "--hfov", "60", "--height", "32", "--width", "48"]
    assert prepare(str(video), *args) == 0
    first = (out / "drive" / "000000.png").stat().st_mtime_ns
    capsys.readouterr()
    assert prepare(str(video), *args) == 0
    assert "already complete; skipped" in capsys.readouterr().out
    assert (out / "drive" / "000000.png").stat().st_mtime_ns == first
    assert prepare(str(video), *args, "--scene", "drive2") == 0
    assert read_split(out, "train") == ["drive", "drive2"] and read_split(out, "val") == ["drive", "drive2"]


def test_folder_of_frames_natural_order_and_crop(tmp_path: Path):
    folder = tmp_path / "frames"
    frames = synthetic_frames()
    for i, frame in enumerate(frames):
        atomic_save_image(folder / f"f{i + 1}.png", frame)  # f10 after f9, not after f1
    out = tmp_path / "prep"
    rc = prepare(str(folder), "--out", str(out), "--intrinsics", "100", "100", "47.5", "31.5",
                 "--height", "32", "--width", "64", "--crop-to-aspect")
    assert rc == 0
    written = list_frames(out / "frames")
    kept = [0, 1, 2, 5, 6, 7, 9, 10, 11]  # exact repeats dropped (PNG is lossless)
    assert len(written) == len(kept)
    top, left, ch, cw = aspect_crop_box((IN_H, IN_W), (32, 64))
    assert (top, left, ch, cw) == (8, 0, 48, 96)
    for path, i in zip(written, kept, strict=True):
        expected = resize_image(np.ascontiguousarray(frames[i][top : top + ch]), (32, 64))
        np.testing.assert_array_equal(read_image(path), expected)
    # crop 8 rows off the top (cy 31.5 -> 23.5), then 96x48 -> 64x32 (s = 2/3)
    s = 2 / 3
    np.testing.assert_allclose(
        read_intrinsics(out / "frames" / "cam.txt"),
        [[100 * s, 0, 48 * s - 0.5], [0, 100 * s, 24 * s - 0.5], [0, 0, 1]],
        rtol=1e-6,
    )


def test_subsample_keep_by_fps():
    kept = [i for i in range(30) if subsample_keep(i, 1, 30.0, 10.0)]
    assert kept == list(range(0, 30, 3))
    assert [i for i in range(10) if subsample_keep(i, 4, None, None)] == [0, 4, 8]
    assert all(subsample_keep(i, 1, 10.0, 25.0) for i in range(5))  # asking for more fps keeps all


def test_bad_inputs(tmp_path: Path, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    out = tmp_path / "prep"
    cases = [
        ([str(bad), "--hfov", "60"], "broken.mp4"),
        ([str(tmp_path / "empty"), "--hfov", "60"], "holds no images"),
        ([str(tmp_path / "nope.mp4"), "--hfov", "60"], "does not exist"),
        ([str(tmp_path / "frames"), "--hfov", "60", "--fps", "5"], "use --every"),
        ([str(tmp_path / "frames"), "--hfov", "200"], "--hfov 200"),
        ([str(tmp_path / "frames"), "--hfov", "60", "--scene", "../x"], "plain folder name"),
        ([str(tmp_path / "frames"), "--hfov", "60", "--static-threshold", "1000"], "only 1 frame"),
    ]
    (tmp_path / "empty").mkdir()
    for i, frame in enumerate(synthetic_frames()[:4]):
        atomic_save_image(tmp_path / "frames" / f"{i:03d}.png", frame)
    for args, message in cases:
        assert prepare(*args, "--out", str(out)) == 2
        err = capsys.readouterr().err
        assert message in err, (args, err)
    assert not (out / "frames").exists()  # a failed preparation leaves no half-written scene
    (tmp_path / "file_out").write_text("x")
    assert prepare(str(tmp_path / "frames"), "--hfov", "60", "--out", str(tmp_path / "file_out")) == 2
    assert "is not a folder" in capsys.readouterr().err
    atomic_save_image(tmp_path / "frames" / "004.png", np.zeros((IN_H + 16, IN_W, 3), np.uint8))
    assert prepare(str(tmp_path / "frames"), "--hfov", "60", "--out", str(out)) == 2
    assert "004.png is 96x80" in capsys.readouterr().err
