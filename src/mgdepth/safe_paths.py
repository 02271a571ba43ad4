"""Paths between files and commands: outputs never alias inputs, inputs are regular files of bounded size.

Every command that writes calls :func:`refuse_aliasing` with its inputs and outputs before it writes;
every reader of a user-named file goes through :func:`read_regular_bytes` (or checks
:func:`require_regular_file` before handing the path to a library), so a FIFO, a character device or a
file of absurd size is an :class:`MgdepthError` instead of a hang or an exhausted memory.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path

from mgdepth.errors import MgdepthError

# Text files read whole (poses, split lists, calibration, cam.txt, JSON run files).
MAX_TEXT_BYTES = 256 * 1024 * 1024
# Config files and intrinsics: a few KB in practice.
MAX_CONFIG_BYTES = 1024 * 1024
# Shown of a user value inside an error message.
MAX_SHOWN = 120

PathLike = str | os.PathLike
# Files at the top of a dataset root that commands read (the prepared format's split lists and
# settings, the ground truth prepare kitti-gt-depth writes there by default).
ROOT_INPUT_FILES = ("train.txt", "val.txt", "test.txt", "world.json", "gt_depths.npz")


def shown(value: object, limit: int = MAX_SHOWN) -> str:
    """``repr(value)`` cut to ``limit`` characters: error messages never echo unbounded input. Containers
    are summarised by type and length (repr of a YAML alias bomb alone takes minutes)."""
    if isinstance(value, (list, tuple, dict, set)):
        return f"a {type(value).__name__} of {len(value)} items"
    if isinstance(value, str) and len(value) > limit:
        return repr(value[:limit]) + f"... ({len(value)} characters)"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 256:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _not_regular(path: Path, what: str, mode: int) -> MgdepthError:
    return MgdepthError(
        f"{what} {path} is {_kind(mode)}, not a regular file; mgdepth reads only regular files "
        "(a pipe or device could block forever or never end). Give a file."
    )


def require_regular_file(path: PathLike, what: str = "input") -> Path:
    """``path`` if it is (or links to) a regular file; a missing path, a folder, FIFO, device or socket
    -> :class:`MgdepthError`. ``stat`` never blocks, so this is safe before a library opens the file."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise MgdepthError(f"{what} {path} cannot be read: {_os_reason(err)}.") from None
    if not stat.S_ISREG(mode):
        raise _not_regular(path, what, mode)
    return path


def _os_reason(err: OSError) -> str:
    if err.errno == errno.ELOOP:
        return "a symlink loop"
    if err.errno == errno.ENOENT:
        return "it does not exist"
    return err.strerror or str(err)


def os_error_message(err: OSError) -> str:
    """One paragraph for an ``OSError`` that reached the command line: the path and the system's reason."""
    where = " -> ".join(str(f) for f in (err.filename, err.filename2) if f is not None) or "a file"
    return (
        f"{where}: {_os_reason(err)} (errno {err.errno}). Check that the path exists and is writable, that "
        "the file system is not read-only or full and that no file is in the way, then rerun."
    )


