"""Checkpoints: round trip, atomic replacement, recovery after a kill, refusal of foreign or unsafe files."""

from __future__ import annotations

import errno
import os
import pickle
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth import checkpoint as ckpt
from mgdepth.errors import MgdepthError
from tests.helpers import plane_batch, small_nets, tiny_config

REPO = Path(__file__).resolve().parents[1]


def trained_nets(cfg):
    """Real networks after one optimisation step, with their optimisers."""
    from mgdepth.networks import build_networks
    from mgdepth.train.step import make_optimizers, train_step

    torch.manual_seed(0)
    nets = build_networks(cfg)
    opts = make_optimizers(nets, cfg)
    train_step(nets, opts, plane_batch(), cfg, step=0)
    return nets, opts


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def test_round_trip_restores_weights_config_and_training_state(tmp_path):
    from mgdepth.train.step import make_optimizers

    cfg = tiny_config(num_scales=2)
    nets, opts = trained_nets(cfg)
    progress = ckpt.Progress(
        step=7,
        epoch=1,
        batch_in_epoch=3,
        best_metric=0.25,
        best_metric_name="abs_rel",
        bad_steps=2,
        elapsed_s=12.5,
    )
    rng = ckpt.capture_rng_state()
    draws = (torch.rand(3), np.random.rand(3), random.random())  # what follows the captured state
    state = {
        "optimizers": {"gen": opts.gen.state_dict(), "disc": opts.disc.state_dict()},
        "schedulers": {},
        "scaler": None,
        "rng": [rng],
    }
    folder = ckpt.save_checkpoint(tmp_path / "run" / "checkpoints" / "last", nets, cfg, progress, state)

    loaded, stored_cfg = ckpt.load_networks(tmp_path / "run")
    assert stored_cfg == cfg and not loaded.depth.training
    for name, module in nets.modules().items():
        for key, value in module.state_dict().items():
            assert torch.equal(value, loaded.modules()[name].state_dict()[key]), f"{name}.{key}"
    tensors, metadata = ckpt.read_weights(folder)
    assert {k.split(".", 1)[0] for k in tensors} == {"depth", "pose", "disc"}
    assert "depth_encoder=resnet18" in metadata["architecture"] and metadata["step"] == "7"

    restored = ckpt.load_training_state(folder)
    assert ckpt.progress_from_state(restored) == progress
    fresh = make_optimizers(loaded, cfg)
    fresh.gen.load_state_dict(restored["optimizers"]["gen"])
    a = opts.gen.state_dict()["state"][0]["exp_avg_sq"]
    assert torch.equal(a, fresh.gen.state_dict()["state"][0]["exp_avg_sq"])

    # RNG states come back exactly (torch, numpy, python), through a weights_only load.
    ckpt.restore_rng_state(restored["rng"][0])
    again = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(draws[0], again[0]) and np.array_equal(draws[1], again[1]) and draws[2] == again[2]


def test_resolve_checkpoint_prefers_best_then_last_and_names_a_missing_path(tmp_path):
    nets, cfg = small_nets(), tiny_config()
    run = tmp_path / "run"
    with pytest.raises(MgdepthError, match=str(run)):
        ckpt.resolve_checkpoint(run)
    run.mkdir()
    with pytest.raises(MgdepthError, match="no checkpoint found in"):
        ckpt.resolve_checkpoint(run)
    last = ckpt.save_checkpoint(run / "checkpoints" / "last", nets, cfg, ckpt.Progress(step=3))
    assert ckpt.resolve_checkpoint(run) == last
    best = ckpt.copy_checkpoint(last, run / "checkpoints" / "best")
    assert ckpt.resolve_checkpoint(run) == best
    assert ckpt.resolve_checkpoint(last) == last
    assert ckpt.resolve_checkpoint(last / ckpt.WEIGHTS_FILE) == last
    (best / ckpt.MANIFEST_FILE).unlink()
    with pytest.raises(MgdepthError, match="incomplete"):
        ckpt.resolve_checkpoint(best)


