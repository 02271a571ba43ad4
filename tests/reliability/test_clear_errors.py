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
    copy_run,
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


# ---------------------------------------------------------------- messages that misled (issue 36, class 6)


def _tiny_video(path: Path) -> Path:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    with imageio.get_writer(path, fps=10, codec="libx264", quality=9, macro_block_size=16) as writer:
        for _ in range(4):
            writer.append_data(rng.integers(0, 256, (32, 48, 3), dtype=np.uint8))
    return path


def _cut_video(tmp: Path) -> Path:
    """A video cut off before its index (moov atom): a recording whose camera lost power."""
    video = _tiny_video(tmp / "cut.mp4")
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    return video


def _no_banner(stdout: str, stderr: str) -> None:
    for banner in ("ffmpeg version", "configuration:", "libavcodec", "=== stderr ===", "Input #0"):
        assert banner not in stderr, f"ffmpeg's banner ({banner!r}) in:\n{stderr}"
    assert "moov atom not found" in stderr  # the one line of ffmpeg that names the cause
    assert len(stderr.strip().splitlines()) == 1, stderr


def _env(**values: str):
    """A context manager: environment variables set around the command."""
    import contextlib
    import os

    @contextlib.contextmanager
    def hold():
        old = {k: os.environ.get(k) for k in values}
        os.environ.update(values)
        try:
            yield
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    return hold


def _slow_ffmpeg(tmp: Path, seconds: float) -> str:
    """An ffmpeg that answers only after ``seconds`` (a machine busy with other work)."""
    import imageio_ffmpeg

    script = tmp / "slow-ffmpeg"
    script.write_text(f"#!/bin/sh\nsleep {seconds}\nexec '{imageio_ffmpeg.get_ffmpeg_exe()}' \"$@\"\n")
    script.chmod(0o755)
    return str(script)


def _video_args(video: Path, out: Path) -> list[str]:
    return ["prepare", "video", str(video), "--hfov", "60", "--out", str(out), "--height", "32", "--width",
            "64", "--static-threshold", "0", "--no-progress"]  # fmt: skip


@row("prepare video", "a video cut before its index (moov atom)",
     "exit 2, the one ffmpeg line naming the cause, no banner (was: 19-28 lines of it)",
     klass="clear-errors")  # fmt: skip
def row_clear_video_ffmpeg_cause_only(tmp, shared):
    video = _cut_video(tmp)
    out = tmp / "prep"
    return Scenario(_video_args(video, out), mentions=[str(video), "interrupted"], check=_no_banner,
                    absent=[out / "cut"])  # fmt: skip


@row("predict-depth", "a video cut before its index (moov atom) among the inputs",
     "exit 2, the one ffmpeg line naming the cause, no banner", klass="clear-errors")  # fmt: skip
def row_clear_predict_depth_video_ffmpeg_cause_only(tmp, shared):
    video = _cut_video(tmp)
    argv = ["predict-depth", str(video), "--checkpoint", str(shared["checkpoint"]), "--out",
            str(tmp / "pred"), "--no-progress"]  # fmt: skip
    return Scenario(argv, mentions=[str(video)], check=_no_banner)


@row("prepare video", "a valid video while ffmpeg takes 3 s to answer and MGDEPTH_FFMPEG_TIMEOUT=1",
     "exit 2, 'ffmpeg did not answer in 1 s', the video not called invalid",
     klass="clear-errors")  # fmt: skip
def row_clear_video_ffmpeg_slow_to_answer(tmp, shared):
    video = _tiny_video(tmp / "drive.mp4")
    out = tmp / "prep"

    def check(stdout, stderr):
        assert "valid" not in stderr and "cannot read" not in stderr, stderr

    return Scenario(
        _video_args(video, out),
        mentions=[str(video), "did not answer in 1 s", "MGDEPTH_FFMPEG_TIMEOUT"],
        check=check,
        hold=_env(IMAGEIO_FFMPEG_EXE=_slow_ffmpeg(tmp, 3), MGDEPTH_FFMPEG_TIMEOUT="1"),
        absent=[out / "drive"],
        alarm=60,
    )


@row("prepare video", "a valid video while ffmpeg takes 1 s to answer", "exit 0, the scene written",
     klass="clear-errors")  # fmt: skip
def row_clear_video_ffmpeg_slow_but_in_time(tmp, shared):
    video = _tiny_video(tmp / "drive.mp4")
    out = tmp / "prep"

    def check(stdout, stderr):
        assert len(list((out / "drive").glob("*.png"))) == 4

    return Scenario(_video_args(video, out), code=0, check=check,
                    hold=_env(IMAGEIO_FFMPEG_EXE=_slow_ffmpeg(tmp, 1)), alarm=60)  # fmt: skip


@row("prepare video",
     "a valid video while ffmpeg takes 11 s to answer (over imageio-ffmpeg's fixed 10 s probe)",
     "exit 0, the scene written (was: 'is it a valid video?')", slow=True, klass="clear-errors")  # fmt: skip
def row_clear_video_ffmpeg_slower_than_imageio_probe(tmp, shared):
    scenario = row_clear_video_ffmpeg_slow_but_in_time(tmp, shared)
    scenario.hold = _env(IMAGEIO_FFMPEG_EXE=_slow_ffmpeg(tmp, 11))
    return scenario


