"""`mgdepth export` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.reliability.common import (
    Scenario,
    class_test,
    copy_run,
    evil_pt,
    row,
    rows_of,
    sentinel,
)


@row("export", "--checkpoint a malicious .pt file", "exit 2; payload not run; --out untouched")
def row_export_malicious_checkpoint(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "model.pt", marker)
    out = tmp / "exported"
    sentinel(out / "depth.onnx", "previous export")
    return Scenario(
        ["export", "--checkpoint", str(evil), "--format", "onnx", "--out", str(out)],
        mentions=[str(evil)],
        protected=[out],
        absent=[marker],
    )


@row("export", "a checkpoint folder without its manifest", "exit 2, 'incomplete'")
def row_export_incomplete_checkpoint(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    (last / "manifest.json").unlink()
    return Scenario(
        ["export", "--checkpoint", str(last), "--format", "onnx", "--out", str(tmp / "exported")],
        mentions=[str(last), "incomplete"],
        absent=[tmp / "exported"],
    )


@row("export", "--networks depth,posenet", "exit 2, names the choices")
def row_export_unknown_network(tmp, shared):
    return Scenario(
        [
            "export",
            "--checkpoint",
            str(shared["run"]),
            "--format",
            "onnx",
            "--networks",
            "depth,posenet",
            "--out",
            str(tmp / "exported"),
        ],
        mentions=["posenet"],
        absent=[tmp / "exported" / "depth.onnx"],
    )


@row("export", "--height 33 (not a multiple of 32)", "exit 2, names the size")
def row_export_bad_height(tmp, shared):
    return Scenario(
        [
            "export",
            "--checkpoint",
            str(shared["run"]),
            "--format",
            "onnx",
            "--height",
            "33",
            "--out",
            str(tmp / "exported"),
        ],
        mentions=["33"],
        absent=[tmp / "exported" / "depth.onnx"],
    )


test_bad_input = class_test('', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
