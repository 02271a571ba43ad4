"""`mgdepth eval-depth` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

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


test_bad_input = class_test('', __name__)
