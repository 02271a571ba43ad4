"""`mgdepth predict-depth` against bad input: its rows of the bad-input table in docs/reliability.md, each
run through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.fixtures_datasets import gradient_image, write_png
from tests.reliability.common import (
    Scenario,
    _image_inputs,
    class_test,
    convert_frames,
    evil_pt,
    huge_png,
    row,
    sentinel,
    truncate,
)


@row("predict-depth", "--checkpoint a malicious .pt file", "exit 2; payload not run; --out untouched")
def row_predict_depth_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    out = tmp / "pred"
    sentinel(out / "im0_depth.png", "previous")
    return Scenario(
        [
            "predict-depth",
            str(_image_inputs(tmp)),
            "--checkpoint",
            str(evil),
            "--out",
            str(out),
            "--no-progress",
        ],
        mentions=[str(evil)],
        protected=[out],
        absent=[marker],
    )


@row("predict-depth", "an input that does not exist", "exit 2, names the input")
def row_predict_depth_missing_input(tmp, shared):
    return Scenario(
        [
            "predict-depth",
            str(tmp / "nope.png"),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "pred"),
        ],
        mentions=[str(tmp / "nope.png")],
        absent=[tmp / "pred"],
    )


@row("predict-depth", "an empty folder", "exit 2, names the folder")
def row_predict_depth_empty_folder(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        ["predict-depth", str(tmp / "empty"), "--checkpoint", str(shared["run"]), "--out", str(tmp / "pred")],
        mentions=[str(tmp / "empty")],
        absent=[tmp / "pred"],
    )


@row("predict-depth", "a truncated image", "exit 2, names the image")
def row_predict_depth_truncated_image(tmp, shared):
    folder = _image_inputs(tmp)
    bad = truncate(folder / "im1.png")
    return Scenario(
        [
            "predict-depth",
            str(folder),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "pred"),
            "--no-progress",
        ],
        mentions=[str(bad)],
    )


@row("predict-depth", "an image whose header claims 30000x30000", "exit 2, names the image, 'resize'")
def row_predict_depth_huge_header(tmp, shared):
    bad = huge_png(tmp / "huge.png")
    return Scenario(
        [
            "predict-depth",
            str(bad),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "pred"),
            "--no-progress",
        ],
        mentions=[str(bad), "resize"],
    )


@row("predict-depth", "greyscale, RGBA, 16-bit and palette images", "exit 0, one depth map each")
def row_predict_depth_grey_rgba_16bit(tmp, shared):
    folder = tmp / "images"
    paths = [write_png(folder / f"im{i}.png", gradient_image((40, 80), seed=i)) for i in range(4)]
    convert_frames(paths)
    out = tmp / "pred"

    def check(stdout, stderr):
        assert sorted(p.name for p in out.rglob("*_depth.png")) == [f"im{i}_depth.png" for i in range(4)]

    return Scenario(
        [
            "predict-depth",
            str(folder),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(out),
            "--no-progress",
        ],
        code=0,
        check=check,
    )


@row("predict-depth", "--out is an existing file", "exit 2, the file unchanged")
def row_predict_depth_out_is_a_file(tmp, shared):
    out = sentinel(tmp / "pred")
    return Scenario(
        ["predict-depth", str(_image_inputs(tmp)), "--checkpoint", str(shared["run"]), "--out", str(out)],
        mentions=[str(out)],
        protected=[out],
    )


test_bad_input = class_test('', __name__)
