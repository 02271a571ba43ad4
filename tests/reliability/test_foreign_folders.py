"""Path-level rows of class ``foreign-folder`` (docs/reliability.md, "Paths between files and commands"): a
preparer never deletes a folder it did not make; each row runs through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.reliability.common import (
    Scenario,
    class_test,
    copy_data,
    frames_folder,
    odom_args,
    odom_tree,
    row,
    sentinel,
)


@row(
    "prepare video",
    "--scene naming a folder of the user's in --out",
    "exit 2; the folder is not deleted",
    klass="foreign-folder",
)
def row_foreign_video_scene_folder(tmp, shared):
    frames = frames_folder(tmp)
    mine = sentinel(tmp / "out" / "mine" / "notes.txt", "my notes\n")
    argv = [
        "prepare",
        "video",
        "--hfov",
        "60",
        str(frames),
        "--out",
        str(tmp / "out"),
        "--scene",
        "mine",
        "--height",
        "32",
        "--width",
        "64",
        "--no-progress",
    ]
    return Scenario(
        argv, mentions=[str(mine.parent), "not made by an mgdepth preparer"], protected=[mine.parent]
    )


@row(
    "prepare kitti-odom",
    "a folder of the user's named like a sequence (00) in --out",
    "exit 2; the folder is not deleted",
    klass="foreign-folder",
)
def row_foreign_kitti_odom_scene_folder(tmp, shared):
    root = odom_tree(tmp)
    mine = sentinel(tmp / "out" / "00" / "notes.txt", "my notes\n")
    return Scenario(odom_args(root, tmp), mentions=[str(mine.parent), "not made"], protected=[mine.parent])


@row(
    "prepare world",
    "--out an existing prepared dataset that is not a world",
    "exit 2; its split lists and scenes untouched",
    klass="foreign-folder",
)
def row_foreign_world_onto_a_dataset(tmp, shared):
    data = copy_data(shared, tmp)
    argv = [
        "prepare",
        "world",
        "--out",
        str(data),
        "--height",
        "32",
        "--width",
        "64",
        "--train-scenes",
        "1",
        "--val-scenes",
        "0",
        "--test-scenes",
        "0",
        "--frames-per-scene",
        "3",
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(data), "train.txt"], protected=[data], absent=[data / "world.json"])


@row(
    "prepare video",
    "a rerun after an interrupted write (the preparer's own unfinished scene)",
    "exit 0: its own folder is redone",
    klass="foreign-folder",
)
def row_foreign_video_redoes_its_own_unfinished_scene(tmp, shared):
    frames = frames_folder(tmp)
    out = tmp / "out"
    (out / "frames").mkdir(parents=True)
    (out / "frames" / ".mgdepth-scene").write_bytes(b"")
    (out / "frames" / "000000.png").write_bytes(b"half a frame")

    def check(stdout, stderr):
        assert (out / "frames" / ".complete").is_file() and (out / "frames" / "cam.txt").is_file()

    argv = [
        "prepare",
        "video",
        "--hfov",
        "60",
        str(frames),
        "--out",
        str(out),
        "--height",
        "32",
        "--width",
        "64",
        "--no-progress",
    ]
    return Scenario(argv, code=0, check=check)


test_preparers_never_delete_a_folder_they_did_not_make = class_test('foreign-folder', __name__)
