"""One door for every path the user names (issue 36): every option that names a file or folder is declared
on its argparse action (mgdepth.commands.paths.declare) and every declared option of every command, read
from the parsers themselves, is fed the hostile set of its kind. Each case must end in exit 2 within a few
seconds, with one paragraph naming the option, the path and the cause, and leave the inputs byte-identical.

An option that looks like a path (a ``Path`` type, a FILE/DIR-like metavar, a path word in its help) but
is not declared fails :func:`test_every_path_option_is_declared`, so a new option cannot skip the door.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import signal
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth.checkpoint import CHECKPOINTS_DIR
from mgdepth.cli import build_parser
from mgdepth.commands.paths import CONFIG_PATH_KEYS, declared, option_label, path_spec
from mgdepth.safe_paths import (
    INPUT_ANY,
    INPUT_FILE,
    INPUT_FOLDER,
    OUTPUT_FILE,
    OUTPUT_FOLDER,
    display_path,
)
from tests.fixtures_datasets import gradient_image, write_png
from tests.reliability.common import DOCS, error_message, pose_file, run_cli

CASE_SECONDS = 10  # the alarm of one case; each answers in milliseconds (the door runs before any work)

# Minimal valid command lines: every other path names a valid input, so that only the hostile one is wrong.
# IN_DIR is a plain folder, TEXT a one-line list, TMP the case's own folder (outputs go there).
BASES = {
    "eval-pose": ["eval-pose", "--pred", "POSES", "--gt", "POSES"],
    "eval-depth": ["eval-depth", "--predictions", "PRED_NPZ", "--data", "DATA", "--protocol", "generic"],
    "predict-depth": ["predict-depth", "IMAGES", "--checkpoint", "CKPT", "--out", "TMP/pred",
                      "--no-progress"],
    "predict-trajectory": ["predict-trajectory", "IMAGES", "--checkpoint", "CKPT", "--out", "TMP/t.txt"],
    "export": ["export", "--checkpoint", "CKPT", "--format", "onnx", "--out", "TMP/exported"],
    "convert": ["convert", "--from", "sc-sfmlearner", "--depth", "PEER", "--out", "TMP/converted"],
    "demo": ["demo", "--checkpoint", "CKPT", "--out", "TMP/demo", "--minutes", "0", "--no-progress"],
    "report": ["report", "RUN", "--out", "TMP/r.html", "--no-progress"],
    "ablate": ["ablate", "--data", "DATA", "--out", "TMP/ablation", "--no-progress"],
    "train": ["train", "--config", "cpu-small", "--data", "DATA", "--out", "TMP/run", "--no-progress"],
    "prepare video": ["prepare", "video", "IMAGES", "--hfov", "60", "--out", "TMP/prep", "--no-progress"],
    "prepare kitti-raw": ["prepare", "kitti-raw", "--raw", "IN_DIR", "--out", "TMP/prep"],
    "prepare kitti-odom": ["prepare", "kitti-odom", "--odom", "IN_DIR", "--out", "TMP/prep"],
    "prepare kitti-gt-depth": ["prepare", "kitti-gt-depth", "--raw", "IN_DIR", "--split", "TEXT", "--out",
                               "TMP/gt.npz"],
    "prepare cityscapes": ["prepare", "cityscapes", "--root", "IN_DIR", "--out", "TMP/prep"],
    "prepare world": ["prepare", "world", "--out", "TMP/prep", "--no-progress"],
}
# Options that exclude one of the base's (a mutually exclusive group): the base's is dropped.
EXCLUDES = {("eval-depth", "--checkpoint"): "--predictions"}
# What a config key needs beside it to be valid (the key's own rule), so that only its file is wrong.
CONFIG_CONTEXT = {"pose_encoder_init=": ["pose_encoder=resnet18"]}
# Not paths, although their help or metavar mentions files: each with the reason.
NOT_PATHS = {
    ("prepare video", "--scene"): "a plain name of the scene folder to write (checked as a name)",
    ("prepare cityscapes", "--split"): "the name of a Cityscapes split folder under --root (a plain name)",
    ("eval-depth", "--predictions-hold"): "a choice, what the --predictions file holds",
}
PATH_HINT = re.compile(r"(FILE|DIR|TXT|CKPT|INPUT|SEQUENCE|VIDEO|POSES|\.json|\.png|\.npz|\.ply)")
PATH_HELP = re.compile(r"\b(file|folder|path|directory)\b|\.txt\b|\.npz\b", re.IGNORECASE)
CONFIG_PATH_HELP = re.compile(r"\b(file|folder|path|state dict)\b|\.pth\b", re.IGNORECASE)

# What the message must say for each hostile case.
CAUSES = {
    "fifo": "FIFO",
    "dev-zero-link": "character device",
    "symlink-loop": "symlink loop",
    "dangling-link": "dangling symlink",
    "folder-for-file": "is a folder",
    "file-for-folder": "not a folder",
    "empty": r"empty \(0 bytes\)",
    "truncated": r"truncat|not a complete|corrupt|damaged|line \d|has \d+ numbers|expected|needs",
    "sparse-1gb": r"zero bytes|above the \d+ byte limit",
    "unreadable": "ermission denied",
    "non-utf8-name": "not valid UTF-8",
    "output-is-input": r"\bis the input\b|lies inside the input",
    "output-inside-input": r"lies inside the input|contains the input",
}
CASES = {
    INPUT_FILE: ["fifo", "dev-zero-link", "symlink-loop", "dangling-link", "folder-for-file", "empty",
                 "truncated", "sparse-1gb", "unreadable", "non-utf8-name"],
    INPUT_ANY: ["fifo", "dev-zero-link", "symlink-loop", "dangling-link", "empty", "truncated", "sparse-1gb",
                "unreadable", "non-utf8-name"],
    INPUT_FOLDER: ["fifo", "dev-zero-link", "symlink-loop", "dangling-link", "file-for-folder", "unreadable",
                   "non-utf8-name"],
    OUTPUT_FILE: ["fifo", "dev-zero-link", "symlink-loop", "dangling-link", "folder-for-file",
                  "non-utf8-name", "output-is-input", "output-inside-input"],
    OUTPUT_FOLDER: ["fifo", "dev-zero-link", "symlink-loop", "dangling-link", "file-for-folder",
                    "non-utf8-name", "output-is-input", "output-inside-input"],
}
IS_ROOT = os.geteuid() == 0  # chmod 000 does not stop root: the unreadable cases are skipped for root


# --------------------------------------------------------------------------- the declarations


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Every command's parser by its name (``prepare video`` for the kinds of prepare)."""
    out = {}
    for action in parser._actions:  # noqa: SLF001 - argparse has no API for this
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for name, sub in action.choices.items():
                nested = _subparsers(sub)
                out.update({f"{name} {k}": v for k, v in nested.items()} if nested else {name: sub})
    return out


