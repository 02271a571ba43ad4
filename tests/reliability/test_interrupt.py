"""Interruptions end to end (issue 36, class 7; docs/reliability.md, "Interruptions").

Each command runs as a subprocess at a tiny size and gets SIGINT or SIGTERM (to its process group, as a
terminal's Ctrl-C or a batch system's stop does) at a moment drawn from a seeded RNG; then the user's
rerun (the same command, ``train --resume`` for a run that exists) runs to the end. Checked:

* right after the signal, nothing looks complete that is not: every file under its final name is
  byte-identical to the uninterrupted run's (the commands are deterministic at these sizes), a scene
  marked complete is the whole scene, a split list names only complete scenes, no temporary is left
  (SIGINT and SIGTERM are handled: only SIGKILL leaves a ``.NAME.XXXX.tmp``), and a training run's
  ``checkpoints/last`` loads;
* after the rerun the output equals the uninterrupted run's: byte for byte for ``prepare`` and
  ``predict-trajectory``; for ``train`` the final weights, optimiser state and every step's losses
  (its ``metrics.jsonl`` holds wall-clock times and ``command.txt`` the resume line, so those files
  are not compared byte for byte).

One moment per command per run (``MGDEPTH_INTERRUPT_SEED``, default 36); ``MGDEPTH_INTERRUPT_MOMENTS=10``
sweeps more moments (``-s`` prints each moment: signal, time, outcome, files the stop left).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mgdepth.data.prepared_format import IN_PROGRESS_MARKER, SPLIT_FILES, scene_is_complete
from tests.fixtures_datasets import gradient_image, make_kitti_drive, write_png, write_synthetic_raw_calib

REPO = Path(__file__).resolve().parents[2]
SEED = int(os.environ.get("MGDEPTH_INTERRUPT_SEED", "36"))
MOMENTS = int(os.environ.get("MGDEPTH_INTERRUPT_MOMENTS", "1"))
SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}
TIMEOUT_S = 300
OUTCOMES = {0: "done", 130: "stopped", 143: "stopped", -2: "outside-main", -15: "outside-main"}
# Each command's wall time as a subprocess beside the in-process reference (the 2-core sandbox's figures,
# torch's import included): the moments spread over 0.05..1.05 of it.
USUAL_S = {"prepare-world": 5.0, "prepare-kitti-raw": 2.0, "prepare-video": 2.0, "predict-trajectory": 7.0,
           "train": 11.0}


@dataclass
class Case:
    """One command: how to build its inputs and how its output is checked."""

    name: str
    build: Callable[[Path], tuple[list[str], Path]]  # tmp -> (argv after 'mgdepth', output path)
    rerun: Callable[[list[str], Path], list[str]] | None = None  # (argv, output) -> the user's rerun
    check_partial: Callable[[Path, Path], None] | None = None  # (killed output, reference output)
    check_final: Callable[[Path, Path], None] | None = None  # (rerun output, reference output)
    # For every other moment of a sweep (the second, fourth, ...; the default run's one moment counts
    # from the start, which costs a third of the time): the clock starts when this file under the output
    # appears (train's first logged step), so the signal lands in the steps or the save rather than in
    # torch's import; usual seconds of the rest of the run.
    clock: str | None = None
    clock_s: float = 0.0


# --------------------------------------------------------------------------- running


def _env() -> dict[str, str]:
    src = str(REPO / "src")
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": f"{src}{os.pathsep}{path}" if path else src}


def _run(argv: list[str]) -> None:
    """Run in this process to the end (exit 0 required): the reference and the rerun need no fresh
    interpreter, only the interrupted run does."""
    from mgdepth.cli import main

    code = main(list(argv))
    assert code == 0, f"mgdepth {' '.join(argv)} exited {code}"


class _Stopped:
    """A subprocess ``mgdepth ARGV`` that gets ``sig`` (to its process group) ``delay`` s after its
    start, or after ``clock`` appears, unless it has ended; the test's process meanwhile runs the
    reference (two cores)."""

    def __init__(self, argv: list[str], cwd: Path, sig: int, delay: float, clock: Path | None = None):
        self.argv, self.sig, self.delay, self.clock = argv, sig, delay, clock
        self.ended = threading.Event()
        self.err = (cwd / f"stderr-{time.monotonic_ns()}.txt").open("w+")  # a pipe could fill and block it
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mgdepth.cli", *argv], cwd=cwd, env=_env(), stdout=subprocess.DEVNULL,
            stderr=self.err, start_new_session=True,  # its own group: the signal reaches ffmpeg too
        )  # fmt: skip
        self.thread = threading.Thread(target=self._signal_later, daemon=True)
        self.thread.start()

    def _signal_later(self) -> None:
        while self.clock is not None and not self.clock.exists() and not self.ended.is_set():
            time.sleep(0.005)
        if not self.ended.wait(self.delay):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, self.sig)

    def result(self) -> tuple[int, str]:
        """(exit status, stderr) once it has ended."""
        try:
            self.proc.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            name = signal.Signals(self.sig).name
            pytest.fail(f"mgdepth {self.argv[0]} did not stop within {TIMEOUT_S} s of {name}")
        finally:
            self.ended.set()
        self.thread.join()
        self.err.seek(0)
        text = self.err.read()
        self.err.close()
        return self.proc.returncode, text


def _moment(case: str, index: int) -> tuple[int, float]:
    """(signal, fraction of the usual wall time) of moment ``index``, from the seed."""
    rng = np.random.default_rng([SEED, zlib.crc32(case.encode()), index])
    return SIGNALS[int(rng.integers(2))], float(rng.uniform(0.05, 1.05))


# --------------------------------------------------------------------------- comparing outputs


def _files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (or ``root`` itself), by path relative to it."""
    if root.is_file():
        return {root.name: root.read_bytes()}
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _temporaries(files: dict[str, bytes]) -> list[str]:
    return [name for name in files if Path(name).name.startswith(".") and name.endswith(".tmp")]