def test_mismatched_checkpoints_are_refused_with_the_tensor_names(tmp_path):
    from safetensors.torch import save_file

    from mgdepth.networks import build_networks

    cfg = tiny_config(num_scales=2)
    folder = ckpt.save_checkpoint(tmp_path / "a", build_networks(cfg), cfg, ckpt.Progress())

    other = build_networks(tiny_config(num_scales=2, disc_base_channels=4))
    with pytest.raises(
        MgdepthError, match=r"wrongly shaped .*disc\.features\.0\.weight \(8, 3, 7, 7\) vs \(4, 3"
    ):
        ckpt.load_weights(other, folder)
    no_gan = build_networks(tiny_config(num_scales=2, use_gan=False))
    with pytest.raises(MgdepthError, match=r"unexpected \(disc\.") as err:
        ckpt.load_weights(no_gan, folder)
    assert "use_gan=True" in str(err.value)  # the stored architecture is named
    ckpt.load_weights(no_gan, folder, modules=["depth", "pose"])  # a subset that matches is fine

    tensors, metadata = ckpt.read_weights(folder)
    dropped = sorted(k for k in tensors if k.startswith("depth.decoder"))[:2] or sorted(tensors)[:2]
    save_file(
        {k: v for k, v in tensors.items() if k not in dropped},
        str(tmp_path / "cut.safetensors"),
        metadata=metadata,
    )
    with pytest.raises(MgdepthError, match="missing") as err:
        ckpt.load_networks(tmp_path / "cut.safetensors")
    assert dropped[0] in str(err.value)
    loaded, _ = ckpt.load_networks(tmp_path / "cut.safetensors", strict=False)
    assert loaded.depth is not None