PARSER = build_parser()
COMMANDS = _subparsers(PARSER)


def _looks_like_a_path(action: argparse.Action) -> bool:
    if action.nargs == 0 or action.choices is not None or action.type in (int, float):
        return False  # switches, choices and numbers name no path
    return (
        action.type is Path
        or bool(PATH_HINT.search(str(action.metavar or "")))
        or bool(PATH_HELP.search(str(action.help or "")))
    )


def test_every_path_option_is_declared():
    """Read from the parsers: an option that looks like a path and is not declared fails here."""
    undeclared = [
        (command, option_label(action))
        for command, parser in COMMANDS.items()
        for action in parser._actions  # noqa: SLF001
        if path_spec(action) is None and _looks_like_a_path(action)
        and (command, option_label(action)) not in NOT_PATHS
    ]
    assert not undeclared, f"path options without a declaration (mgdepth.commands.paths.declare): " \
        f"{undeclared}"
    stale = [k for k in NOT_PATHS if k[0] not in COMMANDS or not any(
        option_label(a) == k[1] and path_spec(a) is None for a in COMMANDS[k[0]]._actions)]  # noqa: SLF001
    assert not stale, f"NOT_PATHS names options that no longer exist or are declared: {stale}"
    assert set(BASES) == set(COMMANDS) - {"info"}, set(BASES) ^ (set(COMMANDS) - {"info"})
    assert not any(path_spec(a) for a in COMMANDS["info"]._actions)  # noqa: SLF001


def test_every_config_key_naming_a_file_is_declared():
    import dataclasses

    from mgdepth.config import Config, key_help

    named = {f.name for f in dataclasses.fields(Config) if CONFIG_PATH_HELP.search(key_help(f.name))}
    assert named == set(CONFIG_PATH_KEYS), named ^ set(CONFIG_PATH_KEYS)


# --------------------------------------------------------------------------- the valid inputs