def _same_files(out: Path, ref: Path) -> None:
    got, want = _files(out), _files(ref)
    assert sorted(got) == sorted(want), (sorted(set(got) - set(want)), sorted(set(want) - set(got)))
    different = [name for name in want if got[name] != want[name]]
    assert not different, f"differs from the uninterrupted run: {different}"


def _partial_prepared(out: Path, ref: Path) -> None:
    """What an interrupted preparer leaves: nothing but its own unfinished-scene marker differs from
    the reference, a complete scene is whole, a split list names only complete scenes."""
    got, want = _files(out), _files(ref)
    assert not _temporaries(got), _temporaries(got)
    extra = [n for n in got if n not in want and Path(n).name != IN_PROGRESS_MARKER]
    assert not extra, f"files the uninterrupted run does not have: {extra}"
    wrong = [n for n in got if n in want and got[n] != want[n]]
    assert not wrong, f"files under their final name that differ from the uninterrupted run's: {wrong}"
    for scene in (p for p in out.iterdir() if p.is_dir()) if out.is_dir() else ():
        if scene_is_complete(scene):
            _same_files(scene, ref / scene.name)
    listed = [n for n in SPLIT_FILES if (out / n).exists()]
    if "train.txt" in listed:  # what a reader needs: the dataset is then whole
        assert listed == [n for n in SPLIT_FILES if (ref / n).exists()], listed
        for split in listed:
            for name in (out / split).read_text().split():
                assert scene_is_complete(out / name), f"{split} names the unfinished scene {name}"


def _partial_outputs(out: Path, ref: Path) -> None:
    """Each output file in the folder ``out`` is either absent or whole; nothing else is there."""
    got, want = _files(out), _files(ref)
    assert set(got) <= set(want), f"not written by the uninterrupted run: {sorted(set(got) - set(want))}"
    wrong = [n for n in got if got[n] != want[n]]
    assert not wrong, f"output files that are not the uninterrupted run's: {wrong}"


