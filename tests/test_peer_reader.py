"""Reading a peer's file never runs code (issue 34, point 2): mgdepth.peers.reader against the files
users download (torch zip and legacy pickles, Lightning checkpoints) and against bad and malicious ones.
Each bad-file case is a row of docs/reliability.md's "Peer files" table."""

from __future__ import annotations

import argparse
import builtins
import os
import pickle
import signal
import sys
import types
from collections import OrderedDict

import pytest
import torch

from mgdepth.errors import MgdepthError
from mgdepth.peers import reader
from mgdepth.peers.reader import (
    DATA_CONTAINERS,
    check_finite,
    check_keys,
    read_peer_file,
    state_dict_of,
)


def _weights() -> OrderedDict:
    return OrderedDict(
        [
            ("conv1.weight", torch.arange(12, dtype=torch.float32).reshape(2, 1, 2, 3)),
            ("bn1.running_mean", torch.zeros(2)),
            ("bn1.num_batches_tracked", torch.tensor(7)),
        ]
    )


def _save(obj, path, legacy: bool = False):
    torch.save(obj, path, _use_new_zipfile_serialization=not legacy)
    return path


def _message(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n\n" not in text and "Traceback" not in text, text
    return text


# --------------------------------------------------------------------------- files that must be read


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_reads_torch_save_files_zip_and_legacy(tmp_path, legacy):
    """SC-SfMLearner's .pth.tar as torch.save writes it: the zip format (torch >= 1.6) and the legacy
    pickle (torch < 1.6); OrderedDicts and Parameters come back as plain dicts and tensors."""
    state = _weights()
    state["p"] = torch.nn.Parameter(torch.ones(3))
    path = _save(
        {"epoch": 3, "state_dict": state, "nested": [1, 2.5, (True, None, "x")]},
        tmp_path / "d.pth.tar",
        legacy,
    )
    got = read_peer_file(path, "--depth")
    assert type(got) is dict and type(got["state_dict"]) is dict
    assert got["epoch"] == 3 and got["nested"] == [1, 2.5, (True, None, "x")]
    assert type(got["state_dict"]["p"]) is torch.Tensor
    for name, tensor in _weights().items():
        assert torch.equal(got["state_dict"][name], tensor)
    assert list(state_dict_of(got, path)) == [*_weights(), "p"]


def _fake_module(monkeypatch, dotted: str) -> types.ModuleType:
    """A throwaway module registered in sys.modules under ``dotted`` (and its parents), so that pickle
    writes references to ``dotted.<name>`` without Lightning installed."""
    parts = dotted.split(".")
    for i in range(1, len(parts) + 1):
        name = ".".join(parts[:i])
        if name not in sys.modules:
            monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    return sys.modules[dotted]


def _attribute_dict_class(monkeypatch, module: types.ModuleType, marker):
    class AttributeDict(dict):
        """Lightning's AttributeDict, as far as pickling sees it; running any of it leaves a marker."""

        def __getattr__(self, key):
            try:
                return self[key]
            except KeyError as err:
                raise AttributeError(key) from err

        def __setattr__(self, key, value):
            self[key] = value

        def __setstate__(self, state):
            open(marker, "w").close()

    AttributeDict.__module__ = module.__name__
    AttributeDict.__qualname__ = "AttributeDict"
    monkeypatch.setattr(module, "AttributeDict", AttributeDict, raising=False)
    return AttributeDict


def _lightning_ckpt(path, attribute_dict, legacy=False, extra=None):
    hparams = attribute_dict(
        lr=1e-4, resnet_layers=18, hparams=argparse.Namespace(dataset_name="kitti", folder_type="sequence")
    )
    if extra:
        hparams.update(extra)
    ckpt = {
        "epoch": 9,
        "global_step": 1000,
        "pytorch-lightning_version": "1.9.0",
        "state_dict": OrderedDict(
            [
                ("depth_net.encoder.conv1.weight", torch.ones(2, 3, 1, 1)),
                ("pose_net.fc.weight", torch.ones(6, 2)),
            ]
        ),
        "optimizer_states": [
            {"state": {0: {"step": torch.tensor(3.0)}}, "param_groups": [{"lr": 1e-4, "params": [0]}]}
        ],
        "hparams_name": "hparams",
        "hyper_parameters": hparams,
    }
    return _save(ckpt, path, legacy)


@pytest.mark.parametrize("container", [n for n in DATA_CONTAINERS if n.endswith("AttributeDict")])
@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_reads_a_lightning_checkpoint_with_its_data_only_containers(tmp_path, monkeypatch, container, legacy):
    """SC-Depth's .ckpt: hyper_parameters is an AttributeDict (under any of the module names Lightning
    used) holding an argparse.Namespace. Both become plain dicts; nothing of the class is run, and the
    allowlist is not left registered afterwards."""
    marker = tmp_path / "ran"
    module = _fake_module(monkeypatch, container.rpartition(".")[0])
    path = _lightning_ckpt(tmp_path / "sc.ckpt", _attribute_dict_class(monkeypatch, module, marker), legacy)
    before = set(torch.serialization.get_safe_globals())
    got = read_peer_file(path, "--ckpt")
    assert set(torch.serialization.get_safe_globals()) == before
    hp = got["hyper_parameters"]
    assert type(hp) is dict and type(hp["hparams"]) is dict
    assert hp == {
        "lr": 1e-4,
        "resnet_layers": 18,
        "hparams": {"dataset_name": "kitti", "folder_type": "sequence"},
    }
    assert got["optimizer_states"][0]["state"][0]["step"].item() == 3.0
    assert not marker.exists()
    depth = state_dict_of(got, path, "--ckpt", prefix="depth_net.")
    assert list(depth) == ["encoder.conv1.weight"]
    with pytest.raises(pickle.UnpicklingError):  # without the reader's scoped allowlist torch refuses it
        torch.load(path, weights_only=True)


def test_reads_a_top_level_namespace_field(tmp_path, monkeypatch):
    path = _save({"args": argparse.Namespace(a=1, b=[1, 2]), "model": _weights()}, tmp_path / "m.pth")
    got = read_peer_file(path)
    assert got["args"] == {"a": 1, "b": [1, 2]} and type(got["args"]) is dict
    assert list(state_dict_of(got, path)) == list(_weights())


def test_a_symlink_to_a_peer_file_is_read(tmp_path):
    """The project's symlink policy (safe_paths): a link is followed and its target must be regular."""
    target = _save({"w": torch.ones(1)}, tmp_path / "real.pth")
    link = tmp_path / "link.pth"
    link.symlink_to(target)
    assert torch.equal(read_peer_file(link)["w"], torch.ones(1))


def test_shared_references_are_converted_once(tmp_path):
    """A pickle can share one list 2**60 times in a few hundred bytes: read in linear time."""
    x: list = []
    for _ in range(30):
        x = [x, x]
    got = read_peer_file(_save({"x": x, "w": torch.ones(1)}, tmp_path / "dag.pth"))
    assert got["x"][0] is got["x"][1]


# --------------------------------------------------------------------------- code that must never run


class _SystemPayload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _ExecPayload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.exec, (f"open({self.marker!r}, 'w').close()",))


