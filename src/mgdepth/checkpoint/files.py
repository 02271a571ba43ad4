"""Finding checkpoint folders: the file names of the format, manifests and their checks, the newest
complete ``last``/``best`` after a kill, and the folder a run, checkpoint or ``.safetensors`` path means
(see :mod:`mgdepth.checkpoint`)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

from mgdepth.errors import MgdepthError
from mgdepth.run_folder import CHECKPOINTS_DIR
from mgdepth.safe_paths import parse_json, read_regular_bytes

FORMAT = "mgdepth-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
STATE_FILE = "training_state.pt"
MANIFEST_FILE = "manifest.json"
LAST, BEST = "last", "best"
KEPT_PREFIX = "step_"  # kept copies (``keep_every``): step_0001000, ...
# A save's temporary and the copy it moves aside: .NAME.tmp-TAG and .NAME.old-TAG beside NAME.
TMP_MARK, OLD_MARK = ".tmp-", ".old-"
MODULE_NAMES = ("depth", "pose", "disc")


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


# The only files a checkpoint folder may list: a manifest naming anything else (``../../.bashrc``, a
# subfolder, an absolute path) is refused, so copying or linking a checkpoint never leaves its folder.
KNOWN_FILES = (WEIGHTS_FILE, STATE_FILE)
MAX_MANIFEST_BYTES = 64 * 1024
MAX_CHECKPOINT_FILE_BYTES = 1 << 40  # 1 TiB: far above any network here, below any overflow


def _weights_path(checkpoint: Path) -> Path:
    return checkpoint if checkpoint.is_file() else checkpoint / WEIGHTS_FILE


def _verify(checkpoint: Path, name: str) -> None:
    if checkpoint.is_file():
        return
    manifest = read_manifest(checkpoint)
    if manifest is None:
        raise MgdepthError(
            f"checkpoint {checkpoint} is incomplete (no valid {MANIFEST_FILE}); use another one."
        )
    info = manifest["files"].get(name)
    if info is None:
        raise MgdepthError(f"checkpoint {checkpoint} holds no {name}; it was saved without it.")
    if file_sha256(checkpoint / name) != info["sha256"]:
        raise MgdepthError(f"{checkpoint / name} is damaged: its SHA-256 differs from {MANIFEST_FILE}.")


def manifest_problem(folder: Path) -> str | None:
    """Why ``folder`` is not a complete checkpoint (None when it is): the manifest unreadable, not an
    mgdepth manifest, naming a file outside :data:`KNOWN_FILES`, a size that is not a plain integer, a
    listed file missing, not a regular file or of another size."""
    path = folder / MANIFEST_FILE
    try:
        manifest = parse_json(read_regular_bytes(path, "checkpoint manifest", MAX_MANIFEST_BYTES), str(path))
    except OSError as err:
        return f"{path} cannot be read ({err.strerror or type(err).__name__})"
    except MgdepthError as err:
        return str(err).rstrip(".")
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        return f"{path} is not an mgdepth checkpoint manifest"
    files = manifest.get("files")
    if not isinstance(files, dict) or WEIGHTS_FILE not in files:
        return f"{path} lists no {WEIGHTS_FILE}"
    step = manifest.get("step", 0)
    if type(step) is not int or not 0 <= step < 1 << 62:
        return f"{path}: step is not a plain non-negative integer"
    for name, info in files.items():
        if name not in KNOWN_FILES:
            return f"{path} lists {name[:80]!r}; a checkpoint holds only {', '.join(KNOWN_FILES)}"
        size = info.get("bytes") if isinstance(info, dict) else None
        digest = info.get("sha256") if isinstance(info, dict) else None
        if type(size) is not int or not 0 <= size <= MAX_CHECKPOINT_FILE_BYTES:
            return f"{path}: the size of {name} is not a plain integer in [0, {MAX_CHECKPOINT_FILE_BYTES}]"
        if not isinstance(digest, str) or len(digest) != 64:
            return f"{path}: the SHA-256 of {name} is not 64 hex digits"
        try:
            info_stat = os.lstat(folder / name)
        except OSError:
            return f"{folder / name} is missing"
        if not stat.S_ISREG(info_stat.st_mode):
            return f"{folder / name} is not a regular file (links and devices are refused)"
        if info_stat.st_size != size:
            return f"{folder / name} is {info_stat.st_size} bytes, the manifest says {size} (truncated?)"
    return None


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest of a complete checkpoint folder (listed files present with the right sizes), else None."""
    if manifest_problem(folder) is not None:
        return None
    return json.loads((folder / MANIFEST_FILE).read_text(encoding="utf-8"))


def verify_files(checkpoint: Path) -> None:
    """Hash every file the manifest of ``checkpoint`` lists; a mismatch -> :class:`MgdepthError`."""
    manifest = read_manifest(checkpoint)
    if manifest is None:
        raise MgdepthError(
            f"checkpoint {checkpoint} is incomplete or damaged: {manifest_problem(checkpoint)}."
        )
    for name in manifest["files"]:
        _verify(checkpoint, name)


def _candidates(parent: Path, name: str) -> list[Path]:
    """``name`` and the aside/temporary copies a killed save may have left of it."""
    found = [parent / name] if (parent / name).is_dir() else []
    if parent.is_dir():
        for prefix in (f".{name}{OLD_MARK}", f".{name}{TMP_MARK}"):
            found += sorted(p for p in parent.iterdir() if p.name.startswith(prefix) and p.is_dir())
    return found


def _newest_complete(parent: Path, name: str) -> Path | None:
    best, best_step = None, -1
    for path in _candidates(parent, name):
        manifest = read_manifest(path)
        if manifest is not None and int(manifest.get("step", 0)) > best_step:
            best, best_step = path, int(manifest.get("step", 0))
    return best


