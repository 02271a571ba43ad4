"""Path-level rows of class ``silent`` (docs/reliability.md, "Paths between files and commands"): no silent
wrong results; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tests.fixtures_datasets import gradient_image
from tests.reliability.common import (
    CHECKPOINT_COMMANDS,
    POSE12,
    Scenario,
    _argv,
    _copy_checkpoint,
    _data_row,
    _tiff_row,
    _write_manifest,
    class_test,
    eval_pose_row,
    good_pose_lines,
    row,
    rows_of,
)


@row(
    "predict-depth",
    "a 32-bit float TIFF (values 0..1)",
    "exit 0, read as the image, not black",
    klass="silent",
)
def row_silent_float_tiff(tmp, shared):
    return _tiff_row(tmp, shared, gradient_image((40, 80), seed=1)[..., 0].astype(np.float32) / 255.0)


@row(
    "predict-depth",
    "a 32-bit integer TIFF (values up to 2**20)",
    "exit 0, read as the image, not white",
    klass="silent",
)
def row_silent_int32_tiff(tmp, shared):
    return _tiff_row(tmp, shared, gradient_image((40, 80), seed=1)[..., 0].astype(np.int32) * 4096)


@row(
    "predict-depth",
    "a checkpoint with NaN weights (manifest consistent)",
    "exit 2, 'NaN'; no depth written",
    klass="silent",
)
def row_silent_nan_weights(tmp, shared):
    from safetensors.torch import load_file, save_file

    from mgdepth.checkpoint import file_sha256, read_weights

    folder = _copy_checkpoint(shared, tmp / "ckpt")
    weights = folder / "model.safetensors"
    tensors, metadata = load_file(str(weights)), read_weights(folder)[1]
    key = next(k for k, t in tensors.items() if k.startswith("depth.") and t.is_floating_point())
    tensors[key] = torch.full_like(tensors[key], float("nan"))
    save_file(tensors, str(weights), metadata=metadata)
    _write_manifest(
        folder,
        lambda m: m["files"].update(
            {"model.safetensors": {"bytes": weights.stat().st_size, "sha256": file_sha256(weights)}}
        ),
    )
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["predict-depth"], tmp, shared, folder),
        mentions=["NaN", key],
        absent=[tmp / "pred"],
    )


@row("eval-pose", "a pose with a 1e308 translation", "exit 2, names file and line", klass="silent")
def row_silent_eval_pose_huge_translation(tmp, shared):
    text = good_pose_lines(5) + POSE12.format(z="1e308")
    scenario = eval_pose_row(tmp, text)
    scenario.mentions.append("line 6")
    return scenario


@row(
    "train",
    "train.txt listing one scene as x, ./x and x/",
    "exit 2, names the list and both lines",
    klass="silent",
)
def row_silent_train_scene_listed_three_ways(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "train.txt").write_text("tr0\n./tr0\ntr0/\ntr1\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "twice")


@row("eval-depth", "a generic --split listing va0 and ./va0", "exit 2, names the list", klass="silent")
def row_silent_eval_depth_scene_listed_twice(tmp, shared):
    split = tmp / "scenes.txt"
    split.write_text("va0\n./va0\n")
    pred = tmp / "p.npz"
    np.savez(
        pred, depth=np.ones((12, 40, 80), np.float32), names=np.array([f"va0/{i:06d}" for i in range(12)])
    )
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(shared["data"]),
        "--protocol",
        "generic",
        "--split",
        str(split),
    ]
    return Scenario(argv, mentions=[str(split), "twice"])


test_no_silent_wrong_results = class_test('silent', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('silent', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
