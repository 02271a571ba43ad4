"""The bad-input table of docs/reliability.md: its rows, their runner and the bad inputs they build.

Every CLI command is driven against every relevant kind of bad input through ``mgdepth.cli.main``,
exactly as a user would. Each ``@row`` is one row of the table and one test id; the rows live in one
file per command (``test_<command>.py``, the bad-input table) and one per path-level class
(``test_<class>.py``). A failing row must give exit status 2, one paragraph ``mgdepth CMD: error: ...``
that names the file (``mentions``) and says what to do, no traceback, and must leave every ``protected``
file or folder byte-identical (outputs that existed are not overwritten) and every ``absent`` path
uncreated (a payload's marker file, outputs). Rows with ``code=0`` are inputs that must WORK
(greyscale, RGBA, palette and 16-bit images are converted).

Bad inputs that other test files already drive through the CLI are listed in docs/reliability.md with
their test ids and not repeated here.
"""

from __future__ import annotations

import importlib
import json
import re
import shutil
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from mgdepth.cli import main
from tests.fixtures_datasets import (
    gradient_image,
    make_cityscapes,
    make_kitti_drive,
    make_kitti_odom,
    write_kitti_poses,
    write_png,
    write_synthetic_raw_calib,
)

REPO = Path(__file__).resolve().parents[2]


SHARED = REPO.parent / "shared"


DOCS = REPO / "docs" / "reliability.md"


# What the message must offer: an instruction, or at least what was expected instead.
HINT = re.compile(
    r"\b(rerun|re-extract|extract|use|pass|fix|give|check|prepare|delete|remove|resize|regenerate|choose|"
    r"set|lower|start|train|download|free|point|sort|write|add|drop|see|continue|rename|move|create|"
    r"must|expected|expects?|needs?|only|report|refus\w*|did you mean)\b",
    re.IGNORECASE,
)


@dataclass
class Scenario:
    argv: list[str]
    code: int = 2
    mentions: list[str] = field(default_factory=list)  # text the message must contain (file paths, keys)
    protected: list[Path] = field(default_factory=list)  # must be byte-identical afterwards
    absent: list[Path] = field(default_factory=list)  # must not exist afterwards
    check: Callable[[str, str], None] | None = None  # (stdout, stderr) of a row that must work
    hold: Callable[[], object] | None = None  # a context manager held around the command (a lock)
    alarm: int = 0  # seconds after which a hang fails the row instead of blocking the suite


@dataclass
class Row:
    id: str
    command: str
    bad_input: str
    outcome: str
    build: Callable[[Path, dict], Scenario]
    slow: bool = False
    klass: str = ""  # the class of docs/reliability.md's path-level tables; "" = the bad-input table
    module: str = ""  # the test module whose table holds the row


ROWS: list[Row] = []


def row(
    command: str,
    bad_input: str,
    outcome: str = "exit 2, names the file",
    slow: bool = False,
    klass: str = "",
):
    def register(fn: Callable[[Path, dict], Scenario]) -> Callable[[Path, dict], Scenario]:
        ROWS.append(
            Row(
                fn.__name__.removeprefix("row_").replace("_", "-"),
                command,
                bad_input,
                outcome,
                fn,
                slow,
                klass,
                fn.__module__,
            )
        )
        return fn

    return register


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def huge_png(path: Path, width: int = 30000, height: int = 30000) -> Path:
    """A valid PNG header claiming ``width`` x ``height`` with almost no data (a decompression bomb)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + _chunk(b"IEND", b"")
    )
    return path


def truncate(path: Path, keep: float = 0.5) -> Path:
    """Cut a file (an image) short: its header stays readable, its pixels do not."""
    data = path.read_bytes()
    path.write_bytes(data[: max(60, int(len(data) * keep))])
    return path


def save_mode(path: Path, rgb: np.ndarray, mode: str) -> Path:
    """Save ``rgb`` as greyscale (L), RGBA, palette (P) or 16-bit greyscale (I;16) -- all must be read."""
    img = Image.fromarray(rgb)
    if mode == "I;16":
        grey = np.asarray(img.convert("L"), dtype=np.uint16) * 257
        img = Image.fromarray(grey)
    else:
        img = img.convert(mode)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path


def convert_frames(paths: list[Path], modes=("L", "RGBA", "I;16", "P")) -> None:
    for i, path in enumerate(paths):
        rgb = np.asarray(Image.open(path).convert("RGB"))
        save_mode(path, rgb, modes[i % len(modes)])


class Payload:
    """Unpickling this creates ``marker``: the shape of a malicious pickle."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def evil_pt(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"format": "mgdepth-checkpoint", "progress": Payload(marker), "state_dict": Payload(marker)}, path
    )
    return path


