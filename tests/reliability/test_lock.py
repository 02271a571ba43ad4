"""Path-level rows of class ``lock`` (docs/reliability.md, "Paths between files and commands"): one writer
per run folder; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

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
