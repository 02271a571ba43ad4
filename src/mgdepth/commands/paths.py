"""One door for every path the user names: each command-line option that names a file or folder is
declared once, on its argparse action, with its kind (:data:`mgdepth.safe_paths.KINDS`), size cap,
format and reader; :func:`check_declared_paths` (called by ``mgdepth.cli`` before any command runs)
puts every given path through the guarded checks of :mod:`mgdepth.safe_paths`, then refuses outputs
that alias inputs. ``tests/reliability/test_one_door.py`` reads the declarations from the parsers.
"""

from __future__ import annotations

import argparse
import importlib
import os
from dataclasses import dataclass
from pathlib import Path

from mgdepth import safe_paths
from mgdepth.errors import MgdepthError

# Caps of the declared input files beyond the text and config caps of mgdepth.safe_paths.
MAX_MODEL_BYTES = 1 << 40  # a checkpoint's weights (mgdepth.checkpoint.files: 1 TiB, below any overflow)
MAX_ARRAY_FILE_BYTES = 16 << 30  # predictions and ground truth (mgdepth.io.MAX_ARRAY_BYTES)
MAX_PEER_FILE_BYTES = 2 << 30  # a peer's .pth/.ckpt (mgdepth.peers.reader.MAX_PEER_BYTES)
MAX_MEDIA_BYTES = 1 << 40  # images (their pixels are capped when read) and videos, which can be long


@dataclass(frozen=True)
class PathSpec:
    """What a path option names. ``fmt``: a cheap structural check (:func:`safe_paths.check_format`);
    ``parse``: ``module:function`` that reads the file (called with the path, its result dropped);
    ``root``: a dataset root whose top level may hold an output file; ``skip``: values that are not paths
    (``numbers``: ``--intrinsics FX FY CX CY``; ``names``: a preset name without a suffix)."""

    kind: str
    max_bytes: int = safe_paths.MAX_TEXT_BYTES
    fmt: str = ""
    parse: str = ""
    root: bool = False
    skip: str = ""
    holds_inputs: bool = False  # an output folder that may hold the inputs (its files' names are checked)

    def __post_init__(self) -> None:
        if self.kind not in safe_paths.KINDS:
            raise ValueError(f"unknown path kind {self.kind!r}")


def declare(action: argparse.Action, kind: str, **spec) -> argparse.Action:
    """Mark the option ``action`` (what ``add_argument`` returned) as naming a path of ``kind``."""
    action.path_spec = PathSpec(kind, **spec)
    return action


def path_spec(action: argparse.Action) -> PathSpec | None:
    return getattr(action, "path_spec", None)


def option_label(action: argparse.Action) -> str:
    """How messages name the option: its longest flag, or a positional's name in capitals (INPUT)."""
    if action.option_strings:
        return max(action.option_strings, key=len)
    return action.dest.upper()


def chosen_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The (sub-)sub-parser that parsed ``args``: ``mgdepth prepare video`` -> prepare's video parser."""
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]  # noqa: SLF001
        if not subs or getattr(args, subs[0].dest, None) is None:
            return parser
        parser = subs[0].choices[getattr(args, subs[0].dest)]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _values(spec: PathSpec, value: object) -> list[Path]:
    items = value if isinstance(value, list) else [value]
    if spec.skip == "numbers" and (len(items) != 1 or _is_number(str(items[0]))):
        return []  # FX FY CX CY, not the one cam.txt (mgdepth.camera.sources reads them the same way)
    paths = []
    for item in items:
        if item is None:
            continue
        text = str(item)
        if spec.skip == "names" and "/" not in text and not Path(text).suffix and not os.path.lexists(text):
            continue
        paths.append(Path(item))
    return paths


def _parse(label: str, path: Path, spec: PathSpec) -> None:
    if not spec.parse:
        return
    module, function = spec.parse.split(":")
    try:
        getattr(importlib.import_module(module), function)(path)
    except MgdepthError as err:
        raise MgdepthError(f"{label}: {err}") from None
    except OSError as err:
        raise MgdepthError(f"{label}: {safe_paths.os_error_message(err)}") from None