def kept_name(step: int) -> str:
    """The folder name of the copy ``keep_every`` keeps at ``step``."""
    return f"{KEPT_PREFIX}{step:07d}"


def _kept_step(name: str) -> int | None:
    digits = name[len(KEPT_PREFIX) :]
    return int(digits) if name.startswith(KEPT_PREFIX) and digits.isdigit() else None


def kept_checkpoints(checkpoints_dir: str | Path) -> list[tuple[int, Path]]:
    """(step, folder) of every complete kept copy in ``checkpoints_dir``, in step order."""
    parent = Path(checkpoints_dir)
    found = []
    for path in parent.iterdir() if parent.is_dir() else []:
        step = _kept_step(path.name)
        if step is not None and path.is_dir() and read_manifest(path) is not None:
            found.append((step, path))
    return sorted(found)


def _kept_names_with_leftovers(parent: Path) -> list[str]:
    """Kept-copy names present as folders or as the temporaries of a killed copy."""
    names = set()
    for path in parent.iterdir():
        name = path.name
        if name.startswith("."):  # a leftover: the name it was written for
            name = name[1:].split(TMP_MARK)[0].split(OLD_MARK)[0]
        if _kept_step(name) is not None:
            names.add(name)
    return sorted(names)


def recover_checkpoints(checkpoints_dir: str | Path, names: tuple[str, ...] | None = None) -> None:
    """After a kill during a save: put the newest complete copy of each named checkpoint (default:
    ``last``, ``best`` and the kept copies) under its name and delete the leftovers (incomplete
    temporaries, superseded copies)."""
    parent = Path(checkpoints_dir)
    if not parent.is_dir():
        return
    if names is None:
        names = (LAST, BEST, *_kept_names_with_leftovers(parent))
    for name in names:
        final = parent / name
        newest = _newest_complete(parent, name)
        if newest is not None and newest != final:
            if final.exists():
                shutil.rmtree(final)
            os.rename(newest, final)
        for path in _candidates(parent, name):
            if path != final:
                shutil.rmtree(path, ignore_errors=True)


def resume_point(checkpoints_dir: str | Path) -> Path | None:
    """The checkpoint a resume continues from: ``last``, complete and with intact hashes; None when the
    run has no checkpoint at all (it died before its first save). A damaged or missing ``last`` beside
    other checkpoints -> :class:`MgdepthError` naming the file and offering the intact one: a resume
    resumes or refuses, it never silently starts again from step 0 (which would overwrite ``best``)."""
    parent = Path(checkpoints_dir)
    last, best = parent / LAST, parent / BEST
    if not last.exists() and not best.exists():
        return None
    try:
        if not last.exists():
            raise MgdepthError(f"{last} is missing")
        verify_files(last)
        return last
    except MgdepthError as err:
        problem = str(err).rstrip(".")
    offer = f" No other complete checkpoint is in {parent}; start a new run with --out."
    if best.exists() and read_manifest(best) is not None:
        step = read_manifest(best).get("step")
        offer = (
            f" {best} (step {step}) is complete: to go on from it, replace {LAST} by a copy of it "
            f"(rm -r {last} && cp -r {best} {last}) and resume again, or start a new run with "
            f"--init-from {best}."
        )
    raise MgdepthError(
        f"cannot resume from {last}: {problem}. Nothing was changed: the run is not restarted from "
        f"step 0, which would overwrite its logs and checkpoints.{offer}"
    )


def resolve_checkpoint(path: str | Path) -> Path:
    """A run folder -> its best checkpoint, else its last; a checkpoint folder or a ``.safetensors`` file as
    is (a file inside a checkpoint folder gives the folder). Nothing usable -> :class:`MgdepthError`."""
    path = Path(path)
    if path.is_file():
        if path.suffix == ".safetensors":
            return path.parent if read_manifest(path.parent) is not None else path
        if path.name in (STATE_FILE, MANIFEST_FILE) and read_manifest(path.parent) is not None:
            return path.parent
        raise MgdepthError(
            f"{path} is not a checkpoint; give a run folder, a checkpoint folder or a .safetensors file."
        )
    if not path.is_dir():
        raise MgdepthError(
            f"checkpoint {path} does not exist; give a run folder (RUN_DIR) or RUN_DIR/checkpoints/last."
        )
    if read_manifest(path) is not None:
        return path
    if (path / MANIFEST_FILE).exists() or (path / WEIGHTS_FILE).exists():
        raise MgdepthError(
            f"checkpoint {path} is incomplete or damaged ({manifest_problem(path)}); "
            "use another checkpoint, e.g. the run's other one (best/last)."
        )
    for parent in (path / CHECKPOINTS_DIR, path):
        for name in (BEST, LAST):
            found = _newest_complete(parent, name)
            if found is not None:
                return found
    for parent in (path / CHECKPOINTS_DIR, path):  # there, but none complete: say what is wrong
        damaged = [p for name in (BEST, LAST) for p in _candidates(parent, name) if p.name == name]
        if damaged:
            problems = "; ".join(f"{p}: {manifest_problem(p) or 'incomplete'}" for p in damaged)
            raise MgdepthError(
                f"no usable checkpoint in {path}: {problems}. The run's checkpoints are damaged or "
                "unfinished; give another checkpoint folder or .safetensors file."
            )
    raise MgdepthError(
        f"no checkpoint found in {path}: expected {path}/{CHECKPOINTS_DIR}/{BEST} or .../{LAST} with a "
        f"{MANIFEST_FILE}. Train first (mgdepth train --out {path}) or give a checkpoint folder."
    )
