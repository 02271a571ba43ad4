"""Atomic writes: a failure at any point of a write (disk full, I/O error, interrupt, kill) leaves the
previous file intact and, unless the process was killed, no temporary file behind; unwritable folders give
an MgdepthError; written files get the mode the umask asks for (not mkstemp's 0600).

Checkpoint-level failures already covered in tests/test_checkpoint.py (safetensors/torch.save raising,
a file in the way, a swap interrupted between the renames, SIGKILL during saves) are not repeated; here
the remaining failure points of ``save_checkpoint`` are injected one by one.
"""

from __future__ import annotations

import errno
import io
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

import mgdepth.io as mio
from mgdepth import checkpoint as ckpt
from mgdepth.errors import MgdepthError

REPO = Path(__file__).resolve().parents[1]


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def umask_022():
    """Every test here starts from umask 022 and gets the caller's umask back."""
    previous = os.umask(0o022)
    yield
    os.umask(previous)


# --------------------------------------------------------------------------- the writers


def _writers() -> dict[str, Callable[[Path], None]]:
    from mgdepth.data.kitti import save_gt_depths_npz
    from mgdepth.evaluation.predictions import save_predictions
    from mgdepth.poses import write_kitti_poses, write_tum_trajectory

    poses = np.tile(np.eye(4), (3, 1, 1))
    return {
        "bytes": lambda p: mio.atomic_write_bytes(p, b"new"),
        "text": lambda p: mio.atomic_write_text(p, "new"),
        "json": lambda p: mio.atomic_write_json(p, {"new": np.float32(1.0)}),
        "npy": lambda p: mio.atomic_save_npy(p, np.ones(3)),
        "png": lambda p: mio.atomic_save_image(p, np.zeros((4, 4, 3), np.uint8)),
        "png16": lambda p: mio.atomic_save_image(p, np.zeros((4, 4), np.uint16)),
        "kitti_poses": lambda p: write_kitti_poses(p, poses),
        "tum_poses": lambda p: write_tum_trajectory(p, poses, np.arange(3.0)),
        "gt_npz": lambda p: save_gt_depths_npz(p, [np.ones((2, 3))]),
        "predictions_npz": lambda p: save_predictions(p, ["a"], [np.ones((2, 3), np.float32)]),
    }


WRITERS = list(_writers())
# Where a write can fail: the data write itself (disk full), the fsync (EIO, e.g. an NFS server
# going away), the final rename (quota, cross-device).
FAILURES = ["write", "fsync", "replace"]


@pytest.mark.parametrize("failure", FAILURES)
@pytest.mark.parametrize("writer", WRITERS)
def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temporary(
    tmp_path, monkeypatch, writer, failure
):
    target = tmp_path / "out" / "file.dat"
    target.parent.mkdir()
    target.write_bytes(b"previous content")
    write = _writers()[writer]
    if failure == "write":
        # Fail once the writer has put bytes into the temporary file: the worst moment. Both open()s
        # are patched: pathlib and zipfile call io.open, the rest builtins.open.
        real_open = io.open

        class FullDisk:
            def __init__(self, f):
                self.f = f

            def __getattr__(self, name):
                return getattr(self.f, name)

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.f.close()

            def write(self, data):
                self.f.write(bytes(data)[: max(1, len(data) // 2)])
                _enospc()

        def failing_open(file, mode="r", *args, **kwargs):
            f = real_open(file, mode, *args, **kwargs)
            name = Path(os.fsdecode(file)).name if isinstance(file, str | bytes | os.PathLike) else ""
            return FullDisk(f) if "w" in mode and name.startswith(".file.dat.") else f

        monkeypatch.setattr("builtins.open", failing_open)
        monkeypatch.setattr(io, "open", failing_open)
    elif failure == "fsync":
        monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.EIO, "I/O error")))
    else:
        monkeypatch.setattr(os, "replace", _enospc)
    with pytest.raises(MgdepthError) as err:
        write(target)
    monkeypatch.undo()
    message = str(err.value)
    assert str(target) in message and "previous file" in message
    assert ("No space left" if failure != "fsync" else "I/O error") in message
    assert target.read_bytes() == b"previous content"
    assert _listing(target.parent) == ["file.dat"]  # no temporary left behind


@pytest.mark.parametrize("writer", WRITERS)
def test_every_writer_replaces_the_file_when_nothing_fails(tmp_path, umask_022, writer):
    target = tmp_path / "file.dat"
    target.write_bytes(b"previous content")
    _writers()[writer](target)
    assert target.read_bytes() != b"previous content"
    assert _listing(tmp_path) == ["file.dat"]
    assert target.stat().st_mode & 0o777 == 0o644


def test_an_interrupt_mid_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("previous")
    with pytest.raises(KeyboardInterrupt), mio.atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise KeyboardInterrupt
    assert target.read_text() == "previous" and _listing(tmp_path) == ["file.txt"]


