"""`mgdepth report` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.reliability.common import (
    Scenario,
    class_test,
    copy_run,
    evil_pt,
    row,
    rows_of,
)


@row("report", "a run folder that does not exist", "exit 2, names the folder")
def row_report_missing_run(tmp, shared):
    return Scenario(["report", str(tmp / "nope"), "--no-progress"], mentions=[str(tmp / "nope")])


@row("report", "--checkpoint a malicious .pt file", "exit 2; payload not run; no report written")
def row_report_malicious_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        ["report", str(run), "--checkpoint", str(evil), "--no-progress"],
        mentions=[str(evil)],
        absent=[marker, run / "report.html"],
        protected=[run],
    )


@row("report", "--out that is not .html", "exit 2, names --out")
def row_report_out_not_html(tmp, shared):
    return Scenario(
        ["report", str(shared["run"]), "--out", str(tmp / "r.txt"), "--no-progress"],
        mentions=[str(tmp / "r.txt")],
        absent=[tmp / "r.txt"],
    )


@row("report", "--data without test scenes that have depth and poses", "exit 2, names --data")
def row_report_data_without_ground_truth(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        [
            "report",
            str(shared["run"]),
            "--data",
            str(tmp / "empty"),
            "--out",
            str(tmp / "r.html"),
            "--no-progress",
        ],
        mentions=[str(tmp / "empty")],
        absent=[tmp / "r.html"],
    )


test_bad_input = class_test('', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