# --------------------------------------------------------------------------- the commands


def _world(tmp: Path) -> tuple[list[str], Path]:
    out = tmp / "world"
    argv = ["prepare", "world", "--out", str(out), "--height", "8", "--width", "32", "--train-scenes", "1",
            "--val-scenes", "0", "--test-scenes", "1", "--frames-per-scene", "3",
            "--no-progress"]  # fmt: skip
    return argv, out


def _kitti(tmp: Path) -> tuple[list[str], Path]:
    root = tmp / "raw"
    write_synthetic_raw_calib(root / "2011_09_28", (24, 72))
    for drive in ("0001", "0002", "0005"):
        make_kitti_drive(root, f"2011_09_28_drive_{drive}_sync", 5, (24, 72), cams=(2, 3))
    out = tmp / "kitti"
    argv = ["prepare", "kitti-raw", "--raw", str(root), "--out", str(out), "--height", "16", "--width", "48"]
    return argv, out


def _frames(folder: Path, n: int, hw: tuple[int, int]) -> Path:
    for i in range(n):
        write_png(folder / f"{i:03d}.png", gradient_image(hw, seed=3 * i))
    return folder


def _video(tmp: Path) -> tuple[list[str], Path]:
    import imageio.v2 as imageio

    tmp.mkdir(parents=True, exist_ok=True)
    video = tmp / "drive.mp4"
    with imageio.get_writer(video, fps=10, codec="libx264", quality=9, macro_block_size=16) as writer:
        for i in range(24):
            writer.append_data(gradient_image((48, 64), seed=5 * i))
    out = tmp / "video"
    argv = ["prepare", "video", str(video), "--out", str(out), "--height", "24", "--width", "32",
            "--hfov", "60", "--no-progress"]  # fmt: skip
    return argv, out


def _trajectory(tmp: Path) -> tuple[list[str], Path]:
    from tests.helpers import save_tiny_run

    run = save_tiny_run(tmp / "model")
    frames = _frames(tmp / "frames", 5, (32, 96))
    out = tmp / "traj" / "frames_tum.txt"
    argv = ["predict-trajectory", str(frames), "--checkpoint", str(run), "--out", str(out), "--format", "tum",
            "--rate", "10", "--plot", str(out.with_suffix(".png")), "--device", "cpu",
            "--no-progress"]  # fmt: skip
    return argv, out.parent


TRAIN_STEPS = 2


def _train(tmp: Path) -> tuple[list[str], Path]:
    from tests.helpers import write_tiny_dataset
    from tests.reliability.common import TINY_TRAIN

    data = write_tiny_dataset(tmp / "data", train_scenes=2, frames=6, val_scenes=1)
    out = tmp / "run"
    argv = ["train", "--config", "cpu-small", "--data", str(data), "--out", str(out), *TINY_TRAIN,
            f"max_steps={TRAIN_STEPS}", "--no-progress"]  # fmt: skip
    return argv, out


def _train_rerun(argv: list[str], out: Path) -> list[str]:
    """What the signal's message says: ``--resume`` an existing run; a run never started is started."""
    return ["train", "--resume", str(out), "--no-progress"] if out.exists() else argv


def _train_state(run: Path) -> tuple[dict, dict, list]:
    from mgdepth import checkpoint as ckpt
    from mgdepth.checkpoint.load import read_safetensors  # noqa: F401 - import check

    last = run / ckpt.CHECKPOINTS_DIR / ckpt.LAST
    return ckpt.read_manifest(last), ckpt.load_training_state(last), _train_losses(run)


def _train_losses(run: Path) -> list:
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [(x["step"], x["losses"]) for x in lines if x["split"] == "train"]


