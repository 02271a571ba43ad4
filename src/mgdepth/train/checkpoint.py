"""Checkpoints: safetensors weights + a weights-only training state, written atomically.

A checkpoint is a folder::

    model.safetensors    every tensor of every network, keys "depth.*", "pose.*", "disc.*";
                         metadata: format, version, config (JSON), architecture, step, epoch
    training_state.pt    optimiser/scaler states, RNG states, step, epoch, position in the epoch,
                         best metric, bad-step count; plain containers and tensors only, read with
                         torch.load(weights_only=True)
    manifest.json        written last: file sizes and SHA-256 sums; without it the folder is incomplete

The folder is written under a temporary name in the same parent and renamed into place; the
previous folder of that name is moved aside first and deleted after. A kill at any moment leaves
either the old or the new folder complete, and :func:`recover_checkpoints` (run before training)
puts the newest complete one back under its name. Nothing here unpickles arbitrary objects.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import uuid
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mgdepth.config import Config, apply_overrides
from mgdepth.errors import MgdepthError
from mgdepth.io import apply_umask

FORMAT = "mgdepth-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
STATE_FILE = "training_state.pt"
MANIFEST_FILE = "manifest.json"
CHECKPOINTS_DIR = "checkpoints"
LAST, BEST = "last", "best"
MODULE_NAMES = ("depth", "pose", "disc")
# Config keys that decide which tensors exist and their shapes.
ARCHITECTURE_KEYS = (
    "depth_encoder",
    "depth_decoder",
    "num_scales",
    "sequence_length",
    "use_mask",
    "mask_skips",
    "pose_encoder",
    "use_gan",
    "disc_base_channels",
)
_SHOW = 5  # names of each kind of mismatch listed in an error


@dataclass
class Progress:
    """Counters of a run, stored in the training state."""

    step: int = 0  # optimisation steps done (skipped ones included)
    epoch: int = 0  # current epoch (0-based)
    batch_in_epoch: int = 0  # batches of ``epoch`` already consumed
    best_metric: float | None = None
    best_metric_name: str = ""
    bad_steps: int = 0
    elapsed_s: float = 0.0


def architecture_string(nets, cfg: Config) -> str:
    classes = " ".join(f"{name}={type(m).__name__}" for name, m in nets.modules().items())
    keys = " ".join(f"{k}={getattr(cfg, k)}" for k in ARCHITECTURE_KEYS)
    return f"{classes} {keys}"


def _state_tensors(nets, names: list[str] | None = None) -> dict[str, torch.Tensor]:
    """Every parameter and buffer, prefixed by its network name, as contiguous CPU copies."""
    out: dict[str, torch.Tensor] = {}
    for name, module in nets.modules().items():
        if names is not None and name not in names:
            continue
        for key, tensor in module.state_dict().items():
            out[f"{name}.{key}"] = tensor.detach().to("cpu", copy=True).contiguous()
    return out


# --------------------------------------------------------------------------- RNG states


def capture_rng_state() -> dict[str, Any]:
    """torch/CUDA/numpy/python RNG states as tensors, ints and lists (loadable with weights_only)."""
    alg, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    cuda = []
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        cuda = list(torch.cuda.get_rng_state_all())
    return {
        "torch": torch.get_rng_state(),
        "cuda": cuda,
        "numpy": {
            "algorithm": str(alg),
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": int(version), "internal": [int(v) for v in internal], "gauss_next": gauss_next},
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    try:
        torch.set_rng_state(state["torch"])
        if (
            state.get("cuda")
            and torch.cuda.is_available()
            and len(state["cuda"]) == torch.cuda.device_count()
        ):
            torch.cuda.set_rng_state_all(state["cuda"])
        npy = state["numpy"]
        np.random.set_state(
            (
                npy["algorithm"],
                npy["keys"].numpy().astype(np.uint32),
                npy["pos"],
                npy["has_gauss"],
                npy["cached_gaussian"],
            )
        )
        py = state["python"]
        random.setstate((py["version"], tuple(py["internal"]), py["gauss_next"]))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise MgdepthError(
            f"the stored RNG state is malformed ({err}); the checkpoint cannot be resumed exactly."
        ) from err


# --------------------------------------------------------------------------- writing


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems cannot fsync folders; the rename is still atomic
    finally:
        os.close(fd)


def _write_folder(
    tmp: Path, nets, cfg: Config, progress: Progress, train_state: dict[str, Any] | None
) -> None:
    from safetensors.torch import save_file

    tmp.mkdir(parents=True)
    metadata = {
        "format": FORMAT,
        "version": str(FORMAT_VERSION),
        "config": json.dumps(cfg.to_dict(), sort_keys=True),
        "architecture": architecture_string(nets, cfg),
        "step": str(progress.step),
        "epoch": str(progress.epoch),
    }
    save_file(_state_tensors(nets), str(tmp / WEIGHTS_FILE), metadata=metadata)
    files = [WEIGHTS_FILE]
    if train_state is not None:
        torch.save(
            {"format": FORMAT, "version": FORMAT_VERSION, "progress": asdict(progress), **train_state},
            tmp / STATE_FILE,
        )
        files.append(STATE_FILE)
    for name in files:
        apply_umask(tmp / name)  # safetensors writes 0600; a shared run folder needs the umask's mode
        _fsync_file(tmp / name)
    manifest = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "step": progress.step,
        "epoch": progress.epoch,
        "architecture": metadata["architecture"],
        "files": {
            name: {"bytes": (tmp / name).stat().st_size, "sha256": _sha256(tmp / name)} for name in files
        },
    }
    (tmp / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    _fsync_file(tmp / MANIFEST_FILE)
    _fsync_dir(tmp)


def _publish(final: Path, fill) -> Path:
    """Run ``fill(tmp)`` to build a complete folder beside ``final``, then swap it in: ``final`` is moved
    aside, ``tmp`` renamed onto it, the aside copy deleted. Write errors -> :class:`MgdepthError` with the
    previous folder kept."""
    from safetensors import SafetensorError

    parent = final.parent
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = parent / f".{final.name}.tmp-{tag}"
    old = None
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fill(tmp)
        if final.exists():
            old = parent / f".{final.name}.old-{tag}"
            os.rename(final, old)
        os.rename(tmp, final)
        _fsync_dir(parent)
    except (OSError, RuntimeError, SafetensorError) as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if not final.exists():
            recover_checkpoints(parent, names=(final.name,))
        reason = getattr(err, "strerror", None) or str(err)
        raise MgdepthError(
            f"saving checkpoint {final} failed: {reason}. The previous checkpoint (if any) was kept; "
            "free disk space or fix the folder's permissions and resume the run."
        ) from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return final


def save_checkpoint(
    folder: str | Path,
    nets,
    cfg: Config,
    progress: Progress,
    train_state: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint folder atomically (see the module docstring). ``train_state`` holds
    ``optimizers``, ``schedulers``, ``scaler`` and ``rng``; None writes weights only. A failed write
    (disk full, permissions) raises :class:`MgdepthError` and leaves the previous folder in place."""
    return _publish(Path(folder), lambda tmp: _write_folder(tmp, nets, cfg, progress, train_state))


