"""The bad-input table of docs/reliability.md: every CLI command against every relevant kind of bad input,
run through ``mgdepth.cli.main`` exactly as a user would.

Each ``@row`` is one row of the table and one test id. A failing row must give exit status 2, one
paragraph ``mgdepth CMD: error: ...`` that names the file (``mentions``) and says what to do, no
traceback, and must leave every ``protected`` file or folder byte-identical (outputs that existed are
not overwritten) and every ``absent`` path uncreated (a payload's marker file, outputs). Rows with
``code=0`` are inputs that must WORK (greyscale, RGBA, palette and 16-bit images are converted).

Bad inputs that other test files already drive through the CLI are listed in docs/reliability.md with
their test ids and not repeated here.
"""

from __future__ import annotations

import json
import pickle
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

REPO = Path(__file__).resolve().parents[1]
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


@dataclass
class Row:
    id: str
    command: str
    bad_input: str
    outcome: str
    build: Callable[[Path, dict], Scenario]
    slow: bool = False


ROWS: list[Row] = []


def row(command: str, bad_input: str, outcome: str = "exit 2, names the file", slow: bool = False):
    def register(fn: Callable[[Path, dict], Scenario]) -> Callable[[Path, dict], Scenario]:
        ROWS.append(
            Row(fn.__name__.removeprefix("row_").replace("_", "-"), command, bad_input, outcome, fn, slow)
        )
        return fn

    return register


# --------------------------------------------------------------------------- building bad files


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


# --------------------------------------------------------------------------- shared inputs


@pytest.fixture(scope="module")
def shared(tmp_path_factory) -> dict:
    """Built once: a tiny prepared dataset, a tiny checkpoint of the real networks, and a run folder."""
    import yaml

    from mgdepth.io import atomic_write_json
    from mgdepth.networks import build_networks
    from mgdepth.train import checkpoint as ckpt
    from tests.test_train_loop import tiny_config, write_tiny_dataset

    base = tmp_path_factory.mktemp("reliability")
    data = write_tiny_dataset(base / "data", train_scenes=2, frames=6, val_scenes=1)
    cfg = tiny_config(num_scales=1)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    run = base / "run"
    state = {"optimizers": {}, "schedulers": {}, "scaler": None, "rng": [ckpt.capture_rng_state()]}
    ckpt.save_checkpoint(run / ckpt.CHECKPOINTS_DIR / ckpt.LAST, nets, cfg, ckpt.Progress(step=1), state)
    (run / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    # As `mgdepth train` writes it, so a resume that rewrites it unchanged leaves the same bytes.
    atomic_write_json(run / "run.json", {"data": str(data.resolve()), "world": False})
    (run / "command.txt").write_text("mgdepth train\n")
    return {"data": data, "run": run, "checkpoint": run / ckpt.CHECKPOINTS_DIR / ckpt.LAST, "cfg": cfg}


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
    from mgdepth.evaluation.poses_io import write_kitti_poses as write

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


# =========================================================================== info


@row("info", "a valid call (nothing can be bad)", "exit 0, JSON with versions")
def row_info_json(tmp, shared):
    def check(out, err):
        assert json.loads(out)["torch"] == torch.__version__

    return Scenario(["info", "--json"], code=0, check=check)


@row("info", "an unknown option", "exit 2, argparse usage naming the option")
def row_info_unknown_option(tmp, shared):
    return Scenario(["info", "--bogus"], mentions=["--bogus"])


@row("(none)", "no command at all", "exit 2, the command list")
def row_no_command(tmp, shared):
    def check(out, err):
        assert "predict-depth" in out and "train" in out

    return Scenario([], code=2, check=check)


# =========================================================================== prepare video


@row("prepare video", "a truncated PNG among the frames")
def row_video_truncated_frame(tmp, shared):
    folder = frames_folder(tmp)
    bad = truncate(folder / "002.png")
    out = tmp / "prep"
    keep = sentinel(out / "train.txt", "other_scene\n")
    (out / "other_scene").mkdir()
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--hfov",
            "60",
            "--out",
            str(out),
            "--static-threshold",
            "0",
            "--no-progress",
        ],
        mentions=[str(bad)],
        protected=[keep],
        absent=[out / "frames"],
    )


@row("prepare video", "a PNG whose header claims 30000x30000", "exit 2, names the file, 'resize'")
def row_video_huge_header_frame(tmp, shared):
    folder = frames_folder(tmp)
    bad = huge_png(folder / "000.png")
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(tmp / "prep"), "--no-progress"],
        mentions=[str(bad), "resize"],
    )


@row("prepare video", "frames of two sizes", "exit 2, names the odd frame")
def row_video_mixed_sizes(tmp, shared):
    folder = frames_folder(tmp)
    write_png(folder / "003.png", gradient_image((48, 80), seed=1))
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(tmp / "prep"), "--no-progress"],
        mentions=[str(folder / "003.png")],
    )


@row("prepare video", "NaN in --intrinsics", "exit 2, names --intrinsics")
def row_video_nan_intrinsics(tmp, shared):
    folder = frames_folder(tmp)
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--intrinsics",
            "nan",
            "50",
            "40",
            "20",
            "--out",
            str(tmp / "prep"),
            "--no-progress",
        ],
        mentions=["--intrinsics"],
    )


@row("prepare video", "--out is an existing file", "exit 2, the file unchanged")
def row_video_out_is_a_file(tmp, shared):
    folder = frames_folder(tmp)
    out = sentinel(tmp / "prep")
    return Scenario(
        ["prepare", "video", str(folder), "--hfov", "60", "--out", str(out), "--no-progress"],
        mentions=[str(out)],
        protected=[out],
    )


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


@row("prepare video", "greyscale (L) frames", "exit 0, written as RGB")
def row_video_grey_frames(tmp, shared):
    return _video_mode_row(tmp, "L")


