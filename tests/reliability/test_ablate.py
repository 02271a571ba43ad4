"""`mgdepth ablate` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

from tests.reliability.common import (
    Scenario,
    class_test,
    row,
    rows_of,
)


@row("ablate", "an unknown preset in --presets", "exit 2, names the preset")
def row_ablate_unknown_preset(tmp, shared):
    return Scenario(
        [
            "ablate",
            "--data",
            str(shared["data"]),
            "--out",
            str(tmp / "abl"),
            "--presets",
            "bmpp",
            "--steps",
            "1",
        ],
        mentions=["bmpp"],
        absent=[tmp / "abl" / "ablation.md"],
    )


@row("ablate", "--steps 0", "exit 2, names the option")
def row_ablate_zero_steps(tmp, shared):
    return Scenario(
        ["ablate", "--data", str(shared["data"]), "--out", str(tmp / "abl"), "--steps", "0"],
        mentions=["--steps"],
        absent=[tmp / "abl"],
    )


@row("ablate", "--data that does not exist", "exit 2, names the folder")
def row_ablate_missing_data(tmp, shared):
    return Scenario(
        ["ablate", "--data", str(tmp / "nope"), "--out", str(tmp / "abl"), "--steps", "1"],
        mentions=[str(tmp / "nope")],
        absent=[tmp / "abl"],
    )


test_bad_input = class_test('', __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of('', __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)
