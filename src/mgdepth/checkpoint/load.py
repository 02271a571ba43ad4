"""Reading checkpoints: weights checked against their manifest, the stored config, networks built
and loaded from it, and the training state of a resume (see :mod:`mgdepth.checkpoint`)."""

from __future__ import annotations

import json
import math
import pickle
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from mgdepth.checkpoint.files import (
    FORMAT,
    MODULE_NAMES,
    STATE_FILE,
    WEIGHTS_FILE,
    _verify,
    _weights_path,
    resolve_checkpoint,
)
from mgdepth.checkpoint.save import LearningRates, Progress, architecture_string
from mgdepth.config import Config, apply_overrides, learning_rates
from mgdepth.errors import MgdepthError
from mgdepth.networks import build_networks

_SHOW = 5  # names of each kind of mismatch listed in an error


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a checkpoint (folder or ``.safetensors`` file), checked against its
    manifest."""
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


def _positive(text: str | None) -> float | None:
    try:
        value = float(text) if text is not None else math.nan
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None


def recorded_learning_rates(metadata: dict[str, str]) -> LearningRates | None:
    """The learning rates a checkpoint records for its last step (metadata ``lr``, ``disc_lr``), or None
    for one written before they were recorded (or holding no valid number)."""
    lr = _positive(metadata.get("lr"))
    return None if lr is None else LearningRates(lr, _positive(metadata.get("disc_lr")))


def ended_learning_rates(metadata: dict[str, str], cfg: Config) -> tuple[LearningRates, bool]:
    """(the learning rates the checkpoint's run ended with, whether recorded): the recorded ones, else
    those of its config's schedule at its last step (``step`` - 1; the config's lr at step 0)."""
    recorded = recorded_learning_rates(metadata)
    if recorded is not None:
        return recorded, True
    try:
        step = max(int(metadata.get("step", "0")), 0)
    except ValueError:
        step = 0
    lr, disc_lr = learning_rates(cfg, step - 1) if step > 0 else (cfg.lr, cfg.disc_lr)
    return LearningRates(lr, disc_lr if cfg.use_gan else None), False


def read_config(path: str | Path) -> Config:
    checkpoint = resolve_checkpoint(path)
    _, metadata = read_weights(checkpoint)
    return config_from_metadata(metadata, str(checkpoint))


def _listing(kind: str, names: list[str]) -> str:
    more = f" and {len(names) - _SHOW} more" if len(names) > _SHOW else ""
    return f"{len(names)} {kind} ({', '.join(names[:_SHOW])}{more})"


def _networks_to_load(present, modules: list[str] | None) -> list[str]:
    """The networks to load (all of ``present`` or ``modules``); unknown or absent names are an error."""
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
    return names


def _require_stored(checkpoint: Path, tensors: dict[str, torch.Tensor], names: list[str]) -> None:
    """Each network asked for by name must have weights in the checkpoint."""
    stored_modules = sorted({key.split(".", 1)[0] for key in tensors})
    lacking = [m for m in names if m not in stored_modules]
    if lacking:
        raise MgdepthError(
            f"checkpoint {checkpoint} has no {', '.join(lacking)} weights (it holds "
            f"{', '.join(stored_modules) or 'nothing'})."
        )


def _mismatches(expected: dict[str, torch.Tensor], given: dict[str, torch.Tensor], strict: bool) -> list[str]:
    """One listing per kind of mismatch: missing and unexpected (strict only), wrongly shaped."""
    missing = sorted(set(expected) - set(given))
    extra = sorted(set(given) - set(expected))
    shapes = sorted(
        f"{k} {tuple(given[k].shape)} vs {tuple(expected[k].shape)}"
        for k in set(expected) & set(given)
        if tuple(given[k].shape) != tuple(expected[k].shape)
    )
    return [
        _listing(kind, items)
        for kind, items in (
            ("missing", missing if strict else []),
            ("unexpected", extra if strict else []),
            ("wrongly shaped (checkpoint vs model)", shapes),
        )
        if items
    ]


def _mismatch_error(
    checkpoint: Path, problems: list[str], metadata: dict[str, str], expected_architecture: str | None
) -> MgdepthError:
    """The error for a checkpoint whose tensors do not fit the networks, naming both architectures."""
    stored = metadata.get("architecture", "unknown")
    wanted = f"; the model is {expected_architecture}" if expected_architecture else ""
    return MgdepthError(
        f"checkpoint {checkpoint} does not match the networks: {'; '.join(problems)} tensors. "
        f"The checkpoint is {stored}{wanted}. Use a checkpoint of the same architecture or the config it "
        "was trained with."
    )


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
    names = _networks_to_load(present, modules)
    if modules is not None:
        _require_stored(checkpoint, tensors, names)
    expected = {f"{m}.{k}": v for m in names for k, v in present[m].state_dict().items()}
    given = {k: v for k, v in tensors.items() if k.split(".", 1)[0] in names}
    if modules is None:
        given = tensors  # loading everything: tensors of networks we lack are extra
    problems = _mismatches(expected, given, strict)
    if problems:
        raise _mismatch_error(checkpoint, problems, metadata, expected_architecture)
    for m in names:
        prefix = f"{m}."
        state = {k[len(prefix) :]: v for k, v in given.items() if k.startswith(prefix) and k in expected}
        present[m].load_state_dict(state, strict=strict)
    return metadata


def load_networks(path: str | Path, device: str | torch.device = "cpu", strict: bool = True):
    """Build the networks from the checkpoint's stored config and load its weights.

    ``path`` is anything :func:`resolve_checkpoint` accepts. Returns ``(Networks, Config)`` in eval mode."""
    checkpoint = resolve_checkpoint(path)
    weights = read_weights(checkpoint)
    cfg = config_from_metadata(weights[1], str(checkpoint))
    nets = build_networks(cfg)
    modules = stored_networks(weights[1])
    load_weights(
        nets, checkpoint, modules=modules, strict=strict,
        expected_architecture=architecture_string(nets, cfg), weights=weights,
    )
    nets.absent = tuple(m for m in nets.modules() if modules is not None and m not in modules)
    return nets.to(torch.device(device)).eval(), cfg


def stored_networks(metadata: dict[str, str]) -> list[str] | None:
    """The networks a checkpoint declares it holds (a converted DepthNet-only peer model: ["depth"]);
    None = every network of its config (what ``mgdepth train`` writes)."""
    declared = metadata.get("networks")
    if declared is None:
        return None
    names = [n for n in declared.split(",") if n]
    if "depth" not in names or not set(names) <= set(MODULE_NAMES):
        raise MgdepthError(
            f"the checkpoint declares the networks {declared!r}; expected depth[,pose[,disc]]."
        )
    return names


def load_training_state(path: str | Path) -> dict[str, Any]:
    """The training state of a checkpoint folder, read with ``weights_only=True``: a file holding anything
    but tensors and plain containers is refused without running any of it."""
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