def check_path(label: str, path: Path, spec: PathSpec, expected: str = "") -> None:
    """The guarded checks of one path of kind ``spec.kind``; every refusal names ``label`` and ``path``
    (``expected``, the option's help, says what a missing one should have been)."""
    kind = spec.kind
    if kind in (safe_paths.OUTPUT_FILE, safe_paths.OUTPUT_FOLDER):
        safe_paths.check_output_path(label, path, folder=kind == safe_paths.OUTPUT_FOLDER)
        return
    if kind == safe_paths.INPUT_FOLDER or (kind == safe_paths.INPUT_ANY and path.is_dir()):
        safe_paths.check_input_folder(label, path, expected)
        return
    head = safe_paths.check_input_file(label, path, spec.max_bytes, expected)
    if spec.fmt == "media":  # an image (its structure walked, not its pixels decoded) or a video
        from mgdepth.commands.inputs import IMAGE_SUFFIXES

        if path.suffix.lower() in IMAGE_SUFFIXES:
            _parse(label, path, PathSpec(spec.kind, parse="mgdepth.io:verify_image"))
        return
    safe_paths.check_format(label, path, spec.fmt, head, spec.max_bytes)
    _parse(label, path, spec)


def declared(parser: argparse.ArgumentParser) -> list[tuple[argparse.Action, PathSpec]]:
    return [(a, s) for a in parser._actions if (s := path_spec(a)) is not None]  # noqa: SLF001


def check_declared_paths(command: str, parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Every declared input given to the command, in the parser's order; then outputs against inputs;
    then what stands where an output goes (an output aliasing an input is named as such first)."""
    actions = declared(chosen_parser(parser, args))
    outputs = (safe_paths.OUTPUT_FILE, safe_paths.OUTPUT_FOLDER)
    for action, spec in actions:
        for path in _values(spec, getattr(args, action.dest, None)):
            if spec.kind not in outputs:
                check_path(option_label(action), path, spec, str(action.help or ""))
    _refuse_aliasing(command, actions, args)
    for action, spec in actions:
        for path in _values(spec, getattr(args, action.dest, None)):
            if spec.kind in outputs:
                check_path(option_label(action), path, spec)


def _refuse_aliasing(command: str, actions, args: argparse.Namespace) -> None:
    """:func:`safe_paths.refuse_aliasing` with the declared outputs, folder outputs, inputs and roots."""
    inputs: dict[str, Path] = {}
    outputs: dict[str, Path] = {}
    folders, roots = [], []
    for action, spec in actions:
        label = option_label(action)
        paths = _values(spec, getattr(args, action.dest, None))
        if spec.kind in (safe_paths.OUTPUT_FILE, safe_paths.OUTPUT_FOLDER):
            if paths:
                outputs[label] = paths[0]
            if spec.kind == safe_paths.OUTPUT_FOLDER and not spec.holds_inputs:
                folders.append(label)
            continue
        for i, path in enumerate(paths):
            inputs[label + (f" #{i + 1}" if len(paths) > 1 else "")] = _as_read(action.dest, path)
        if spec.root:
            roots.append(label)
    safe_paths.refuse_aliasing(command, inputs, outputs, tuple(folders), tuple(roots))


def _as_read(dest: str, path: Path) -> Path:
    # A run folder given as a checkpoint is read through its checkpoints/ only (its other files are outputs).
    if dest in ("checkpoint", "init_from", "resume", "run_dir"):
        from mgdepth.run_folder import CHECKPOINTS_DIR

        if (path / CHECKPOINTS_DIR).is_dir():
            return path / CHECKPOINTS_DIR
    return path


# Config keys that name a file, declared as the options are (the test reads this table and fails on a key
# whose help names a file but is missing here).
CONFIG_PATH_KEYS = {
    "depth_encoder_init": PathSpec(safe_paths.INPUT_FILE, max_bytes=MAX_PEER_FILE_BYTES, fmt="torch"),
    "pose_encoder_init": PathSpec(safe_paths.INPUT_FILE, max_bytes=MAX_PEER_FILE_BYTES, fmt="torch"),
}


def check_config_paths(cfg: object) -> None:
    """The files the config keys of :data:`CONFIG_PATH_KEYS` name (empty = none), through the door."""
    for key, spec in CONFIG_PATH_KEYS.items():
        value = getattr(cfg, key)
        if value:
            check_path(f"config key '{key}'", Path(value), spec)