PAYLOADS = {"os.system": _SystemPayload, "builtins.exec": _ExecPayload}


def _write_payload(path, payload, how: str):
    obj = {"epoch": 1, "state_dict": {"w": torch.ones(1)}, "extra": payload}
    if how == "pickle":  # a plain pickle (a tensor in it would itself be a torch.load call: refused too)
        path.write_bytes(pickle.dumps({"epoch": 1, "extra": payload}, protocol=2))
    else:
        _save(obj, path, legacy=how == "legacy")
    return path


@pytest.mark.parametrize("name", list(PAYLOADS))
def test_the_payloads_are_live(tmp_path, name):
    """Unpickled freely, the payloads below do run: only the reader's refusal keeps the markers away."""
    marker = tmp_path / "pwned"
    pickle.loads(pickle.dumps(PAYLOADS[name](marker), protocol=2))
    assert marker.exists()


@pytest.mark.parametrize("how", ["pickle", "zip", "legacy"])
@pytest.mark.parametrize("name", list(PAYLOADS))
def test_a_malicious_pth_tar_runs_nothing(tmp_path, name, how):
    marker = tmp_path / "pwned"
    path = _write_payload(tmp_path / "dispnet_model_best.pth.tar", PAYLOADS[name](marker), how)
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    text = _message(excinfo)
    assert str(path) in text and "--depth" in text
    assert "refers to the Python object" in text and name.split(".")[1] in text
    assert "os.system" in text if name == "os.system" else "builtins.exec" in text
    assert "nothing in it was run" in text
    assert not marker.exists()