@row("prepare video", "RGBA frames", "exit 0, written as RGB")
def row_video_rgba_frames(tmp, shared):
    return _video_mode_row(tmp, "RGBA")


@row("prepare video", "16-bit greyscale frames", "exit 0, written as 8-bit RGB")
def row_video_16bit_frames(tmp, shared):
    return _video_mode_row(tmp, "I;16")


@row("prepare video", "palette (P) frames", "exit 0, written as RGB")
def row_video_palette_frames(tmp, shared):
    return _video_mode_row(tmp, "P")


@row("prepare video", "a binary train.txt already in --out", "exit 2, names train.txt; it is not rewritten")
def row_video_binary_split_list_in_out(tmp, shared):
    folder = frames_folder(tmp)
    out = tmp / "prep"
    split = out / "train.txt"
    split.parent.mkdir()
    split.write_bytes(b"\xff\xfe\x00scene\n")
    return Scenario(
        [
            "prepare",
            "video",
            str(folder),
            "--hfov",
            "60",
            "--out",
            str(out),
            "--static-threshold",
            "0",
            "--no-progress",
        ],
        mentions=[str(split)],
        protected=[split],
    )


# =========================================================================== prepare kitti-raw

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


@row("prepare kitti-raw", "NaN in calib_cam_to_cam.txt P_rect_02", "exit 2, names the file and key")
def row_kitti_raw_nan_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "P_rect_02", lambda v: ["nan", *v[1:]])
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(calib), "P_rect_02"], absent=[tmp / "out"])


@row("prepare kitti-raw", "Inf in calib_cam_to_cam.txt R_rect_00", "exit 2, names the file and key")
def row_kitti_raw_inf_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "R_rect_00", lambda v: [*v[:-1], "inf"])
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(calib), "R_rect_00"], absent=[tmp / "out"])


@row("prepare kitti-raw", "P_rect_02 with 11 numbers instead of 12", "exit 2, names file, key and count")
def row_kitti_raw_wrong_column_count(tmp, shared):
    root = raw_tree(tmp)
    calib = _edit_calib(root, "P_rect_02", lambda v: v[:-1])
    return Scenario(
        raw_args(root, tmp / "out"), mentions=[str(calib), "P_rect_02", "11"], absent=[tmp / "out"]
    )


@row(
    "prepare kitti-raw",
    "a binary (non-UTF-8) calib_velo_to_cam.txt",
    "exit 2, names the file",
)
def row_kitti_raw_binary_velo_calibration(tmp, shared):
    root = raw_tree(tmp)
    calib = root / "2011_09_28" / "calib_velo_to_cam.txt"
    calib.write_bytes(b"\xff\xfe\x00R: 1 2 3\x80\x81")
    return Scenario(
        [*raw_args(root, tmp / "out"), "--with-depth"], mentions=[str(calib)], absent=[tmp / "out"]
    )


@row("prepare kitti-raw", "an empty root folder", "exit 2, the expected layout")
def row_kitti_raw_empty_root(tmp, shared):
    (tmp / "raw").mkdir()
    return Scenario(raw_args(tmp / "raw", tmp / "out"), mentions=[str(tmp / "raw"), "image_02"])


@row("prepare kitti-raw", "a truncated frame", "exit 2, names the frame; split files untouched")
def row_kitti_raw_truncated_image(tmp, shared):
    root = raw_tree(tmp)
    bad = truncate(root / "2011_09_28" / DRIVE / "image_02" / "data" / "0000000002.png")
    out = tmp / "out"
    keep = sentinel(out / "train.txt", "older_scene\n")
    return Scenario(raw_args(root, out), mentions=[str(bad)], protected=[keep])


@row("prepare kitti-raw", "a frame whose header claims 30000x30000", "exit 2, names the frame, 'resize'")
def row_kitti_raw_huge_header_image(tmp, shared):
    root = raw_tree(tmp)
    bad = huge_png(root / "2011_09_28" / DRIVE / "image_02" / "data" / "0000000001.png")
    return Scenario(raw_args(root, tmp / "out"), mentions=[str(bad), "resize"])


@row("prepare kitti-raw", "greyscale, RGBA, 16-bit and palette frames", "exit 0, converted to RGB")
def row_kitti_raw_grey_rgba_16bit_images(tmp, shared):
    root = raw_tree(tmp)
    convert_frames(sorted((root / "2011_09_28" / DRIVE / "image_02" / "data").glob("*.png")))
    out = tmp / "out"

    def check(stdout, stderr):
        from mgdepth.data.prepared import load_scene

        assert len(load_scene(out / f"{DRIVE}_02").frames) == 4

    return Scenario(raw_args(root, out), code=0, check=check)


# =========================================================================== prepare kitti-odom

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


@row("prepare kitti-odom", "a pose line with 11 numbers", "exit 2, names the pose file and line")
def row_kitti_odom_pose_wrong_columns(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 2, lambda v: v[:-1])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 3"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "Inf in a pose", "exit 2, names the pose file and line")
def row_kitti_odom_pose_inf(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 1, lambda v: ["inf", *v[1:]])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 2"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "NaN in a pose", "exit 2, names the pose file and line")
def row_kitti_odom_pose_nan(tmp, shared):
    root = odom_tree(tmp)
    poses = _edit_pose_file(tmp / "poses" / "00.txt", 3, lambda v: [*v[:5], "nan", *v[6:]])
    return Scenario(
        odom_args(root, tmp, "--poses", str(tmp / "poses")),
        mentions=[str(poses), "line 4"],
        absent=[tmp / "out"],
    )


@row("prepare kitti-odom", "calib.txt P2 with 13 numbers", "exit 2, names the file and key")
def row_kitti_odom_calib_extra_column(tmp, shared):
    root = odom_tree(tmp)
    calib = root / "sequences" / "00" / "calib.txt"
    calib.write_text(calib.read_text().replace("P2: ", "P2: 1.0 "))
    return Scenario(odom_args(root, tmp), mentions=[str(calib), "'P2'"], absent=[tmp / "out"])


