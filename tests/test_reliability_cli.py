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
            )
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

    from mgdepth import checkpoint as ckpt
    from mgdepth.io import atomic_write_json
    from mgdepth.networks import build_networks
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
    from mgdepth import checkpoint as ckpt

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
        from mgdepth.poses import read_kitti_poses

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
        from mgdepth.poses import read_kitti_poses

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


# =========================================================================== path-level classes
#
# Each class below is one guarantee of docs/reliability.md ("Paths between files and commands") and one
# table-driven test (test_<class>); its rows drive every command that has the exposure.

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
        from mgdepth.checkpoint import _sha256

        manifest["files"][name] = {"bytes": payload.stat().st_size, "sha256": _sha256(payload)}

    _write_manifest(evil, edit)
    return evil, victim, payload


def _register_checkpoint_rows() -> None:
    for command, template in CHECKPOINT_COMMANDS.items():

        def escape(tmp, shared, template=template):
            evil, victim, payload = _escaping_checkpoint(tmp, shared)
            return Scenario(
                _argv(template, tmp, shared, evil),
                mentions=[str(evil), "../../../victim"],
                protected=[victim, payload],
                absent=[tmp / "demo" / "victim", tmp / "exported", tmp / "pred"],
            )

        ROWS.append(
            Row(
                f"ckpt-manifest-escape-{command}",
                command,
                "a checkpoint whose manifest.json names '../../../victim' (size and hash of a payload)",
                "exit 2, names the manifest entry; the victim file outside is untouched",
                escape,
                klass="checkpoint",
            )
        )


_register_checkpoint_rows()


def _checkpoint_with_config(tmp: Path, shared: dict, config_text: str) -> Path:
    """A weights-only checkpoint folder whose stored config is ``config_text`` (manifest consistent)."""
    from safetensors.torch import load_file, save_file

    from mgdepth.checkpoint import _sha256, read_weights

    folder = _copy_checkpoint(shared, tmp / "crafted")
    (folder / "training_state.pt").unlink()
    _, metadata = read_weights(shared["checkpoint"])
    weights = folder / "model.safetensors"
    save_file(load_file(str(weights)), str(weights), metadata={**metadata, "config": config_text})

    def edit(manifest: dict) -> None:
        manifest["files"] = {
            "model.safetensors": {"bytes": weights.stat().st_size, "sha256": _sha256(weights)}
        }

    _write_manifest(folder, edit)
    return folder


@row(
    "predict-depth",
    "a checkpoint whose stored config asks for disc_base_channels=10**9",
    "exit 2 before any network is built, names the key and the limit",
    klass="checkpoint",
)
def row_ckpt_config_huge_width(tmp, shared):
    config = dict(shared["cfg"].to_dict(), disc_base_channels=10**9)
    crafted = _checkpoint_with_config(tmp, shared, json.dumps(config))
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["predict-depth"], tmp, shared, crafted),
        mentions=["disc_base_channels", "256"],
        absent=[tmp / "pred"],
        alarm=60,
    )


@row(
    "export",
    "a checkpoint whose stored config is nested 100000 levels deep",
    "exit 2, 'nested too deeply'; no recursion crash",
    klass="checkpoint",
)
def row_ckpt_config_deep_nesting(tmp, shared):
    crafted = _checkpoint_with_config(tmp, shared, "[" * 100_000 + "]" * 100_000)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["export"], tmp, shared, crafted),
        mentions=[str(crafted), "nested"],
        absent=[tmp / "exported"],
    )


@row("eval-depth", "a manifest whose file size is 1e999", "exit 2, names the manifest", klass="checkpoint")
def row_ckpt_manifest_size_1e999(tmp, shared):
    folder = _copy_checkpoint(shared, tmp / "ckpt")
    path = folder / "manifest.json"
    text = re.sub(r'"bytes": \d+', '"bytes": 1e999', path.read_text(), count=1)
    path.write_text(text)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["eval-depth"], tmp, shared, folder),
        mentions=[str(folder), "1e999"],
        absent=[tmp / "e.json"],
    )


