"""Path-level rows of class ``non-regular`` (docs/reliability.md, "Paths between files and commands"): only
regular files are read (no hang on a FIFO or device); each row runs through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.reliability.common import (
    Scenario,
    _data_row,
    _dev_zero_link,
    _fifo,
    class_test,
    frames_folder,
    pose_file,
    row,
    rows_of,
    train_args,
)


@row("train", "--config a FIFO named .yaml", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_special_train_config_fifo(tmp, shared):
    fifo = _fifo(tmp / "cfg.yaml")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(fifo)
    return Scenario(argv, mentions=[str(fifo), "FIFO"], alarm=60, absent=[tmp / "run"])


@row(
    "train",
    "--config a symlink to /dev/zero named .yaml",
    "exit 2 at once, 'character device'",
    klass="non-regular",
)
def row_special_train_config_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "cfg.yaml")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(link)
    return Scenario(argv, mentions=[str(link), "character device"], alarm=60, absent=[tmp / "run"])


@row("prepare video", "a FIFO named .mp4 as the video", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_special_video_fifo(tmp, shared):
    fifo = _fifo(tmp / "clip.mp4")
    argv = ["prepare", "video", str(fifo), "--hfov", "60", "--out", str(tmp / "out"), "--no-progress"]
    return Scenario(argv, mentions=[str(fifo)], alarm=60, absent=[tmp / "out"])


@row("predict-depth", "a FIFO named .mp4 among the inputs", "exit 2 at once", klass="non-regular")
def row_special_predict_depth_fifo(tmp, shared):
    fifo = _fifo(tmp / "clip.mp4")
    argv = [
        "predict-depth",
        str(fifo),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(tmp / "pred"),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60)


@row("predict-trajectory", "--intrinsics a FIFO", "exit 2 at once", klass="non-regular")
def row_special_predict_trajectory_intrinsics_fifo(tmp, shared):
    fifo = _fifo(tmp / "cam.txt")
    argv = [
        "predict-trajectory",
        str(frames_folder(tmp)),
        "--checkpoint",
        str(shared["run"]),
        "--refine-steps",
        "1",
        "--intrinsics",
        str(fifo),
        "--out",
        str(tmp / "t.txt"),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60, absent=[tmp / "t.txt"])


@row("eval-pose", "--gt a symlink to /dev/zero", "exit 2 at once, 'character device'", klass="non-regular")
def row_special_eval_pose_gt_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "gt.txt")
    argv = ["eval-pose", "--pred", str(pose_file(tmp / "pred.txt")), "--gt", str(link)]
    return Scenario(argv, mentions=[str(link)], alarm=60)


@row("eval-depth", "--split a FIFO", "exit 2 at once", klass="non-regular")
def row_special_eval_depth_split_fifo(tmp, shared):
    fifo = _fifo(tmp / "scenes.txt")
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
        "--split",
        str(fifo),
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60)


@row("train", "a scene's cam.txt that is a FIFO", "exit 2 at once", klass="non-regular")
def row_special_train_cam_fifo(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr0" / "cam.txt").unlink()
        _fifo(data / "tr0" / "cam.txt")
        return data / "tr0"

    scenario = _data_row(tmp, shared, edit)
    scenario.alarm = 60
    return scenario


test_only_regular_files_are_read = class_test('non-regular', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('non-regular', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
