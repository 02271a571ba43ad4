"""`mgdepth info` and a call with no command against bad input: its rows of the bad-input table in
docs/reliability.md, each run through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import json

import torch

from tests.reliability.common import (
    Scenario,
    class_test,
    row,
)


@row("info", "a valid call (nothing can be bad)", "exit 0, JSON with versions")
def row_info_json(tmp, shared):
    def check(out, err):
        assert json.loads(out)["torch"] == torch.__version__

    return Scenario(["info", "--json"], code=0, check=check)


@row("info", "an unknown option", "exit 2, argparse usage naming the option")
def row_info_unknown_option(tmp, shared):
    return Scenario(["info", "--bogus"], mentions=["--bogus"])


@row("(none)", "no command at all", "exit 2, the command list")
def row_no_command(tmp, shared):
    def check(out, err):
        assert "predict-depth" in out and "train" in out

    return Scenario([], code=2, check=check)


test_bad_input = class_test('', __name__)