@row(
    "predict-depth",
    "a checkpoint whose manifest lists the weights as a symlink to a file elsewhere",
    "exit 2, 'not a regular file'",
    klass="checkpoint",
)
def row_ckpt_weights_symlink(tmp, shared):
    folder = _copy_checkpoint(shared, tmp / "ckpt")
    real = tmp / "elsewhere.safetensors"
    (folder / "model.safetensors").rename(real)
    (folder / "model.safetensors").symlink_to(real)
    return Scenario(
        _argv(CHECKPOINT_COMMANDS["predict-depth"], tmp, shared, folder),
        mentions=[str(folder), "regular file"],
        absent=[tmp / "pred"],
    )


# --------------------------------------------------------------------------- outputs never alias inputs


def _alias_pose_files(tmp: Path) -> tuple[Path, Path]:
    return pose_file(tmp / "gt.txt"), pose_file(tmp / "pred.txt")


def _alias_row(argv: list[str], protected: list[Path], *mentions: str, absent=()) -> Scenario:
    return Scenario(argv, mentions=["input", *mentions], protected=protected, absent=list(absent))


@row("eval-pose", "--json equal to --gt", "exit 2, names both; --gt untouched", klass="alias")
def row_alias_eval_pose_json_is_gt(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    return _alias_row(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(gt)], [gt, pred], "--json"
    )


@row(
    "eval-pose",
    "--plot a symlink to --pred",
    "exit 2, resolved through the link; --pred untouched",
    klass="alias",
)
def row_alias_eval_pose_plot_links_to_pred(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    link = tmp / "plot.png"
    link.symlink_to(pred)
    return _alias_row(
        ["eval-pose", "--pred", str(pred), "--gt", str(gt), "--plot", str(link)], [gt, pred], "--plot"
    )


@row("eval-pose", "--json a hard link of --gt", "exit 2 (same file); --gt untouched", klass="alias")
def row_alias_eval_pose_json_hard_link(tmp, shared):
    gt, pred = _alias_pose_files(tmp)
    link = tmp / "out.json"
    link.hardlink_to(gt)
    return _alias_row(["eval-pose", "--pred", str(pred), "--gt", str(gt), "--json", str(link)], [gt, pred])


@row(
    "eval-depth", "--save-predictions equal to --predictions", "exit 2; predictions untouched", klass="alias"
)
def row_alias_eval_depth_save_predictions(tmp, shared):
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(shared["data"]),
        "--protocol",
        "generic",
        "--save-predictions",
        str(pred),
    ]
    return _alias_row(argv, [pred], "--save-predictions")


@row("eval-depth", "--json inside --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_eval_depth_json_in_data(tmp, shared):
    data = copy_data(shared, tmp)
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(data),
        "--protocol",
        "generic",
        "--json",
        str(data / "va0" / "cam.txt"),
    ]
    return _alias_row(argv, [data], "--json")


@row("predict-trajectory", "SCENE --out SCENE/poses.txt", "exit 2; poses.txt untouched", klass="alias")
def row_alias_predict_trajectory_out_in_scene(tmp, shared):
    data = copy_data(shared, tmp)
    scene = data / "tr0"
    (scene / "poses.txt").write_text(good_pose_lines(6))
    return _alias_row(
        [
            "predict-trajectory",
            str(scene),
            "--checkpoint",
            str(shared["run"]),
            "--out",
            str(scene / "poses.txt"),
            "--no-progress",
        ],
        [scene],
        "--out",
    )


@row("predict-trajectory", "--plot equal to --gt", "exit 2; --gt untouched", klass="alias")
def row_alias_predict_trajectory_plot_is_gt(tmp, shared):
    gt = pose_file(tmp / "gt.txt")
    return _alias_row(
        [
            "predict-trajectory",
            str(shared["data"] / "tr0"),
            "--checkpoint",
            str(shared["run"]),
            "--gt",
            str(gt),
            "--plot",
            str(gt),
            "--out",
            str(tmp / "t.txt"),
        ],
        [gt],
        "--plot",
        absent=[tmp / "t.txt"],
    )


