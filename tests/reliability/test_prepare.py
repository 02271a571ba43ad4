"""`mgdepth prepare KIND` (video, kitti-raw, kitti-odom, kitti-gt-depth, cityscapes, world) against bad
input: its rows of the bad-input table in docs/reliability.md, each run through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

import pytest

from tests.fixtures_datasets import gradient_image, write_png
from tests.reliability.common import (
    DRIVE,
    Scenario,
    _camera_file,
    _edit_calib,
    _edit_pose_file,
    _video_mode_row,
    class_test,
    convert_frames,
    cs_args,
    cs_tree,
    frames_folder,
    gt_args,
    huge_png,
    odom_args,
    odom_tree,
    raw_args,
    raw_tree,
    row,
    sentinel,
    truncate,
)


@row("prepare video", "a truncated PNG among the frames")
def row_video_truncated_frame(tmp, shared):
    folder = frames_folder(tmp)
    bad = truncate(folder / "002.png")
    out = tmp / "prep"
    keep = sentinel(out / "train.txt", "other_scene\n")
    (out / "other_scene").mkdir()
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--hfov",
            "60",
            "--out",
            str(out),
            "--static-threshold",
            "0",
            "--no-progress",
        ],
        mentions=[str(bad)],
        protected=[keep],
        absent=[out / "frames"],
    )


@row("prepare video", "a PNG whose header claims 30000x30000", "exit 2, names the file, 'resize'")
def row_video_huge_header_frame(tmp, shared):
    folder = frames_folder(tmp)
    bad = huge_png(folder / "000.png")
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(tmp / "prep"), "--no-progress"],
        mentions=[str(bad), "resize"],
    )


@row("prepare video", "frames of two sizes", "exit 2, names the odd frame")
def row_video_mixed_sizes(tmp, shared):
    folder = frames_folder(tmp)
    write_png(folder / "003.png", gradient_image((48, 80), seed=1))
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(tmp / "prep"), "--no-progress"],
        mentions=[str(folder / "003.png")],
    )


@row("prepare video", "NaN in --intrinsics", "exit 2, names --intrinsics")
def row_video_nan_intrinsics(tmp, shared):
    folder = frames_folder(tmp)
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--intrinsics",
            "nan",
            "50",
            "40",
            "20",
            "--out",
            str(tmp / "prep"),
            "--no-progress",
        ],
        mentions=["--intrinsics"],
    )


@row("prepare video", "--out is an existing file", "exit 2, the file unchanged")
def row_video_out_is_a_file(tmp, shared):
    folder = frames_folder(tmp)
    out = sentinel(tmp / "prep")
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(out), "--no-progress"],
        mentions=[str(out)],
        protected=[out],
    )


@row("prepare video", "greyscale (L) frames", "exit 0, written as RGB")
def row_video_grey_frames(tmp, shared):
    return _video_mode_row(tmp, "L")


@row("prepare video", "RGBA frames", "exit 0, written as RGB")
def row_video_rgba_frames(tmp, shared):
    return _video_mode_row(tmp, "RGBA")


@row("prepare video", "16-bit greyscale frames", "exit 0, written as 8-bit RGB")
def row_video_16bit_frames(tmp, shared):
    return _video_mode_row(tmp, "I;16")


@row("prepare video", "palette (P) frames", "exit 0, written as RGB")
def row_video_palette_frames(tmp, shared):
    return _video_mode_row(tmp, "P")


@row("prepare video", "a binary train.txt already in --out", "exit 2, names train.txt; it is not rewritten")
def row_video_binary_split_list_in_out(tmp, shared):
    folder = frames_folder(tmp)
    out = tmp / "prep"
    split = out / "train.txt"
    split.parent.mkdir()
    split.write_bytes(b"\xff\xfe\x00scene\n")
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--hfov",
            "60",
            "--out",
            str(out),
            "--static-threshold",
            "0",
            "--no-progress",
        ],
        mentions=[str(split)],
        protected=[split],
    )


@row("prepare kitti-raw", "NaN in calib_cam_to_cam.txt P_rect_02", "exit 2, names the file and key")
def row_kitti_raw_nan_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "P_rect_02", lambda v: ["nan", *v[1:]])
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(calib), "P_rect_02"], absent=[tmp / "out"])


@row("prepare kitti-raw", "Inf in calib_cam_to_cam.txt R_rect_00", "exit 2, names the file and key")
def row_kitti_raw_inf_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "R_rect_00", lambda v: [*v[:-1], "inf"])
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(calib), "R_rect_00"], absent=[tmp / "out"])


@row("prepare kitti-raw", "P_rect_02 with 11 numbers instead of 12", "exit 2, names file, key and count")
def row_kitti_raw_wrong_column_count(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "P_rect_02", lambda v: v[:-1])
    return Scenario(
        raw_args(root, tmp / "out"), mentions=[str(calib), "P_rect_02", "11"], absent=[tmp / "out"]
    )


@row(
    "prepare kitti-raw",
    "a binary (non-UTF-8) calib_velo_to_cam.txt",
    "exit 2, names the file",
)
def row_kitti_raw_binary_velo_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = root / "2011_09_28" / "calib_velo_to_cam.txt"
    calib.write_bytes(b"\xff\xfe\x00R: 1 2 3\x80\x81")
    return Scenario(
        [*raw_args(root, tmp / "out"), "--with-depth"], mentions=[str(calib)], absent=[tmp / "out"]
    )


@row("prepare kitti-raw", "an empty root folder", "exit 2, the expected layout")
def row_kitti_raw_empty_root(tmp, shared):
    (tmp / "raw").mkdir()
    return Scenario(raw_args(tmp / "raw", tmp / "out"), mentions=[str(tmp / "raw"), "image_02"])


@row("prepare kitti-raw", "a truncated frame", "exit 2, names the frame; split files untouched")
def row_kitti_raw_truncated_image(tmp, shared):
    root = raw_tree(tmp)
    bad = truncate(root / "2011_09_28" / DRIVE / "image_02" / "data" / "0000000002.png")
    out = tmp / "out"
    keep = sentinel(out / "train.txt", "older_scene\n")
    return Scenario(raw_args(root, out), mentions=[str(bad)], protected=[keep])


@row("prepare kitti-raw", "a frame whose header claims 30000x30000", "exit 2, names the frame, 'resize'")
def row_kitti_raw_huge_header_image(tmp, shared):
    root = raw_tree(tmp)
    bad = huge_png(root / "2011_09_28" / DRIVE / "image_02" / "data" / "0000000001.png")
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(bad), "resize"])


@row("prepare kitti-raw", "greyscale, RGBA, 16-bit and palette frames", "exit 0, converted to RGB")
def row_kitti_raw_grey_rgba_16bit_images(tmp, shared):
    root = raw_tree(tmp)
    convert_frames(sorted((root / "2011_09_28" / DRIVE / "image_02" / "data").glob("*.png")))
    out = tmp / "out"

    def check(stdout, stderr):
        from mgdepth.data.prepared import load_scene

        assert len(load_scene(out / f"{DRIVE}_02").frames) == 4

    return Scenario(raw_args(root, out), code=0, check=check)


@row("prepare kitti-odom", "a pose line with 11 numbers", "exit 2, names the pose file and line")
def row_kitti_odom_pose_wrong_columns(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 2, lambda v: v[:-1])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 3"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "Inf in a pose", "exit 2, names the pose file and line")
def row_kitti_odom_pose_inf(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 1, lambda v: ["inf", *v[1:]])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 2"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "NaN in a pose", "exit 2, names the pose file and line")
def row_kitti_odom_pose_nan(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 3, lambda v: [*v[:5], "nan", *v[6:]])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 4"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "calib.txt P2 with 13 numbers", "exit 2, names the file and key")
def row_kitti_odom_calib_extra_column(tmp, shared):
    root = odom_tree(tmp)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text(calib.read_text().replace("P2: ", "P2: 1.0 "))
    return Scenario(odom_args(root, tmp), mentions=[str(calib), "'P2'"], absent=[tmp / "out"])


@row("prepare kitti-odom", "the first frame's header claims 30000x30000", "exit 2, names the frame")
def row_kitti_odom_huge_header_image(tmp, shared):
    root = odom_tree(tmp)
    bad = huge_png(root / "sequences" / "00" / "image_2" / "000000.png")
    return Scenario(odom_args(root, tmp), mentions=[str(bad), "resize"], absent=[tmp / "out"])


@row("prepare kitti-odom", "16-bit and greyscale frames", "exit 0, converted")
def row_kitti_odom_16bit_images(tmp, shared):
    root = odom_tree(tmp)
    convert_frames(sorted((root / "sequences" / "00" / "image_2").glob("*.png")), modes=("I;16", "L"))
    return Scenario(
        odom_args(root, tmp),
        code=0,
        check=lambda out, err: None if (tmp / "out" / "00" / ".complete").is_file() else pytest.fail(),
    )


@row("prepare kitti-gt-depth", "a split line '../../etc 5 l'", "exit 2, names list and line; npz untouched")
def row_gt_depth_split_escapes_root(tmp, shared):
    (tmp / "etc").mkdir()  # exists, so only the escape check can refuse it
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 1 l\n../etc 5 l\n")
    sc.mentions += ["line 2", "escapes"]
    return sc


@row("prepare kitti-gt-depth", "an absolute path in the split list", "exit 2, names list and line")
def row_gt_depth_absolute_path(tmp, shared):
    sc = gt_args(tmp, f"{tmp}/2011_09_26_drive_0001_sync 1 l\n")
    sc.mentions += ["line 1"]
    return sc


@row("prepare kitti-gt-depth", "a binary split list", "exit 2, names the list")
def row_gt_depth_binary_split(tmp, shared):
    return gt_args(tmp, b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")


@row("prepare kitti-gt-depth", "a frame number that is not a number", "exit 2, names list and line")
def row_gt_depth_malformed_line(tmp, shared):
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync one l\n")
    sc.mentions += ["line 1"]
    return sc


@row("prepare kitti-gt-depth", "a split naming velodyne scans that are not there", "exit 2, names the scan")
def row_gt_depth_missing_velodyne(tmp, shared):
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 1 l\n")
    sc.mentions += ["0000000001.bin"]
    return sc


@row("prepare cityscapes", "NaN focal length in the camera json", "exit 2, names the camera file")
def row_cityscapes_nan_intrinsics(tmp, shared):
    root = cs_tree(tmp)
    cam = _camera_file(root)
    cam.write_text('{"intrinsic": {"fx": NaN, "fy": 2265.3, "u0": 1096.9, "v0": 513.1}}')
    return Scenario(cs_args(tmp, root), mentions=[str(cam)], absent=[tmp / "out"])


@row("prepare cityscapes", "an integer too large for a float in the camera json", "exit 2, names the file")
def row_cityscapes_overflowing_intrinsics(tmp, shared):
    root = cs_tree(tmp)
    cam = _camera_file(root)
    cam.write_text('{"intrinsic": {"fx": 1' + "0" * 400 + ', "fy": 2265.3, "u0": 1096.9, "v0": 513.1}}')
    return Scenario(cs_args(tmp, root), mentions=[str(cam)], absent=[tmp / "out"])


@row("prepare cityscapes", "a truncated frame", "exit 2, names the frame")
def row_cityscapes_truncated_frame(tmp, shared):
    root = cs_tree(tmp)
    bad = truncate(sorted((root / "leftImg8bit_sequence" / "train" / "aachen").glob("*.png"))[1])
    return Scenario(cs_args(tmp, root), mentions=[str(bad)])


@row("prepare cityscapes", "RGBA and greyscale frames", "exit 0, converted")
def row_cityscapes_rgba_frames(tmp, shared):
    root = cs_tree(tmp)
    convert_frames(
        sorted((root / "leftImg8bit_sequence" / "train" / "aachen").glob("*.png")), modes=("RGBA", "L")
    )
    return Scenario(
        cs_args(tmp, root),
        code=0,
        check=lambda out, err: (
            None
            if (tmp / "out" / "aachen_000000" / ".complete").is_file()
            else pytest.fail("scene not written")
        ),
    )


@row("prepare cityscapes", "a missing root", "exit 2, the expected layout")
def row_cityscapes_missing_root(tmp, shared):
    return Scenario(cs_args(tmp, tmp / "nope"), mentions=[str(tmp / "nope"), "leftImg8bit_sequence"])


@row("prepare world", "--frames-per-scene 1", "exit 2, names the option")
def row_world_too_few_frames(tmp, shared):
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--frames-per-scene", "1", "--no-progress"],
        mentions=["frames"],
        absent=[tmp / "w"],
    )


@row("prepare world", "--height 4", "exit 2, names the size")
def row_world_tiny_size(tmp, shared):
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--height", "4", "--no-progress"],
        mentions=["4"],
        absent=[tmp / "w"],
    )


@row("prepare world", "--out is an existing file", "exit 2, the file unchanged")
def row_world_out_is_a_file(tmp, shared):
    out = sentinel(tmp / "w")
    return Scenario(
        ["prepare", "world", "--out", str(out), "--no-progress"], mentions=[str(out)], protected=[out]
    )


@row("prepare world", "a world.json in --out that is not a mapping", "exit 2, names world.json")
def row_world_settings_not_a_mapping(tmp, shared):
    settings = sentinel(tmp / "w" / "world.json", "[1, 2]\n")
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--no-progress"],
        mentions=[str(settings)],
        protected=[settings],
    )


test_bad_input = class_test('', __name__)