def copy_checkpoint(source: str | Path, folder: str | Path) -> Path:
    """Publish a copy of the complete checkpoint ``source`` as ``folder`` (atomically, like a save).
    Files are hard-linked where the filesystem allows it: checkpoint files are never modified in place,
    so ``best`` can share them with the ``last`` it was taken from."""
    source = Path(source)
    manifest = read_manifest(source)
    if manifest is None:
        raise MgdepthError(f"cannot copy checkpoint {source}: {manifest_problem(source)}.")
    verify_files(source)  # every file it brings is hashed before it is linked or copied

    def fill(tmp: Path) -> None:
        tmp.mkdir(parents=True)
        for name in [*manifest["files"], MANIFEST_FILE]:
            try:
                os.link(source / name, tmp / name)
            except OSError:
                shutil.copy2(source / name, tmp / name)
                _fsync_file(tmp / name)
        _fsync_dir(tmp)

    return _publish(Path(folder), fill)


# --------------------------------------------------------------------------- finding checkpoints


# The only files a checkpoint folder may list: a manifest naming anything else (``../../.bashrc``, a
# subfolder, an absolute path) is refused, so copying or linking a checkpoint never leaves its folder.
KNOWN_FILES = (WEIGHTS_FILE, STATE_FILE)
MAX_MANIFEST_BYTES = 64 * 1024
MAX_CHECKPOINT_FILE_BYTES = 1 << 40  # 1 TiB: far above any network here, below any overflow


def manifest_problem(folder: Path) -> str | None:
    """Why ``folder`` is not a complete checkpoint (None when it is): the manifest unreadable, not an
    mgdepth manifest, naming a file outside :data:`KNOWN_FILES`, a size that is not a plain integer, a
    listed file missing, not a regular file or of another size."""
    import stat

    from mgdepth.safe_paths import parse_json, read_regular_bytes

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
        for prefix in (f".{name}.old-", f".{name}.tmp-"):
            found += sorted(p for p in parent.iterdir() if p.name.startswith(prefix) and p.is_dir())
    return found