def test_a_payload_inside_lightning_hyper_parameters_runs_nothing(tmp_path, monkeypatch):
    """The allowlisted containers open no door: a payload inside them is refused like any other."""
    marker, ran = tmp_path / "pwned", tmp_path / "ran"
    module = _fake_module(monkeypatch, "lightning.fabric.utilities.data")
    attribute_dict = _attribute_dict_class(monkeypatch, module, ran)
    path = _lightning_ckpt(tmp_path / "evil.ckpt", attribute_dict, extra={"cb": _SystemPayload(marker)})
    with pytest.raises(MgdepthError, match="os.system"):
        read_peer_file(path, "--ckpt")
    assert not marker.exists() and not ran.exists()


def test_a_class_outside_the_allowlist_is_refused(tmp_path):
    """A data class that is not on the fixed allowlist (a pathlib path in the hyper-parameters)."""
    from pathlib import PurePosixPath

    path = _save(
        {"hyper_parameters": {"root": PurePosixPath("/data")}, "state_dict": _weights()}, tmp_path / "x.ckpt"
    )
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--ckpt")
    assert "refers to the Python object pathlib.PurePosixPath" in _message(excinfo)


# --------------------------------------------------------------------------- files that are not checkpoints


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_a_truncated_file_is_refused(tmp_path, legacy):
    path = _save({"state_dict": _weights()}, tmp_path / "d.pth.tar", legacy)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    text = _message(excinfo)
    assert str(path) in text and "cannot be read as a PyTorch checkpoint" in text and "truncated" in text


def test_a_text_file_is_refused(tmp_path):
    path = tmp_path / "d.pth.tar"
    path.write_text("<html>404 Not Found</html>\n")
    with pytest.raises(MgdepthError, match="cannot be read as a PyTorch checkpoint"):
        read_peer_file(path)


def test_a_zero_byte_file_is_refused(tmp_path):
    path = tmp_path / "d.pth.tar"
    path.write_bytes(b"")
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    assert str(path) in _message(excinfo) and "empty (0 bytes)" in _message(excinfo)


def test_a_folder_is_refused(tmp_path):
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(tmp_path, "--depth")
    assert "is a folder, not a regular file" in _message(excinfo)


def test_a_missing_file_is_refused(tmp_path):
    with pytest.raises(MgdepthError, match="does not exist"):
        read_peer_file(tmp_path / "nope.pth", "--depth")


def _alarm(signum, frame):
    raise TimeoutError("read_peer_file blocked on a FIFO")


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "d.pth.tar"
    os.mkfifo(fifo)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(20)
    try:
        with pytest.raises(MgdepthError) as excinfo:
            read_peer_file(fifo, "--depth")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert "FIFO" in _message(excinfo) and str(fifo) in _message(excinfo)


def test_a_symlink_to_a_device_is_refused(tmp_path):
    link = tmp_path / "d.pth.tar"
    link.symlink_to("/dev/zero")
    with pytest.raises(MgdepthError, match="character device"):
        read_peer_file(link, "--depth")


