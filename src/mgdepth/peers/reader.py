"""Reading a peer's file never runs code.

SC-SfMLearner's ``.pth.tar``, monodepth2's ``.pth``, SC-Depth's Lightning ``.ckpt`` and torchvision's
ResNet files are Python pickles (inside torch's zip format, or the legacy non-zip format that torch
before 1.6 wrote). :func:`read_peer_file` opens one only through the guarded reader of
:mod:`mgdepth.safe_paths` (a regular file, no FIFO or device, at most :data:`MAX_PEER_BYTES`) and
unpickles it with ``torch.load(weights_only=True)``: torch's restricted unpickler, which never imports
a module nor calls anything but its tensor rebuilders. The one widening is a fixed allowlist of
data-only containers that Lightning writes into ``hyper_parameters`` (:data:`DATA_CONTAINERS`):
stand-ins registered under exactly those names become plain dicts; nothing of the peer's class is
imported or run. The result is then checked to be plain data (tensors, numbers, strings, bools, None,
lists, tuples, dicts) and returned as plain dicts.

The converters then take the weights out with :func:`state_dict_of`, compare them with the layout they
expect with :func:`check_keys` and refuse NaN/Inf with :func:`check_finite`. Every refusal is one
:class:`MgdepthError` paragraph that names the file, what it holds and what was expected.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import PathLike, read_regular_bytes, require_regular_file, shown

# The largest real peer files: SC-SfMLearner's ResNet-50 DispResNet (~150-300 MB), a Lightning .ckpt
# with its optimizer state (about three times the weights, under 1 GB). 2 GiB leaves room for both.
MAX_PEER_BYTES = 2 * 1024**3
# Nesting of a real checkpoint: ckpt -> optimizer_states -> [0] -> state -> 12 -> exp_avg is 6 levels.
MAX_DEPTH = 32
# Names shown per kind in an error message (then "and N more").
SHOWN_NAMES = 10

# Where a state dict sits in the peers' files (SC-SfMLearner and Lightning: "state_dict").
STATE_DICT_KEYS = ("state_dict", "model", "model_state_dict", "net", "network")

# Data-only classes a Lightning checkpoint may hold in "hyper_parameters", by the module and name the
# pickle refers to. Lightning's AttributeDict (a dict with attribute access) moved between versions;
# argparse.Namespace is what configargparse / argparse return. Nothing else is allowed.
DATA_CONTAINERS = (
    "lightning.fabric.utilities.data.AttributeDict",
    "lightning_fabric.utilities.data.AttributeDict",
    "pytorch_lightning.utilities.parsing.AttributeDict",
    "argparse.Namespace",
)


def _stand_in(full_name: str) -> type:
    """A class the weights-only unpickler accepts under ``full_name`` (it matches allowed globals by
    ``f"{cls.__module__}.{cls.__qualname__}"``). Creating one runs only this code. A pickled dict
    subclass (AttributeDict) is ``NEWOBJ`` then ``SETITEMS``, which torch allows on an exact ``dict``
    only: ``__new__`` returns a plain dict. A pickled object (Namespace) is ``NEWOBJ`` then ``BUILD``
    with its ``__dict__``, which torch hands to ``__setstate__`` of an allowed type: ``__new__`` returns
    an instance of the stand-in, a dict subclass that stores the attributes as items, and
    :func:`_plain` makes it a plain dict. The pickle's ``NEWOBJ`` arguments are ignored."""
    module, _, name = full_name.rpartition(".")
    is_dict = name == "AttributeDict"

    def __new__(cls, *args, **kwargs):  # noqa: N807
        return {} if is_dict else dict.__new__(cls)

    def __init__(self, *args, **kwargs):  # only if a pickle REDUCEs the class itself: arguments ignored
        dict.__init__(self)

    def __setstate__(self, state):  # BUILD: an object's __dict__, or (__dict__, slots)
        if isinstance(state, tuple) and len(state) == 2:
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise TypeError(f"{full_name} state is a {type(state).__name__}, not a dict")
        self.update(state)

    cls = type(
        name,
        (dict,),
        {"__new__": __new__, "__init__": __init__, "__setstate__": __setstate__, "__module__": module},
    )
    cls.__qualname__ = name
    return cls


_STAND_INS = tuple(_stand_in(name) for name in DATA_CONTAINERS)

_TOP_LEVEL = (
    "a peer checkpoint is a dict of named tensors, or a dict holding one under 'state_dict' or 'model' "
    "(as torch.save(model.state_dict()) and the peers' training scripts write it)"
)
_PLAIN = "a checkpoint holds only tensors, numbers, strings, bools, None and lists, tuples or dicts of them"