def _newest_complete(parent: Path, name: str) -> Path | None:
    best, best_step = None, -1
    for path in _candidates(parent, name):
        manifest = read_manifest(path)
        if manifest is not None and int(manifest.get("step", 0)) > best_step:
            best, best_step = path, int(manifest.get("step", 0))
    return best


def recover_checkpoints(checkpoints_dir: str | Path, names: tuple[str, ...] = (LAST, BEST)) -> None:
    """After a kill during a save: put the newest complete copy of each named checkpoint (``last``,
    ``best``) under its name and delete the leftovers (incomplete temporaries, superseded copies)."""
    parent = Path(checkpoints_dir)
    if not parent.is_dir():
        return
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
    raise MgdepthError(
        f"no checkpoint found in {path}: expected {path}/{CHECKPOINTS_DIR}/{BEST} or .../{LAST} with a "
        f"{MANIFEST_FILE}. Train first (mgdepth train --out {path}) or give a checkpoint folder."
    )


# --------------------------------------------------------------------------- reading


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
    if _sha256(checkpoint / name) != info["sha256"]:
        raise MgdepthError(f"{checkpoint / name} is damaged: its SHA-256 differs from {MANIFEST_FILE}.")


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a checkpoint (folder or ``.safetensors`` file), checked against its
    manifest."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    checkpoint = Path(path)
    weights = _weights_path(checkpoint)
    if not weights.is_file():
        raise MgdepthError(f"checkpoint {checkpoint} has no {WEIGHTS_FILE}.")
    _verify(checkpoint, WEIGHTS_FILE)
    try:
        with safe_open(str(weights), framework="pt") as f:
            metadata = dict(f.metadata() or {})
        tensors = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as err:
        raise MgdepthError(f"{weights} is not a readable safetensors file ({err}).") from err
    if metadata.get("format") != FORMAT:
        raise MgdepthError(
            f"{weights} is a safetensors file but not an mgdepth checkpoint (no '{FORMAT}' metadata)."
        )
    broken = [k for k, t in tensors.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if broken:  # NaN/Inf weights would write NaN depth and report success
        raise MgdepthError(
            f"{weights} holds NaN or Inf weights in {_listing('tensors', sorted(broken))}; the training "
            "diverged or the file is damaged. Use another checkpoint (e.g. the run's best)."
        )
    return tensors, metadata


def config_from_metadata(metadata: dict[str, str], source: str) -> Config:
    # Checked before any network is built from it: a crafted config must not allocate or recurse.
    try:
        values = json.loads(metadata["config"])
    except (KeyError, ValueError, RecursionError) as err:
        reason = "nested too deeply" if isinstance(err, RecursionError) else type(err).__name__
        raise MgdepthError(
            f"checkpoint {source} stores no readable config ({reason}); nothing was built from it. Use a "
            "checkpoint written by mgdepth train."
        ) from None
    if not isinstance(values, dict) or not all(isinstance(k, str) for k in values):
        raise MgdepthError(
            f"checkpoint {source} stores a config that is not a mapping of key: value; use a checkpoint "
            "written by mgdepth train."
        )
    # Checkpoints from before depth_decoder existed all have SC-SfMLearner's decoder.
    values.setdefault("depth_decoder", "sc-sfmlearner")
    return apply_overrides(Config(), values, source=f"the config stored in {source}").validate()


def read_config(path: str | Path) -> Config:
    checkpoint = resolve_checkpoint(path)
    _, metadata = read_weights(checkpoint)
    return config_from_metadata(metadata, str(checkpoint))


def _listing(kind: str, names: list[str]) -> str:
    more = f" and {len(names) - _SHOW} more" if len(names) > _SHOW else ""
    return f"{len(names)} {kind} ({', '.join(names[:_SHOW])}{more})"


def load_weights(
    nets,
    path: str | Path,
    modules: list[str] | None = None,
    strict: bool = True,
    expected_architecture: str | None = None,
    weights: tuple[dict[str, torch.Tensor], dict[str, str]] | None = None,
) -> dict[str, str]:
    """Copy the checkpoint's tensors into ``nets`` (all networks or the ``modules`` named). Missing,
    unexpected (strict only) or wrongly shaped tensors -> :class:`MgdepthError` listing the first names
    of each kind. Returns the checkpoint metadata."""
    checkpoint = Path(path)
    tensors, metadata = weights if weights is not None else read_weights(checkpoint)  # read (and hashed) once
    present = nets.modules()
    names = list(present) if modules is None else list(modules)
    unknown = [m for m in names if m not in MODULE_NAMES]
    if unknown:
        raise MgdepthError(f"unknown network(s) {', '.join(unknown)}; choose from {', '.join(MODULE_NAMES)}.")
    absent = [m for m in names if m not in present]
    if absent:
        raise MgdepthError(
            f"the networks of this config have no {', '.join(absent)} (e.g. disc needs use_gan=true); "
            "drop it from the list of networks to load."
        )
    stored_modules = sorted({key.split(".", 1)[0] for key in tensors})
    if modules is not None:
        lacking = [m for m in names if m not in stored_modules]
        if lacking:
            raise MgdepthError(
                f"checkpoint {checkpoint} has no {', '.join(lacking)} weights (it holds "
                f"{', '.join(stored_modules) or 'nothing'})."
            )
    expected = {f"{m}.{k}": v for m in names for k, v in present[m].state_dict().items()}
    given = {k: v for k, v in tensors.items() if k.split(".", 1)[0] in names}
    if modules is None:
        given = tensors  # loading everything: tensors of networks we lack are extra
    missing = sorted(set(expected) - set(given))
    extra = sorted(set(given) - set(expected))
    shapes = sorted(
        f"{k} {tuple(given[k].shape)} vs {tuple(expected[k].shape)}"
        for k in set(expected) & set(given)
        if tuple(given[k].shape) != tuple(expected[k].shape)
    )
    problems = [
        _listing(kind, items)
        for kind, items in (
            ("missing", missing if strict else []),
            ("unexpected", extra if strict else []),
            ("wrongly shaped (checkpoint vs model)", shapes),
        )
        if items
    ]
    if problems:
        stored = metadata.get("architecture", "unknown")
        wanted = f"; the model is {expected_architecture}" if expected_architecture else ""
        raise MgdepthError(
            f"checkpoint {checkpoint} does not match the networks: {'; '.join(problems)} tensors. "
            f"The checkpoint is {stored}{wanted}. Use a checkpoint of the same architecture or the config it "
            "was trained with."
        )
    for m in names:
        prefix = f"{m}."
        state = {k[len(prefix) :]: v for k, v in given.items() if k.startswith(prefix) and k in expected}
        present[m].load_state_dict(state, strict=strict)
    return metadata


def load_networks(path: str | Path, device: str | torch.device = "cpu", strict: bool = True):
    """Build the networks from the checkpoint's stored config and load its weights.

    ``path`` is anything :func:`resolve_checkpoint` accepts. Returns ``(Networks, Config)`` in eval mode."""
    from mgdepth.networks import build_networks

    checkpoint = resolve_checkpoint(path)
    weights = read_weights(checkpoint)
    cfg = config_from_metadata(weights[1], str(checkpoint))
    nets = build_networks(cfg)
    load_weights(
        nets, checkpoint, strict=strict, expected_architecture=architecture_string(nets, cfg), weights=weights
    )
    return nets.to(torch.device(device)).eval(), cfg


def load_training_state(path: str | Path) -> dict[str, Any]:
    """The training state of a checkpoint folder, read with ``weights_only=True``: a file holding anything
    but tensors and plain containers is refused without running any of it."""
    import pickle

    checkpoint = Path(path)
    state_path = checkpoint / STATE_FILE
    if not state_path.is_file():
        raise MgdepthError(
            f"checkpoint {checkpoint} has no {STATE_FILE}; it holds weights only and cannot be "
            "resumed (use --init-from to start a new run from its weights)."
        )
    _verify(checkpoint, STATE_FILE)
    try:
        state = torch.load(state_path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, AttributeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise MgdepthError(
            f"refusing to load {state_path}: it is not a plain training state (weights_only load failed: "
            f"{first}). Only tensors and plain containers are accepted; delete the file if you did not "
            "write it."
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT or "progress" not in state:
        raise MgdepthError(f"{state_path} is not an mgdepth training state.")
    return state


def progress_from_state(state: dict[str, Any]) -> Progress:
    raw = state["progress"]
    known = {f.name for f in fields(Progress)}
    if not isinstance(raw, dict) or set(raw) - known:
        raise MgdepthError("the stored training progress is malformed; the checkpoint cannot be resumed.")
    return Progress(**raw)


__all__ = [
    "BEST",
    "CHECKPOINTS_DIR",
    "LAST",
    "Progress",
    "architecture_string",
    "capture_rng_state",
    "load_networks",
    "load_training_state",
    "load_weights",
    "progress_from_state",
    "read_config",
    "read_weights",
    "recover_checkpoints",
    "resolve_checkpoint",
    "restore_rng_state",
    "save_checkpoint",
]
