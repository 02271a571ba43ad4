"""`mgdepth eval-depth` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.reliability.common import (
    Scenario,
    _json_out,
    class_test,
    copy_data,
    evil_npz,
    evil_pt,
    row,
    sentinel,
    truncate,
)


@row("eval-depth", "--predictions that does not exist", "exit 2, names the file; --json untouched")
def row_eval_depth_missing_predictions(tmp, shared):
    out = _json_out(tmp)
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(tmp / "p.npz"),
            "--data",
            str(shared["data"]),
            "--protocol",
            "generic",
            "--json",
            str(out),
        ],
        mentions=[str(tmp / "p.npz")],
        protected=[out],
    )


@row("eval-depth", "--predictions that is a text file", "exit 2, 'not a readable npz'")
def row_eval_depth_predictions_not_npz(tmp, shared):
    pred = sentinel(tmp / "p.npz", "not an archive")
    out = _json_out(tmp)
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(pred),
            "--data",
            str(shared["data"]),
            "--protocol",
            "generic",
            "--json",
            str(out),
        ],
        mentions=[str(pred)],
        protected=[out],
    )


@row("eval-depth", "--predictions holding pickled objects", "exit 2, 'no pickle'; payload not run")
def row_eval_depth_pickled_predictions(tmp, shared):
    marker = tmp / "pwned"
    pred = evil_npz(tmp / "p.npz", marker, "depth")
    out = _json_out(tmp)
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(pred),
            "--data",
            str(shared["data"]),
            "--protocol",
            "generic",
            "--json",
            str(out),
        ],
        mentions=[str(pred), "pickle"],
        protected=[out],
        absent=[marker],
    )


@row(
    "eval-depth",
    "a monodepth2-style pickled gt_depths.npz without --allow-pickle",
    "exit 2, explains --allow-pickle; payload not run",
)
def row_eval_depth_kitti_gt_pickle_refused(tmp, shared):
    marker = tmp / "pwned"
    gt = evil_npz(tmp / "gt_depths.npz", marker, "data")
    split = tmp / "test_files.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0002_sync 69 l\n2011_09_26/2011_09_26_drive_0002_sync 70 l\n"
    )
    (tmp / "kitti").mkdir()
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((2, 4, 4), np.float32), names=np.array(["a", "b"]))
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(pred),
            "--data",
            str(tmp / "kitti"),
            "--split",
            str(split),
            "--gt-depth",
            str(gt),
        ],
        mentions=[str(gt), "--allow-pickle"],
        absent=[marker],
    )


@row("eval-depth", "a generic --split naming '../outside'", "exit 2, 'escapes'")
def row_eval_depth_generic_split_escape(tmp, shared):
    data = copy_data(shared, tmp)
    (tmp / "outside").mkdir()
    split = tmp / "scenes.txt"
    split.write_text("va0\n../outside\n")
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(pred),
            "--data",
            str(data),
            "--protocol",
            "generic",
            "--split",
            str(split),
        ],
        mentions=["../outside", "escapes"],
    )


@row("eval-depth", "a binary generic --split file", "exit 2, names the list")
def row_eval_depth_generic_binary_split(tmp, shared):
    split = tmp / "scenes.txt"
    split.write_bytes(b"va0\n\xff\xfe\x81\n")
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    return Scenario(
        [
            "eval-depth",
            "--predictions",
            str(pred),
            "--data",
            str(shared["data"]),
            "--protocol",
            "generic",
            "--split",
            str(split),
        ],
        mentions=[str(split)],
    )


@row(
    "eval-depth", "a scene whose .complete marker holds binary junk", "exit 0, the marker's count is ignored"
)
def row_eval_depth_binary_complete_marker(tmp, shared):
    data = copy_data(shared, tmp)
    (data / "va0" / ".complete").write_bytes(b"\xff\xfe\x00\x81")
    pred = tmp / "p.npz"
    names = np.array([f"va0/{i:06d}" for i in range(6)])
    np.savez(pred, depth=np.full((6, 40, 80), 10.0, np.float32), names=names)

    def check(out, err):
        assert "6 images" in out

    return Scenario(
        ["eval-depth", "--predictions", str(pred), "--data", str(data), "--protocol", "generic"],
        code=0,
        check=check,
    )


@row("eval-depth", "--protocol kitti without --split", "exit 2, asks for --split")
def row_eval_depth_kitti_without_split(tmp, shared):
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    return Scenario(["eval-depth", "--predictions", str(pred), "--data", str(tmp)], mentions=["--split"])


@row("eval-depth", "--protocol make3d on a folder without Test134", "exit 2, the expected layout")
def row_eval_depth_make3d_missing(tmp, shared):
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    return Scenario(
        ["eval-depth", "--predictions", str(pred), "--data", str(tmp), "--protocol", "make3d"],
        mentions=[str(tmp / "Test134")],
    )


@row("eval-depth", "a Make3D depth .mat that is damaged", "exit 2, names the .mat")
def row_eval_depth_make3d_corrupt_mat(tmp, shared):
    from tests.fixtures_datasets import make_make3d

    root = make_make3d(tmp / "m3d", ["a", "b"])
    bad = sorted((root / "Gridlaserdata").glob("*.mat"))[0]
    truncate(bad, 0.3)
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((2, 8, 16), np.float32), names=np.array(["a", "b"]))
    return Scenario(
        ["eval-depth", "--predictions", str(pred), "--data", str(root), "--protocol", "make3d"],
        mentions=[str(bad)],
    )


@row("eval-depth", "--checkpoint a malicious .pt file", "exit 2, 'not a checkpoint'; payload not run")
def row_eval_depth_checkpoint_malicious_pt(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        ["eval-depth", "--checkpoint", str(evil), "--data", str(shared["data"]), "--protocol", "generic"],
        mentions=[str(evil)],
        absent=[marker],
    )


@row("eval-depth", "--checkpoint of another architecture (tensors renamed)", "exit 2, lists the mismatch")
def row_eval_depth_checkpoint_missing_tensors(tmp, shared):
    from safetensors.torch import save_file

    from mgdepth import checkpoint as ckpt

    tensors, metadata = ckpt.read_weights(shared["checkpoint"])
    renamed = {
        (k.replace("depth.", "depth.old_", 1) if k.startswith("depth.") else k): v for k, v in tensors.items()
    }
    path = tmp / "other.safetensors"
    save_file(renamed, str(path), metadata=metadata)
    return Scenario(
        ["eval-depth", "--checkpoint", str(path), "--data", str(shared["data"]), "--protocol", "generic"],
        mentions=[str(path), "missing", "unexpected", "depth.old_"],
    )


# ---------------------------------------------------------------- prediction files: their structure

VA0 = np.array([f"va0/{i:06d}" for i in range(6)])  # the generic test set of the shared dataset


def _npz(tmp, name: str = "p.npz", **members) -> Path:
    """A predictions file (written through a handle: np.savez would add .npz to any other name)."""
    members = {"depth": np.full((6, 40, 80), 10.0, np.float32), "names": VA0, **members}
    path = tmp / name
    with open(path, "wb") as f:
        np.savez(f, **members)
    return path


def _npy(tmp, name: str, maps: np.ndarray) -> Path:
    path = tmp / name
    with open(path, "wb") as f:
        np.save(f, maps)
    return path


def _predictions_row(tmp, shared, pred: Path, *mentions: str, hold: str | None = None, refuse=()) -> Scenario:
    """eval-depth --predictions PRED on the shared generic test set: exit 2 naming PRED and ``mentions``,
    none of ``refuse`` (the old, misleading diagnoses) in the message, --json untouched."""
    out = _json_out(tmp)

    def check(stdout, stderr):
        for text in refuse:
            assert text not in stderr, f"{text!r} still in:\n{stderr}"

    extra = ["--predictions-hold", hold] if hold else []
    argv = ["eval-depth", "--predictions", str(pred), *extra, "--data", str(shared["data"]), "--protocol",
            "generic", "--json", str(out)]  # fmt: skip
    return Scenario(argv, mentions=[str(pred), *mentions], protected=[out], check=check)


def _hw(last: list) -> np.ndarray:
    return np.array([[40, 80]] * 5 + [last], dtype=np.asarray(last).dtype)


@row("eval-depth", "--predictions whose 'hw' holds a negative height (-1x80)",
     "exit 2, names 'hw', the map and the allowed sizes (was: cropped silently, exit 0)")  # fmt: skip
def row_eval_depth_predictions_hw_negative(tmp, shared):
    pred = _npz(tmp, hw=_hw([-1, 80]).astype(np.int32))
    return _predictions_row(tmp, shared, pred, "'hw'", "-1x80", "va0/000005", "40x80")


@row("eval-depth", "--predictions whose 'hw' holds a zero height (0x80)",
     "exit 2, names 'hw' (was: blamed the depth's shape)")  # fmt: skip
def row_eval_depth_predictions_hw_zero(tmp, shared):
    pred = _npz(tmp, hw=_hw([0, 80]).astype(np.int32))
    return _predictions_row(tmp, shared, pred, "'hw'", "0x80", refuse=["2-D"])


@row("eval-depth", "--predictions whose 'hw' is larger than the stored maps (40x81 of 40x80)",
     "exit 2, names 'hw' and the maps' size")  # fmt: skip
def row_eval_depth_predictions_hw_above_the_maps(tmp, shared):
    pred = _npz(tmp, hw=_hw([40, 81]).astype(np.int32))
    return _predictions_row(tmp, shared, pred, "'hw'", "40x81")


@row("eval-depth", "--predictions whose 'hw' holds floats (39.7)", "exit 2, 'expected integers'")
def row_eval_depth_predictions_hw_float(tmp, shared):
    pred = _npz(tmp, hw=_hw([39.7, 80.0]))
    return _predictions_row(tmp, shared, pred, "'hw'", "float64", "integers")


@row("eval-depth", "--predictions whose 'depth' is a bool array",
     "exit 2, names the dtype (was: evaluated, perfect figures)")  # fmt: skip
def row_eval_depth_predictions_bool_depth(tmp, shared):
    pred = _npz(tmp, depth=np.ones((6, 40, 80), bool))
    return _predictions_row(tmp, shared, pred, "'depth'", "bool", "floating-point")


@row("eval-depth", "--predictions whose 'depth' maps hold no pixels (6x0x80)", "exit 2, names the shape")
def row_eval_depth_predictions_empty_maps(tmp, shared):
    pred = _npz(tmp, depth=np.ones((6, 0, 80), np.float32))
    return _predictions_row(tmp, shared, pred, "'depth'", "(6, 0, 80)")


@row("eval-depth", "--predictions whose 'names' are byte strings (numpy 'S')",
     "exit 0, decoded as UTF-8 (was: 'expected numbers')")  # fmt: skip
def row_eval_depth_predictions_byte_names(tmp, shared):
    pred = _npz(tmp, names=VA0.astype("S"))

    def check(stdout, stderr):
        assert "6 images" in stdout

    argv = ["eval-depth", "--predictions", str(pred), "--data", str(shared["data"]), "--protocol", "generic"]
    return Scenario(argv, code=0, check=check)


@row("eval-depth", "--predictions whose byte-string 'names' are not UTF-8", "exit 2, names the entry")
def row_eval_depth_predictions_names_not_utf8(tmp, shared):
    pred = _npz(tmp, names=np.array([b"\xff\xfe%d" % i for i in range(6)]))
    return _predictions_row(tmp, shared, pred, "'names' entry 0", "UTF-8", refuse=["expected numbers"])


@row("eval-depth", "an .npz of --save-predictions renamed .npy (with --predictions-hold depth)",
     "exit 2, 'an .npz archive', rename it (was: internal error)")  # fmt: skip
def row_eval_depth_npz_named_npy(tmp, shared):
    pred = _npz(tmp, "p.npy")
    return _predictions_row(tmp, shared, pred, ".npz archive", "rename", hold="depth")


@row("eval-depth", "a bare .npy array named .npz", "exit 2, rename it and pass --predictions-hold")
def row_eval_depth_npy_named_npz(tmp, shared):
    pred = _npy(tmp, "p.npz", np.full((6, 40, 80), 0.1, np.float32))
    return _predictions_row(tmp, shared, pred, "bare .npy", "--predictions-hold")


@row("eval-depth", "a disparity .npy holding a NaN (--predictions-hold disparity)",
     "exit 2, '1 NaN' (was: 'disparities <= 0')")  # fmt: skip
def row_eval_depth_nan_disparity(tmp, shared):
    maps = np.full((6, 40, 80), 0.1, np.float32)
    maps[2, 3, 3] = np.nan
    pred = _npy(tmp, "disps.npy", maps)
    return _predictions_row(tmp, shared, pred, "map 2", "1 NaN", hold="disparity", refuse=["<= 0"])


@row("eval-depth", "--predictions whose depth map holds Inf", "exit 2, names the file and the map")
def row_eval_depth_predictions_inf_depth(tmp, shared):
    depth = np.full((6, 40, 80), 10.0, np.float32)
    depth[4, 0, 0] = np.inf
    pred = _npz(tmp, depth=depth)
    return _predictions_row(tmp, shared, pred, "va0/000004", "1 infinite")


test_bad_input = class_test('', __name__)