def _describe(value: Any) -> str:
    """What a loaded value is, in words, for a message."""
    if isinstance(value, torch.Tensor):
        return f"a tensor of shape {tuple(value.shape)}"
    if isinstance(value, (list, tuple, dict, set, frozenset)):
        return f"a {type(value).__name__} of {len(value)} items"
    if value is None or isinstance(value, (bool, int, float, str)):
        return f"{type(value).__name__} {shown(value, 40)}"
    return f"a {type(value).__module__}.{type(value).__qualname__}"


def _cut(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _names(names: list[str]) -> str:
    head = ", ".join(_cut(n) for n in names[:SHOWN_NAMES])
    more = len(names) - SHOWN_NAMES
    return head + (f" and {more} more" if more > 0 else "")


# --------------------------------------------------------------------------- reading


def read_peer_file(path: PathLike, what: str = "peer file", max_bytes: int | None = None) -> dict[str, Any]:
    """The content of a peer's checkpoint file as plain data: a ``dict`` whose values are tensors (CPU,
    dense), ``int``/``float``/``bool``/``str``/``None`` and lists, tuples and dicts of them (OrderedDicts,
    Lightning's AttributeDict and argparse.Namespace become plain dicts).

    ``what`` names the file in messages (``"--depth"``, ``"SC-SfMLearner depth file"``); ``max_bytes``
    defaults to :data:`MAX_PEER_BYTES` (read at call time). Refused with
    :class:`MgdepthError`, nothing of the file run: a missing path, a folder, FIFO or device, a file over
    ``max_bytes`` or empty, a file torch cannot read (truncated, not a torch.save file), one that refers
    to any Python object beyond tensors and plain containers (the message names it, e.g. ``os.system``),
    a top level that is not a dict, and nested values of any other type.
    """
    path = Path(path)
    max_bytes = MAX_PEER_BYTES if max_bytes is None else max_bytes
    if not os.path.lexists(path):
        raise MgdepthError(f"{what} {path} does not exist; check the path of the peer's file.")
    require_regular_file(path, what)  # stat only: a FIFO is refused before any open
    size = os.stat(path).st_size
    if size > max_bytes:
        raise MgdepthError(
            f"{what} {path} is {size} bytes, above the {max_bytes} byte ({max_bytes / 2**30:.3g} GiB) "
            "limit for a peer's checkpoint (the largest real ones, SC-SfMLearner's ResNet-50 and SC-Depth's "
            "Lightning .ckpt with its optimizer state, are under 1 GB); is it the right file?"
        )
    if size == 0:
        raise MgdepthError(
            f"{what} {path} is empty (0 bytes), not a checkpoint: the download or copy did not finish. "
            "Download the peer's file again."
        )
    data = read_regular_bytes(path, what, max_bytes)  # non-blocking open, fstat, bounded read
    obj = _load(data, path, what)
    del data
    if not isinstance(obj, dict):
        raise MgdepthError(
            f"{what} {path} holds {_describe(obj)} at its top level, not a dict; {_TOP_LEVEL}. "
            "Give the peer's checkpoint file itself."
        )
    return _plain(obj, path, what, "", 0, {}, set())


def _load(data: bytes, path: Path, what: str) -> Any:
    """``torch.load`` of the bytes with the weights-only unpickler and the stand-ins allowed."""
    try:
        with torch.serialization.safe_globals(list(_STAND_INS)):
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True, mmap=False)
    except Exception as err:  # noqa: BLE001 - any failure to parse an untrusted file is the same refusal
        raise _load_error(err, path, what) from None


_GLOBAL = re.compile(r"GLOBAL (\S+?)(?: was not an allowed global| whose module)")
_REASON = re.compile(r"WeightsUnpickler error:\s*(.+?)(?:\n\s*\nCheck the documentation|\Z)", re.DOTALL)