def _poses(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


KITTI_LINE = "1 0 0 0 0 1 0 0 0 0 1 {z}"


@row("eval-pose", "--pred a TUM file against a KITTI --gt (formats detected from the columns)",
     "exit 2, names both files and formats (was: 'has no frame indices')", klass="clear-errors")  # fmt: skip
def row_clear_eval_pose_tum_against_kitti(tmp, shared):
    gt = _poses(tmp / "gt.txt", [KITTI_LINE.format(z=i) for i in range(6)])
    pred = _poses(tmp / "pred.txt", [f"{i} 0 0 {i} 0 0 0 1" for i in range(5)])
    return Scenario(["eval-pose", "--pred", str(pred), "--gt", str(gt)],
                    mentions=[str(pred), str(gt), "TUM", "KITTI"])  # fmt: skip


@row("eval-pose", "a TUM file read with --format kitti", "exit 2, names the file and says it is TUM",
     klass="clear-errors")  # fmt: skip
def row_clear_eval_pose_tum_read_as_kitti(tmp, shared):
    gt = _poses(tmp / "gt.txt", [f"{i} 0 0 {i} 0 0 0 1" for i in range(6)])
    pred = _poses(tmp / "pred.txt", [f"{i} 0 0 {i} 0 0 0 1" for i in range(6)])
    return Scenario(["eval-pose", "--pred", str(pred), "--gt", str(gt), "--format", "kitti"],
                    mentions=[str(gt), "line 1", "TUM", "--format tum"])  # fmt: skip


@row("eval-pose", "a 13-column KITTI file whose frame index is 1e19",
     "exit 2, names file, line and value; no numpy warning, no -9223372036854775808",
     klass="clear-errors")  # fmt: skip
def row_clear_eval_pose_frame_index_1e19(tmp, shared):
    import contextlib
    import warnings

    gt = _poses(tmp / "gt.txt", [KITTI_LINE.format(z=i) for i in range(6)])
    lines = [f"{i} " + KITTI_LINE.format(z=i) for i in (0, 1)] + ["1e19 " + KITTI_LINE.format(z=2)]
    pred = _poses(tmp / "pred.txt", lines)
    caught: list = []

    @contextlib.contextmanager
    def record():
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            yield
        caught.extend(seen)

    def check(stdout, stderr):
        assert not caught, [str(w.message) for w in caught]
        assert "-9223372036854775808" not in stderr

    return Scenario(["eval-pose", "--pred", str(pred), "--gt", str(gt)],
                    mentions=[str(pred), "line 3", "1e+19"], check=check, hold=record)  # fmt: skip


def _damaged_last(tmp: Path, shared: dict, key: str) -> Path:
    import json

    run = copy_run(shared, tmp)
    path = run / "checkpoints" / "last" / "manifest.json"
    manifest = json.loads(path.read_text())
    if key == "step":
        manifest["step"] = "STEP"
    else:
        manifest["files"]["model.safetensors"]["bytes"] = "STEP"
    path.write_text(json.dumps(manifest).replace('"STEP"', "1e999"))
    return run


@row("predict-depth", "--checkpoint RUN whose last manifest holds a file size of 1e999",
     "exit 2, names last's manifest (was: 'no checkpoint found')", klass="clear-errors")  # fmt: skip
def row_clear_predict_depth_run_last_manifest_1e999(tmp, shared):
    run = _damaged_last(tmp, shared, "bytes")
    images = frames_folder(tmp, n=1)
    argv = ["predict-depth", str(images), "--checkpoint", str(run), "--out", str(tmp / "pred"),
            "--no-progress"]  # fmt: skip

    def check(stdout, stderr):
        assert "no checkpoint found" not in stderr

    return Scenario(argv, mentions=[str(run / "checkpoints" / "last"), "1e999"], check=check,
                    absent=[tmp / "pred"])  # fmt: skip


@row("eval-depth", "--checkpoint RUN whose last manifest holds step 1e999",
     "exit 2, names last's manifest (was: 'no checkpoint found')", klass="clear-errors")  # fmt: skip
def row_clear_eval_depth_run_last_step_1e999(tmp, shared):
    run = _damaged_last(tmp, shared, "step")
    argv = ["eval-depth", "--checkpoint", str(run), "--data", str(shared["data"]), "--protocol", "generic"]
    return Scenario(argv, mentions=[str(run / "checkpoints" / "last")])


@row("predict-trajectory", "--format tum --times whose stamps are all equal",
     "exit 2, names the file and line 2 (was: a TUM file with one timestamp)",
     klass="clear-errors")  # fmt: skip
def row_clear_predict_trajectory_equal_times(tmp, shared):
    times = sentinel(tmp / "times.txt", "0.5\n" * 6)
    out = tmp / "traj.txt"
    argv = ["predict-trajectory", str(shared["data"] / "tr0"), "--checkpoint", str(shared["checkpoint"]),
            "--out", str(out), "--format", "tum", "--times", str(times), "--no-progress"]  # fmt: skip
    return Scenario(argv, mentions=[str(times), "line 2", "repeats"], absent=[out])


test_bad_paths_and_values_are_clear_errors = class_test('clear-errors', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('clear-errors', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
