"""Kill -9 a real training run at random moments, resume it, repeat: every kill leaves a loadable
checkpoint and ``--resume`` always continues (never restarts) until the run completes.

The kill times come from a seeded RNG, drawn after a new checkpoint has appeared, so a kill lands in a
step, in a checkpoint save (which here takes a good part of each step: checkpoint_every=1) or between
the two. ``MGDEPTH_KILL_CYCLES`` / ``MGDEPTH_KILL_SEED`` run a longer soak (docs/reliability.md).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth import checkpoint as ckpt
from tests.helpers import write_tiny_dataset

REPO = Path(__file__).resolve().parents[1]
CYCLES = int(os.environ.get("MGDEPTH_KILL_CYCLES", "3"))
SEED = int(os.environ.get("MGDEPTH_KILL_SEED", "2024"))
MAX_STEPS = 2 * CYCLES + 1  # a cycle aimed at a save uses two steps
# Tiny and CPU-only: ResNet-18, 32x64, one scale, no validation (so only `last` is written).
OVERRIDES = [
    "height=32", "width=64", "batch_size=2", "num_workers=0", "checkpoint_every=1", f"max_steps={MAX_STEPS}",
    "num_scales=1", "disc_base_channels=8", "val_batches=0", "log_every=1", "image_log_every=0", "device=cpu",
]
WAIT_S = 240  # for a new checkpoint; generous because the sandbox is shared and slow


def _start(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "mgdepth.cli", "train", *args, "--no-progress"],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the kill reaches everything it started
    )


def _newest_step(checkpoints: Path) -> int:
    """Step of the newest complete copy of `last` (as resolve_checkpoint would find it), -1 if none."""
    found = ckpt._newest_complete(checkpoints, ckpt.LAST) if checkpoints.is_dir() else None
    manifest = ckpt.read_manifest(found) if found is not None else None
    return int(manifest["step"]) if manifest else -1


def _wait_for_checkpoint_after(proc: subprocess.Popen, checkpoints: Path, step: int) -> int:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        newest = _newest_step(checkpoints)
        if newest > step:
            return newest
        if proc.poll() is not None:
            pytest.fail(f"training exited ({proc.returncode}) before a checkpoint after step {step}: "
                        f"{proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no checkpoint after step {step} within {WAIT_S} s")


def _wait_for_save_to_start(proc: subprocess.Popen, checkpoints: Path) -> None:
    """Until a temporary `last` folder exists (a save is writing) or the process has ended."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and proc.poll() is None:
        if any(p.name.startswith(".last.tmp-") for p in checkpoints.iterdir()):
            return
        time.sleep(0.01)


def _check_loadable(run: Path) -> tuple[int, bool]:
    """Load the run as a user would (read-only), then recover as --resume does and load `last` itself.
    Returns (step of last, whether the kill interrupted a save)."""
    checkpoints = run / ckpt.CHECKPOINTS_DIR
    leftovers = [p.name for p in checkpoints.iterdir() if p.name != ckpt.LAST]
    nets, cfg = ckpt.load_networks(run)  # finds best/last or a complete copy a killed save left
    assert cfg.max_steps == MAX_STEPS
    assert all(torch.isfinite(p).all() for p in nets.depth.parameters())
    ckpt.recover_checkpoints(checkpoints)
    assert sorted(p.name for p in checkpoints.iterdir()) == [ckpt.LAST]
    ckpt.load_networks(checkpoints / ckpt.LAST)
    state = ckpt.load_training_state(checkpoints / ckpt.LAST)
    step = int(state["progress"]["step"])
    assert step == ckpt.read_manifest(checkpoints / ckpt.LAST)["step"]
    return step, bool(leftovers)


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_until_the_run_completes(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", train_scenes=2, frames=6, val_scenes=1)
    run = tmp_path / "run"
    checkpoints = run / ckpt.CHECKPOINTS_DIR
    rng = np.random.default_rng(SEED)
    args = ["--config", "cpu-small", "--data", str(data), "--out", str(run), *OVERRIDES]
    steps, mid_save, passed = [], 0, 0
    previous = -1
    for cycle in range(CYCLES):
        proc = _start(args if cycle == 0 else ["--resume", str(run)])
        newest = _wait_for_checkpoint_after(proc, checkpoints, previous)
        if rng.uniform() < 0.5:  # aim at a save: wait until the next one has started writing
            _wait_for_save_to_start(proc, checkpoints)
            time.sleep(float(rng.uniform(0.0, 0.5)))
        else:
            time.sleep(float(rng.uniform(0.0, 1.5)))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        step, interrupted_save = _check_loadable(run)
        assert step >= newest > previous, (step, newest, previous)  # resumed, not restarted
        steps.append(step)
        mid_save += interrupted_save
        previous = step
        passed += 1
        if step >= MAX_STEPS:
            break
    proc = _start(["--resume", str(run)])
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert f"max_steps at step {MAX_STEPS}" in err and "Traceback" not in err
    assert f"max_steps={MAX_STEPS} is reached: to train on, --resume it with a larger max_steps=" in err
    final, _ = _check_loadable(run)
    assert final == MAX_STEPS and steps == sorted(steps)
    # Each step logged once, in order: a resume drops what a killed session logged after its checkpoint.
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines if x["split"] == "train"] == list(range(1, MAX_STEPS + 1))
    print(f"kill/resume: {passed} of {CYCLES} cycles passed ({mid_save} killed during a save), "
          f"checkpoint steps {steps}, completed at step {final}")
    assert passed == CYCLES or steps[-1] >= MAX_STEPS