@row(
    "predict-depth",
    "an image x_depth.png whose depth PNG would be x_depth.png (--out = its folder)",
    "exit 2; no input overwritten",
    klass="alias",
)
def row_alias_predict_depth_overwrites_an_input(tmp, shared):
    folder = tmp / "shots"
    write_png(folder / "a.png", gradient_image((40, 80), seed=1))
    write_png(folder / "a_depth.png", gradient_image((40, 80), seed=2))
    argv = [
        "predict-depth",
        str(folder / "a.png"),
        str(folder / "a_depth.png"),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(folder),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(folder / "a_depth.png"), "overwrite"], protected=[folder])


@row("predict-depth", "--out inside the input folder", "exit 2; the images untouched", klass="alias")
def row_alias_predict_depth_out_inside_input(tmp, shared):
    folder = _image_inputs(tmp)
    argv = [
        "predict-depth",
        str(folder),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(folder / "depth"),
        "--no-progress",
    ]
    return _alias_row(argv, [folder], "--out", absent=[folder / "depth"])


@row("export", "--out the checkpoint folder itself", "exit 2; the checkpoint untouched", klass="alias")
def row_alias_export_into_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    return _alias_row(
        ["export", "--checkpoint", str(last), "--format", "onnx", "--out", str(last)], [run], "--out"
    )


@row("report", "--out inside RUN_DIR/checkpoints", "exit 2; the run untouched", klass="alias")
def row_alias_report_into_checkpoints(tmp, shared):
    run = copy_run(shared, tmp)
    out = run / "checkpoints" / "last" / "r.html"
    return _alias_row(["report", str(run), "--out", str(out), "--no-progress"], [run], "--out", absent=[out])


@row("demo", "--out a folder holding --checkpoint", "exit 2; the checkpoint untouched", klass="alias")
def row_alias_demo_out_holds_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    return _alias_row(
        [
            "demo",
            "--checkpoint",
            str(run / "checkpoints" / "last"),
            "--out",
            str(run),
            "--minutes",
            "0",
            "--no-progress",
        ],
        [run],
        "--out",
    )


