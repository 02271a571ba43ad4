"""Path-level rows of class ``unwritable`` (docs/reliability.md, "Paths between files and commands"): an
unwritable --out is exit 2; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.reliability.common import (
    Scenario,
    _blocked,
    class_test,
    frames_folder,
    odom_args,
    odom_tree,
    row,
    rows_of,
    train_args,
)


@row("prepare video", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_prepare_video(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        [
            "prepare",
            "video",
            "--hfov",
            "60",
        "--hfov",
        "60",
            str(frames_folder(tmp)),
            "--out",
            str(out),
            "--height",
            "32",
            "--width",
            "64",
            "--no-progress",
        ],
        mentions=[str(out.parent)],
        protected=[out.parent],
    )


@row("prepare world", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_prepare_world(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["prepare", "world", "--out", str(out), "--height", "32", "--width", "64", "--no-progress"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row(
    "prepare kitti-odom", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable"
)
def row_unwritable_prepare_kitti_odom(tmp, shared):
    root = odom_tree(tmp)
    argv = odom_args(root, tmp)
    out = _blocked(tmp)
    argv[argv.index("--out") + 1] = str(out)
    return Scenario(argv, mentions=[str(out)], protected=[out.parent])


@row("train", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_train(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        train_args(shared["data"], out, "max_steps=1"), mentions=[str(out)], protected=[out.parent]
    )


@row("demo", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_demo(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["demo", "--out", str(out), "--checkpoint", str(shared["run"]), "--minutes", "0", "--no-progress"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row("ablate", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_ablate(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(out), "--steps", "1"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row(
    "prepare world",
    "--out on a read-only file system (/sys, where it is one)",
    "exit 2, names the path",
    klass="unwritable",
)
def row_unwritable_read_only_fs(tmp, shared):
    import os

    out = Path("/sys/mgdepth-test-out")
    try:
        os.mkdir(out)
        os.rmdir(out)
        pytest.skip("/sys is writable here")
    except OSError:
        pass
    return Scenario(
        ["prepare", "world", "--out", str(out), "--height", "32", "--width", "64", "--no-progress"],
        mentions=[str(out)],
    )


test_an_unwritable_out_is_exit_2 = class_test('unwritable', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('unwritable', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