def _load_error(err: Exception, path: Path, what: str) -> MgdepthError:
    text = str(err)
    found = _GLOBAL.search(text)
    if found:
        name = found.group(1)
        if "." not in name:  # torch drops the "builtins." of exec, eval, getattr, ...
            name = f"builtins.{name}"
        name = _cut(name)
        module, _, attr = name.rpartition(".")
        if module in ("posix", "nt"):  # os.system pickles as posix.system
            name = f"os.{attr} ({name} in the pickle)"
        return MgdepthError(
            f"{what} {path} refers to the Python object {name}; {_PLAIN}, so mgdepth "
            "refuses to load it and nothing in it was run. Use the file as the peer published it (a file "
            "that needs code to load can run anything)."
        )
    if "Weights only load failed" in text and "Unsupported operand" not in text:  # not a pickle at all
        match = _REASON.search(text)
        reason = " ".join((match.group(1) if match else text.splitlines()[-1]).split())
        return MgdepthError(
            f"{what} {path} is not plain checkpoint data ({_cut(reason, 160)}); {_PLAIN}, so mgdepth "
            "refuses to load it and nothing in it was run. Use the file as the peer published it."
        )
    match = _REASON.search(text)  # torch's advice around it (load with weights_only=False) is not ours
    reason = " ".join((match.group(1) if match else text).split()) or type(err).__name__
    return MgdepthError(
        f"{what} {path} cannot be read as a PyTorch checkpoint ({_cut(reason, 160)}): it is truncated, "
        "damaged or not a file torch.save wrote. Download the peer's file again and check its size."
    )


def _plain(
    value: Any, path: Path, what: str, where: str, depth: int, done: dict[int, Any], active: set[int]
) -> Any:
    """``value`` as plain data, or an :class:`MgdepthError` naming ``where`` it is not. Shared
    references are converted once (a pickle can share a list 2**60 times in a few hundred bytes),
    cycles and deep nesting are refused."""
    if value is None or type(value) in (bool, int, float, str):
        return value
    if isinstance(value, torch.Tensor):
        return _plain_tensor(value, path, what, where)
    if type(value) not in (dict, list, tuple, torch.Size) and not isinstance(value, dict):
        raise MgdepthError(
            f"{what} {path} holds {_describe(value)} at {where or 'its top level'}; {_PLAIN}. Give the "
            "peer's own checkpoint file (this one was written by other code)."
        )
    key = id(value)
    if key in done:
        return done[key]
    if key in active or depth >= MAX_DEPTH:
        raise MgdepthError(
            f"{what} {path} nests containers more than {MAX_DEPTH} levels deep at {_cut(where, 200)} (or "
            "a container holds itself); a real checkpoint is a few levels of dicts and lists. Give the "
            "peer's own checkpoint file."
        )
    active.add(key)
    if isinstance(value, dict):  # dict, OrderedDict, Counter and the stand-ins alike
        out: Any = {}
        for k, v in value.items():
            if type(k) not in (str, int):
                raise MgdepthError(
                    f"{what} {path} has a key that is {_describe(k)} at {where or 'its top level'}; the "
                    "keys of a checkpoint are strings (tensor names) or integers. Give the peer's own file."
                )
            out[k] = _plain(v, path, what, f"{where}[{k!r}]", depth + 1, done, active)
    else:
        items = [_plain(v, path, what, f"{where}[{i}]", depth + 1, done, active) for i, v in enumerate(value)]
        out = items if type(value) is list else tuple(items)
    active.discard(key)
    done[key] = out
    return out


def _plain_tensor(value: torch.Tensor, path: Path, what: str, where: str) -> torch.Tensor:
    problem = None
    if type(value) not in (torch.Tensor, torch.nn.Parameter):
        problem = f"a tensor subclass {type(value).__qualname__}"
    elif value.layout != torch.strided or value.is_quantized:
        problem = f"a {value.layout} {'quantized ' if value.is_quantized else ''}tensor"
    elif value.device.type != "cpu":
        problem = f"a tensor on the {value.device.type} device (no data)"
    elif value.numel() * value.element_size() > value.untyped_storage().nbytes():
        problem = f"a tensor of shape {tuple(value.shape)} larger than the data it was stored with"
    if problem:
        raise MgdepthError(
            f"{what} {path} holds {problem} at {where or 'its top level'}; peer weights are dense tensors "
            "stored with their data. Give the peer's own checkpoint file."
        )
    return value.detach() if type(value) is torch.nn.Parameter else value


# --------------------------------------------------------------------------- layouts


def _is_state(mapping: Any, extras: Iterable[str] = ()) -> bool:
    if not isinstance(mapping, dict):
        return False
    skip = set(extras)
    tensors = [v for k, v in mapping.items() if k not in skip]
    return bool(tensors) and all(isinstance(v, torch.Tensor) for v in tensors)