@pytest.fixture(scope="session")
def valid(shared, tmp_path_factory) -> dict[str, Path]:
    """One valid input of each kind the bases and the truncated cases need."""
    base = tmp_path_factory.mktemp("one-door")
    images = base / "images"
    for i in range(2):
        write_png(images / f"im{i}.png", gradient_image((40, 80), seed=i))
    (base / "in_dir").mkdir()
    (base / "in_dir" / "file.txt").write_text("x\n")
    (base / "text.txt").write_text("tr0\n")
    np.savez(base / "pred.npz", depth=np.ones((2, 4, 4), np.float32), names=np.array(["a", "b"]))
    np.save(base / "pred.npy", np.ones((2, 40, 80), np.float32))
    torch.save({"state_dict": {"w": torch.zeros(64)}}, base / "peer.pth")
    from safetensors.torch import save_file

    save_file({"w": torch.arange(256, dtype=torch.float32)}, str(base / "model.safetensors"))
    (base / "cam.txt").write_text("50 0 39.5\n0 50 19.5\n0 0 1\n")
    (base / "calib.yaml").write_text(
        "%YAML:1.0\n---\nimage_width: 80\nimage_height: 40\ncamera_matrix: !!opencv-matrix\n   rows: 3\n"
        "   cols: 3\n   dt: d\n   data: [ 50., 0., 39.5, 0., 50., 19.5, 0., 0., 1. ]\n"
    )
    return {
        "POSES": pose_file(base / "poses.txt"),
        "PRED_NPZ": base / "pred.npz",
        "PRED_NPY": base / "pred.npy",
        "DATA": shared["data"],
        "IMAGES": images,
        "IMAGE": images / "im0.png",
        "CKPT": shared["checkpoint"],
        "SAFETENSORS": base / "model.safetensors",  # small: cut and copied by the cases
        "RUN": shared["run"],
        "PEER": base / "peer.pth",
        "IN_DIR": base / "in_dir",
        "TEXT": base / "text.txt",
        "CAM_TXT": base / "cam.txt",
        "CALIBRATION": base / "calib.yaml",
    }


def _truncation_source(spec) -> str | None:
    """The valid file a truncated case cuts in half, for the formats truncation breaks (free text lists
    and YAML configs stay valid when cut: their readers' own rows cover them)."""
    if spec.fmt == "media" or spec.fmt == "safetensors":
        return "IMAGE" if spec.fmt == "media" else "SAFETENSORS"
    by_parser = {
        "mgdepth.poses:read_trajectory": "POSES",
        "mgdepth.camera.cam_txt:read_intrinsics": "CAM_TXT",
        "mgdepth.camera.sources:read_opencv_calibration": "CALIBRATION",
    }
    if spec.parse in by_parser:
        return by_parser[spec.parse]
    return {"npy-npz": "PRED_NPY", "zip": "PRED_NPZ", "torch": "PEER"}.get(spec.fmt)


# --------------------------------------------------------------------------- the hostile cases


@dataclass
class Case:
    command: str
    option: str  # the label messages use (--gt, INPUT)
    flags: tuple[str, ...]  # () for a positional
    kind: str
    name: str
    spec: object = None

    @property
    def id(self) -> str:
        return f"{self.command.replace(' ', '-')}:{self.option}:{self.name}"


def _cases() -> list[Case]:
    out = []
    for command, parser in COMMANDS.items():
        for action, spec in declared(parser):
            for name in CASES[spec.kind]:
                if name == "truncated" and _truncation_source(spec) is None:
                    continue
                out.append(Case(command, option_label(action), tuple(action.option_strings), spec.kind, name,
                                spec))
    for key, spec in CONFIG_PATH_KEYS.items():
        for name in CASES[spec.kind]:
            if name != "truncated" or _truncation_source(spec) is not None:
                out.append(Case("train", f"config key '{key}'", (f"{key}=",), spec.kind, name, spec))
    return out


ALL_CASES = _cases()


def _fill(argv: list[str], valid: dict[str, Path], tmp: Path) -> list[str]:
    out = []
    for arg in argv:
        if arg.startswith("TMP/"):
            arg = str(tmp / arg[4:])
        elif arg in valid:
            arg = str(valid[arg])
        out.append(arg)
    return out


def _base_inputs(case: Case, argv: list[str]) -> tuple[list[Path], list[Path]]:
    """(input files, input folders) of the base command line, from its declarations."""
    files, folders = [], []
    parser = COMMANDS[case.command]
    positional = [a for a in parser._actions if not a.option_strings and path_spec(a)]  # noqa: SLF001
    for action, spec in declared(parser):
        values = []
        if action.option_strings:
            values = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in action.option_strings]
        elif action in positional:
            offset = len(case.command.split())
            values = [argv[offset]] if len(argv) > offset and not argv[offset].startswith("-") else []
        for value in values:
            path = Path(value)
            if path.is_dir() and (path / CHECKPOINTS_DIR).is_dir():
                path = path / CHECKPOINTS_DIR  # a run folder is read through its checkpoints/ only
            if spec.kind in (INPUT_FILE, INPUT_ANY, INPUT_FOLDER) and path.exists():
                (folders if path.is_dir() else files).append(path)
    return files, folders