def test_a_symlink_loop_is_refused(tmp_path):
    loop = tmp_path / "d.pth.tar"
    loop.symlink_to(loop)
    with pytest.raises(MgdepthError, match="symlink loop"):
        read_peer_file(loop, "--depth")


def test_an_oversize_file_is_refused(tmp_path, monkeypatch):
    path = _save({"state_dict": _weights()}, tmp_path / "d.pth.tar")
    monkeypatch.setattr(reader, "MAX_PEER_BYTES", 100)
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    text = _message(excinfo)
    assert str(path) in text and "limit for a peer's checkpoint" in text and "right file" in text
    assert read_peer_file(path, max_bytes=10**6)["state_dict"]  # an explicit cap overrides the default


@pytest.mark.parametrize(
    "top, described",
    [(torch.ones(3), "a tensor of shape (3,)"), ([torch.ones(1), 2], "a list of 2 items"), (5, "int 5")],
    ids=["tensor", "list", "number"],
)
def test_a_top_level_that_is_not_a_dict_is_refused(tmp_path, top, described):
    path = _save(top, tmp_path / "d.pth")
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    text = _message(excinfo)
    assert f"holds {described} at its top level, not a dict" in text and str(path) in text


@pytest.mark.parametrize(
    "value, described",
    [
        ({1, 2}, "a set of 2 items"),
        (b"\x00\x01", "a builtins.bytes"),
        (torch.device("cpu"), "a torch.device"),
        (torch.float32, "a torch.dtype"),
        (torch.ones(2).untyped_storage(), "storage"),
        (torch.ones(2, 2).to_sparse(), "torch.sparse_coo"),
        (torch.empty(4, device="meta"), "meta device"),
        (torch.ones(1).expand(1000), "larger than the data"),
    ],
    ids=["set", "bytes", "device", "dtype", "storage", "sparse", "meta", "expanded-view"],
)
def test_a_nested_value_of_a_forbidden_type_is_refused(tmp_path, value, described):
    path = _save({"state_dict": _weights(), "extra": {"deep": [0, value]}}, tmp_path / "d.pth")
    with pytest.raises(MgdepthError) as excinfo:
        read_peer_file(path, "--depth")
    text = _message(excinfo)
    assert described in text and "['extra']['deep'][1]" in text and str(path) in text


def test_a_container_holding_itself_is_refused(tmp_path):
    loop: list = [1]
    loop.append(loop)
    path = _save({"state_dict": _weights(), "loop": loop}, tmp_path / "d.pth")
    with pytest.raises(MgdepthError, match="holds itself"):
        read_peer_file(path)


def test_a_non_string_key_is_refused(tmp_path):
    path = _save({"state_dict": _weights(), "odd": {(1, 2): 3}}, tmp_path / "d.pth")
    with pytest.raises(MgdepthError, match="has a key that is a tuple"):
        read_peer_file(path)


# --------------------------------------------------------------------------- the converters' helpers


def test_state_dict_of_finds_the_peers_layouts(tmp_path):
    w = dict(_weights())
    assert state_dict_of(w, "f") == w  # torchvision, monodepth2's depth.pth
    assert state_dict_of({"epoch": 1, "state_dict": w}, "f") == w  # SC-SfMLearner
    assert state_dict_of({"model": w, "optimizer": {"x": 1}}, "f") == w
    encoder = {**w, "height": 192, "width": 640, "use_stereo": False}  # monodepth2's encoder.pth
    assert state_dict_of(encoder, "f", extras=("height", "width", "use_stereo")) == w
    parallel = {f"module.{k}": v for k, v in w.items()}  # saved from nn.DataParallel
    assert state_dict_of({"state_dict": parallel}, "f") == w
    lightning = {
        "state_dict": {**{f"depth_net.{k}": v for k, v in w.items()}, "pose_net.fc.bias": torch.ones(6)}
    }
    assert state_dict_of(lightning, "f", prefix="depth_net.") == w


