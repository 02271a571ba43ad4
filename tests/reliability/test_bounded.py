"""Path-level rows of class ``bounded`` (docs/reliability.md, "Paths between files and commands"): user
values cannot allocate without bound; each row runs through the real CLI
(tests.reliability.common.run_row)."""

from __future__ import annotations

import numpy as np

from tests.reliability.common import (
    Scenario,
    _image_inputs,
    _npy_header_claiming,
    class_test,
    copy_data,
    row,
    train_args,
)


@row(
    "train",
    "height=100032 (a multiple of 32 above the limit)",
    "exit 2, names the key and the limit",
    klass="bounded",
)
def row_bounded_train_height(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "height=100032"),
        mentions=["height", "4096"],
        absent=[tmp / "run"],
    )


@row("train", "batch_size=100000", "exit 2, names the key and the limit", klass="bounded")
def row_bounded_train_batch_size(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "batch_size=100000"),
        mentions=["batch_size", "1024"],
        absent=[tmp / "run"],
    )


@row("predict-depth", "--batch-size 1000000000", "exit 2, names the option and the limit", klass="bounded")
def row_bounded_predict_depth_batch_size(tmp, shared):
    argv = [
        "predict-depth",
        str(_image_inputs(tmp)),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(tmp / "pred"),
        "--batch-size",
        "1000000000",
    ]
    return Scenario(argv, mentions=["--batch-size", "1024"], absent=[tmp / "pred"])


@row(
    "export", "--height 1000000 (a multiple of 32)", "exit 2, names the option and the limit", klass="bounded"
)
def row_bounded_export_height(tmp, shared):
    argv = [
        "export",
        "--checkpoint",
        str(shared["run"]),
        "--format",
        "onnx",
        "--height",
        "1000000",
        "--out",
        str(tmp / "exported"),
    ]
    return Scenario(argv, mentions=["--height", "4096"], absent=[tmp / "exported"])


@row("prepare world", "--height 100000", "exit 2, names the option and the limit", klass="bounded")
def row_bounded_world_height(tmp, shared):
    argv = ["prepare", "world", "--out", str(tmp / "w"), "--height", "100000", "--no-progress"]
    return Scenario(argv, mentions=["--height", "4096"], absent=[tmp / "w"])


@row(
    "train",
    "a YAML alias bomb as a config value",
    "exit 2 within seconds; the message stays short",
    klass="bounded",
)
def row_bounded_train_config_alias_bomb(tmp, shared):
    # 10**9 leaves through 9 levels of anchors: its repr alone took 27 s before values were cut short.
    levels = ["&a0 [" + ", ".join(["x"] * 10) + "]"]
    levels += [f"&a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    bomb = tmp / "bomb.yaml"
    bomb.write_text("lr: [" + ", ".join(levels) + "]\n")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(bomb)

    def check(stdout, stderr):
        assert len(stderr) < 2000, f"the message echoes the bomb: {len(stderr)} characters"

    return Scenario(argv, mentions=[str(bomb)], alarm=30, check=check, absent=[tmp / "run"])


@row(
    "eval-depth",
    "a depth .npy whose header claims 100000x100000 floats",
    "exit 2, names the file",
    klass="bounded",
)
def row_bounded_eval_depth_npy_header(tmp, shared):
    data = copy_data(shared, tmp)
    bad = _npy_header_claiming(data / "va0" / "depth" / "000000.npy", (100_000, 100_000))
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((6, 40, 80), np.float32), names=np.array([f"va0/{i:06d}" for i in range(6)]))
    argv = ["eval-depth", "--predictions", str(pred), "--data", str(data), "--protocol", "generic"]
    return Scenario(argv, mentions=[str(bad), "claims"], alarm=60)


@row(
    "eval-depth",
    "--predictions whose depth member claims 10**6 x 10**6 floats",
    "exit 2, names the file",
    klass="bounded",
)
def row_bounded_eval_depth_predictions_header(tmp, shared):
    import zipfile

    pred = tmp / "p.npz"
    fake = _npy_header_claiming(tmp / "depth.npy", (1_000_000, 1000, 1000))
    with zipfile.ZipFile(pred, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.write(fake, "depth.npy")
    argv = ["eval-depth", "--predictions", str(pred), "--data", str(shared["data"]), "--protocol", "generic"]
    return Scenario(argv, mentions=[str(pred)], alarm=60)


test_user_values_are_bounded = class_test('bounded', __name__)