def _hostile(case: Case, tmp: Path, valid: dict[str, Path], inputs: tuple[list[Path], list[Path]]):
    """Build the hostile path of ``case`` under ``tmp`` (None: this command has no input to alias)."""
    name = case.name
    suffix = {"media": ".png", "safetensors": ".safetensors", "npy-npz": ".npy", "zip": ".npz",
              "torch": ".pth"}.get(getattr(case.spec, "fmt", ""), ".txt")
    if case.kind in (INPUT_FOLDER, OUTPUT_FOLDER) or case.spec.skip == "names":
        suffix = ".yaml" if case.spec.skip == "names" else ""
    path = tmp / f"hostile{suffix}"
    if name == "fifo":
        os.mkfifo(path)
    elif name == "dev-zero-link":
        path.symlink_to("/dev/zero")
    elif name == "symlink-loop":
        path.symlink_to(path.name)
    elif name == "dangling-link":
        path.symlink_to(tmp / "nowhere" / "x")
    elif name == "folder-for-file":
        path.mkdir()
    elif name == "file-for-folder":
        path.write_text("a file\n")
    elif name == "empty":
        path.touch()
    elif name == "truncated":
        data = valid[_truncation_source(case.spec)].read_bytes()
        cut = len(data) // 2
        path.write_bytes(data[: cut + (3 if data[cut - 1:cut] == b"\n" else 0)])
    elif name == "sparse-1gb":
        with open(path, "wb") as f:
            f.truncate(1 << 30)
    elif name == "unreadable":
        if case.kind == INPUT_FOLDER:
            shutil.copytree(valid["IN_DIR"], path)
        else:
            shutil.copy(valid[_truncation_source(case.spec) or "TEXT"], path)
        path.chmod(0)
    elif name == "non-utf8-name":
        path = Path(os.fsdecode(os.fsencode(tmp) + b"/bad-\xff\xfe" + suffix.encode()))
        if case.kind in (INPUT_FOLDER,):
            path.mkdir()
        elif case.kind in (INPUT_FILE, INPUT_ANY):
            shutil.copy(valid[_truncation_source(case.spec) or "TEXT"], path)
    else:
        files, folders = inputs
        if name == "output-inside-input":
            return (folders[0] / "sub" / "out.json") if folders else None
        if case.kind == OUTPUT_FOLDER:
            return (folders or files or [None])[0]
        inside = [f for folder in folders for f in sorted(folder.rglob("*")) if f.is_file()]
        return (files or inside or [None])[0]  # a file read, or one inside a folder read
    return path


def _argv(case: Case, valid: dict[str, Path], tmp: Path, hostile: Path) -> list[str]:
    argv = _fill(BASES[case.command], valid, tmp)
    drop = EXCLUDES.get((case.command, case.option))
    if drop in argv:
        i = argv.index(drop)
        del argv[i : i + 2]
    if case.option.startswith("config key"):
        return [*argv, *CONFIG_CONTEXT.get(case.flags[0], []), f"{case.flags[0]}{hostile}"]
    if not case.flags:  # a positional: the base's value right after the command's words
        argv[len(case.command.split())] = str(hostile)
        return argv
    for i, arg in enumerate(argv):
        if arg in case.flags:
            argv[i + 1] = str(hostile)
            return argv
    return [*argv, case.flags[0], str(hostile)]


def _fingerprint(paths: list[Path]) -> dict[str, object]:
    """The SHA-256 of every input file; a file over 8 MB (the shared checkpoint's weights, the sparse
    gigabyte) by its size, mtime, ctime and blocks and the hash of its first and last MB, which any write
    changes, instead of a read of every byte in every case."""
    out: dict[str, object] = {}
    for root in paths:
        files = sorted(root.rglob("*")) if root.is_dir() else [root]
        for f in files:
            try:
                info = f.lstat()
            except OSError:
                continue
            if not stat.S_ISREG(info.st_mode):
                out[str(f)] = stat.S_IFMT(info.st_mode)
            elif info.st_size > 8 << 20:
                with open(f, "rb") as handle:
                    head = handle.read(1 << 20)
                    handle.seek(-(1 << 20), os.SEEK_END)
                    ends = head + handle.read()
                key = (info.st_size, info.st_mtime_ns, info.st_ctime_ns, info.st_blocks)
                out[str(f)] = (*key, hashlib.sha256(ends).hexdigest())
            elif os.access(f, os.R_OK):
                out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def _alarm(signum, frame):
    raise TimeoutError("the command blocked on a hostile path")