@row("train", "--out inside --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_train_out_inside_data(tmp, shared):
    data = copy_data(shared, tmp)
    return _alias_row(train_args(data, data / "run", "max_steps=1"), [data], "--out", absent=[data / "run"])


@row("ablate", "--out equal to --data", "exit 2; the dataset untouched", klass="alias")
def row_alias_ablate_out_is_data(tmp, shared):
    data = copy_data(shared, tmp)
    return _alias_row(["ablate", "--data", str(data), "--out", str(data), "--steps", "1"], [data], "--out")


@row(
    "prepare video",
    "FRAMES_DIR --out PARENT_OF_FRAMES_DIR (the report's reproduction)",
    "exit 2; the frames are not deleted",
    klass="alias",
)
def row_alias_video_out_is_parent_of_frames(tmp, shared):
    frames = frames_folder(tmp)
    argv = [
        "prepare",
        "video",
        "--hfov",
        "60",
        str(frames),
        "--out",
        str(tmp),
        "--height",
        "32",
        "--width",
        "64",
        "--no-progress",
    ]
    return _alias_row(argv, [frames], "--out")


@row(
    "prepare kitti-odom",
    "--out inside the odometry root (the report's reproduction)",
    "exit 2; the sequence is not deleted",
    klass="alias",
)
def row_alias_kitti_odom_out_inside_root(tmp, shared):
    root = odom_tree(tmp)
    argv = odom_args(root, tmp)
    argv[argv.index("--out") + 1] = str(root / "sequences")
    return _alias_row(argv, [root], "--out")


@row("prepare kitti-raw", "--out equal to the raw root", "exit 2; the drives untouched", klass="alias")
def row_alias_kitti_raw_out_is_root(tmp, shared):
    root = raw_tree(tmp)
    return _alias_row(raw_args(root, root), [root], "--out")


@row(
    "prepare cityscapes",
    "--out a symlink into the Cityscapes root",
    "exit 2; the root untouched",
    klass="alias",
)
def row_alias_cityscapes_out_links_into_root(tmp, shared):
    root = cs_tree(tmp)
    (tmp / "out").symlink_to(root / "leftImg8bit_sequence")
    return _alias_row(cs_args(tmp, root), [root], "--out")


@row("prepare kitti-gt-depth", "--out equal to --split", "exit 2; the split list untouched", klass="alias")
def row_alias_gt_depth_out_is_split(tmp, shared):
    scenario = gt_args(tmp, "2011_09_26/2011_09_26_drive_0001_sync 0 l\n")
    split = Path(scenario.argv[scenario.argv.index("--split") + 1])
    scenario.argv[scenario.argv.index("--out") + 1] = str(split)
    return _alias_row(scenario.argv, [split], "--out")


# ------------------------------------------------------------------- preparers keep folders they did not make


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


# --------------------------------------------------------------------------- only regular files are read


def _fifo(path: Path) -> Path:
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    os.mkfifo(path)
    return path


def _dev_zero_link(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.symlink_to("/dev/zero")
    return path


@row("train", "--config a FIFO named .yaml", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_special_train_config_fifo(tmp, shared):
    fifo = _fifo(tmp / "cfg.yaml")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(fifo)
    return Scenario(argv, mentions=[str(fifo), "FIFO"], alarm=60, absent=[tmp / "run"])


@row(
    "train",
    "--config a symlink to /dev/zero named .yaml",
    "exit 2 at once, 'character device'",
    klass="non-regular",
)
def row_special_train_config_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "cfg.yaml")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(link)
    return Scenario(argv, mentions=[str(link), "character device"], alarm=60, absent=[tmp / "run"])


@row("prepare video", "a FIFO named .mp4 as the video", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_special_video_fifo(tmp, shared):
    fifo = _fifo(tmp / "clip.mp4")
    argv = ["prepare", "video", str(fifo), "--hfov", "60", "--out", str(tmp / "out"), "--no-progress"]
    return Scenario(argv, mentions=[str(fifo)], alarm=60, absent=[tmp / "out"])


@row("predict-depth", "a FIFO named .mp4 among the inputs", "exit 2 at once", klass="non-regular")
def row_special_predict_depth_fifo(tmp, shared):
    fifo = _fifo(tmp / "clip.mp4")
    argv = [
        "predict-depth",
        str(fifo),
        "--checkpoint",
        str(shared["run"]),
        "--out",
        str(tmp / "pred"),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60)


@row("predict-trajectory", "--intrinsics a FIFO", "exit 2 at once", klass="non-regular")
def row_special_predict_trajectory_intrinsics_fifo(tmp, shared):
    fifo = _fifo(tmp / "cam.txt")
    argv = [
        "predict-trajectory",
        str(frames_folder(tmp)),
        "--checkpoint",
        str(shared["run"]),
        "--refine-steps",
        "1",
        "--intrinsics",
        str(fifo),
        "--out",
        str(tmp / "t.txt"),
        "--no-progress",
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60, absent=[tmp / "t.txt"])


@row("eval-pose", "--gt a symlink to /dev/zero", "exit 2 at once, 'character device'", klass="non-regular")
def row_special_eval_pose_gt_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "gt.txt")
    argv = ["eval-pose", "--pred", str(pose_file(tmp / "pred.txt")), "--gt", str(link)]
    return Scenario(argv, mentions=[str(link)], alarm=60)


@row("eval-depth", "--split a FIFO", "exit 2 at once", klass="non-regular")
def row_special_eval_depth_split_fifo(tmp, shared):
    fifo = _fifo(tmp / "scenes.txt")
    pred = tmp / "p.npz"
    np.savez(pred, depth=np.ones((1, 4, 4), np.float32), names=np.array(["a"]))
    argv = [
        "eval-depth",
        "--predictions",
        str(pred),
        "--data",
        str(shared["data"]),
        "--protocol",
        "generic",
        "--split",
        str(fifo),
    ]
    return Scenario(argv, mentions=[str(fifo)], alarm=60)


@row("train", "a scene's cam.txt that is a FIFO", "exit 2 at once", klass="non-regular")
def row_special_train_cam_fifo(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr0" / "cam.txt").unlink()
        _fifo(data / "tr0" / "cam.txt")
        return data / "tr0"

    scenario = _data_row(tmp, shared, edit)
    scenario.alarm = 60
    return scenario


# --------------------------------------------------------------------------- bounded values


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


def _npy_header_claiming(path: Path, shape: tuple[int, ...], dtype: str = "<f4") -> Path:
    """A .npy file whose header claims ``shape`` but holds 16 bytes of data."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.getvalue() + b"\0" * 16)
    return path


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


# --------------------------------------------------------------------------- an unwritable --out is exit 2


def _blocked(tmp: Path) -> Path:
    """A path below a regular file: every write there fails with ENOTDIR, also for root."""
    return sentinel(tmp / "a-file") / "out"


@row("prepare video", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_prepare_video(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        [
            "prepare",
            "video",
            "--hfov",
            "60",
        "--hfov",
        "60",
            str(frames_folder(tmp)),
            "--out",
            str(out),
            "--height",
            "32",
            "--width",
            "64",
            "--no-progress",
        ],
        mentions=[str(out.parent)],
        protected=[out.parent],
    )


@row("prepare world", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_prepare_world(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["prepare", "world", "--out", str(out), "--height", "32", "--width", "64", "--no-progress"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row(
    "prepare kitti-odom", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable"
)
def row_unwritable_prepare_kitti_odom(tmp, shared):
    root = odom_tree(tmp)
    argv = odom_args(root, tmp)
    out = _blocked(tmp)
    argv[argv.index("--out") + 1] = str(out)
    return Scenario(argv, mentions=[str(out)], protected=[out.parent])


@row("train", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_train(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        train_args(shared["data"], out, "max_steps=1"), mentions=[str(out)], protected=[out.parent]
    )


@row("demo", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_demo(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["demo", "--out", str(out), "--checkpoint", str(shared["run"]), "--minutes", "0", "--no-progress"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row("ablate", "--out below a regular file (ENOTDIR)", "exit 2, names the path", klass="unwritable")
def row_unwritable_ablate(tmp, shared):
    out = _blocked(tmp)
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(out), "--steps", "1"],
        mentions=[str(out)],
        protected=[out.parent],
    )


@row(
    "prepare world",
    "--out on a read-only file system (/sys, where it is one)",
    "exit 2, names the path",
    klass="unwritable",
)
def row_unwritable_read_only_fs(tmp, shared):
    import os

    out = Path("/sys/mgdepth-test-out")
    try:
        os.mkdir(out)
        os.rmdir(out)
        pytest.skip("/sys is writable here")
    except OSError:
        pass
    return Scenario(
        ["prepare", "world", "--out", str(out), "--height", "32", "--width", "64", "--no-progress"],
        mentions=[str(out)],
    )


# --------------------------------------------------------------------------- clear errors, not crashes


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


# --------------------------------------------------------------------------- no silent wrong results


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

    from mgdepth.checkpoint import _sha256, read_weights

    folder = _copy_checkpoint(shared, tmp / "ckpt")
    weights = folder / "model.safetensors"
    tensors, metadata = load_file(str(weights)), read_weights(folder)[1]
    key = next(k for k, t in tensors.items() if k.startswith("depth.") and t.is_floating_point())
    tensors[key] = torch.full_like(tensors[key], float("nan"))
    save_file(tensors, str(weights), metadata=metadata)
    _write_manifest(
        folder,
        lambda m: m["files"].update(
            {"model.safetensors": {"bytes": weights.stat().st_size, "sha256": _sha256(weights)}}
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


# --------------------------------------------------------------------------- a resume resumes or refuses


def _run_with_best(tmp: Path, shared: dict) -> Path:
    run = copy_run(shared, tmp)
    shutil.copytree(run / "checkpoints" / "last", run / "checkpoints" / "best")
    (run / "metrics.jsonl").write_text('{"step": 1, "split": "train", "losses": {"total": 0.5}}\n')
    return run


@row(
    "train",
    "--resume whose last model.safetensors is truncated (best intact)",
    "exit 2, names the file, offers best; metrics.jsonl and best untouched",
    klass="resume",
)
def row_resume_truncated_last(tmp, shared):
    run = _run_with_best(tmp, shared)
    weights = truncate(run / "checkpoints" / "last" / "model.safetensors")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(weights), str(run / "checkpoints" / "best"), "--init-from"],
        protected=[run],
    )


@row(
    "train",
    "--resume whose last is gone but best is there",
    "exit 2, offers best; nothing changed",
    klass="resume",
)
def row_resume_last_missing(tmp, shared):
    run = _run_with_best(tmp, shared)
    shutil.rmtree(run / "checkpoints" / "last")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run / "checkpoints" / "last"), "best"],
        protected=[run],
    )


@row(
    "train",
    "--resume whose last lost its manifest.json",
    "exit 2, names last; nothing changed",
    klass="resume",
)
def row_resume_last_without_manifest(tmp, shared):
    run = _run_with_best(tmp, shared)
    (run / "checkpoints" / "last" / "manifest.json").unlink()
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run / "checkpoints" / "last")],
        protected=[run],
    )


# --------------------------------------------------------------------------- one writer per run folder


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


@row(
    "train",
    "--resume RUN while another process trains RUN",
    "exit 2, 'in use', names the holder's pid",
    klass="lock",
)
def row_lock_train_resume_in_use(tmp, shared):
    run = copy_run(shared, tmp)
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run), "in use", "pid="],
        protected=[run / "checkpoints", run / "run.json"],
        hold=_held_by_another_process(run),
    )


@row("train", "--out RUN while RUN is locked", "exit 2, 'in use'", klass="lock")
def row_lock_train_out_in_use(tmp, shared):
    run = tmp / "run"
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(run), "in use"],
        hold=_held_here(run),
        absent=[run / "checkpoints"],
    )


@row("demo", "--out RUN while RUN is locked", "exit 2, 'in use'", klass="lock")
def row_lock_demo_in_use(tmp, shared):
    run = tmp / "demo"
    return Scenario(
        ["demo", "--out", str(run), "--checkpoint", str(shared["run"]), "--minutes", "0", "--no-progress"],
        mentions=[str(run), "in use"],
        hold=_held_here(run),
        absent=[run / "report.html"],
    )


@row("ablate", "--out while it is locked", "exit 2, 'in use'", klass="lock")
def row_lock_ablate_in_use(tmp, shared):
    out = tmp / "abl"
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(out), "--steps", "1"],
        mentions=[str(out), "in use"],
        hold=_held_here(out),
        absent=[out / "ablation.md"],
    )


@row(
    "train",
    "--out RUN holding a stale .lock of a killed process",
    "exit 0: the stale lock is taken over",
    klass="lock",
)
def row_lock_stale_lock_is_taken_over(tmp, shared):
    run = tmp / "run"
    sentinel(run / ".lock", "pid=999999999\nhost=elsewhere\ncommand=mgdepth train (killed)\n")

    def check(stdout, stderr):
        assert (run / "checkpoints" / "last" / "manifest.json").is_file()
        assert not (run / ".lock").exists(), "the lock file outlived the run"

    return Scenario(train_args(shared["data"], run, "max_steps=1"), code=0, check=check)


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


def rows_of(klass: str) -> list:
    return [
        pytest.param(r, id=r.id, marks=[pytest.mark.slow] if r.slow else [])
        for r in ROWS
        if r.klass == klass
    ]


@pytest.mark.parametrize("spec", rows_of(""))
def test_bad_input(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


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


@pytest.mark.parametrize("spec", rows_of("checkpoint"))
def test_checkpoint_brings_only_its_own_files(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("alias"))
def test_outputs_never_alias_inputs(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("foreign-folder"))
def test_preparers_never_delete_a_folder_they_did_not_make(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("non-regular"))
def test_only_regular_files_are_read(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("bounded"))
def test_user_values_are_bounded(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("unwritable"))
def test_an_unwritable_out_is_exit_2(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("clear-errors"))
def test_bad_paths_and_values_are_clear_errors(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("silent"))
def test_no_silent_wrong_results(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("resume"))
def test_a_resume_resumes_or_refuses(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


@pytest.mark.parametrize("spec", rows_of("lock"))
def test_one_writer_per_run_folder(spec: Row, tmp_path, shared, capsys, one_thread):
    run_row(spec, tmp_path, shared, capsys)


def test_every_path_class_has_a_test_and_rows():
    classes = {r.klass for r in ROWS} - {""}
    assert classes == set(PATH_CLASSES), classes ^ set(PATH_CLASSES)
    names = {name for name in globals() if name.startswith("test_")}
    assert len(names) >= len(PATH_CLASSES) + 1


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