def test_a_writer_bug_mid_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "poses.txt"
    target.write_text("previous")
    from mgdepth.poses import write_kitti_poses

    with pytest.raises(MgdepthError, match="NaN or Inf"):
        write_kitti_poses(target, np.full((2, 4, 4), np.nan))
    assert target.read_text() == "previous" and _listing(tmp_path) == ["poses.txt"]


# --------------------------------------------------------------------------- unwritable destinations


def test_a_read_only_folder_gives_an_mgdepth_error(tmp_path, monkeypatch):
    """The permission error as the OS reports it (simulated: the tests may run as root, which ignores
    folder modes); the real chmod case follows."""
    folder = tmp_path / "ro"
    folder.mkdir()

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(MgdepthError, match=r"cannot write .*ro/out.json: Permission denied.*writable"):
        mio.atomic_write_json(folder / "out.json", {})
    monkeypatch.undo()
    assert _listing(folder) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores folder permissions; covered by the test above")
def test_a_chmod_read_only_folder_gives_an_mgdepth_error(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "out.json").write_text("previous")
    folder.chmod(0o555)
    try:
        with pytest.raises(MgdepthError, match="Permission denied"):
            mio.atomic_write_json(folder / "out.json", {})
        assert (folder / "out.json").read_text() == "previous"
    finally:
        folder.chmod(0o755)


def test_a_file_where_the_folder_should_be_gives_an_mgdepth_error(tmp_path):
    (tmp_path / "blocked").write_text("a file, not a folder")
    with pytest.raises(MgdepthError, match=r"cannot write .*blocked/x.txt"):
        mio.atomic_write_text(tmp_path / "blocked" / "x.txt", "x")
    assert (tmp_path / "blocked").read_text() == "a file, not a folder"


def test_the_cli_reports_an_unwritable_json_output_with_exit_2(tmp_path, capsys):
    from mgdepth.cli import main
    from mgdepth.poses import write_kitti_poses

    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = np.arange(5.0)
    write_kitti_poses(tmp_path / "gt.txt", poses)
    (tmp_path / "blocked").write_text("")
    code = main(["eval-pose", "--pred", str(tmp_path / "gt.txt"), "--gt", str(tmp_path / "gt.txt"),
                 "--json", str(tmp_path / "blocked" / "out.json")])
    err = capsys.readouterr().err
    assert code == 2 and "blocked/out.json" in err and "Traceback" not in err