def evil_npz(path: Path, marker: Path, key: str) -> Path:
    np.savez(path, **{key: np.array([Payload(marker), Payload(marker)], dtype=object)})
    return path


def sentinel(path: Path, text: str = "keep me\n") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def snapshot(paths: list[Path]) -> dict[str, bytes | None]:
    out: dict[str, bytes | None] = {}
    for path in paths:
        if path.is_dir():
            for f in sorted(path.rglob("*")):
                out[str(f)] = f.read_bytes() if f.is_file() else None
        else:
            out[str(path)] = path.read_bytes() if path.exists() else None
    return out


def copy_data(shared: dict, tmp: Path) -> Path:
    return Path(shutil.copytree(shared["data"], tmp / "data"))


def copy_run(shared: dict, tmp: Path) -> Path:
    return Path(shutil.copytree(shared["run"], tmp / "run"))


def frames_folder(tmp: Path, n: int = 4, hw: tuple[int, int] = (40, 80)) -> Path:
    folder = tmp / "frames"
    for i in range(n):
        write_png(folder / f"{i:03d}.png", gradient_image(hw, seed=3 * i))
    return folder


TINY_TRAIN = [
    "height=32",
    "width=64",
    "batch_size=2",
    "num_workers=0",
    "num_scales=1",
    "disc_base_channels=8",
    "val_batches=0",
    "log_every=1",
    "image_log_every=0",
    "device=cpu",
    "deterministic=true",
]


def train_args(data: Path, out: Path, *extra: str) -> list[str]:
    return [
        "train",
        "--config",
        "cpu-small",
        "--data",
        str(data),
        "--out",
        str(out),
        "--no-progress",
        *TINY_TRAIN,
        *extra,
    ]


def pose_file(path: Path, n: int = 6) -> Path:
    from mgdepth.poses import write_kitti_poses as write

    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n, dtype=np.float64)
    write(path, poses)
    return path


def eval_pose_row(tmp: Path, pred_text: str | bytes) -> Scenario:
    gt = pose_file(tmp / "gt.txt")
    pred = tmp / "pred.txt"
    pred.write_bytes(pred_text if isinstance(pred_text, bytes) else pred_text.encode())
    out = sentinel(tmp / "out.json", "{}\n")
    return Scenario(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(out)],
        mentions=[str(pred)],
        protected=[out],
    )


POSE12 = "1 0 0 0 0 1 0 0 0 0 1 {z}\n"


def good_pose_lines(n: int = 6) -> str:
    return "".join(POSE12.format(z=i) for i in range(n))


def _video_mode_row(tmp: Path, mode: str) -> Scenario:
    folder = frames_folder(tmp)
    convert_frames(sorted(folder.iterdir()), modes=(mode,))
    out = tmp / "prep"

    def check(stdout, stderr):
        from mgdepth.io import read_image

        frames = sorted((out / "frames").glob("*.png"))
        assert len(frames) == 4 and all(read_image(f).shape == (32, 64, 3) for f in frames)

    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--hfov",
            "60",
            "--out",
            str(out),
            "--height",
            "32",
            "--width",
            "64",
            "--static-threshold",
            "0",
            "--no-progress",
        ],
        code=0,
        check=check,
    )


RAW_HW = (30, 100)


DRIVE = "2011_09_28_drive_0001_sync"