@row("prepare kitti-odom", "the first frame's header claims 30000x30000", "exit 2, names the frame")
def row_kitti_odom_huge_header_image(tmp, shared):
    root = odom_tree(tmp)
    bad = huge_png(root / "sequences" / "00" / "image_2" / "000000.png")
    return Scenario(odom_args(root, tmp), mentions=[str(bad), "resize"], absent=[tmp / "out"])


@row("prepare kitti-odom", "16-bit and greyscale frames", "exit 0, converted")
def row_kitti_odom_16bit_images(tmp, shared):
    root = odom_tree(tmp)
    convert_frames(sorted((root / "sequences" / "00" / "image_2").glob("*.png")), modes=("I;16", "L"))
    return Scenario(
        odom_args(root, tmp),
        code=0,
        check=lambda out, err: None if (tmp / "out" / "00" / ".complete").is_file() else pytest.fail(),
    )


# =========================================================================== prepare kitti-gt-depth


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


@row("prepare kitti-gt-depth", "a split line '../../etc 5 l'", "exit 2, names list and line; npz untouched")
def row_gt_depth_split_escapes_root(tmp, shared):
    (tmp / "etc").mkdir()  # exists, so only the escape check can refuse it
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 1 l\n../etc 5 l\n")
    sc.mentions += ["line 2", "escapes"]
    return sc


@row("prepare kitti-gt-depth", "an absolute path in the split list", "exit 2, names list and line")
def row_gt_depth_absolute_path(tmp, shared):
    sc = gt_args(tmp, f"{tmp}/2011_09_26_drive_0001_sync 1 l\n")
    sc.mentions += ["line 1"]
    return sc


@row("prepare kitti-gt-depth", "a binary split list", "exit 2, names the list")
def row_gt_depth_binary_split(tmp, shared):
    return gt_args(tmp, b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")


@row("prepare kitti-gt-depth", "a frame number that is not a number", "exit 2, names list and line")
def row_gt_depth_malformed_line(tmp, shared):
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync one l\n")
    sc.mentions += ["line 1"]
    return sc


@row("prepare kitti-gt-depth", "a split naming velodyne scans that are not there", "exit 2, names the scan")
def row_gt_depth_missing_velodyne(tmp, shared):
    sc = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 1 l\n")
    sc.mentions += ["0000000001.bin"]
    return sc


# =========================================================================== prepare cityscapes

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


@row("prepare cityscapes", "NaN focal length in the camera json", "exit 2, names the camera file")
def row_cityscapes_nan_intrinsics(tmp, shared):
    root = cs_tree(tmp)
    cam = _camera_file(root)
    cam.write_text('{"intrinsic": {"fx": NaN, "fy": 2265.3, "u0": 1096.9, "v0": 513.1}}')
    return Scenario(cs_args(tmp, root), mentions=[str(cam)], absent=[tmp / "out"])


@row("prepare cityscapes", "an integer too large for a float in the camera json", "exit 2, names the file")
def row_cityscapes_overflowing_intrinsics(tmp, shared):
    root = cs_tree(tmp)
    cam = _camera_file(root)
    cam.write_text('{"intrinsic": {"fx": 1' + "0" * 400 + ', "fy": 2265.3, "u0": 1096.9, "v0": 513.1}}')
    return Scenario(cs_args(tmp, root), mentions=[str(cam)], absent=[tmp / "out"])


@row("prepare cityscapes", "a truncated frame", "exit 2, names the frame")
def row_cityscapes_truncated_frame(tmp, shared):
    root = cs_tree(tmp)
    bad = truncate(sorted((root / "leftImg8bit_sequence" / "train" / "aachen").glob("*.png"))[1])
    return Scenario(cs_args(tmp, root), mentions=[str(bad)])


@row("prepare cityscapes", "RGBA and greyscale frames", "exit 0, converted")
def row_cityscapes_rgba_frames(tmp, shared):
    root = cs_tree(tmp)
    convert_frames(
        sorted((root / "leftImg8bit_sequence" / "train" / "aachen").glob("*.png")), modes=("RGBA", "L")
    )
    return Scenario(
        cs_args(tmp, root),
        code=0,
        check=lambda out, err: (
            None
            if (tmp / "out" / "aachen_000000" / ".complete").is_file()
            else pytest.fail("scene not written")
        ),
    )


@row("prepare cityscapes", "a missing root", "exit 2, the expected layout")
def row_cityscapes_missing_root(tmp, shared):
    return Scenario(cs_args(tmp, tmp / "nope"), mentions=[str(tmp / "nope"), "leftImg8bit_sequence"])


# =========================================================================== prepare world


@row("prepare world", "--frames-per-scene 1", "exit 2, names the option")
def row_world_too_few_frames(tmp, shared):
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--frames-per-scene", "1", "--no-progress"],
        mentions=["frames"],
        absent=[tmp / "w"],
    )


@row("prepare world", "--height 4", "exit 2, names the size")
def row_world_tiny_size(tmp, shared):
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--height", "4", "--no-progress"],
        mentions=["4"],
        absent=[tmp / "w"],
    )


@row("prepare world", "--out is an existing file", "exit 2, the file unchanged")
def row_world_out_is_a_file(tmp, shared):
    out = sentinel(tmp / "w")
    return Scenario(
        ["prepare", "world", "--out", str(out), "--no-progress"], mentions=[str(out)], protected=[out]
    )


@row("prepare world", "a world.json in --out that is not a mapping", "exit 2, names world.json")
def row_world_settings_not_a_mapping(tmp, shared):
    settings = sentinel(tmp / "w" / "world.json", "[1, 2]\n")
    return Scenario(
        ["prepare", "world", "--out", str(tmp / "w"), "--no-progress"],
        mentions=[str(settings)],
        protected=[settings],
    )