def read_regular_bytes(path: PathLike, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``. The file is opened non-blocking (a FIFO
    does not hang the open) and checked with ``fstat`` on the open descriptor (no race with a swap).
    Missing files raise ``FileNotFoundError`` as ``read_bytes`` does, so callers keep their messages."""
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise MgdepthError(f"{what} {path} cannot be read: a symlink loop.") from None
        raise
    info = os.fstat(fd)  # before fdopen, which refuses folders with its own IsADirectoryError
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise _not_regular(path, what, info.st_mode)
    with os.fdopen(fd, "rb") as f:
        if info.st_size > max_bytes:
            raise MgdepthError(
                f"{what} {path} is {info.st_size} bytes, above the {max_bytes} byte limit for this kind "
                "of file; check that it is the right file."
            )
        data = f.read(max_bytes + 1)  # a file growing while read stops at the limit too
    if len(data) > max_bytes:
        raise MgdepthError(f"{what} {path} grew past the {max_bytes} byte limit while being read.")
    return data


def read_regular_text(path: PathLike, what: str = "file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """:func:`read_regular_bytes` decoded as UTF-8 (``UnicodeDecodeError`` as ``read_text`` raises it)."""
    return read_regular_bytes(path, what, max_bytes).decode("utf-8")


# --------------------------------------------------------------------------- lock and marker files

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def _link_refused(path: Path, what: str) -> MgdepthError:
    try:
        target = f" (pointing to {shown(os.readlink(path))})"
    except OSError:
        target = ""
    return MgdepthError(
        f"{what} {path} is a symlink{target}; mgdepth never writes a lock or marker file through a link "
        "(that would write outside the folder). Remove the link and rerun."
    )


def open_marker(path: PathLike, what: str = "marker file", write: bool = True, append: bool = False) -> int:
    """An open descriptor of the lock or marker file ``path``, never through a link: created with
    ``O_CREAT | O_EXCL | O_NOFOLLOW``, or, when it exists, opened with ``O_NOFOLLOW`` (and non-blocking).
    A symlink there (live or dangling), a FIFO, device or folder, or a hard link of another file is an
    :class:`MgdepthError` naming ``path``; other ``OSError`` propagate. ``write=False`` opens read-only and
    creates nothing; ``append`` opens for appending."""
    path = Path(path)
    access = (os.O_WRONLY | os.O_APPEND if append else os.O_RDWR) if write else os.O_RDONLY
    flags = access | _NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
    for _ in range(100):
        if write:
            try:
                fd = os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o666)
                break
            except FileExistsError:
                pass  # a file, or a symlink (O_EXCL never follows one): opened below without following
        try:
            fd = os.open(path, flags)
            break
        except FileNotFoundError:
            if not write:
                raise
            continue  # removed between the two opens: create it again
        except OSError as err:
            if err.errno in (errno.ELOOP, errno.EMLINK) and os.path.islink(path):
                raise _link_refused(path, what) from None
            raise
    else:
        raise MgdepthError(f"{what} {path} kept appearing and disappearing while opened; is another "
                           "process creating and removing it? Stop it and rerun.")
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise MgdepthError(
            f"{what} {path} is {_kind(info.st_mode)}, not a regular file; remove it and rerun (mgdepth "
            "writes its lock and marker files as plain files)."
        )
    if info.st_nlink > 1:
        os.close(fd)
        raise MgdepthError(
            f"{what} {path} is a hard link of another file ({info.st_nlink} links); writing it would change "
            "that file too. Remove it and rerun."
        )
    if write:
        os.set_blocking(fd, True)
    return fd


def write_marker(path: PathLike, text: str, what: str = "marker file") -> None:
    """Write ``text`` as the whole content of the marker file ``path`` through :func:`open_marker` (never
    through a symlink or onto a hard link of another file)."""
    fd = open_marker(path, what)
    try:
        os.ftruncate(fd, 0)
        data = text.encode("utf-8")
        written = 0
        while written < len(data):
            written += os.pwrite(fd, data[written:], written)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- outputs vs inputs


def _resolved(path: PathLike) -> Path | None:
    try:
        return Path(path).resolve()
    except (OSError, RuntimeError):  # a symlink loop: the reader of that input reports it
        return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)  # hard links and bind mounts too
    except OSError:
        return False


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def refuse_aliasing(
    command: str,
    inputs: Mapping[str, PathLike | None],
    outputs: Mapping[str, PathLike | None],
    folder_outputs: tuple[str, ...] = (),
    roots: tuple[str, ...] = (),
) -> None:
    """Refuse outputs that are, or would write into, one of the inputs (resolved through symlinks).

    ``inputs`` maps a label (``--gt``, ``SCENE``) to a path read by the command: a file, or a folder whose
    whole content is read. ``outputs`` maps labels to paths written; those named in ``folder_outputs``
    are folders the command fills. A file output may not be an input file nor lie inside an input
    folder; a folder output may not be, contain or lie inside an input.

    Inputs named in ``roots`` are dataset roots read through their split lists and subfolders (scenes,
    drives): a file output may sit directly in such a root (``--json DATA/results.json``), never in one
    of its subfolders nor onto a split list."""
    ins = [(label, Path(p), _resolved(p)) for label, p in inputs.items() if p is not None]
    for out_label, out_path in outputs.items():
        if out_path is None:
            continue
        out = _resolved(out_path)
        if out is None:
            raise MgdepthError(f"{command}: {out_label} {out_path} cannot be resolved (a symlink loop).")
        for in_label, in_path, source in ins:
            if source is None:
                continue
            clash = _inside(out, source) or _same_file(out, source)
            if clash and in_label in roots and out_label not in folder_outputs and out.parent == source:
                clash = out.name in ROOT_INPUT_FILES  # beside the scenes: only the split lists are read
            if out_label in folder_outputs:
                clash = clash or _inside(source, out)
            if clash:
                relation = "is" if out == source or _same_file(out, source) else (
                    "lies inside" if _inside(out, source) else "contains"
                )
                raise MgdepthError(
                    f"{command}: {out_label} {out_path} {relation} the input {in_label} {in_path} "
                    f"(resolved: {out} / {source}); writing there could overwrite or delete the input. "
                    f"Choose an {out_label} outside the inputs."
                )


def _label(dest: str) -> str:
    return dest.upper() if dest in ("input", "inputs", "run_dir") else f"--{dest.replace('_', '-')}"


def _as_input(dest: str, path: Path, checkpoint_args: tuple[str, ...]) -> Path:
    # A run folder given as a checkpoint is read through its checkpoints/ only (its other files are outputs).
    # The name is mgdepth.run_folder.CHECKPOINTS_DIR, spelled here: safe_paths sits below run_folder.
    if dest in checkpoint_args and (path / "checkpoints").is_dir():
        return path / "checkpoints"
    return path


def check_command_paths(
    command: str,
    args: object,
    outputs: tuple[str, ...] = (),
    folder_outputs: tuple[str, ...] = (),
    unchecked: tuple[str, ...] = (),
    checkpoint_args: tuple[str, ...] = ("checkpoint", "init_from", "resume", "run_dir"),
    path_args: tuple[str, ...] = (),
    roots: tuple[str, ...] = (),
) -> None:
    """:func:`refuse_aliasing` for a parsed command line: the arguments named in ``outputs`` (files) and
    ``folder_outputs`` are written, every other path argument (or list of paths) is an input.
    ``path_args`` names options parsed as plain strings that are paths all the same."""
    values = {
        dest: Path(value) if dest in path_args and isinstance(value, str) else value
        for dest, value in vars(args).items()
    }
    written = {_label(d): values.get(d) for d in (*outputs, *folder_outputs)}
    inputs: dict[str, Path] = {}
    for dest, value in values.items():
        if dest in outputs or dest in folder_outputs or dest in unchecked or dest.startswith("_"):
            continue
        items = value if isinstance(value, list) else [value]
        for i, item in enumerate(items):
            if isinstance(item, Path):
                key = _label(dest) + (f" #{i + 1}" if len(items) > 1 else "")
                inputs[key] = _as_input(dest, item, checkpoint_args)
    refuse_aliasing(
        command, inputs, written, tuple(_label(d) for d in folder_outputs), tuple(_label(d) for d in roots)
    )


def refuse_overwriting(command: str, outputs: Iterable[Path], inputs: Iterable[Path]) -> None:
    """Per-item outputs (one file per input image): none may be one of the input files."""
    sources = {r for r in map(_resolved, inputs) if r is not None}
    for out in outputs:
        if _resolved(out) in sources:
            raise MgdepthError(
                f"{command}: the output {out} would overwrite an input file of the same name; choose an "
                "--out folder that does not hold the inputs."
            )


def _finite_float(text: str) -> float:
    value = float(text)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{text[:40]} is not a finite number")
    return value


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _duplicate_key(what: str, key: object, where: str = "") -> MgdepthError:
    return MgdepthError(
        f"{what}: the key {shown(key)} appears twice{where}; a parser would silently keep only one of "
        "the values. Remove one of them."
    )


def _unique_pairs(what: str):
    def hook(pairs: list[tuple[str, object]]) -> dict:
        out: dict = {}
        for key, value in pairs:
            if key in out:
                raise _duplicate_key(what, key)
            out[key] = value
        return out

    return hook


def parse_json(
    text: str | bytes, what: str, advice: str = "delete or regenerate it", finite: bool = True
) -> object:
    """``json.loads`` that refuses what Python's json accepts but JSON does not (``NaN``, ``Infinity``),
    numbers that overflow to infinity (``1e999``), a key given twice in one object (json keeps the last
    silently) and nesting deep enough to exhaust the stack. ``finite=False`` lets non-finite numbers
    through, for a caller that names the key holding one (the config)."""
    import json

    try:
        hook = _unique_pairs(what)
        if not finite:
            return json.loads(text, object_pairs_hook=hook)
        return json.loads(text, parse_float=_finite_float, parse_constant=_no_constant,
                          object_pairs_hook=hook)
    except RecursionError:
        reason = "it is nested too deeply to be a real file"
    except ValueError as err:  # JSONDecodeError, a non-finite number, bad UTF-8
        reason = shown(str(err))
    raise MgdepthError(f"{what} is not valid JSON ({reason}); {advice}.")


def parse_yaml(
    text: str, what: str, constructors: Mapping[str, object] | None = None, advice: str = "fix it"
) -> object:
    """YAML read with :class:`yaml.SafeLoader` (no tags that build objects) that also refuses anchors and
    aliases (``&a`` / ``*a``: an alias bomb of a few hundred bytes expands to 10^9 values), a key given
    twice in one mapping (YAML keeps the last silently) and nesting deep enough to exhaust the stack.
    ``constructors`` maps extra tags to SafeLoader constructors (OpenCV's ``!!opencv-matrix``). Every
    problem is an :class:`MgdepthError` naming ``what`` and the line."""
    import yaml

    class Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                kind = "alias" if isinstance(event, yaml.AliasEvent) else "anchor"
                raise MgdepthError(
                    f"{what} line {event.start_mark.line + 1}: YAML {kind}s (&name, *name) are not accepted "
                    "(a few of them can expand into billions of values); write the values out."
                )
            return super().compose_node(parent, index)

        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen: dict = {}
                for key_node, _ in node.value:
                    line = key_node.start_mark.line + 1
                    if key_node.tag == "tag:yaml.org,2002:merge":
                        raise MgdepthError(f"{what} line {line}: YAML merge keys (<<) are not accepted; "
                                           "write the keys out.")
                    key = self.construct_object(key_node, deep=True)
                    try:
                        first = seen.get(key)
                    except TypeError:
                        raise MgdepthError(
                            f"{what} line {line}: a mapping key must be a plain value, not {shown(key)}."
                        ) from None
                    if first is not None:
                        raise _duplicate_key(what, key, f" (lines {first} and {line})")
                    seen[key] = line
            return super().construct_mapping(node, deep)

    for tag, constructor in (constructors or {}).items():
        Loader.add_constructor(tag, constructor)
    try:
        return yaml.load(text, Loader=Loader)  # noqa: S506 - a SafeLoader subclass
    except RecursionError:
        reason = "it is nested too deeply to be a real file"
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        reason = where + " ".join(str(err.problem or err.context or "a syntax error")[:300].split())
    except (yaml.YAMLError, ValueError, TypeError, OverflowError) as err:
        # ValueError: a scalar the loader cannot build (!!int x, 2001-13-01, an int of > 4300 digits)
        reason = " ".join(str(err)[:300].split())
    raise MgdepthError(f"{what} is not valid YAML ({reason}); {advice}.")


def read_json(path: PathLike, what: str = "JSON file", max_bytes: int = MAX_CONFIG_BYTES) -> object:
    """A JSON file (regular, at most ``max_bytes``) parsed by :func:`parse_json`; problems name ``path``."""
    return parse_json(read_regular_bytes(path, what, max_bytes), f"{what} {path}")


# --------------------------------------------------------------------------- the door: user-named paths

# The kinds of path a command-line option or config key names (mgdepth.commands.paths declares them).
INPUT_FILE = "input file"
INPUT_FOLDER = "input folder"
INPUT_ANY = "input file or folder"
OUTPUT_FILE = "output file"
OUTPUT_FOLDER = "output folder"
KINDS = (INPUT_FILE, INPUT_FOLDER, INPUT_ANY, OUTPUT_FILE, OUTPUT_FOLDER)
# Bytes read from the start of an input file to tell a real file from a sparse or pre-allocated one.
HEAD_BYTES = 4096


def display_path(path: PathLike) -> str:
    """``path`` as text that can always be printed: bytes that are not UTF-8 shown as ``\\xff``."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def _door_error(label: str, path: PathLike, cause: str) -> MgdepthError:
    return MgdepthError(f"{label} {display_path(path)}: {cause}")


def check_utf8_name(label: str, path: PathLike) -> None:
    """Path names must be UTF-8: they are written into JSON, run folders and messages."""
    try:
        os.fsencode(path).decode("utf-8")
    except UnicodeDecodeError:
        raise _door_error(
            label, path, "the name is not valid UTF-8 (it could not be written into the run's JSON and text "
            "files or shown in messages); rename it with UTF-8 characters and rerun."
        ) from None


def _link_cause(path: Path) -> str | None:
    """Why the symlink ``path`` cannot be followed (a loop, nothing at its end), or None."""
    try:
        os.stat(path)
    except OSError as err:
        if err.errno == errno.ELOOP:
            return "is a symlink loop; replace the link by the real path."
        try:
            target = shown(os.readlink(path))
        except OSError:
            target = "?"
        return f"is a dangling symlink (to {target}, which does not exist); fix or remove the link."
    return None


def _existing_mode(label: str, path: Path, missing: str) -> int:
    """The mode of what ``path`` names (links followed); a missing path, a broken link -> MgdepthError."""
    try:
        os.lstat(path)
    except OSError as err:
        cause = missing if err.errno == errno.ENOENT else f"cannot be read: {_os_reason(err)}; check it."
        raise _door_error(label, path, cause) from None
    if os.path.islink(path) and (cause := _link_cause(path)) is not None:
        raise _door_error(label, path, cause)
    try:
        return os.stat(path).st_mode
    except OSError as err:
        raise _door_error(label, path, f"cannot be read: {_os_reason(err)}.") from None


def _missing(expected: str) -> str:
    return "does not exist; check the path" + (f" ({shown(expected, 200)})." if expected else ".")


def check_input_file(
    label: str, path: PathLike, max_bytes: int = MAX_TEXT_BYTES, expected: str = ""
) -> bytes:
    """Refuse what ``path`` must not be as an input file (missing, a broken link, a folder, FIFO or
    device, unreadable, empty, over ``max_bytes``, a head of zero bytes) and return its first
    :data:`HEAD_BYTES` bytes. Opened non-blocking and checked with ``fstat``: a FIFO never hangs it.
    ``expected`` (the option's help) says what a missing path should have been."""
    path = Path(path)
    check_utf8_name(label, path)
    _existing_mode(label, path, _missing(expected))
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        raise _door_error(label, path, f"cannot be read: {_os_reason(err)}; check its permissions.") from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise _door_error(label, path, "is a folder; give a file.")
        if not stat.S_ISREG(info.st_mode):
            raise _door_error(label, path, f"is {_kind(info.st_mode)}, not a regular file; give a file "
                              "(a pipe or device could block forever or never end).")
        if info.st_size == 0:
            raise _door_error(label, path, "is empty (0 bytes); give the complete file.")
        if info.st_size > max_bytes:
            raise _door_error(label, path, f"is {info.st_size} bytes, above the {max_bytes} byte limit for "
                              "this kind of file; check that it is the right file.")
        head = os.pread(fd, HEAD_BYTES, 0)
    finally:
        os.close(fd)
    if not head.strip(b"\0"):
        raise _door_error(label, path, f"starts with {len(head)} zero bytes, which no file mgdepth reads "
                          "does (a sparse or pre-allocated file, an unfinished download?); give the complete "
                          "file.")
    return head


def check_input_folder(label: str, path: PathLike, expected: str = "") -> None:
    """Refuse an input folder that is missing, a broken link, not a folder or unreadable."""
    path = Path(path)
    check_utf8_name(label, path)
    mode = _existing_mode(label, path, _missing(expected))
    if not stat.S_ISDIR(mode):
        what = "a file" if stat.S_ISREG(mode) else _kind(mode)
        raise _door_error(label, path, f"is not a folder: it is {what}; give a folder.")
    try:
        with os.scandir(path) as entries:
            next(entries, None)
    except OSError as err:
        raise _door_error(label, path, f"cannot be read: {_os_reason(err)}; check its permissions.") from None


def check_output_path(label: str, path: PathLike, folder: bool) -> None:
    """Refuse an output whose place is taken by what it must not replace or write through: a broken
    link, a FIFO or device, a folder where a file goes, a file where a folder goes."""
    path = Path(path)
    check_utf8_name(label, path)
    if not os.path.lexists(path):
        return
    mode = _existing_mode(label, path, "does not exist; check the path.")
    if folder and not stat.S_ISDIR(mode):
        what = "a file" if stat.S_ISREG(mode) else _kind(mode)
        raise _door_error(label, path, f"is not a folder: it is {what}; give a folder to write into (or "
                          "remove what is there).")
    if not folder and stat.S_ISDIR(mode):
        raise _door_error(label, path, "is a folder; give the name of the file to write.")
    if not folder and not stat.S_ISREG(mode):
        raise _door_error(label, path, f"is {_kind(mode)}, not a regular file; mgdepth writes its outputs "
                          "as regular files: choose another name (or remove it).")


def _check_zip(label: str, path: Path, what: str = "is not a complete zip archive") -> None:
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        raise _door_error(label, path, f"{what} ({shown(str(err))}): truncated or damaged; give the "
                          "complete file (download or write it again).") from None
    if not names:
        raise _door_error(label, path, f"{what}: a zip archive holding nothing; give the complete file.")


def _check_npy(label: str, path: Path, size: int) -> None:
    import numpy as np

    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            fmt = np.lib.format
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(f)
            offset = f.tell()
    except (ValueError, OSError, SyntaxError, TypeError) as err:
        raise _door_error(label, path, f"has no valid .npy header ({shown(str(err))}); give the complete "
                          "file.") from None
    count = 1
    for n in shape:
        count *= int(n)
    expected = offset + count * dtype.itemsize
    if not dtype.hasobject and size < expected:
        raise _door_error(label, path, f"is truncated: {size} bytes where its header {shape} {dtype} needs "
                          f"{expected}; give the complete file.")


# Files of a checkpoint folder that stand for the folder (mgdepth.checkpoint.files.resolve_checkpoint).
CHECKPOINT_MEMBER_FILES = ("training_state.pt", "manifest.json")


def _check_safetensors(label: str, path: Path, head: bytes, size: int) -> None:
    if path.name in CHECKPOINT_MEMBER_FILES:
        return  # the checkpoint folder it sits in is read
    if path.suffix != ".safetensors":
        raise _door_error(label, path, "is not a checkpoint; give a run folder, a checkpoint folder or a "
                          ".safetensors file (mgdepth never unpickles .pt/.pth files: mgdepth convert reads "
                          "a peer's).")
    n = int.from_bytes(head[:8], "little") if len(head) >= 8 else -1
    reason = ""
    if not 2 <= n <= size - 8 or n > MAX_CONFIG_BYTES * 100:
        reason = "its header length does not fit the file"
    else:
        with open(path, "rb") as f:
            f.seek(8)
            try:
                header = parse_json(f.read(n), f"{label} {display_path(path)} header")
            except MgdepthError as err:
                reason = str(err)
                header = {}
        ends = [v["data_offsets"][1] for v in header.values() if isinstance(v, dict) and "data_offsets" in v]
        if not reason and ends and 8 + n + max(ends) > size:
            reason = f"it is truncated ({size} bytes, its tensors need {8 + n + max(ends)})"
    if reason:
        raise _door_error(label, path, f"is not a complete .safetensors file: {reason}; give the complete "
                          "file (a checkpoint folder or its model.safetensors).")


def check_format(label: str, path: PathLike, fmt: str, head: bytes, max_bytes: int = MAX_TEXT_BYTES) -> None:
    """Cheap structural checks of an input file of format ``fmt`` (truncation, the wrong kind of file):
    ``text`` UTF-8, ``yaml`` / ``json`` parsed by :func:`parse_yaml` / :func:`parse_json`, ``zip``
    (``.npz``), ``npy-npz``, ``safetensors``, ``torch`` (a zip or pickle). The readers check the rest."""
    path = Path(path)
    size = os.stat(path).st_size
    if fmt in ("text", "yaml", "json"):
        try:
            text = read_regular_text(path, label, max_bytes)
        except UnicodeDecodeError as err:
            cause = f"is not UTF-8 text (byte {err.start}); give the text file."
            raise _door_error(label, path, cause) from None
        if fmt == "yaml":
            parse_yaml(text, f"{label} {display_path(path)}")
        elif fmt == "json":
            parse_json(text, f"{label} {display_path(path)}")
    elif fmt == "torch" and head.startswith(b"PK"):
        _check_zip(label, path, "cannot be read as a PyTorch checkpoint: not a complete zip archive")
    elif fmt == "zip" or (fmt == "npy-npz" and head.startswith(b"PK")):
        _check_zip(label, path)
    elif fmt == "npy-npz":
        _check_npy(label, path, size)
    elif fmt == "safetensors":
        _check_safetensors(label, path, head, size)
    elif fmt == "torch" and not head.startswith(b"\x80"):
        raise _door_error(label, path, "cannot be read as a PyTorch checkpoint: it is neither torch's zip "
                          "format nor a pickle; give the .pth/.ckpt file itself.")
    elif fmt not in ("", "torch"):
        raise ValueError(f"unknown file format {fmt!r}")