def raw_tree(tmp: Path) -> Path:
    root = tmp / "raw"
    write_synthetic_raw_calib(root / "2011_09_28", RAW_HW)
    make_kitti_drive(root, DRIVE, 4, RAW_HW, cams=(2,))
    return root


def raw_args(root: Path, out: Path) -> list[str]:
    return [
        "prepare",
        "kitti-raw",
        "--raw",
        str(root),
        "--out",
        str(out),
        "--cam",
        "02",
        "--height",
        "16",
        "--width",
        "48",
    ]


def _edit_calib(root: Path, key: str, edit: Callable[[list[str]], list[str]]) -> Path:
    path = root / "2011_09_28" / "calib_cam_to_cam.txt"
    lines = []
    for line in path.read_text().splitlines():
        if line.startswith(f"{key}:"):
            line = f"{key}: " + " ".join(edit(line.split(":", 1)[1].split()))
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")
    return path


ODOM_HW = (20, 60)


def odom_tree(tmp: Path, frames: int = 4) -> Path:
    root = make_kitti_odom(tmp / "odom", {"00": frames}, ODOM_HW)
    from tests.fixtures_datasets import kitti_poses

    write_kitti_poses(tmp / "poses" / "00.txt", kitti_poses(frames))
    return root


def odom_args(root: Path, tmp: Path, *extra: str) -> list[str]:
    return [
        "prepare",
        "kitti-odom",
        "--odom",
        str(root),
        "--out",
        str(tmp / "out"),
        "--sequences",
        "00",
        "--height",
        "16",
        "--width",
        "48",
        *extra,
    ]


def _edit_pose_file(path: Path, line: int, edit: Callable[[list[str]], list[str]]) -> Path:
    lines = path.read_text().splitlines()
    lines[line] = " ".join(edit(lines[line].split()))
    path.write_text("\n".join(lines) + "\n")
    return path


def gt_args(tmp: Path, split_text: str | bytes) -> Scenario:
    root = tmp / "raw"
    write_synthetic_raw_calib(root / "2011_09_26", RAW_HW)
    split = tmp / "split.txt"
    split.write_bytes(split_text if isinstance(split_text, bytes) else split_text.encode())
    out = sentinel(tmp / "gt_depths.npz", "previous ground truth")
    return Scenario(
        ["prepare", "kitti-gt-depth", "--raw", str(root), "--split", str(split), "--out", str(out)],
        mentions=[str(split)],
        protected=[out],
    )


CS_HW = (32, 64)


def cs_tree(tmp: Path) -> Path:
    return make_cityscapes(tmp / "cs", [("aachen", "000000", 0, 4)], CS_HW)


def cs_args(tmp: Path, root: Path) -> list[str]:
    return [
        "prepare",
        "cityscapes",
        "--root",
        str(root),
        "--out",
        str(tmp / "out"),
        "--height",
        "16",
        "--width",
        "32",
    ]


def _camera_file(root: Path) -> Path:
    return next((root / "camera" / "train" / "aachen").glob("*_camera.json"))


def _config_row(tmp: Path, shared: dict, name: str, text: str, *mentions: str) -> Scenario:
    config = tmp / name
    config.write_text(text)
    return Scenario(
        ["train", "--config", str(config), "--data", str(shared["data"]), "--out", str(tmp / "run")],
        mentions=[str(config), *mentions],
        absent=[tmp / "run"],
    )


def _data_row(tmp: Path, shared: dict, edit: Callable[[Path], Path | str], *mentions: str) -> Scenario:
    data = copy_data(shared, tmp)
    named = edit(data)
    run = tmp / "run"
    return Scenario(
        train_args(data, run, "max_steps=1"),
        mentions=[str(named), *mentions],
        absent=[run / "run.json", run / "checkpoints"],
    )