@pytest.fixture(scope="module")
def cases_root(module_tmp) -> Path:
    """One folder for all cases, each in its own numbered subfolder (pytest's tmp_path numbers its
    folders by listing their parent: 30 ms a case by the five hundredth)."""
    return module_tmp.mktemp("hostile")


@pytest.fixture(scope="module")
def one_parser():
    """``mgdepth.cli.main`` parses with the parser built once here: building it takes 50 ms, as long as
    the rest of a case; argparse keeps no state between parses."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("mgdepth.cli.build_parser", lambda: PARSER)
        yield


def _skip_reason(case: Case) -> str:
    if case.name == "unreadable" and IS_ROOT:
        return "running as root: chmod 000 does not stop root from reading"
    return ""


def _run_case(index: int, case: Case, valid: dict[str, Path], root: Path, capsys) -> str:
    """Run one hostile case: "" when it passed, "skipped: <why>", else what went wrong."""
    if reason := _skip_reason(case):
        return f"skipped: {reason}"
    tmp = root / f"case{index}"
    tmp.mkdir()
    inputs = _base_inputs(case, _fill(BASES[case.command], valid, tmp))
    hostile = _hostile(case, tmp, valid, inputs)
    if hostile is None:
        return f"skipped: {case.command} has no input of this kind to alias"
    argv = _argv(case, valid, tmp, hostile)
    protected = [*inputs[0], *inputs[1], hostile]
    before = _fingerprint(protected)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_SECONDS)
    try:
        code, out, err = run_cli(argv, capsys)
    except TimeoutError as timeout:
        return str(timeout)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        if case.name == "unreadable":
            hostile.chmod(0o755)
    if code != 2 or "error:" not in err:
        return f"exit {code}\nstdout:\n{out}\nstderr:\n{err}"
    return _message_problem(case, argv, err, hostile) or (
        "" if _fingerprint(protected) == before else "an input changed"
    )


def _message_problem(case: Case, argv: list[str], err: str, hostile: Path) -> str:
    message = error_message(argv[0], err)
    if "\n\n" in message or "Traceback" in err or "internal error" in message:
        return f"not one clean paragraph: {err}"
    for wanted, what in ((case.option, "the option"), (display_path(hostile), "the path")):
        if wanted not in message:
            return f"{what} {wanted!r} not named in: {message}"
    if not re.search(CAUSES[case.name], message):
        return f"the cause {CAUSES[case.name]!r} not in: {message}"
    return ""


# One test per declared option (or config key), running its whole hostile set: 67 test items instead of
# 575 keeps pytest's per-item cost (fixtures, the suite's leftover-process scan) out of the budget.
OPTIONS = list(dict.fromkeys((c.command, c.option) for c in ALL_CASES))


def _option_id(command: str, option: str) -> str:
    return f"{command.replace(' ', '-')}:{option.removeprefix('config key ').strip(chr(39))}"


@pytest.mark.parametrize("option", OPTIONS, ids=[_option_id(*o) for o in OPTIONS])
def test_a_hostile_path_is_refused_by_the_door(option, valid, cases_root, one_parser, capsys):
    results = {
        case.id: _run_case(index, case, valid, cases_root, capsys)
        for index, case in enumerate(ALL_CASES)
        if (case.command, case.option) == option
    }
    failed = {k: v for k, v in results.items() if v and not v.startswith("skipped: ")}
    assert not failed, "\n\n".join(f"{k}: {v}" for k, v in failed.items())
    assert len(results) - sum(v.startswith("skipped: ") for v in results.values()) > 0


# --------------------------------------------------------------------------- the docs


def _counts() -> dict[str, int]:
    counts = {name: 0 for name in CAUSES}
    for case in ALL_CASES:
        counts[case.name] += 1
    return counts


def test_the_docs_list_every_hostile_class_with_its_count():
    """docs/reliability.md's one-door table: a row per hostile class, naming the class and its count of
    cases (as generated from the parsers; the unreadable and alias skips are stated there)."""
    docs = DOCS.read_text(encoding="utf-8")
    for name, count in _counts().items():
        lines = [ln for ln in docs.splitlines() if ln.startswith(f"| `{name}` |")]
        assert len(lines) == 1, f"no (or more than one) row for {name} in {DOCS}"
        line = lines[0]
        assert "test_a_hostile_path_is_refused_by_the_door" in line, line
        assert f"| {count} |" in line, f"the {name} row does not give its {count} cases: {line}"
