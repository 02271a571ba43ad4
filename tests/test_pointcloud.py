"""Point clouds: ``predict-depth --pointcloud`` writes a binary PLY that a reader written here (after
the PLY format's published header grammar) reads back: every pixel's point, ``depth * K^-1 [u, v, 1]``,
with its colour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mgdepth.cli import main
from tests.helpers import save_tiny_run, smooth_image

PLY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1", "int": "<i4"}


def read_ply(path: Path) -> tuple[dict, np.ndarray]:
    """(header info, structured vertex array) of a binary little-endian PLY with one element."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    fields, count, comments = [], None, []
    for line in lines[2:]:
        words = line.split()
        if words[0] == "comment":
            comments.append(line[8:])
        elif words[0] == "element":
            assert words[1] == "vertex"
            count = int(words[2])
        elif words[0] == "property":
            fields.append((words[2], PLY_TYPES[words[1]]))
    vertices = np.frombuffer(data[end:], dtype=np.dtype(fields), count=count)
    assert len(data) == end + count * np.dtype(fields).itemsize  # nothing after the vertices
    return {"comments": comments, "fields": [f for f, _ in fields]}, vertices


@pytest.fixture(scope="module")
def run_dir(module_tmp) -> Path:
    return save_tiny_run(module_tmp.mktemp("pointcloud") / "run")


def test_predict_depth_pointcloud_round_trip(run_dir, tmp_path):
    from mgdepth.io import atomic_save_image

    image = smooth_image((40, 60), 3)
    atomic_save_image(tmp_path / "img.png", image)
    out, ply = tmp_path / "pred", tmp_path / "cloud.ply"
    K = np.array([[50.0, 0, 29.5], [0, 50.0, 19.5], [0, 0, 1]])
    code = main(["predict-depth", str(tmp_path / "img.png"), "--checkpoint", str(run_dir), "--out", str(out),
                 "--format", "npy", "--pointcloud", str(ply), "--intrinsics", "50", "50", "29.5", "19.5",
                 "--no-progress", "--device", "cpu"])
    assert code == 0
    header, v = read_ply(ply)
    assert header["fields"] == ["x", "y", "z", "red", "green", "blue"]
    assert any("relative" in c for c in header["comments"])
    depth = np.load(out / "img_depth.npy")
    assert len(v) == depth.size  # every pixel has a positive depth
    vv, uu = np.mgrid[0:40, 0:60]
    expected = np.stack([(uu - 29.5) / 50.0 * depth, (vv - 19.5) / 50.0 * depth, depth], -1).reshape(-1, 3)
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], -1), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], -1), image.reshape(-1, 3))
    info = json.loads((out / "depth_info.json").read_text())
    assert info["units"].startswith("relative") and np.allclose(info["frames"]["img"]["intrinsics"], K)


def test_pointcloud_max_depth_and_several_frames(run_dir, tmp_path):
    from mgdepth.io import atomic_save_image

    folder = tmp_path / "clip"
    folder.mkdir()
    for i in range(2):
        atomic_save_image(folder / f"{i}.png", smooth_image((40, 60), 10 + i))
    out, ply = tmp_path / "pred", tmp_path / "pc.ply"
    common = ["--checkpoint", str(run_dir), "--format", "npy", "--hfov", "70", "--no-progress",
              "--device", "cpu"]
    code = main(["predict-depth", str(folder), *common, "--out", str(out), "--pointcloud", str(ply),
                 "--pointcloud-max-depth", "1e9"])
    assert code == 0
    for i in range(2):
        _, v = read_ply(tmp_path / f"pc_clip_{i}.ply")
        assert len(v) == 40 * 60
    depth = np.load(out / "clip" / "0_depth.npy")
    limit = float(np.median(depth))
    code = main(["predict-depth", str(folder), *common, "--out", str(tmp_path / "p2"),
                 "--pointcloud", str(tmp_path / "near.ply"), "--pointcloud-max-depth", str(limit)])
    assert code == 0
    _, v = read_ply(tmp_path / "near_clip_0.ply")
    assert len(v) == int((depth <= np.float32(limit)).sum()) and v["z"].max() <= limit


def test_pointcloud_needs_intrinsics(run_dir, tmp_path, capsys):
    from mgdepth.io import atomic_save_image

    atomic_save_image(tmp_path / "img.png", smooth_image((40, 60), 3))
    code = main(["predict-depth", str(tmp_path / "img.png"), "--checkpoint", str(run_dir), "--out",
                 str(tmp_path / "p"), "--pointcloud", str(tmp_path / "c.ply"), "--no-progress",
                 "--device", "cpu"])
    assert code == 2 and "--pointcloud needs the camera intrinsics" in capsys.readouterr().err
