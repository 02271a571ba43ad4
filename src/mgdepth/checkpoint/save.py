"""Writing checkpoint folders atomically, and the training progress and RNG states they carry
(see :mod:`mgdepth.checkpoint`)."""

from __future__ import annotations

import json
import os
import random
import shutil
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch
from safetensors import SafetensorError

from mgdepth.checkpoint.files import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_FILE,
    OLD_MARK,
    STATE_FILE,
    TMP_MARK,
    WEIGHTS_FILE,
    file_sha256,
    manifest_problem,
    read_manifest,
    recover_checkpoints,
    verify_files,
)
from mgdepth.config import Config, architecture_keys
from mgdepth.errors import MgdepthError
from mgdepth.io import apply_umask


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


@dataclass(frozen=True)
class LearningRates:
    """The effective learning rates of a checkpoint's last step (after the drop and the warm-up):
    where its run ended, and so where a fine-tune of it starts. ``disc_lr`` is None without a
    discriminator."""
    lr: float
    disc_lr: float | None = None


def architecture_string(nets, cfg: Config) -> str:
    classes = " ".join(f"{name}={type(m).__name__}" for name, m in nets.modules().items())
    keys = " ".join(f"{k}={getattr(cfg, k)}" for k in architecture_keys())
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


def checkpoint_bytes(nets, with_training_state: bool = True) -> int:
    """About what one checkpoint of ``nets`` takes on disk: its weights and buffers, and with the training
    state Adam's two moments of every trainable parameter (the shipped recipe at 224x64 writes 118.6 MB
    of weights and 237.1 MB of state: the state is the moments)."""
    modules = nets.modules().values()
    weights = sum(t.numel() * t.element_size() for m in modules for t in m.state_dict().values())
    trainable = [p for m in modules for p in m.parameters() if p.requires_grad]
    moments = 2 * sum(p.numel() * p.element_size() for p in trainable)
    return weights + (moments if with_training_state else 0)


def disk_room_warning(free_bytes: int, one_checkpoint: int, kept_copies: int) -> str | None:
    """A warning where a run's checkpoints may not fit in ``free_bytes``: ``last``, ``best`` and a save in
    progress (written in full before the old one goes), plus the ``kept_copies`` still to come; else None."""
    copies = 3 + kept_copies
    needed = one_checkpoint * copies
    if free_bytes >= needed:
        return None
    kept = f" and {kept_copies} kept copies (keep_every)" if kept_copies else ""
    return (
        f"warning: the run folder's disk has {free_bytes / 1e9:.2f} GB free, and this run may need "
        f"{needed / 1e9:.2f} GB: {copies} checkpoints of {one_checkpoint / 1e6:.0f} MB (last, best, a save "
        f"in progress{kept}). A save that does not fit stops the run and keeps the previous checkpoint; "
        "free some space or raise keep_every."
    )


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
    tmp: Path, nets, cfg: Config, progress: Progress, train_state: dict[str, Any] | None,
    origin: dict[str, Any] | None = None, networks: list[str] | None = None,
    rates: LearningRates | None = None,
) -> None:

    tmp.mkdir(parents=True)
    metadata = {
        "format": FORMAT,
        "version": str(FORMAT_VERSION),
        "config": json.dumps(cfg.to_dict(), sort_keys=True),
        "architecture": architecture_string(nets, cfg),
        "step": str(progress.step),
        "epoch": str(progress.epoch),
    }
    if origin is not None:  # a converted peer model: where its weights came from (mgdepth.peers)
        metadata["origin"] = json.dumps(origin, sort_keys=True)
    if networks is not None:  # only these networks are stored (a peer file may hold the DepthNet only)
        metadata["networks"] = ",".join(networks)
    if rates is not None:  # where a fine-tune of this checkpoint starts (finetune_lr=auto)
        metadata["lr"] = repr(rates.lr)
        if rates.disc_lr is not None:
            metadata["disc_lr"] = repr(rates.disc_lr)
    tensors = _state_tensors(nets, networks)
    safetensors.torch.save_file(tensors, str(tmp / WEIGHTS_FILE), metadata=metadata)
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
        **({"origin": origin} if origin is not None else {}),
        **({"networks": networks} if networks is not None else {}),
        "files": {
            name: {"bytes": (tmp / name).stat().st_size, "sha256": file_sha256(tmp / name)} for name in files
        },
    }
    (tmp / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    _fsync_file(tmp / MANIFEST_FILE)
    _fsync_dir(tmp)


def _publish(final: Path, fill) -> Path:
    """Run ``fill(tmp)`` to build a complete folder beside ``final``, then swap it in: ``final`` is moved
    aside, ``tmp`` renamed onto it, the aside copy deleted. Write errors -> :class:`MgdepthError` with the
    previous folder kept."""
    parent = final.parent
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = parent / f".{final.name}{TMP_MARK}{tag}"
    old = None
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fill(tmp)
        if final.exists():
            old = parent / f".{final.name}{OLD_MARK}{tag}"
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
    origin: dict[str, Any] | None = None,
    networks: list[str] | None = None,
    rates: LearningRates | None = None,
) -> Path:
    """Write a checkpoint folder atomically (see the module docstring). ``train_state`` holds
    ``optimizers``, ``schedulers``, ``scaler`` and ``rng``; None writes weights only. ``origin`` records a
    converted peer model's provenance; ``networks`` limits the stored networks (default all); ``rates``
    records the learning rates the run ended with (metadata ``lr``, ``disc_lr``). A failed
    write (disk full, permissions) raises :class:`MgdepthError` and leaves the previous folder in place."""
    return _publish(
        Path(folder),
        lambda tmp: _write_folder(tmp, nets, cfg, progress, train_state, origin, networks, rates),
    )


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
