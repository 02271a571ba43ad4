"""Path-level rows of class ``alias`` (docs/reliability.md, "Paths between files and commands"): outputs
never alias inputs; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.fixtures_datasets import gradient_image, write_png
from tests.reliability.common import (
    Scenario,
    _alias_pose_files,
    _alias_row,
    _image_inputs,
    class_test,
    copy_data,
    copy_run,
    cs_args,
    cs_tree,
    frames_folder,
    good_pose_lines,
    gt_args,
    odom_args,
    odom_tree,
    pose_file,
    raw_args,
    raw_tree,
    row,
    rows_of,
    train_args,
)


@row("eval-pose", "--json equal to --gt", "exit 2, names both; --gt untouched", klass="alias")
def row_alias_eval_pose_json_is_gt(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    return _alias_row(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(gt)], [gt, pred], "--json"
    )


@row(
    "eval-pose",
    "--plot a symlink to --pred",
    "exit 2, resolved through the link; --pred untouched",
    klass="alias",
)
def row_alias_eval_pose_plot_links_to_pred(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    link = tmp / "plot.png"
    link.symlink_to(pred)
    return _alias_row(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--plot", str(link)], [gt, pred], "--plot"
    )


@row("eval-pose", "--json a hard link of --gt", "exit 2 (same file); --gt untouched", klass="alias")
def row_alias_eval_pose_json_hard_link(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    link = tmp / "out.json"
    link.hardlink_to(gt)
    return _alias_row(["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(link)], [gt, pred])


@row(
    "eval-depth", "--save-predictions equal to --predictions", "exit 2; predictions untouched", klass="alias"
)
def row_alias_eval_depth_save_predictions(tmp, shared):
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(shared["data"]),
        "--protocol",
        "generic",
        "--save-predictions",
        str(pred),
    ]
    return _alias_row(argv, [pred], "--save-predictions")


@row("eval-depth", "--json inside --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_eval_depth_json_in_data(tmp, shared):
    data = copy_data(shared, tmp)
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(data),
        "--protocol",
        "generic",
        "--json",
        str(data / "va0" / "cam.txt"),
    ]
    return _alias_row(argv, [data], "--json")


@row("predict-trajectory", "SCENE --out SCENE/poses.txt", "exit 2; poses.txt untouched", klass="alias")
def row_alias_predict_trajectory_out_in_scene(tmp, shared):
    data = copy_data(shared, tmp)
    scene = data / "tr0"
    (scene / "poses.txt").write_text(good_pose_lines(6))
    return _alias_row(
        [
            "predict-trajectory",
            str(scene),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(scene / "poses.txt"),
            "--no-progress",
        ],
        [scene],
        "--out",
    )


@row("predict-trajectory", "--plot equal to --gt", "exit 2; --gt untouched", klass="alias")
def row_alias_predict_trajectory_plot_is_gt(tmp, shared):
    gt = pose_file(tmp / "gt.txt")
    return _alias_row(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--gt",
            str(gt),
            "--plot",
            str(gt),
            "--out",
            str(tmp / "t.txt"),
        ],
        [gt],
        "--plot",
        absent=[tmp / "t.txt"],
    )


@row(
    "predict-depth",
    "an image x_depth.png whose depth PNG would be x_depth.png (--out = its folder)",
    "exit 2; no input overwritten",
    klass="alias",
)
def row_alias_predict_depth_overwrites_an_input(tmp, shared):
    folder = tmp / "shots"
    write_png(folder / "a.png", gradient_image((40, 80), seed=1))
    write_png(folder / "a_depth.png", gradient_image((40, 80), seed=2))
    argv = [
        "predict-depth",
        str(folder / "a.png"),
        str(folder / "a_depth.png"),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(folder),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(folder / "a_depth.png"), "overwrite"], protected=[folder])


@row("predict-depth", "--out inside the input folder", "exit 2; the images untouched", klass="alias")
def row_alias_predict_depth_out_inside_input(tmp, shared):
    folder = _image_inputs(tmp)
    argv = [
        "predict-depth",
        str(folder),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(folder / "depth"),
        "--no-progress",
    ]
    return _alias_row(argv, [folder], "--out", absent=[folder / "depth"])


def _pointcloud_argv(inputs: list[Path], shared: dict, out: Path, ply: Path) -> list[str]:
    return [
        "predict-depth",
        *map(str, inputs),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(out),
        "--pointcloud",
        str(ply),
        "--hfov",
        "60",
        "--no-progress",
    ]


@row(
    "predict-depth",
    "--pointcloud inside the input image folder (the report's reproduction)",
    "exit 2, names --pointcloud and the folder; no .ply written there",
    klass="alias",
)
def row_alias_predict_depth_pointcloud_in_input(tmp, shared):
    folder = _image_inputs(tmp)
    argv = _pointcloud_argv([folder], shared, tmp / "depth", folder / "cloud.ply")
    return _alias_row(
        argv,
        [folder],
        "--pointcloud",
        "the input INPUTS",
        str(folder),
        absent=[folder / "cloud.ply", tmp / "depth"],
    )


@row(
    "predict-depth",
    "--pointcloud equal to the one input image",
    "exit 2, names --pointcloud; the image untouched",
    klass="alias",
)
def row_alias_predict_depth_pointcloud_is_input(tmp, shared):
    image = write_png(tmp / "shot.png", gradient_image((40, 80), seed=3))
    argv = _pointcloud_argv([image], shared, tmp / "depth", image)
    return _alias_row(
        argv, [image], "--pointcloud", "is the input INPUTS", str(image), absent=[tmp / "depth"]
    )


@row(
    "predict-depth",
    "--pointcloud a symlink into the input folder",
    "exit 2, resolved through the link; the images untouched",
    klass="alias",
)
def row_alias_predict_depth_pointcloud_links_into_input(tmp, shared):
    folder = _image_inputs(tmp)
    (tmp / "clouds").symlink_to(folder)
    argv = _pointcloud_argv([folder], shared, tmp / "depth", tmp / "clouds" / "c.ply")
    return _alias_row(argv, [folder], "--pointcloud", "lies inside the input INPUTS", absent=[tmp / "depth"])


@row(
    "predict-trajectory",
    "no --out, run from inside the input folder (the default ./<name>_kitti.txt lands in it)",
    "exit 2, names --out and the input; nothing written",
    klass="alias",
)
def row_alias_predict_trajectory_default_out_in_input(tmp, shared):
    import os

    frames = frames_folder(tmp)
    argv = ["predict-trajectory", str(frames), "--checkpoint", str(shared["run"]), "--no-progress"]
    scenario = _alias_row(argv, [frames], "--out", "the input INPUT", absent=[frames / "frames_kitti.txt"])
    here = os.getcwd()

    class InFrames:
        def __enter__(self):
            os.chdir(frames)

        def __exit__(self, *exc):
            os.chdir(here)

    scenario.hold = InFrames
    return scenario


@row("export", "--out the checkpoint folder itself", "exit 2; the checkpoint untouched", klass="alias")
def row_alias_export_into_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    return _alias_row(
        ["export", "--checkpoint", str(last), "--format", "onnx", "--out", str(last)], [run], "--out"
    )


@row("report", "--out inside RUN_DIR/checkpoints", "exit 2; the run untouched", klass="alias")
def row_alias_report_into_checkpoints(tmp, shared):
    run = copy_run(shared, tmp)
    out = run / "checkpoints" / "last" / "r.html"
    return _alias_row(["report", str(run), "--out", str(out), "--no-progress"], [run], "--out", absent=[out])


@row("demo", "--out a folder holding --checkpoint", "exit 2; the checkpoint untouched", klass="alias")
def row_alias_demo_out_holds_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    return _alias_row(
        [
            "demo",
            "--checkpoint",
            str(run / "checkpoints" / "last"),
            "--out",
            str(run),
            "--minutes",
            "0",
            "--no-progress",
        ],
        [run],
        "--out",
    )


@row("train", "--out inside --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_train_out_inside_data(tmp, shared):
    data = copy_data(shared, tmp)
    return _alias_row(train_args(data, data / "run", "max_steps=1"), [data], "--out", absent=[data / "run"])


@row("ablate", "--out equal to --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_ablate_out_is_data(tmp, shared):
    data = copy_data(shared, tmp)
    return _alias_row(["ablate", "--data", str(data), "--out", str(data), "--steps", "1"], [data], "--out")


@row(
    "prepare video",
    "FRAMES_DIR --out PARENT_OF_FRAMES_DIR (the report's reproduction)",
    "exit 2; the frames are not deleted",
    klass="alias",
)
def row_alias_video_out_is_parent_of_frames(tmp, shared):
    frames = frames_folder(tmp)
    argv = [
        "prepare",
        "video",
        "--hfov",
        "60",
        str(frames),
        "--out",
        str(tmp),
        "--height",
        "32",
        "--width",
        "64",
        "--no-progress",
    ]
    return _alias_row(argv, [frames], "--out")


@row(
    "prepare kitti-odom",
    "--out inside the odometry root (the report's reproduction)",
    "exit 2; the sequence is not deleted",
    klass="alias",
)
def row_alias_kitti_odom_out_inside_root(tmp, shared):
    root = odom_tree(tmp)
    argv = odom_args(root, tmp)
    argv[argv.index("--out") + 1] = str(root / "sequences")
    return _alias_row(argv, [root], "--out")


@row("prepare kitti-raw", "--out equal to the raw root", "exit 2; the drives untouched", klass="alias")
def row_alias_kitti_raw_out_is_root(tmp, shared):
    root = raw_tree(tmp)
    return _alias_row(raw_args(root, root), [root], "--out")


@row(
    "prepare cityscapes",
    "--out a symlink into the Cityscapes root",
    "exit 2; the root untouched",
    klass="alias",
)
def row_alias_cityscapes_out_links_into_root(tmp, shared):
    root = cs_tree(tmp)
    (tmp / "out").symlink_to(root / "leftImg8bit_sequence")
    return _alias_row(cs_args(tmp, root), [root], "--out")


@row("prepare kitti-gt-depth", "--out equal to --split", "exit 2; the split list untouched", klass="alias")
def row_alias_gt_depth_out_is_split(tmp, shared):
    scenario = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 0 l\n")
    split = Path(scenario.argv[scenario.argv.index("--split") + 1])
    scenario.argv[scenario.argv.index("--out") + 1] = str(split)
    return _alias_row(scenario.argv, [split], "--out")


test_outputs_never_alias_inputs = class_test('alias', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('alias', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