def state_dict_of(
    obj: Mapping[str, Any],
    path: PathLike,
    what: str = "peer file",
    candidates: Iterable[str] = STATE_DICT_KEYS,
    extras: Iterable[str] = (),
    prefix: str = "",
) -> dict[str, torch.Tensor]:
    """The state dict (name -> tensor) in ``obj``, a :func:`read_peer_file` result.

    Layouts, in order: ``obj`` itself when every value is a tensor except the keys named in ``extras``
    (monodepth2's ``encoder.pth`` also holds ``height``, ``width``, ``use_stereo``; they are left out of
    the result), else the first of ``candidates`` that holds a dict of tensors (SC-SfMLearner's
    ``{"epoch", "state_dict"}``, Lightning's ``.ckpt``). With ``prefix`` only the names starting with it
    are kept, without it (``"depth_net."`` of an SC-Depth ``.ckpt``). Names all starting with
    ``module.`` (saved from ``nn.DataParallel``) lose it. No match -> :class:`MgdepthError` listing the
    keys the file has."""
    candidates = tuple(candidates)
    extras = tuple(extras)
    if _is_state(obj, extras):
        state = {k: v for k, v in obj.items() if k not in extras}
        where = "at its top level"
    else:
        found = next((c for c in candidates if _is_state(obj.get(c))), None)
        if found is None:
            # The values that are not tensors first: they are what keeps a dict of tensors from being one.
            order = sorted(obj, key=lambda k: isinstance(obj[k], torch.Tensor))
            keys = [f"{k!r} ({_describe(obj[k])})" for k in order]
            wanted = " or ".join(repr(c) for c in candidates)
            raise MgdepthError(
                f"{what} {path} holds no known checkpoint layout: its top level has {len(keys)} keys, "
                f"{_names(keys)}; expected a dict of tensors, or one under {wanted}. Is it the right "
                "peer's file (the model file, not a log or optimizer state)?"
            )
        state, where = obj[found], f"under {found!r}"
    bad = [k for k in state if not isinstance(k, str)]
    if bad:
        raise MgdepthError(
            f"{what} {path} has tensor names that are not strings {where} "
            f"({_names([repr(k) for k in bad])}); a state dict maps names to tensors. Give the peer's "
            "model file."
        )
    if prefix:
        chosen = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        if not chosen:
            heads = sorted({k.split(".", 1)[0] + "." for k in state})
            raise MgdepthError(
                f"{what} {path} has no tensor named {prefix}* {where}; its names start with "
                f"{_names(heads)}. Is it the right peer's file?"
            )
        state = chosen
    if state and all(k.startswith("module.") for k in state):
        state = {k.removeprefix("module."): v for k, v in state.items()}
    return dict(state)


def check_keys(
    expected: Mapping[str, tuple[int, ...]],
    got: Mapping[str, torch.Tensor],
    path: PathLike,
    peer: str,
    what: str = "peer file",
    optional: Iterable[str] = (),
) -> None:
    """Refuse ``got`` unless its names and shapes are exactly ``expected`` (name -> shape): one
    paragraph with the missing names, the unexpected ones and the wrong shapes (the first
    :data:`SHOWN_NAMES` of each, with their counts). Names in ``optional`` may be missing
    (``num_batches_tracked``, which torchvision's ResNet files lack)."""
    may_miss = set(optional)
    missing = [k for k in expected if k not in got and k not in may_miss]
    unexpected = [k for k in got if k not in expected]
    wrong = [
        f"{k} {tuple(got[k].shape)} instead of {tuple(shape)}"
        for k, shape in expected.items()
        if k in got and tuple(got[k].shape) != tuple(shape)
    ]
    if not (missing or unexpected or wrong):
        return
    parts = []
    if missing:
        parts.append(f"{len(missing)} missing ({_names(missing)})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected ({_names(unexpected)})")
    if wrong:
        parts.append(f"{len(wrong)} with another shape ({_names(wrong)})")
    raise MgdepthError(
        f"{what} {path} does not hold the {peer} weights mgdepth expects ({len(expected)} tensors): "
        f"{'; '.join(parts)}. Check that it is the {peer} file of the architecture asked for (encoder "
        "depth, depth or pose network) and not another model's."
    )


def check_finite(state: Mapping[str, torch.Tensor], path: PathLike, what: str = "peer file") -> None:
    """Refuse a state dict holding NaN or infinite values, naming the first :data:`SHOWN_NAMES` tensors
    that do (with how many bad values each) and how many do in all."""
    bad = []
    for name, tensor in state.items():
        if tensor.is_floating_point() or tensor.is_complex():
            finite = torch.isfinite(tensor)
            if not bool(finite.all()):
                nan = int(torch.isnan(tensor).sum())
                inf = int((~finite).sum()) - nan
                bad.append(f"{name} ({nan} NaN, {inf} Inf of {tensor.numel()})")
    if bad:
        raise MgdepthError(
            f"{what} {path} holds NaN or infinite weights in {len(bad)} of {len(state)} tensors: "
            f"{_names(bad)}; the training that wrote it diverged or the file is damaged. Use another "
            "checkpoint of the peer."
        )