def _truncated_training(tmp: Path, shared: dict, workers: int) -> Scenario:
    data = copy_data(shared, tmp)
    for scene in ("tr0", "tr1"):  # every 3-frame snippet holds frame 2 or 3
        for i in (2, 3):
            truncate(data / scene / f"{i:06d}.png")
    run = tmp / "run"
    return Scenario(
        train_args(data, run, "max_steps=1", f"num_workers={workers}"),
        mentions=[str(data / "tr"), "corrupt or truncated"],
        absent=[run / "checkpoints" / "last"],
    )


def _rewrite_manifest(folder: Path, name: str) -> None:
    from mgdepth import checkpoint as ckpt

    manifest = json.loads((folder / ckpt.MANIFEST_FILE).read_text())
    file = folder / name
    manifest["files"][name] = {"bytes": file.stat().st_size, "sha256": ckpt.file_sha256(file)}
    (folder / ckpt.MANIFEST_FILE).write_text(json.dumps(manifest))


def _json_out(tmp: Path) -> Path:
    return sentinel(tmp / "metrics.json", "{}\n")


def _image_inputs(tmp: Path) -> Path:
    folder = tmp / "images"
    for i in range(3):
        write_png(folder / f"im{i}.png", gradient_image((40, 80), seed=i))
    return folder


CHECKPOINT_COMMANDS = {
    # command -> argv with CKPT in place of the checkpoint (outputs under TMP)
    "demo": ["demo", "--checkpoint", "CKPT", "--out", "TMP/demo", "--minutes", "0", "--no-progress"],
    "eval-depth": [
        "eval-depth",
        "--checkpoint",
        "CKPT",
        "--data",
        "DATA",
        "--protocol",
        "generic",
        "--json",
        "TMP/e.json",
    ],
    "predict-depth": [
        "predict-depth",
        "IMAGES",
        "--checkpoint",
        "CKPT",
        "--out",
        "TMP/pred",
        "--no-progress",
    ],
    "predict-trajectory": [
        "predict-trajectory",
        "DATA/tr0",
        "--checkpoint",
        "CKPT",
        "--out",
        "TMP/traj.txt",
        "--no-progress",
    ],
    "export": ["export", "--checkpoint", "CKPT", "--format", "onnx", "--out", "TMP/exported"],
    "report": ["report", "RUN", "--checkpoint", "CKPT", "--out", "TMP/r.html", "--no-progress"],
    "train": [
        "train",
        "--config",
        "cpu-small",
        "--data",
        "DATA",
        "--out",
        "TMP/run2",
        "--init-from",
        "CKPT",
        "--no-progress",
        *TINY_TRAIN,
        "max_steps=1",
    ],
}


def _argv(template: list[str], tmp: Path, shared: dict, ckpt: Path) -> list[str]:
    images = _image_inputs(tmp) if "IMAGES" in template else None
    subs = {"CKPT": str(ckpt), "DATA": str(shared["data"]), "RUN": str(shared["run"]), "IMAGES": str(images)}
    out = []
    for arg in template:
        for key, value in subs.items():
            if arg == key or arg.startswith(key + "/"):
                arg = value + arg[len(key) :]
        out.append(arg.replace("TMP", str(tmp)) if arg.startswith("TMP") else arg)
    return out


def _copy_checkpoint(shared: dict, dest: Path) -> Path:
    return Path(shutil.copytree(shared["checkpoint"], dest))


def _write_manifest(folder: Path, edit: Callable[[dict], None]) -> None:
    path = folder / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


def _escaping_checkpoint(tmp: Path, shared: dict) -> tuple[Path, Path, Path]:
    """The report's attack: a manifest naming '../../../victim'. A copy or hard link of the checkpoint
    (demo puts it into RUN/checkpoints/.last.tmp-X/) would land on TMP/victim, outside the run."""
    victim = sentinel(tmp / "victim", "the user's shell start-up file\n")
    evil = _copy_checkpoint(shared, tmp / "a" / "b" / "c" / "d" / "evil")
    payload = sentinel(tmp / "a" / "b" / "victim", "echo pwned\n")
    name = "../../../victim"
    assert (evil / name).resolve() == payload.resolve()

    def edit(manifest: dict) -> None:
        from mgdepth.checkpoint import file_sha256

        manifest["files"][name] = {"bytes": payload.stat().st_size, "sha256": file_sha256(payload)}

    _write_manifest(evil, edit)
    return evil, victim, payload