def test_state_dict_of_refuses_an_unknown_layout(tmp_path):
    path = tmp_path / "x.pth"
    with pytest.raises(MgdepthError) as excinfo:
        state_dict_of({"epoch": 3, "weights_here": [torch.ones(1)]}, path, "--depth")
    text = _message(excinfo)
    assert "no known checkpoint layout" in text and "'epoch' (int 3)" in text and "'state_dict'" in text
    encoder = {**_weights(), "height": 192}
    with pytest.raises(MgdepthError, match="'height' \\(int 192\\)"):
        state_dict_of(encoder, path)  # a scalar beside the tensors is a layout only when named in extras
    with pytest.raises(MgdepthError, match="no tensor named depth_net.\\* under 'state_dict'.*conv1."):
        state_dict_of({"state_dict": _weights()}, path, prefix="depth_net.")


def test_check_keys_lists_missing_unexpected_and_wrong_shapes():
    expected = {f"layer.{i}.weight": (4, 4) for i in range(25)}
    got = {f"layer.{i}.weight": torch.ones(4, 4) for i in range(3, 25)}  # 3 missing
    got["layer.5.weight"] = torch.ones(4, 2)
    got.update({f"extra.{i}": torch.ones(1) for i in range(12)})
    with pytest.raises(MgdepthError) as excinfo:
        check_keys(expected, got, "d.pth.tar", "SC-SfMLearner ResNet-18 DispResNet", "--depth")
    text = _message(excinfo)
    assert "3 missing (layer.0.weight, layer.1.weight, layer.2.weight)" in text
    assert "12 unexpected (extra.0," in text and "extra.9 and 2 more" in text
    assert "1 with another shape (layer.5.weight (4, 2) instead of (4, 4))" in text
    assert "SC-SfMLearner ResNet-18 DispResNet" in text and "d.pth.tar" in text
    good = {k: torch.ones(s) for k, s in expected.items()}
    check_keys(expected, good, "f", "peer")
    del good["layer.0.weight"]
    check_keys(expected, good, "f", "peer", optional=["layer.0.weight"])


def test_check_finite_names_the_tensors_with_nan_or_inf():
    state = dict(_weights())
    check_finite(state, "f")
    state["conv1.weight"] = state["conv1.weight"].clone()
    state["conv1.weight"][0, 0, 0, :2] = torch.tensor([float("nan"), float("inf")])
    state["bn1.running_var"] = torch.tensor([1.0, float("-inf")])
    with pytest.raises(MgdepthError) as excinfo:
        check_finite(state, "d.pth.tar", "--depth")
    text = _message(excinfo)
    assert "in 2 of 4 tensors" in text
    assert "conv1.weight (1 NaN, 1 Inf of 12)" in text and "bn1.running_var (0 NaN, 1 Inf of 2)" in text


def test_nan_weights_read_from_a_file_are_refused(tmp_path):
    w = _weights()
    w["bn1.running_mean"] = torch.tensor([0.0, float("nan")])
    path = _save({"state_dict": w}, tmp_path / "d.pth.tar")
    state = state_dict_of(read_peer_file(path, "--depth"), path, "--depth")
    with pytest.raises(MgdepthError, match=r"bn1.running_mean \(1 NaN"):
        check_finite(state, path, "--depth")


def test_stand_ins_construct_nothing_of_the_peer():
    """The allowlist's stand-ins are registered under exactly the names the pickles refer to."""
    names = {f"{c.__module__}.{c.__qualname__}" for c in reader._STAND_INS}  # noqa: SLF001
    assert names == set(DATA_CONTAINERS)
    for cls in reader._STAND_INS:  # noqa: SLF001
        made = cls.__new__(cls, "ignored")
        assert isinstance(made, dict) and not made