# --------------------------------------------------------------------------- file modes


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_files_get_the_umask_mode_not_mkstemps_0600(tmp_path, umask, mode):
    previous = os.umask(umask)
    try:
        assert mio.process_umask() == umask
        assert os.umask(umask) == umask  # reading it did not change it
        mio.atomic_write_text(tmp_path / "a.txt", "x")
        mio.atomic_save_image(tmp_path / "a.png", np.zeros((2, 2, 3), np.uint8))
    finally:
        os.umask(previous)
    for name in ("a.txt", "a.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name
    # A plain open() under the same umask gives the same mode: what users expect.
    os.umask(umask)
    try:
        (tmp_path / "plain.txt").write_text("x")
    finally:
        os.umask(previous)
    assert (tmp_path / "plain.txt").stat().st_mode & 0o777 == mode


def test_checkpoint_files_get_the_umask_mode(tmp_path):
    from tests.helpers import small_nets, tiny_config

    previous = os.umask(0o027)
    try:
        folder = ckpt.save_checkpoint(
            tmp_path / "last", small_nets(), tiny_config(), ckpt.Progress(), {"rng": []}
        )
    finally:
        os.umask(previous)
    for name in (ckpt.WEIGHTS_FILE, ckpt.STATE_FILE, ckpt.MANIFEST_FILE):
        assert (folder / name).stat().st_mode & 0o777 == 0o640, name  # safetensors alone writes 0600


# --------------------------------------------------------------------------- checkpoint saves


@pytest.fixture(scope="module")
def real_run(module_tmp):
    """A checkpoint of the real (tiny) networks, as training writes it: weights + training state."""
    from mgdepth.networks import build_networks
    from tests.helpers import tiny_config

    torch.manual_seed(0)
    cfg = tiny_config(num_scales=1)
    nets = build_networks(cfg)
    return nets, cfg, module_tmp.mktemp("ckpt_src")


def _save(folder: Path, nets, cfg, step: int) -> Path:
    state = {"optimizers": {}, "rng": [ckpt.capture_rng_state()], "scaler": None}
    return ckpt.save_checkpoint(folder, nets, cfg, ckpt.Progress(step=step), state)


def _fail_manifest(monkeypatch):
    real = Path.write_text

    def write_text(self, *args, **kwargs):
        if self.name == ckpt.MANIFEST_FILE:
            _enospc()
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", write_text)


def _fail_state(monkeypatch):
    monkeypatch.setattr(torch, "save", _enospc)


def _fail_fsync(monkeypatch):
    monkeypatch.setattr(os, "fsync", _enospc)


def _fail_second_rename(monkeypatch):
    """The old folder is already moved aside when the new one cannot take its name."""
    real = os.rename

    def rename(src, dst):
        if Path(src).name.startswith(".last.tmp-"):
            _enospc()
        return real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


def _fail_first_rename(monkeypatch):
    real = os.rename

    def rename(src, dst):
        if Path(src).name == "last":
            _enospc()
        return real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


SAVE_FAILURES = {
    "manifest": _fail_manifest,
    "training_state": _fail_state,
    "fsync": _fail_fsync,
    "move_aside": _fail_first_rename,
    "rename_into_place": _fail_second_rename,
}


@pytest.mark.parametrize("failure", list(SAVE_FAILURES))
def test_a_checkpoint_save_failing_with_enospc_keeps_the_previous_one_loadable(
    real_run, tmp_path, monkeypatch, failure
):
    nets, cfg, _ = real_run
    checkpoints = tmp_path / "run" / ckpt.CHECKPOINTS_DIR
    _save(checkpoints / ckpt.LAST, nets, cfg, step=7)
    SAVE_FAILURES[failure](monkeypatch)
    with pytest.raises(MgdepthError, match="No space left on device.*previous checkpoint"):
        _save(checkpoints / ckpt.LAST, nets, cfg, step=8)
    monkeypatch.undo()
    assert _listing(checkpoints) == [ckpt.LAST]  # no temporary or aside copy left
    loaded, stored = ckpt.load_networks(checkpoints / ckpt.LAST)
    assert stored == cfg
    assert ckpt.load_training_state(checkpoints / ckpt.LAST)["progress"]["step"] == 7
    assert all(torch.equal(a, b) for a, b in zip(
        loaded.depth.state_dict().values(), nets.depth.state_dict().values(), strict=True
    ))


def test_copying_best_failing_with_enospc_keeps_the_previous_best(real_run, tmp_path, monkeypatch):
    import shutil

    nets, cfg, _ = real_run
    checkpoints = tmp_path / ckpt.CHECKPOINTS_DIR
    _save(checkpoints / ckpt.BEST, nets, cfg, step=3)
    last = _save(checkpoints / ckpt.LAST, nets, cfg, step=4)
    monkeypatch.setattr(os, "link", _enospc)  # hard links impossible: copy2 is tried, and fails too
    monkeypatch.setattr(shutil, "copy2", _enospc)
    with pytest.raises(MgdepthError, match="No space left"):
        ckpt.copy_checkpoint(last, checkpoints / ckpt.BEST)
    monkeypatch.undo()
    assert _listing(checkpoints) == [ckpt.BEST, ckpt.LAST]
    assert ckpt.read_manifest(checkpoints / ckpt.BEST)["step"] == 3
    ckpt.load_networks(checkpoints / ckpt.BEST)


# --------------------------------------------------------------------------- a kill mid-write


_WRITER = textwrap.dedent(
    """
    import sys
    from mgdepth.io import atomic_write_bytes
    version = 0
    while True:
        version += 1
        atomic_write_bytes(sys.argv[1], bytes([version % 256]) * (4 << 20))  # 4 MiB, one byte value
        print(version, flush=True)
    """
)


def test_sigkill_during_atomic_writes_leaves_the_old_or_the_new_file_whole(tmp_path):
    """A kill cannot clean up: a dot-named temporary may stay beside the file (readers skip dot
    files), but the file itself is always one complete version."""
    from mgdepth.data.prepared import list_frames

    script = tmp_path / "writer.py"
    script.write_text(_WRITER)
    target = tmp_path / "data" / "000000.png"
    rng = np.random.default_rng(7)
    for _ in range(3):
        proc = subprocess.Popen(
            [sys.executable, str(script), str(target)], stdout=subprocess.PIPE, text=True, cwd=REPO
        )
        assert proc.stdout.readline().strip()  # one write completed
        time.sleep(float(rng.uniform(0.0, 0.3)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        data = target.read_bytes()
        assert len(data) == 4 << 20 and data == bytes([data[0]]) * len(data)
        leftovers = [p.name for p in target.parent.iterdir() if p != target]
        assert all(name.startswith(".000000.png.") and name.endswith(".tmp") for name in leftovers)
        assert list_frames(target.parent) == [target]  # temporaries are never taken for frames


def test_finite_or_none_replaces_every_undefined_float_for_json():
    import math

    import numpy as np

    from mgdepth.io import finite_or_none

    got = finite_or_none(
        {"a": float("nan"), "b": {"c": np.float32("inf"), "d": 1.5}, "e": [2, float("-inf")], "f": "x"}
    )
    assert got == {"a": None, "b": {"c": None, "d": 1.5}, "e": [2, None], "f": "x"}
    assert math.isfinite(got["b"]["d"])