def _checkpoint_with_config(tmp: Path, shared: dict, config_text: str) -> Path:
    """A weights-only checkpoint folder whose stored config is ``config_text`` (manifest consistent)."""
    from safetensors.torch import load_file, save_file

    from mgdepth.checkpoint import file_sha256, read_weights

    folder = _copy_checkpoint(shared, tmp / "crafted")
    (folder / "training_state.pt").unlink()
    _, metadata = read_weights(shared["checkpoint"])
    weights = folder / "model.safetensors"
    save_file(load_file(str(weights)), str(weights), metadata={**metadata, "config": config_text})

    def edit(manifest: dict) -> None:
        manifest["files"] = {
            "model.safetensors": {"bytes": weights.stat().st_size, "sha256": file_sha256(weights)}
        }

    _write_manifest(folder, edit)
    return folder


def _alias_pose_files(tmp: Path) -> tuple[Path, Path]:
    return pose_file(tmp / "gt.txt"), pose_file(tmp / "pred.txt")


def _alias_row(argv: list[str], protected: list[Path], *mentions: str, absent=()) -> Scenario:
    return Scenario(argv, mentions=["input", *mentions], protected=protected, absent=list(absent))


def _fifo(path: Path) -> Path:
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    os.mkfifo(path)
    return path


def _dev_zero_link(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to("/dev/zero")
    return path


def _npy_header_claiming(path: Path, shape: tuple[int, ...], dtype: str = "<f4") -> Path:
    """A .npy file whose header claims ``shape`` but holds 16 bytes of data."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.getvalue() + b"\0" * 16)
    return path


def _blocked(tmp: Path) -> Path:
    """A path below a regular file: every write there fails with ENOTDIR, also for root."""
    return sentinel(tmp / "a-file") / "out"


def _tiff(path: Path, array: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)
    return path


def _tiff_row(tmp: Path, shared: dict, array: np.ndarray) -> Scenario:
    from mgdepth.io import read_image

    tif = _tiff(tmp / "shots" / "x.tif", array)
    out = tmp / "pred"

    def check(stdout, stderr):
        grey = read_image(tif)[..., 0].astype(np.float64)
        assert grey.std() > 20, "read as a flat (black or white) image"
        assert (out / "x_depth.png").is_file()

    return Scenario(
        ["predict-depth", str(tif), "--checkpoint", str(shared["run"]), "--out", str(out), "--no-progress"],
        code=0,
        check=check,
    )


def _run_with_best(tmp: Path, shared: dict) -> Path:
    run = copy_run(shared, tmp)
    shutil.copytree(run / "checkpoints" / "last", run / "checkpoints" / "best")
    (run / "metrics.jsonl").write_text('{"step": 1, "split": "train", "losses": {"total": 0.5}}\n')
    return run


def _held_by_another_process(folder: Path):
    """A context manager: a second Python process holding the lock of ``folder`` meanwhile."""
    import contextlib
    import subprocess
    import sys

    @contextlib.contextmanager
    def hold():
        code = (
            "import sys, time; from mgdepth.run_lock import run_folder_lock\n"
            f"with run_folder_lock({str(folder)!r}, 'train'):\n"
            "    print('held', flush=True); sys.stdin.readline()\n"
        )
        env = {**__import__("os").environ, "PYTHONPATH": str(REPO / "src")}
        proc = subprocess.Popen(
            [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
        try:
            assert proc.stdout.readline().strip() == "held"
            yield
        finally:
            proc.communicate("\n", timeout=60)

    return hold


def _held_here(folder: Path):
    from mgdepth.run_lock import run_folder_lock

    return lambda: run_folder_lock(folder, "test")


PATH_CLASSES = {
    "checkpoint": "a checkpoint brings only its own files, hashed, with a validated config",
    "alias": "outputs never alias inputs",
    "foreign-folder": "a preparer never deletes a folder it did not make",
    "non-regular": "only regular files are read (no hang on a FIFO or device)",
    "bounded": "user values cannot allocate without bound",
    "unwritable": "an unwritable --out is exit 2",
    "clear-errors": "bad paths and values are one-paragraph errors",
    "silent": "no silent wrong results",
    "resume": "a resume resumes or refuses",
    "lock": "one writer per run folder",
}


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own errors
        code = int(exit_.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def error_message(command: str, err: str) -> str:
    """The CLI's error paragraph (progress bars may precede it on stderr)."""
    start = err.find(f"mgdepth {command}: error:")
    if start < 0:
        start = err.find("error:")  # argparse: "mgdepth info: error: unrecognized arguments"
    assert start >= 0, f"no error message on stderr:\n{err}"
    return err[start:].strip()


def rows_of(klass: str, module: str | None = None) -> list:
    """The rows of ``klass`` ("" = the bad-input table), of one test module or of all imported."""
    return [
        pytest.param(r, id=r.id, marks=[pytest.mark.slow] if r.slow else [])
        for r in ROWS
        if r.klass == klass and (module is None or r.module == module)
    ]


# The test function that runs each class of rows, by class ("" = the bad-input table).
CLASS_TESTS = {
    "": "test_bad_input",
    "checkpoint": "test_checkpoint_brings_only_its_own_files",
    "alias": "test_outputs_never_alias_inputs",
    "foreign-folder": "test_preparers_never_delete_a_folder_they_did_not_make",
    "non-regular": "test_only_regular_files_are_read",
    "bounded": "test_user_values_are_bounded",
    "unwritable": "test_an_unwritable_out_is_exit_2",
    "clear-errors": "test_bad_paths_and_values_are_clear_errors",
    "silent": "test_no_silent_wrong_results",
    "resume": "test_a_resume_resumes_or_refuses",
    "lock": "test_one_writer_per_run_folder",
}


def class_test(klass: str, module: str):
    """The test of ``module``'s rows of ``klass``: one test id per row, run by :func:`run_row`."""

    @pytest.mark.parametrize("spec", rows_of(klass, module))
    def test(spec: Row, tmp_path, shared, capsys, one_thread):
        run_row(spec, tmp_path, shared, capsys)

    test.__name__ = test.__qualname__ = CLASS_TESTS[klass]
    return test


def all_rows() -> list[Row]:
    """Every row of every table module of this folder (imported here, so the registry is complete)."""
    for path in sorted(Path(__file__).parent.glob("test_*.py")):
        importlib.import_module(f"tests.reliability.{path.stem}")
    return ROWS


def _alarm(signum, frame):
    raise TimeoutError("the command blocked (a FIFO or device read?)")


def run_row(spec: Row, tmp_path: Path, shared: dict, capsys) -> None:
    import contextlib
    import signal

    scenario = spec.build(tmp_path, shared)
    before = snapshot(scenario.protected)
    held = scenario.hold() if scenario.hold is not None else contextlib.nullcontext()
    previous = signal.signal(signal.SIGALRM, _alarm) if scenario.alarm else None
    try:
        with held:
            signal.alarm(scenario.alarm)
            code, out, err = run_cli(scenario.argv, capsys)
    finally:
        if scenario.alarm:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
    assert "Traceback" not in err and "Traceback" not in out, err
    assert code == scenario.code, f"exit {code}, expected {scenario.code}\nstdout:\n{out}\nstderr:\n{err}"
    if scenario.code == 2 and scenario.argv:
        message = error_message(scenario.argv[0], err)
        assert "\n\n" not in message, f"not one paragraph:\n{message}"
        assert "internal error" not in message
        for text in scenario.mentions:
            assert text in message, f"{text!r} not named in:\n{message}"
        assert HINT.search(message) or "usage:" in err, f"no hint of what to do in:\n{message}"
    if scenario.check is not None:
        scenario.check(out, err)
    assert snapshot(scenario.protected) == before, "a protected file or folder was changed"
    for path in scenario.absent:
        assert not path.exists(), f"{path} was created"
