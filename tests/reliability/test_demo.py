"""`mgdepth demo` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.reliability.common import (
    Scenario,
    class_test,
    evil_pt,
    row,
    rows_of,
)


@row("demo", "--world-scenes 3,1", "exit 2, names the option")
def row_demo_bad_world_scenes(tmp, shared):
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--world-scenes", "3,1", "--no-progress"],
        mentions=["--world-scenes"],
        absent=[tmp / "demo"],
    )


@row("demo", "--checkpoint a malicious .pt file", "exit 2; payload not run")
def row_demo_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--checkpoint", str(evil), "--minutes", "0", "--no-progress"],
        mentions=[str(evil)],
        absent=[marker],
    )


@row("demo", "--minutes -1", "exit 2, names the option")
def row_demo_negative_minutes(tmp, shared):
    return Scenario(
        ["demo", "--out", str(tmp / "demo"), "--minutes", "-1", "--no-progress"],
        mentions=["--minutes"],
        absent=[tmp / "demo"],
    )


test_bad_input = class_test('', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
