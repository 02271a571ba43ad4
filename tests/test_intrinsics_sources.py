"""The user's camera: each intrinsics source on tiny fixtures (explicit, FoV, OpenCV YAML/JSON,
ROS camera_info, COLMAP cameras.txt, EXIF), their precedence, rescaling, and prepare video using
them (printing which one) and undistorting frames."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mgdepth.camera.sources import (
    exif_camera,
    read_colmap_cameras,
    read_opencv_calibration,
    resolve_camera,
)
from mgdepth.cli import main
from mgdepth.errors import MgdepthError

OPENCV_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 319.5, 0., 510., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.2, 0.05, 0.001, -0.002, 0.01 ]
"""

ROS_YAML = """image_width: 320
image_height: 240
camera_name: narrow
camera_matrix:
  rows: 3
  cols: 3
  data: [250.0, 0.0, 160.0, 0.0, 251.0, 120.0, 0.0, 0.0, 1.0]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.1, -0.02, 0.003, -0.0004]
"""

COLMAP_TXT = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 3
1 PINHOLE 640 480 500 510 320 240
2 SIMPLE_RADIAL 320 240 260 160.5 120.5 -0.03
3 OPENCV_FISHEYE 640 480 300 301 320 240 0.1 0.01 -0.002 0.0003
"""


def jpeg_with_exif(path: Path, size=(96, 64), f35: int | None = 28) -> Path:
    img = Image.fromarray(np.full((size[1], size[0], 3), 128, np.uint8))
    exif = Image.Exif()
    if f35 is not None:
        exif.get_ifd(0x8769)[0xA405] = f35  # FocalLengthIn35mmFilm, in the Exif sub-IFD
    img.save(path, exif=exif.tobytes())
    return path


def test_opencv_filestorage_yaml(tmp_path):
    path = tmp_path / "calib.yaml"
    path.write_text(OPENCV_YAML)
    cam = read_opencv_calibration(path)
    np.testing.assert_allclose(cam.K, [[500, 0, 319.5], [0, 510, 239.5], [0, 0, 1]])
    np.testing.assert_allclose(cam.distortion, [-0.2, 0.05, 0.001, -0.002, 0.01])
    assert cam.model == "radtan" and cam.hw == (480, 640) and cam.distorted
    # The same calibration for 320x240 frames: focal halves, pixel centres stay pixel centres.
    half = cam.at_size((240, 320))
    np.testing.assert_allclose(half.K, [[250, 0, 159.5], [0, 255, 119.5], [0, 0, 1]])
    assert "rescaled from 640x480 to 320x240" in half.describe()
    with pytest.raises(MgdepthError, match="aspect"):
        cam.at_size((240, 240))


def test_ros_camera_info_yaml_with_the_fisheye_model(tmp_path):
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_YAML)
    cam = read_opencv_calibration(path)
    assert cam.model == "fisheye" and cam.hw == (240, 320)
    np.testing.assert_allclose(cam.distortion, [0.1, -0.02, 0.003, -0.0004])
    np.testing.assert_allclose(cam.K[1, 1], 251.0)


def test_json_calibration_and_its_errors(tmp_path):
    path = tmp_path / "calib.json"
    K = [[400, 0, 200], [0, 400, 100], [0, 0, 1]]
    path.write_text(json.dumps({"K": K, "dist_coeffs": [0.01, 0, 0, 0], "image_size": [400, 200]}))
    cam = read_opencv_calibration(path)
    assert cam.hw == (200, 400) and cam.K[0, 0] == 400
    np.testing.assert_allclose(cam.distortion, [0.01, 0, 0, 0, 0])
    path.write_text(json.dumps({"focal": 3}))
    with pytest.raises(MgdepthError, match="no camera matrix"):
        read_opencv_calibration(path)
    path.write_text(json.dumps({"K": [[400, 0, 200], [0, -1, 100], [0, 0, 1]]}))
    with pytest.raises(MgdepthError, match="focal"):
        read_opencv_calibration(path)
    path.write_text("{not json")
    with pytest.raises(MgdepthError, match="JSON"):
        read_opencv_calibration(path)


def test_colmap_cameras_txt_models_and_pixel_centres(tmp_path):
    path = tmp_path / "cameras.txt"
    path.write_text(COLMAP_TXT)
    with pytest.raises(MgdepthError, match="--colmap-camera"):
        read_colmap_cameras(path)
    pinhole = read_colmap_cameras(path, 1)
    # COLMAP's top-left pixel centre is (0.5, 0.5), mgdepth's (0, 0).
    np.testing.assert_allclose(pinhole.K, [[500, 0, 319.5], [0, 510, 239.5], [0, 0, 1]])
    assert not pinhole.distorted and pinhole.hw == (480, 640)
    radial = read_colmap_cameras(path, 2)
    np.testing.assert_allclose(radial.K, [[260, 0, 160], [0, 260, 120], [0, 0, 1]])
    np.testing.assert_allclose(radial.distortion, [-0.03, 0, 0, 0, 0])
    fisheye = read_colmap_cameras(path, 3)
    assert fisheye.model == "fisheye"
    np.testing.assert_allclose(fisheye.distortion, [0.1, 0.01, -0.002, 0.0003])
    with pytest.raises(MgdepthError, match="no camera 7"):
        read_colmap_cameras(path, 7)
    path.write_text("1 FOV 640 480 500 500 320 240 0.9\n")
    with pytest.raises(MgdepthError, match="not supported"):
        read_colmap_cameras(path)


def test_exif_35mm_focal_length(tmp_path):
    photo = jpeg_with_exif(tmp_path / "photo.jpg", (96, 64), 28)
    cam = exif_camera(photo, (64, 96))
    f = 28 * math.hypot(96, 64) / math.hypot(36, 24)  # 35 mm equivalent: by the frame diagonal
    np.testing.assert_allclose(cam.K, [[f, 0, 47.5], [0, f, 31.5], [0, 0, 1]])
    assert "EXIF FocalLengthIn35mmFilm 28 mm" in cam.source
    assert exif_camera(jpeg_with_exif(tmp_path / "bare.jpg", f35=None), (64, 96)) is None


def test_precedence_explicit_fov_calibration_colmap_scene_exif(tmp_path):
    calib = tmp_path / "calib.yaml"
    calib.write_text(OPENCV_YAML)
    colmap = tmp_path / "cameras.txt"
    colmap.write_text("1 PINHOLE 640 480 700 700 320 240\n")
    photo = jpeg_with_exif(tmp_path / "p.jpg", (640, 480), 50)
    scene_K = np.array([[111.0, 0, 320], [0, 111.0, 240], [0, 0, 1]])
    hw = (480, 640)
    every = dict(explicit=["600", "601", "320", "240"], hfov=90.0, calibration=calib, colmap=colmap,
                 scene_K=scene_K, exif_image=photo)
    cam = resolve_camera(hw, **every)
    assert cam.K[0, 0] == 600 and cam.source.startswith("--intrinsics")
    assert cam.ignored == ("--hfov", "--calibration", "--colmap", "the scene's cam.txt")
    assert "not used: --hfov" in cam.describe()
    every.pop("explicit")
    assert resolve_camera(hw, **every).K[0, 0] == pytest.approx(320.0)  # 90 deg over 640 px
    every.pop("hfov")
    assert resolve_camera(hw, **every).K[0, 0] == 500.0
    every.pop("calibration")
    assert resolve_camera(hw, **every).K[0, 0] == 700.0
    every.pop("colmap")
    assert resolve_camera(hw, **every).K[0, 0] == 111.0
    every.pop("scene_K")
    assert resolve_camera(hw, **every).K[0, 0] == pytest.approx(50 * 800 / math.hypot(36, 24))
    every.pop("exif_image")
    assert resolve_camera(hw, **every) is None


def test_explicit_cam_txt_and_bad_values(tmp_path):
    cam_txt = tmp_path / "cam.txt"
    cam_txt.write_text("100 0 50\n0 100 25\n0 0 1\n")
    assert resolve_camera((50, 100), explicit=[str(cam_txt)]).K[0, 0] == 100
    with pytest.raises(MgdepthError, match="--intrinsics"):
        resolve_camera((50, 100), explicit=["1", "2", "3"])
    with pytest.raises(MgdepthError, match="--intrinsics"):
        resolve_camera((50, 100), explicit=["nan", "2", "3", "4"])
    with pytest.raises(MgdepthError, match="--hfov"):
        resolve_camera((50, 100), hfov=190.0)


def frames_folder(root: Path, n: int = 4, size=(48, 64)) -> Path:
    folder = root / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (size[0], size[1], 3), dtype=np.uint8)
    for i in range(n):
        Image.fromarray(np.roll(base, 3 * i, axis=1)).save(folder / f"{i:03d}.jpg", quality=95)
    return folder


def test_prepare_video_takes_exif_from_a_folder_of_photos_and_says_so(tmp_path, capsys):
    folder = frames_folder(tmp_path)
    for path in sorted(folder.iterdir()):
        jpeg_with_exif(path, (64, 48), 24)
    out = tmp_path / "prep"
    code = main(["prepare", "video", str(folder), "--out", str(out), "--height", "24", "--width", "32",
                 "--static-threshold", "0", "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "intrinsics from EXIF FocalLengthIn35mmFilm 24 mm" in printed
    from mgdepth.camera.cam_txt import read_intrinsics

    f = 24 * math.hypot(64, 48) / math.hypot(36, 24) * 0.5  # then resized by 1/2
    np.testing.assert_allclose(read_intrinsics(out / "frames" / "cam.txt")[0, 0], f, rtol=1e-6)


def test_prepare_video_without_any_camera_source_says_what_to_give(tmp_path, capsys):
    folder = frames_folder(tmp_path)
    code = main(["prepare", "video", str(folder), "--out", str(tmp_path / "prep"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    for option in ("--intrinsics", "--hfov", "--calibration", "--colmap", "EXIF"):
        assert option in err


def test_prepare_video_undistorts_with_a_calibration_file(tmp_path, capsys):
    """A COLMAP OPENCV camera with distortion: the written frames are the undistorted input,
    resized; without distortion they are the input, resized."""
    from mgdepth.camera.undistort import Undistorter
    from mgdepth.data.augment import resize_image
    from mgdepth.io import read_image

    folder = frames_folder(tmp_path, size=(48, 64))
    colmap = tmp_path / "cameras.txt"
    colmap.write_text("1 OPENCV 64 48 40 40 32 24 -0.25 0.05 0.001 0.0\n")
    out = tmp_path / "prep"
    code = main(["prepare", "video", str(folder), "--out", str(out), "--height", "48", "--width", "64",
                 "--colmap", str(colmap), "--static-threshold", "0", "--no-progress"])
    assert code == 0
    assert "radtan distortion -0.25 0.05 0.001 0" in capsys.readouterr().out
    first = read_image(sorted(folder.iterdir())[0])
    K = np.array([[40, 0, 31.5], [0, 40, 23.5], [0, 0, 1]])
    expected = resize_image(Undistorter(K, "radtan", [-0.25, 0.05, 0.001, 0, 0], (48, 64))(first), (48, 64))
    written = read_image(out / "frames" / "000000.png")
    np.testing.assert_array_equal(written, expected)
    assert np.abs(written.astype(int) - first.astype(int)).mean() > 5  # it did change the frame
