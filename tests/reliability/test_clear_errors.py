"""Path-level rows of class ``clear-errors`` (docs/reliability.md, "Paths between files and commands"): bad
paths and values are one-paragraph errors; each row runs through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.reliability.common import (
    Scenario,
    _data_row,
    class_test,
    copy_data,
    frames_folder,
    row,
    rows_of,
    sentinel,
    train_args,
)


@row(
    "train",
    "a train.txt naming a scene that is a symlink loop",
    "exit 2, names the list and the loop",
    klass="clear-errors",
)
def row_clear_train_symlink_loop(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "loop").symlink_to(data / "loop")
        (data / "train.txt").write_text("tr0\nloop\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "loop")


@row("eval-depth", "a depth .npy of strings", "exit 2, names the file and the dtype", klass="clear-errors")
def row_clear_eval_depth_npy_strings(tmp, shared):
    data = copy_data(shared, tmp)
    bad = data / "va0" / "depth" / "000000.npy"
    np.save(bad, np.full((40, 80), "ten", dtype="<U3"))
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((6, 40, 80), np.float32), names=np.array([f"va0/{i:06d}" for i in range(6)]))
    argv = ["eval-depth", "--predictions", str(pred), "--data", str(data), "--protocol", "generic"]
    return Scenario(argv, mentions=[str(bad), "dtype"])


@row(
    "train", "a cam.txt with a denormal focal length (1e-320)", "exit 2, names cam.txt", klass="clear-errors"
)
def row_clear_train_denormal_focal(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr0" / "cam.txt").write_text("1e-320 0 40\n0 1e-320 20\n0 0 1\n")
        return data / "tr0" / "cam.txt"

    return _data_row(tmp, shared, edit, "focal")


@row("prepare video", "--intrinsics with fx = 0", "exit 2, names --intrinsics", klass="clear-errors")
def row_clear_video_zero_focal(tmp, shared):
    argv = [
        "prepare",
        "video",
        str(frames_folder(tmp)),
        "--out",
        str(tmp / "out"),
        "--intrinsics",
        "0",
        "50",
        "40",
        "20",
        "--no-progress",
    ]
    return Scenario(argv, mentions=["--intrinsics"], absent=[tmp / "out" / "frames"])


@row("train", "device=banana", "exit 2, names the key and the choices", klass="clear-errors")
def row_clear_train_device_banana(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "device=banana"),
        mentions=["device", "banana"],
        absent=[tmp / "run"],
    )


@row("train", "seed=10**23", "exit 2, names the key", klass="clear-errors")
def row_clear_train_huge_seed(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", f"seed={10**23}"), mentions=["seed"], absent=[tmp / "run"]
    )


@row("ablate", "an ablation_result.json holding 1e999", "exit 2, names the file", klass="clear-errors")
def row_clear_ablate_result_1e999(tmp, shared):
    result = sentinel(tmp / "abl" / "basic" / "ablation_result.json", '{"steps": 1e999}\n')
    argv = [
        "ablate",
        "--data",
        str(shared["data"]),
        "--out",
        str(tmp / "abl"),
        "--presets",
        "basic",
        "--steps",
        "1",
    ]
    return Scenario(argv, mentions=[str(result)], protected=[result])


test_bad_paths_and_values_are_clear_errors = class_test('clear-errors', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('clear-errors', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
