"""Path-level rows of class ``resume`` (docs/reliability.md, "Paths between files and commands"): a resume
resumes or refuses; each row runs through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import shutil

from tests.reliability.common import (
    Scenario,
    _run_with_best,
    class_test,
    row,
    rows_of,
    truncate,
)


@row(
    "train",
    "--resume whose last model.safetensors is truncated (best intact)",
    "exit 2, names the file, offers best; metrics.jsonl and best untouched",
    klass="resume",
)
def row_resume_truncated_last(tmp, shared):
    run = _run_with_best(tmp, shared)
    weights = truncate(run / "checkpoints" / "last" / "model.safetensors")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(weights), str(run / "checkpoints" / "best"), "--init-from"],
        protected=[run],
    )


@row(
    "train",
    "--resume whose last is gone but best is there",
    "exit 2, offers best; nothing changed",
    klass="resume",
)
def row_resume_last_missing(tmp, shared):
    run = _run_with_best(tmp, shared)
    shutil.rmtree(run / "checkpoints" / "last")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run / "checkpoints" / "last"), "best"],
        protected=[run],
    )


@row(
    "train",
    "--resume whose last lost its manifest.json",
    "exit 2, names last; nothing changed",
    klass="resume",
)
def row_resume_last_without_manifest(tmp, shared):
    run = _run_with_best(tmp, shared)
    (run / "checkpoints" / "last" / "manifest.json").unlink()
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(run / "checkpoints" / "last")],
        protected=[run],
    )


test_a_resume_resumes_or_refuses = class_test('resume', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('resume', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