# =========================================================================== train: configuration


def _config_row(tmp: Path, shared: dict, name: str, text: str, *mentions: str) -> Scenario:
    config = tmp / name
    config.write_text(text)
    return Scenario(
        ["train", "--config", str(config), "--data", str(shared["data"]), "--out", str(tmp / "run")],
        mentions=[str(config), *mentions],
        absent=[tmp / "run"],
    )


@row("train", "an unknown key in a YAML config file", "exit 2, names file and key, suggests the right one")
def row_train_config_unknown_key(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "batch_sise: 4\n", "batch_sise", "batch_size")


@row("train", "invalid YAML", "exit 2, names the file")
def row_train_config_invalid_yaml(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: [0.1\n")


@row("train", "a YAML date where a number belongs (lr: 2001-13-01)", "exit 2, names the file")
def row_train_config_unbuildable_yaml_value(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: 2001-13-01\n")


@row("train", "lr: .inf in a YAML file", "exit 2, names the key")
def row_train_config_inf_value(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: .inf\n", "'lr'")


@row("train", "NaN in a JSON config file", "exit 2, names the key")
def row_train_config_json_nan(tmp, shared):
    return _config_row(tmp, shared, "c.json", '{"gamma": NaN}', "'gamma'")


@row("train", "a config file holding a list", "exit 2, names the file")
def row_train_config_not_a_mapping(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "- lr\n- 0.1\n")


@row("train", "a config file that does not exist", "exit 2, names the file")
def row_train_config_missing_file(tmp, shared):
    return Scenario(
        ["train", "--config", str(tmp / "nope.yaml"), "--out", str(tmp / "run")],
        mentions=[str(tmp / "nope.yaml")],
        absent=[tmp / "run"],
    )


@row("train", "an unknown preset (--config bmpp)", "exit 2, suggests 'bmp'")
def row_train_unknown_preset(tmp, shared):
    return Scenario(
        ["train", "--config", "bmpp", "--out", str(tmp / "run")],
        mentions=["bmpp", "bmp"],
        absent=[tmp / "run"],
    )


@row("train", "lr=nan on the command line", "exit 2, names the key")
def row_train_nan_override(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "lr=nan"), mentions=["'lr'"], absent=[tmp / "run"]
    )


@row("train", "mask_processing=fuzzy", "exit 2, names key and choices")
def row_train_invalid_choice(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "mask_processing=fuzzy"),
        mentions=["mask_processing", "boolean"],
        absent=[tmp / "run"],
    )


@row("train", "batch_size=0", "exit 2, names the key")
def row_train_zero_batch(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "batch_size=0"), mentions=["batch_size"], absent=[tmp / "run"]
    )


# =========================================================================== train: data


def _data_row(tmp: Path, shared: dict, edit: Callable[[Path], Path | str], *mentions: str) -> Scenario:
    data = copy_data(shared, tmp)
    named = edit(data)
    run = tmp / "run"
    return Scenario(
        train_args(data, run, "max_steps=1"),
        mentions=[str(named), *mentions],
        absent=[run / "run.json", run / "checkpoints"],
    )


@row("train", "--data that does not exist", "exit 2, names the folder")
def row_train_data_missing(tmp, shared):
    return Scenario(train_args(tmp / "nope", tmp / "run"), mentions=[str(tmp / "nope")], absent=[tmp / "run"])


@row("train", "an empty --data folder", "exit 2, names the missing train.txt")
def row_train_data_empty_folder(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        train_args(tmp / "empty", tmp / "run"),
        mentions=[str(tmp / "empty" / "train.txt")],
        absent=[tmp / "run" / "run.json"],
    )


@row("train", "train.txt naming '../outside' (a folder that exists)", "exit 2, 'escapes the dataset root'")
def row_train_split_escapes_root(tmp, shared):
    def edit(data: Path) -> Path:
        (tmp / "outside").mkdir()
        (data / "train.txt").write_text("tr0\n../outside\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "line 2", "escapes")


@row("train", "train.txt naming an absolute path", "exit 2, names list and line")
def row_train_split_absolute_path(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "train.txt").write_text(f"{data / 'tr0'}\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "line 1")


@row("train", "train.txt naming a symlink that points outside the root", "exit 2, 'escapes'")
def row_train_split_symlink_escape(tmp, shared):
    def edit(data: Path) -> Path:
        shutil.copytree(data / "tr0", tmp / "elsewhere")
        (data / "link").symlink_to(tmp / "elsewhere")
        (data / "train.txt").write_text("link\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "escapes")


@row("train", "a binary train.txt", "exit 2, names the list")
def row_train_split_binary(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "train.txt").write_bytes(b"tr0\n\xff\xfe\x00\x81\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit)


@row("train", "NaN in a scene's cam.txt", "exit 2, names cam.txt")
def row_train_cam_nan(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr1" / "cam.txt").write_text("48 0 40\n0 nan 20\n0 0 1\n")
        return data / "tr1" / "cam.txt"

    return _data_row(tmp, shared, edit)


@row("train", "cam.txt with 8 numbers", "exit 2, names cam.txt and the count")
def row_train_cam_wrong_count(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr0" / "cam.txt").write_text("48 0 40\n0 48 20\n0 0\n")
        return data / "tr0" / "cam.txt"

    return _data_row(tmp, shared, edit, "8 numbers")


@row("train", "Inf in a scene's poses.txt", "exit 2, names poses.txt and line")
def row_train_poses_inf(tmp, shared):
    def edit(data: Path) -> Path:
        lines = good_pose_lines().splitlines()
        lines[3] = lines[3].replace(" 3", " inf")
        (data / "tr0" / "poses.txt").write_text("\n".join(lines) + "\n")
        return data / "tr0" / "poses.txt"

    return _data_row(tmp, shared, edit, "line 4")


@row("train", "poses.txt lines with 11 numbers", "exit 2, names poses.txt and line")
def row_train_poses_wrong_columns(tmp, shared):
    def edit(data: Path) -> Path:
        lines = good_pose_lines().splitlines()
        lines[0] = lines[0].rsplit(" ", 1)[0]
        (data / "tr0" / "poses.txt").write_text("\n".join(lines) + "\n")
        return data / "tr0" / "poses.txt"

    return _data_row(tmp, shared, edit, "line 1")


@row("train", "a frame whose header claims 30000x30000", "exit 2, names the frame, 'resize'")
def row_train_huge_header_frame(tmp, shared):
    return _data_row(tmp, shared, lambda data: huge_png(data / "tr1" / "000004.png"), "resize")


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


@row("train", "truncated frames found while training", "exit 2, names the frame", slow=True)
def row_train_truncated_frame(tmp, shared):
    return _truncated_training(tmp, shared, 0)


@row(
    "train",
    "truncated frames read by a DataLoader worker",
    "exit 2, names the frame, no worker traceback",
    slow=True,
)
def row_train_truncated_frame_in_worker(tmp, shared):
    return _truncated_training(tmp, shared, 1)


@row("train", "one truncated frame among readable ones", "exit 0, logs the frame, trains on", slow=True)
def row_train_one_truncated_frame_is_skipped(tmp, shared):
    data = copy_data(shared, tmp)
    bad = truncate(data / "tr0" / "000002.png")  # 3 of the 8 snippets hold it
    run = tmp / "run"

    def check(out, err):
        assert "skipping snippet" in err and str(bad) in err, err[-2000:]
        assert err.count("skipping snippet") == 1  # logged once, however often it is met
        assert "max_steps at step 6" in err and (run / "checkpoints" / "last" / "manifest.json").is_file()

    return Scenario(train_args(data, run, "max_steps=6"), code=0, check=check)


@row("train", "one truncated frame with skip_bad_frames=false", "exit 2, names the frame", slow=True)
def row_train_one_truncated_frame_stops_when_asked(tmp, shared):
    data = copy_data(shared, tmp)
    bad = truncate(data / "tr0" / "000002.png")
    run = tmp / "run"
    return Scenario(
        train_args(data, run, "max_steps=6", "skip_bad_frames=false"),
        mentions=[str(bad), "corrupt or truncated"],
        absent=[run / "checkpoints" / "last"],
    )


@row("train", "greyscale, RGBA, 16-bit and palette frames", "exit 0, trains", slow=True)
def row_train_grey_rgba_16bit_frames(tmp, shared):
    data = copy_data(shared, tmp)
    convert_frames(sorted((data / "tr0").glob("*.png")) + sorted((data / "tr1").glob("*.png")))
    run = tmp / "run"

    def check(out, err):
        assert "max_steps at step 1" in err and (run / "checkpoints" / "last" / "manifest.json").is_file()

    return Scenario(train_args(data, run, "max_steps=1"), code=0, check=check)


# =========================================================================== train: run folders, checkpoints


@row("train", "--out holding a run already", "exit 2, suggests --resume; run untouched")
def row_train_out_already_a_run(tmp, shared):
    run = copy_run(shared, tmp)
    return Scenario(train_args(shared["data"], run), mentions=[str(run), "--resume"], protected=[run])


@row("train", "--resume of a folder that does not exist", "exit 2, names the folder")
def row_train_resume_missing(tmp, shared):
    return Scenario(["train", "--resume", str(tmp / "nope")], mentions=[str(tmp / "nope")])


@row("train", "--resume of a folder that is not a run", "exit 2, suggests --out")
def row_train_resume_not_a_run(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        ["train", "--resume", str(tmp / "empty")],
        mentions=[str(tmp / "empty"), "--out"],
        protected=[tmp / "empty"],
    )


def _rewrite_manifest(folder: Path, name: str) -> None:
    from mgdepth.train import checkpoint as ckpt

    manifest = json.loads((folder / ckpt.MANIFEST_FILE).read_text())
    manifest["files"][name] = {"bytes": (folder / name).stat().st_size, "sha256": ckpt._sha256(folder / name)}
    (folder / ckpt.MANIFEST_FILE).write_text(json.dumps(manifest))


@row(
    "train",
    "--resume with a malicious pickle as training_state.pt (manifest consistent)",
    "exit 2, refused without running the payload; run untouched",
    slow=True,
)
def row_train_resume_malicious_state(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    marker = tmp / "pwned"
    evil_pt(last / "training_state.pt", marker)
    _rewrite_manifest(last, "training_state.pt")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(last / "training_state.pt"), "refusing"],
        protected=[last, run / "run.json", run / "config.yaml"],
        absent=[marker],
    )


@row(
    "train",
    "--resume with a pickle renamed model.safetensors (manifest consistent)",
    "exit 2, 'not a readable safetensors file'; payload not run",
)
def row_train_resume_pickle_as_safetensors(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    marker = tmp / "pwned"
    (last / "model.safetensors").write_bytes(pickle.dumps(Payload(marker)))
    _rewrite_manifest(last, "model.safetensors")
    return Scenario(
        ["train", "--resume", str(run)],
        mentions=[str(last / "model.safetensors")],
        protected=[run],
        absent=[marker],
    )


@row("train", "--resume with one byte of the weights flipped", "exit 2, 'damaged' (SHA-256); run untouched")
def row_train_resume_damaged_weights(tmp, shared):
    run = copy_run(shared, tmp)
    weights = run / "checkpoints" / "last" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x01
    weights.write_bytes(bytes(data))
    return Scenario(["train", "--resume", str(run)], mentions=[str(weights), "damaged"], protected=[run])


@row("train", "--resume with --data pointing at an empty folder", "exit 2; run.json still names the old data")
def row_train_resume_bad_data(tmp, shared):
    run = copy_run(shared, tmp)
    (tmp / "empty").mkdir()
    return Scenario(
        ["train", "--resume", str(run), "--data", str(tmp / "empty")],
        mentions=[str(tmp / "empty" / "train.txt")],
        protected=[run],
    )


@row("train", "--init-from a malicious .pt file", "exit 2, 'not a checkpoint'; payload not run", slow=True)
def row_train_init_from_malicious_pt(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "weights.pt", marker)
    return Scenario(
        [*train_args(shared["data"], tmp / "run", "max_steps=1"), "--init-from", str(evil)],
        mentions=[str(evil), "not a checkpoint"],
        absent=[marker, tmp / "run" / "checkpoints"],
    )


@row(
    "train",
    "--init-from a folder holding only a malicious training_state.pt",
    "exit 2; payload not run",
    slow=True,
)
def row_train_init_from_state_only_folder(tmp, shared):
    marker = tmp / "pwned"
    folder = tmp / "ckpt"
    evil_pt(folder / "training_state.pt", marker)
    return Scenario(
        [*train_args(shared["data"], tmp / "run", "max_steps=1"), "--init-from", str(folder)],
        mentions=[str(folder)],
        absent=[marker, tmp / "run" / "checkpoints"],
    )


# =========================================================================== eval-pose


@row("eval-pose", "--pred that does not exist", "exit 2, names the file; --json untouched")
def row_eval_pose_missing_pred(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines())
    (tmp / "pred.txt").unlink()
    return sc


@row("eval-pose", "an empty file", "exit 2, names the file")
def row_eval_pose_empty_file(tmp, shared):
    return eval_pose_row(tmp, "# only a comment\n\n")


@row("eval-pose", "a line with 11 numbers", "exit 2, names file and line")
def row_eval_pose_wrong_columns(tmp, shared):
    lines = good_pose_lines().splitlines()
    lines[2] = lines[2].rsplit(" ", 1)[0]
    sc = eval_pose_row(tmp, "\n".join(lines) + "\n")
    sc.mentions.append("line 3")
    return sc


@row("eval-pose", "KITTI lines mixed with TUM lines", "exit 2, names file and line")
def row_eval_pose_mixed_columns(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(3) + "0.1 0 0 0 0 0 0 1\n")
    sc.mentions.append("line 4")
    return sc


@row("eval-pose", "NaN in a pose", "exit 2, names file and line")
def row_eval_pose_nan(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(4) + POSE12.format(z="nan") + POSE12.format(z=5))
    sc.mentions.append("line 5")
    return sc


@row("eval-pose", "Inf in a pose", "exit 2, names file and line")
def row_eval_pose_inf(tmp, shared):
    sc = eval_pose_row(tmp, POSE12.format(z="-inf") + good_pose_lines(5))
    sc.mentions.append("line 1")
    return sc


@row("eval-pose", "a word among the numbers", "exit 2, names file and line")
def row_eval_pose_word(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(2) + POSE12.format(z="three") + good_pose_lines(3))
    sc.mentions.append("line 3")
    return sc


@row("eval-pose", "a binary file", "exit 2, names the file")
def row_eval_pose_binary(tmp, shared):
    return eval_pose_row(tmp, b"\x00\xff\xfe\x81" * 64)


@row("eval-pose", "a 3x3 block that is not a rotation", "exit 2, names file and line")
def row_eval_pose_not_a_rotation(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(5) + "2 0 0 0 0 2 0 0 0 0 2 5\n")
    sc.mentions.append("line 6")
    return sc


@row("eval-pose", "huge numbers whose R^T R overflows to NaN", "exit 2, names file and line")
def row_eval_pose_overflowing_rotation(tmp, shared):
    sc = eval_pose_row(tmp, good_pose_lines(5) + "1e200 1e200 0 0 -1e200 1e200 0 0 0 0 1 5\n")
    sc.mentions.append("line 6")
    return sc


@row("eval-pose", "a TUM file with a non-unit quaternion", "exit 2, names file and line")
def row_eval_pose_tum_bad_quaternion(tmp, shared):
    gt = tmp / "gt.txt"
    gt.write_text("".join(f"{i}.0 0 0 {i} 0 0 0 1\n" for i in range(6)))
    pred = tmp / "pred.txt"
    pred.write_text("".join(f"{i}.0 0 0 {i} 0 0 0 {1 if i != 2 else 3}\n" for i in range(6)))
    return Scenario(["eval-pose", "--pred", str(pred), "--gt", str(gt)], mentions=[str(pred), "line 3"])


@row("eval-pose", "a real KITTI prediction (kitti-odom-eval example, sequence 09)", "exit 0, the figures")
def row_eval_pose_real_kitti(tmp, shared):
    pred = SHARED / "data" / "kitti_odom" / "kitti-odom-eval_result_example_0" / "09.txt"
    gt = SHARED / "data" / "kitti_odom" / "gt_poses" / "09.txt"
    if not pred.is_file() or not gt.is_file():
        pytest.skip(f"reference data {pred.parent} is not available (../shared missing)")
    out = tmp / "out.json"

    def check(stdout, stderr):
        assert "t_err" in stdout and json.loads(out.read_text())["n_frames"] > 1000

    return Scenario(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(out)], code=0, check=check
    )


# =========================================================================== eval-depth


def _json_out(tmp: Path) -> Path:
    return sentinel(tmp / "metrics.json", "{}\n")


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

    from mgdepth.train import checkpoint as ckpt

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


# =========================================================================== predict-depth


def _image_inputs(tmp: Path) -> Path:
    folder = tmp / "images"
    for i in range(3):
        write_png(folder / f"im{i}.png", gradient_image((40, 80), seed=i))
    return folder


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


# =========================================================================== predict-trajectory


@row("predict-trajectory", "--checkpoint a malicious .pt file", "exit 2; payload not run")
def row_predict_trajectory_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(evil),
            "--out",
            str(tmp / "traj.txt"),
        ],
        mentions=[str(evil)],
        absent=[marker, tmp / "traj.txt"],
    )


@row("predict-trajectory", "a prepared scene with NaN in poses.txt", "exit 2, names poses.txt")
def row_predict_trajectory_scene_nan_poses(tmp, shared):
    data = copy_data(shared, tmp)
    poses = data / "tr0" / "poses.txt"
    poses.write_text(good_pose_lines(5) + POSE12.format(z="nan"))
    return Scenario(
        [
            "predict-trajectory",
            str(data / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "traj.txt"),
            "--no-progress",
        ],
        mentions=[str(poses)],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--gt with 8 columns on one line and 12 on the next", "exit 2, names --gt file")
def row_predict_trajectory_bad_gt(tmp, shared):
    gt = tmp / "gt.txt"
    gt.write_text("0 0 0 0 0 0 0 1\n" + POSE12.format(z=1))
    return Scenario(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(tmp / "traj.txt"),
            "--plot",
            str(tmp / "p.png"),
            "--gt",
            str(gt),
        ],
        mentions=[str(gt), "line 2"],
        absent=[tmp / "traj.txt", tmp / "p.png"],
    )


@row(
    "predict-trajectory",
    "a folder of frames with a truncated one",
    "exit 2, names the frame; --out untouched",
)
def row_predict_trajectory_truncated_frame(tmp, shared):
    folder = frames_folder(tmp, n=5)
    bad = truncate(folder / "003.png")
    out = sentinel(tmp / "traj.txt", "previous trajectory\n")
    return Scenario(
        [
            "predict-trajectory",
            str(folder),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(out),
            "--no-progress",
        ],
        mentions=[str(bad)],
        protected=[out],
    )


@row("predict-trajectory", "16-bit and RGBA frames", "exit 0, a KITTI trajectory")
def row_predict_trajectory_16bit_frames(tmp, shared):
    folder = frames_folder(tmp, n=5)
    convert_frames(sorted(folder.iterdir()), modes=("I;16", "RGBA"))
    out = tmp / "traj.txt"

    def check(stdout, stderr):
        from mgdepth.evaluation.poses_io import read_kitti_poses

        assert len(read_kitti_poses(out)) == 5

    return Scenario(
        [
            "predict-trajectory",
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


@row(
    "predict-trajectory",
    "--refine-steps on a folder of frames without --intrinsics",
    "exit 2, asks for --intrinsics; no output",
)
def row_predict_trajectory_refine_without_intrinsics(tmp, shared):
    folder = frames_folder(tmp, n=4)
    return Scenario(
        ["predict-trajectory", str(folder), "--checkpoint", str(shared["run"]), "--refine-steps", "3",
         "--out", str(tmp / "traj.txt"), "--no-progress"],
        mentions=["--intrinsics"],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--intrinsics with 8 numbers", "exit 2, names the intrinsics file")
def row_predict_trajectory_short_intrinsics(tmp, shared):
    folder = frames_folder(tmp, n=4)
    cam = tmp / "cam.txt"
    cam.write_text("40 0 40 0 40 20 0 0\n")
    return Scenario(
        ["predict-trajectory", str(folder), "--checkpoint", str(shared["run"]), "--refine-steps", "3",
         "--intrinsics", str(cam), "--out", str(tmp / "traj.txt"), "--no-progress"],
        mentions=[str(cam)],
        absent=[tmp / "traj.txt"],
    )


@row("predict-trajectory", "--refine-steps 2 on a prepared scene (its cam.txt)", "exit 0, a KITTI trajectory")
def row_predict_trajectory_refined_scene(tmp, shared):
    out = tmp / "traj.txt"

    def check(stdout, stderr):
        from mgdepth.evaluation.poses_io import read_kitti_poses

        poses = read_kitti_poses(out)
        assert len(poses) >= 3 and np.isfinite(poses.poses).all()

    return Scenario(
        ["predict-trajectory", str(shared["data"] / "tr0"), "--checkpoint", str(shared["run"]),
         "--refine-steps", "2", "--out", str(out), "--no-progress"],
        code=0,
        check=check,
    )


# =========================================================================== export


@row("export", "--checkpoint a malicious .pt file", "exit 2; payload not run; --out untouched")
def row_export_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    out = tmp / "exported"
    sentinel(out / "depth.onnx", "previous export")
    return Scenario(
        ["export", "--checkpoint", str(evil), "--format", "onnx", "--out", str(out)],
        mentions=[str(evil)],
        protected=[out],
        absent=[marker],
    )


@row("export", "a checkpoint folder without its manifest", "exit 2, 'incomplete'")
def row_export_incomplete_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    (last / "manifest.json").unlink()
    return Scenario(
        ["export", "--checkpoint", str(last), "--format", "onnx", "--out", str(tmp / "exported")],
        mentions=[str(last), "incomplete"],
        absent=[tmp / "exported"],
    )


@row("export", "--networks depth,posenet", "exit 2, names the choices")
def row_export_unknown_network(tmp, shared):
    return Scenario(
        [
            "export",
            "--checkpoint",
            str(shared["run"]),
            "--format",
            "onnx",
            "--networks",
            "depth,posenet",
            "--out",
            str(tmp / "exported"),
        ],
        mentions=["posenet"],
        absent=[tmp / "exported" / "depth.onnx"],
    )


@row("export", "--height 33 (not a multiple of 32)", "exit 2, names the size")
def row_export_bad_height(tmp, shared):
    return Scenario(
        [
            "export",
            "--checkpoint",
            str(shared["run"]),
            "--format",
            "onnx",
            "--height",
            "33",
            "--out",
            str(tmp / "exported"),
        ],
        mentions=["33"],
        absent=[tmp / "exported" / "depth.onnx"],
    )


# =========================================================================== demo and report


@row("demo", "--world-scenes 3,1", "exit 2, names the option")
def row_demo_bad_world_scenes(tmp, shared):
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--world-scenes", "3,1", "--no-progress"],
        mentions=["--world-scenes"],
        absent=[tmp / "demo"],
    )


@row("demo", "--checkpoint a malicious .pt file", "exit 2; payload not run")
def row_demo_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--checkpoint", str(evil), "--minutes", "0", "--no-progress"],
        mentions=[str(evil)],
        absent=[marker],
    )


@row("demo", "--minutes -1", "exit 2, names the option")
def row_demo_negative_minutes(tmp, shared):
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--minutes", "-1", "--no-progress"],
        mentions=["--minutes"],
        absent=[tmp / "demo"],
    )


@row("report", "a run folder that does not exist", "exit 2, names the folder")
def row_report_missing_run(tmp, shared):
    return Scenario(["report", str(tmp / "nope"), "--no-progress"], mentions=[str(tmp / "nope")])


@row("report", "--checkpoint a malicious .pt file", "exit 2; payload not run; no report written")
def row_report_malicious_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        ["report", str(run), "--checkpoint", str(evil), "--no-progress"],
        mentions=[str(evil)],
        absent=[marker, run / "report.html"],
        protected=[run],
    )


@row("report", "--out that is not .html", "exit 2, names --out")
def row_report_out_not_html(tmp, shared):
    return Scenario(
        ["report", str(shared["run"]), "--out", str(tmp / "r.txt"), "--no-progress"],
        mentions=[str(tmp / "r.txt")],
        absent=[tmp / "r.txt"],
    )


@row("report", "--data without test scenes that have depth and poses", "exit 2, names --data")
def row_report_data_without_ground_truth(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        [
            "report",
            str(shared["run"]),
            "--data",
            str(tmp / "empty"),
            "--out",
            str(tmp / "r.html"),
            "--no-progress",
        ],
        mentions=[str(tmp / "empty")],
        absent=[tmp / "r.html"],
    )


# =========================================================================== ablate


@row("ablate", "an unknown preset in --presets", "exit 2, names the preset")
def row_ablate_unknown_preset(tmp, shared):
    return Scenario(
        [
            "ablate",
            "--data",
            str(shared["data"]),
            "--out",
            str(tmp / "abl"),
            "--presets",
            "bmpp",
            "--steps",
            "1",
        ],
        mentions=["bmpp"],
        absent=[tmp / "abl" / "ablation.md"],
    )


@row("ablate", "--steps 0", "exit 2, names the option")
def row_ablate_zero_steps(tmp, shared):
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(tmp / "abl"), "--steps", "0"],
        mentions=["--steps"],
        absent=[tmp / "abl"],
    )


@row("ablate", "--data that does not exist", "exit 2, names the folder")
def row_ablate_missing_data(tmp, shared):
    return Scenario(
        ["ablate", "--data", str(tmp / "nope"), "--out", str(tmp / "abl"), "--steps", "1"],
        mentions=[str(tmp / "nope")],
        absent=[tmp / "abl"],
    )


# =========================================================================== the runner


@pytest.fixture
def one_thread():
    # The sandbox has 2 shared cores: one thread per process avoids oversubscription stalls.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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


@pytest.mark.parametrize(
    "spec", [pytest.param(r, id=r.id, marks=[pytest.mark.slow] if r.slow else []) for r in ROWS]
)
def test_bad_input(spec: Row, tmp_path, shared, capsys, monkeypatch, one_thread):
    scenario = spec.build(tmp_path, shared)
    before = snapshot(scenario.protected)
    code, out, err = run_cli(scenario.argv, capsys)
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


def test_the_payload_is_live(tmp_path):
    """The malicious files above do run code when unpickled: only the loaders' refusal keeps the markers
    from appearing."""
    marker = tmp_path / "pwned"
    evil = evil_pt(tmp_path / "model.pt", marker)
    torch.load(evil, weights_only=False)
    assert marker.exists()
    marker.unlink()
    np.load(evil_npz(tmp_path / "e.npz", marker, "data"), allow_pickle=True)["data"]
    assert marker.exists()


def test_debug_shows_the_traceback(tmp_path):
    from mgdepth.errors import MgdepthError

    with pytest.raises(MgdepthError, match="does not exist"):
        main(["--debug", "eval-pose", "--pred", str(tmp_path / "a.txt"), "--gt", str(tmp_path / "b.txt")])


def test_every_command_has_rows_and_every_row_is_in_the_docs():
    from mgdepth.cli import build_parser

    parser = build_parser()
    commands = set(parser._subparsers._group_actions[0].choices)  # noqa: SLF001 - argparse has no API
    covered = {r.command.split()[0] for r in ROWS}
    assert commands <= covered, f"commands without bad-input rows: {sorted(commands - covered)}"
    prepare = parser._subparsers._group_actions[0].choices["prepare"]  # noqa: SLF001
    kinds = set(prepare._subparsers._group_actions[0].choices)  # noqa: SLF001
    covered_kinds = {r.command.split()[1] for r in ROWS if r.command.startswith("prepare ")}
    assert kinds <= covered_kinds, f"preparers without rows: {sorted(kinds - covered_kinds)}"
    docs = DOCS.read_text(encoding="utf-8")
    missing = [r.id for r in ROWS if f"`{r.id}`" not in docs]
    assert not missing, f"rows missing from {DOCS}: {missing}"


def test_building_the_cli_does_not_import_torch():
    """`mgdepth --help` and argument errors answer without loading torch (1.6 s of a 2.3 s start)."""
    import subprocess
    import sys

    code = "import sys; from mgdepth.cli import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "False"
