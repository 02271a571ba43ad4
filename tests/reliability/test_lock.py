"""Path-level rows of class ``lock`` (docs/reliability.md, "Paths between files and commands"): one writer
per run folder; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import os
from pathlib import Path

from tests.reliability.common import (
    Scenario,
    _held_by_another_process,
    _held_here,
    class_test,
    copy_run,
    row,
    sentinel,
    train_args,
)


@row(
    "train",
    "--resume RUN while another process trains RUN",
    "exit 2, 'in use', names the holder's pid",
    klass="lock",
)
def row_lock_train_resume_in_use(tmp, shared):
    run = copy_run(shared, tmp)
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run), "in use", "pid="],
        protected=[run / "checkpoints", run / "run.json"],
        hold=_held_by_another_process(run),
    )


@row("train", "--out RUN while RUN is locked", "exit 2, 'in use'", klass="lock")
def row_lock_train_out_in_use(tmp, shared):
    run = tmp / "run"
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(run), "in use"],
        hold=_held_here(run),
        absent=[run / "checkpoints"],
    )


@row("demo", "--out RUN while RUN is locked", "exit 2, 'in use'", klass="lock")
def row_lock_demo_in_use(tmp, shared):
    run = tmp / "demo"
    return Scenario(
        ["demo", "--out", str(run), "--checkpoint", str(shared["run"]), "--minutes", "0", "--no-progress"],
        mentions=[str(run), "in use"],
        hold=_held_here(run),
        absent=[run / "report.html"],
    )


@row("ablate", "--out while it is locked", "exit 2, 'in use'", klass="lock")
def row_lock_ablate_in_use(tmp, shared):
    out = tmp / "abl"
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(out), "--steps", "1"],
        mentions=[str(out), "in use"],
        hold=_held_here(out),
        absent=[out / "ablation.md"],
    )


@row(
    "train",
    "--out RUN holding a stale .lock of a killed process",
    "exit 0: the stale lock is taken over",
    klass="lock",
)
def row_lock_stale_lock_is_taken_over(tmp, shared):
    run = tmp / "run"
    sentinel(run / ".lock", "pid=999999999\nhost=elsewhere\ncommand=mgdepth train (killed)\n")

    def check(stdout, stderr):
        assert (run / "checkpoints" / "last" / "manifest.json").is_file()
        assert not (run / ".lock").exists(), "the lock file outlived the run"

    return Scenario(train_args(shared["data"], run, "max_steps=1"), code=0, check=check)


def _symlinked_lock(run: Path, target: Path) -> Path:
    run.mkdir(parents=True, exist_ok=True)
    (run / ".lock").symlink_to(target)
    return run / ".lock"


@row(
    "train",
    "--out RUN whose .lock is a symlink to a file outside RUN",
    "exit 2, names the lock and 'symlink'; the file outside is unchanged",
    klass="lock",
)
def row_lock_train_out_symlink(tmp, shared):
    run, victim = tmp / "run", sentinel(tmp / "outside" / "victim.txt")
    lock = _symlinked_lock(run, victim)
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(lock), "symlink"],
        protected=[victim],
        absent=[run / "checkpoints", run / "metrics.jsonl"],
    )


@row(
    "train",
    "--out RUN whose .lock is a dangling symlink to a path outside RUN",
    "exit 2, names the lock; the link's target is not created",
    klass="lock",
)
def row_lock_train_out_dangling_symlink(tmp, shared):
    run, target = tmp / "run", tmp / "outside" / "created-through-the-link"
    target.parent.mkdir(parents=True)
    lock = _symlinked_lock(run, target)
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(lock), "symlink"],
        absent=[target, run / "checkpoints"],
    )


@row(
    "train",
    "--resume RUN whose .lock is a symlink to a file outside RUN",
    "exit 2, names the lock; the file outside and the run are unchanged",
    klass="lock",
)
def row_lock_train_resume_symlink(tmp, shared):
    run, victim = copy_run(shared, tmp), sentinel(tmp / "outside" / "victim.txt")
    lock = _symlinked_lock(run, victim)
    return Scenario(
        ["train", "--resume", str(run), "--no-progress", "max_steps=2"],
        mentions=[str(lock), "symlink"],
        protected=[victim, run / "checkpoints", run / "run.json", run / "config.yaml", run / "command.txt"],
    )


@row(
    "train",
    "--resume RUN whose .lock is a dangling symlink to a path outside RUN",
    "exit 2, names the lock; the link's target is not created, the run unchanged",
    klass="lock",
)
def row_lock_train_resume_dangling_symlink(tmp, shared):
    run, target = copy_run(shared, tmp), tmp / "outside" / "created-through-the-link"
    target.parent.mkdir(parents=True)
    lock = _symlinked_lock(run, target)
    return Scenario(
        ["train", "--resume", str(run), "--no-progress", "max_steps=2"],
        mentions=[str(lock), "symlink"],
        protected=[run / "checkpoints", run / "run.json", run / "command.txt"],
        absent=[target],
    )


@row(
    "train",
    "--out RUN whose .lock is a hard link of a file outside RUN",
    "exit 2, names the lock and 'hard link'; the file outside is unchanged",
    klass="lock",
)
def row_lock_train_out_hard_link(tmp, shared):
    run, victim = tmp / "run", sentinel(tmp / "outside" / "victim.txt")
    run.mkdir()
    os.link(victim, run / ".lock")
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(run / ".lock"), "hard link"],
        protected=[victim],
        absent=[run / "checkpoints"],
    )


@row(
    "demo",
    "--out RUN whose .lock is a dangling symlink",
    "exit 2, names the lock; the link's target is not created",
    klass="lock",
)
def row_lock_demo_dangling_symlink(tmp, shared):
    run, target = tmp / "demo", tmp / "outside" / "created-through-the-link"
    target.parent.mkdir(parents=True)
    lock = _symlinked_lock(run, target)
    return Scenario(
        ["demo", "--out", str(run), "--checkpoint", str(shared["run"]), "--minutes", "0", "--no-progress"],
        mentions=[str(lock), "symlink"],
        absent=[target, run / "report.html"],
    )


@row(
    "train",
    "--out RUN whose metrics.jsonl is a dangling symlink to a path outside RUN",
    "exit 2, names the log and 'symlink'; the link's target is not created",
    klass="lock",
)
def row_lock_train_metrics_dangling_symlink(tmp, shared):
    run, target = tmp / "run", tmp / "outside" / "created-through-the-link"
    target.parent.mkdir(parents=True)
    run.mkdir()
    (run / "metrics.jsonl").symlink_to(target)
    return Scenario(
        train_args(shared["data"], run, "max_steps=1"),
        mentions=[str(run / "metrics.jsonl"), "symlink"],
        absent=[target],
    )


test_one_writer_per_run_folder = class_test('lock', __name__)


def test_in_use_means_held_now_not_a_lock_file_left_behind(tmp_path):
    """run_folder_in_use (what tools/learning_curve.py --watch waits on): true while another process
    holds the lock, false after it released it, and false for a lock file a killed process left."""
    from mgdepth.run_lock import run_folder_in_use

    run = tmp_path / "run"
    run.mkdir()
    assert not run_folder_in_use(run)
    with _held_by_another_process(run)():
        assert run_folder_in_use(run)
    assert not run_folder_in_use(run)
    sentinel(run / ".lock", "pid=999999999\nhost=elsewhere\ncommand=mgdepth train (killed)\n")
    assert not run_folder_in_use(run)


def test_marker_files_are_never_written_through_a_link(tmp_path):
    """safe_paths.open_marker / write_marker (the lock, the scene marker, the training log): a regular file
    is created or rewritten; a live or dangling symlink, a hard link, a FIFO are refused, nothing written."""
    import pytest

    from mgdepth.errors import MgdepthError
    from mgdepth.safe_paths import write_marker

    write_marker(tmp_path / "plain", "one\n")
    write_marker(tmp_path / "plain", "2\n")
    assert (tmp_path / "plain").read_text() == "2\n"
    victim = sentinel(tmp_path / "victim")
    (tmp_path / "live").symlink_to(victim)
    (tmp_path / "dangling").symlink_to(tmp_path / "nothing")
    os.link(victim, tmp_path / "hard")
    os.mkfifo(tmp_path / "fifo")
    cases = [("live", "symlink"), ("dangling", "symlink"), ("hard", "hard link"), ("fifo", "FIFO")]
    for name, reason in cases:
        with pytest.raises(MgdepthError, match=reason):
            write_marker(tmp_path / name, "pwned\n")
    assert victim.read_text() == "keep me\n" and not (tmp_path / "nothing").exists()