def test_foreign_and_damaged_files_are_refused(tmp_path):
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "plain.safetensors"))
    with pytest.raises(MgdepthError, match="not an mgdepth checkpoint"):
        ckpt.load_networks(tmp_path / "plain.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(MgdepthError, match="not a readable safetensors"):
        ckpt.read_weights(tmp_path / "junk.safetensors")
    folder = ckpt.save_checkpoint(tmp_path / "last", small_nets(), tiny_config(), ckpt.Progress())
    data = bytearray((folder / ckpt.WEIGHTS_FILE).read_bytes())
    data[-1] ^= 0xFF  # same size, different content
    (folder / ckpt.WEIGHTS_FILE).write_bytes(bytes(data))
    with pytest.raises(MgdepthError, match="damaged"):
        ckpt.read_weights(folder)


class _Payload:
    """Unpickling this creates a file: the shape of a malicious training state."""

    def __init__(self, target: Path):
        self.target = str(target)

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_a_malicious_training_state_is_refused_without_running_it(tmp_path):
    folder = ckpt.save_checkpoint(
        tmp_path / "last", small_nets(), tiny_config(), ckpt.Progress(), {"optimizers": {}, "rng": []}
    )
    evil = folder / ckpt.STATE_FILE
    marker = tmp_path / "pwned"
    # The payload is live: a plain unpickle would create the marker.
    probe = tmp_path / "probe.pt"
    torch.save({"format": ckpt.FORMAT, "progress": _Payload(tmp_path / "probe_marker")}, probe)
    torch.load(probe, weights_only=False)
    assert (tmp_path / "probe_marker").exists()

    torch.save({"format": ckpt.FORMAT, "progress": _Payload(marker)}, evil)
    # Keep the manifest consistent so only the unpickling stands between the file and the payload.
    import json

    manifest = json.loads((folder / ckpt.MANIFEST_FILE).read_text())
    manifest["files"][ckpt.STATE_FILE] = {"bytes": evil.stat().st_size, "sha256": ckpt.file_sha256(evil)}
    (folder / ckpt.MANIFEST_FILE).write_text(json.dumps(manifest))
    with pytest.raises(MgdepthError, match="refusing to load"):
        ckpt.load_training_state(folder)
    assert not marker.exists()
    with pytest.raises((pickle.UnpicklingError, RuntimeError)):
        torch.load(evil, weights_only=True)  # the library refuses it the same way
    assert not marker.exists()


def test_a_failed_save_raises_mgdepth_error_and_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    import safetensors.torch

    nets, cfg = small_nets(), tiny_config()
    folder = tmp_path / "checkpoints" / "last"
    ckpt.save_checkpoint(folder, nets, cfg, ckpt.Progress(step=1))

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(safetensors.torch, "save_file", disk_full)
    with pytest.raises(MgdepthError, match="No space left on device.*previous checkpoint"):
        ckpt.save_checkpoint(folder, nets, cfg, ckpt.Progress(step=2))
    monkeypatch.undo()

    def torch_save_fails(*args, **kwargs):
        raise RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed")

    monkeypatch.setattr(torch, "save", torch_save_fails)
    with pytest.raises(MgdepthError, match="failed writing"):
        ckpt.save_checkpoint(folder, nets, cfg, ckpt.Progress(step=3), {"rng": []})
    monkeypatch.undo()
    assert ckpt.read_manifest(folder)["step"] == 1
    assert sorted(p.name for p in folder.parent.iterdir()) == ["last"]  # no temporaries left behind
    ckpt.load_weights(small_nets(), folder)
    # A destination that cannot be a folder at all (a file in the way) is a clean error too.
    (tmp_path / "blocked").write_text("")
    with pytest.raises(MgdepthError, match="saving checkpoint"):
        ckpt.save_checkpoint(tmp_path / "blocked" / "last", nets, cfg, ckpt.Progress())


def test_a_swap_interrupted_between_the_renames_is_recovered(tmp_path):
    nets, cfg = small_nets(), tiny_config()
    parent = tmp_path / "checkpoints"
    ckpt.save_checkpoint(parent / "last", nets, cfg, ckpt.Progress(step=1))
    newer = ckpt.save_checkpoint(parent / "staging", nets, cfg, ckpt.Progress(step=2))
    # The kill came after `last` was moved aside and before the new folder took its name.
    os.rename(parent / "last", parent / ".last.old-1-aa")
    os.rename(newer, parent / ".last.tmp-1-bb")
    (parent / ".last.tmp-2-cc").mkdir()  # an unfinished temporary of another save
    found = ckpt.resolve_checkpoint(tmp_path)  # read-only lookup already finds a complete one
    assert ckpt.read_manifest(found)["step"] == 2
    ckpt.recover_checkpoints(parent)
    assert sorted(p.name for p in parent.iterdir()) == ["last"]
    assert ckpt.read_manifest(parent / "last")["step"] == 2


_SAVER = textwrap.dedent(
    """
    import sys, torch
    from torch import nn
    sys.path.insert(0, {repo!r})
    from tests.helpers import SmallNets
    from tests.helpers import tiny_config
    from mgdepth import checkpoint as ckpt
    nets = SmallNets(nn.Linear(1024, 2048), nn.Linear(2048, 1024))  # ~16 MB a save
    cfg = tiny_config()
    step = int(sys.argv[2])
    while True:
        step += 1
        state = {{"rng": [], "blob": torch.ones(step)}}
        ckpt.save_checkpoint(sys.argv[1], nets, cfg, ckpt.Progress(step=step), state)
        print(step, flush=True)
    """
)


@pytest.mark.slow
def test_sigkill_at_any_moment_leaves_a_loadable_checkpoint(tmp_path):
    script = tmp_path / "saver.py"
    script.write_text(_SAVER.format(repo=str(REPO)))
    folder = tmp_path / "checkpoints" / "last"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(4):
        proc = subprocess.Popen(
            [sys.executable, str(script), str(folder), str(seen)], stdout=subprocess.PIPE, env=env, text=True
        )
        assert proc.stdout.readline().strip()  # at least one save finished
        time.sleep(float(rng.uniform(0.0, 0.6)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        ckpt.recover_checkpoints(folder.parent)
        manifest = ckpt.read_manifest(folder)
        assert manifest is not None and manifest["step"] > seen
        seen = manifest["step"]
        ckpt.read_weights(folder)  # checksums match
        assert int(ckpt.load_training_state(folder)["blob"].numel()) == seen
        assert sorted(p.name for p in folder.parent.iterdir()) == ["last"]