def _weights(run: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(str(run / "checkpoints" / "last" / "model.safetensors"))


def _partial_train(out: Path, ref: Path) -> None:
    """A stopped run is resumable: `last`, when there is one, loads, and the log ends on whole lines."""
    from mgdepth import checkpoint as ckpt

    if not out.exists():
        return
    files = _files(out)
    assert not _temporaries(files) and not any(".tmp-" in n for n in files), sorted(files)
    last = out / ckpt.CHECKPOINTS_DIR / ckpt.LAST
    if last.exists():
        ckpt.load_networks(last)
        step = int(ckpt.load_training_state(last)["progress"]["step"])
        assert step == ckpt.read_manifest(last)["step"]
    metrics = out / "metrics.jsonl"
    if metrics.exists():
        text = metrics.read_text()
        assert not text or text.endswith("\n"), "metrics.jsonl ends in a half-written line"


def _final_train(out: Path, ref: Path) -> None:
    import torch

    a, b = _weights(out), _weights(ref)
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"weights differ from the uninterrupted run's: {different[:5]}"
    assert _train_losses(out) == _train_losses(ref)
    assert (out / "checkpoints" / "last" / "training_state.pt").read_bytes() == (
        ref / "checkpoints" / "last" / "training_state.pt"
    ).read_bytes() or _same_optimiser(out, ref)


def _same_optimiser(out: Path, ref: Path) -> bool:
    import torch

    from mgdepth import checkpoint as ckpt

    a = ckpt.load_training_state(out / "checkpoints" / "last")["optimizers"]
    b = ckpt.load_training_state(ref / "checkpoints" / "last")["optimizers"]

    def flat(x, prefix=""):
        if isinstance(x, dict):
            return {k2: v2 for k, v in x.items() for k2, v2 in flat(v, f"{prefix}/{k}").items()}
        if isinstance(x, list | tuple):
            return {k2: v2 for i, v in enumerate(x) for k2, v2 in flat(v, f"{prefix}/{i}").items()}
        return {prefix: x}

    fa, fb = flat(a), flat(b)
    assert fa.keys() == fb.keys()
    for key in fa:
        same = torch.equal(fa[key], fb[key]) if isinstance(fa[key], torch.Tensor) else fa[key] == fb[key]
        assert same, f"optimiser state {key} differs"
    return True


CASES = [
    Case("prepare-world", _world, check_partial=_partial_prepared, check_final=_same_files),
    Case("prepare-kitti-raw", _kitti, check_partial=_partial_prepared, check_final=_same_files),
    Case("prepare-video", _video, check_partial=_partial_prepared, check_final=_same_files),
    Case("predict-trajectory", _trajectory, check_partial=_partial_outputs, check_final=_same_files),
    Case("train", _train, rerun=_train_rerun, check_partial=_partial_train, check_final=_final_train,
         clock="metrics.jsonl", clock_s=4.0),  # two steps and the save of last
]


def _swap_out(argv: list[str], old: Path, new: Path) -> list[str]:
    """``argv`` with every path under ``old`` moved under ``new`` (the reference runs elsewhere)."""
    return [str(new / Path(a).relative_to(old)) if Path(a).is_relative_to(old) else a for a in argv]


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_interrupted_then_rerun_equals_an_uninterrupted_run(case: Case, tmp_path: Path, one_thread):
    argv, out = case.build(tmp_path / "in")
    ref_argv = _swap_out(argv, out, tmp_path / "ref" / out.name)
    ref = tmp_path / "ref" / out.name
    outcomes = []
    for index in range(MOMENTS):
        _reset(out)
        sig, fraction = _moment(case.name, index)
        clocked = case.clock is not None and index % 2 == 1  # sweeps: every other moment in the work
        usual = case.clock_s if clocked else USUAL_S[case.name]
        stopped = _Stopped(argv, tmp_path, sig, fraction * usual, out / case.clock if clocked else None)
        if index == 0:
            _run(ref_argv)  # meanwhile
        code, err = stopped.result()
        # -sig: the signal came before mgdepth.cli.main started (importing) or after it returned
        assert code in (0, EXIT_CODES[sig], -sig), f"{signal.Signals(sig).name}: exit {code}: {err}"
        assert "Traceback" not in err and "internal error" not in err, err
        left = len(_files(out))  # what the stop left under final or temporary names
        if case.check_partial:
            case.check_partial(out, ref)
        rerun = case.rerun(argv, out) if case.rerun else argv
        _run(rerun)
        case.check_final(out, ref)
        moment = f"{fraction * usual:.2f}s" + (f" after {case.clock}" if clocked else "")
        outcomes.append(f"{signal.Signals(sig).name}@{moment}:{OUTCOMES.get(code, code)}:{left}")
    print(f"{case.name}: {len(outcomes)} moments passed: {', '.join(outcomes)}")


def _reset(out: Path) -> None:
    import shutil

    if out.is_dir():
        shutil.rmtree(out)
    elif out.exists():
        out.unlink()


def test_moments_come_from_the_seed():
    assert _moment("train", 0) == _moment("train", 0)
    assert len({_moment(c.name, i) for c in CASES for i in range(3)}) == 3 * len(CASES)


# --------------------------------------------------------------------------- every step of the writers

# The file-system calls through which the prepared-format writer changes what a reader sees: renames
# onto final names (every atomic write) and deletions (shutil.rmtree and Path.unlink call os.unlink and
# os.rmdir). Stopping before the k-th of them, for every k, is every moment a signal can land between two
# visible changes.
STEPS = ("replace", "unlink", "rmdir")


class _StopAt:
    """Raise KeyboardInterrupt (what SIGINT and, through mgdepth.cli, SIGTERM raise) instead of the
    ``k``-th step; counts the steps when ``k`` is None."""

    def __init__(self, monkeypatch, k: int | None):
        self.k, self.count = k, 0
        for name in STEPS:
            real = getattr(os, name)
            monkeypatch.setattr(os, name, self._wrap(real))
        monkeypatch.setattr(os, "fsync", lambda fd: None)  # a power cut's concern, not a signal's: faster

    def _wrap(self, real):
        def step(*args, **kwargs):
            if self.k is not None and self.count == self.k:
                self.k = None  # one signal: the cleanup it triggers runs unhindered
                raise KeyboardInterrupt
            self.count += 1
            return real(*args, **kwargs)

        return step


def _scene_frames(n: int = 1):
    from mgdepth.data.prepared_format import Frame

    for i in range(n):
        yield Frame(image=gradient_image((8, 16), seed=i), depth=np.full((8, 16), 5.0 + i, np.float32),
                    pose=np.eye(4), classes=np.full((8, 16), i, np.uint8))  # fmt: skip


def _write(out: Path, name: str = "s", overwrite: bool = False) -> None:
    from mgdepth.data.prepared_format import write_scene

    K = np.array([[8.0, 0, 8], [0, 8, 4], [0, 0, 1]])
    write_scene(out, name, _scene_frames(), K, overwrite=overwrite)


def _stopped_at_every_step(tmp: Path, monkeypatch, prepare: Callable[[Path], None],
                           act: Callable[[Path], None]) -> int:  # fmt: skip
    """Run ``act`` on a folder made by ``prepare``, stopped before each of its steps in turn; after each
    stop no scene may look complete unless it equals the whole scene, a rerun of ``act`` must work and
    give the uninterrupted result. Returns the number of moments."""
    ref = tmp / "ref"
    prepare(ref)
    act(ref)
    with monkeypatch.context() as m:
        counter = _StopAt(m, None)
        prepare(tmp / "count")
        counter.count = 0
        act(tmp / "count")
    for k in range(counter.count):
        out = tmp / f"stop{k}"
        prepare(out)
        with monkeypatch.context() as m:
            _StopAt(m, k)
            with pytest.raises(KeyboardInterrupt):
                act(out)
        _partial_prepared(out, ref)
        act(out)
        _same_files(out, ref)
    return counter.count


def test_writing_a_scene_stopped_at_every_step(tmp_path, monkeypatch):
    moments = _stopped_at_every_step(tmp_path, monkeypatch, lambda out: None, _write)
    print(f"write_scene: stopped at each of its {moments} steps")
    assert moments >= 7  # a frame, its depth and classes, cam.txt, poses.txt, the markers


def test_redoing_a_complete_scene_stopped_at_every_step(tmp_path, monkeypatch):
    """``--overwrite`` (prepare video) removes the complete scene first: a stop there must not leave a
    folder still marked complete with frames gone, nor one that no longer looks like the preparer's."""
    moments = _stopped_at_every_step(tmp_path, monkeypatch, _write, lambda out: _write(out, overwrite=True))
    print(f"redoing a complete scene: stopped at each of its {moments} steps")
    assert moments >= 16


def test_split_lists_stopped_at_every_step(tmp_path, monkeypatch):
    from mgdepth.data.prepared_format import write_split_files

    def act(out: Path) -> None:
        _write(out, "a")
        write_split_files(out, {"train": ["a"], "val": ["a"], "test": ["a"]})

    moments = _stopped_at_every_step(tmp_path, monkeypatch, lambda out: None, act)
    print(f"a scene and its split lists: stopped at each of their {moments} steps")
    assert moments >= 10


# --------------------------------------------------------------------------- the CLI's handling of a stop


def _signal_self(sig: int) -> None:
    """Deliver ``sig`` to this process now (the handler runs before the next bytecode)."""
    os.kill(os.getpid(), sig)
    time.sleep(5)  # not reached: the handler raises
    pytest.fail(f"{signal.Signals(sig).name} was not delivered")


@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_a_signal_that_breaks_an_import_is_reported_as_the_stop(sig, monkeypatch, capsys):
    """numpy turns a KeyboardInterrupt inside its C import into an ImportError ("Importing the numpy
    C-extensions failed ... a bad install"), which mgdepth printed with a traceback: the stop is named."""
    import mgdepth.cli as cli

    def broken_import(*args):
        try:
            _signal_self(sig)
        except KeyboardInterrupt as err:
            raise ImportError("PyCapsule_Import could not import module 'datetime'") from err

    monkeypatch.setattr(cli, "build_parser", broken_import)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert cli.main(["info"]) == EXIT_CODES[sig]
    err = capsys.readouterr().err
    assert "mgdepth info: " + ("terminated" if sig == signal.SIGTERM else "interrupted") in err
    assert "Traceback" not in err and "ImportError" not in err
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


@pytest.mark.parametrize("sig", SIGNALS, ids=["SIGINT", "SIGTERM"])
def test_an_error_a_signal_caused_is_reported_as_the_stop(sig, monkeypatch, capsys):
    """A stop that ends a child process first (ffmpeg gets the group's signal too) surfaces as the
    command's own error ("the video ended early"): exit 130/143, not a misleading exit 2."""
    from mgdepth.commands import info
    from mgdepth.errors import MgdepthError

    def run(args):
        try:
            _signal_self(sig)
        except KeyboardInterrupt:
            raise MgdepthError("ffmpeg stopped before the video's end") from None

    from mgdepth.cli import main

    monkeypatch.setattr(info, "run", run)
    assert main(["info"]) == EXIT_CODES[sig]
    assert "ffmpeg" not in capsys.readouterr().err


def test_a_signal_ignored_at_start_stays_ignored():
    """``nohup`` and a script's background jobs start with SIGINT ignored: neither the CLI's handlers nor
    the training loop's take that back, so a Ctrl-C meant for the foreground job stops no training."""
    from mgdepth.errors import StopSignals
    from mgdepth.train.loop import StopRequest

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with StopSignals(), StopRequest() as stop:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) == stop._handle
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.signum is None
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
