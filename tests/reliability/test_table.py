"""The table itself: every command and preparer has rows, every row is in docs/reliability.md, every path
class has its test, the payloads are live, --debug shows tracebacks, building the parser needs no torch."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from mgdepth.cli import main
from tests.reliability.common import (
    CLASS_TESTS,
    DOCS,
    PATH_CLASSES,
    all_rows,
    evil_npz,
    evil_pt,
)


def test_every_path_class_has_a_test_and_rows():
    rows = all_rows()
    classes = {r.klass for r in rows} - {""}
    assert classes == set(PATH_CLASSES), classes ^ set(PATH_CLASSES)
    assert set(CLASS_TESTS) == set(PATH_CLASSES) | {""}
    for r in rows:  # each row's module runs its class
        module = sys.modules[r.module]
        assert callable(getattr(module, CLASS_TESTS[r.klass], None)), f"{r.module} does not run {r.id}"


def test_the_payload_is_live(tmp_path):
    """The malicious files above do run code when unpickled: only the loaders' refusal keeps the markers
    from appearing."""
    marker = tmp_path / "pwned"
    evil = evil_pt(tmp_path / "model.pt", marker)
    torch.load(evil, weights_only=False)
    assert marker.exists()
    marker.unlink()
    np.load(evil_npz(tmp_path / "e.npz", marker, "data"), allow_pickle=True)["data"]
    assert marker.exists()


def test_debug_shows_the_traceback(tmp_path):
    from mgdepth.errors import MgdepthError

    with pytest.raises(MgdepthError, match="does not exist"):
        main(["--debug", "eval-pose", "--pred", str(tmp_path / "a.txt"), "--gt", str(tmp_path / "b.txt")])


def test_every_command_has_rows_and_every_row_is_in_the_docs():
    from mgdepth.cli import build_parser

    parser = build_parser()
    commands = set(parser._subparsers._group_actions[0].choices)  # noqa: SLF001 - argparse has no API
    rows = all_rows()
    covered = {r.command.split()[0] for r in rows}
    assert commands <= covered, f"commands without bad-input rows: {sorted(commands - covered)}"
    prepare = parser._subparsers._group_actions[0].choices["prepare"]  # noqa: SLF001
    kinds = set(prepare._subparsers._group_actions[0].choices)  # noqa: SLF001
    covered_kinds = {r.command.split()[1] for r in rows if r.command.startswith("prepare ")}
    assert kinds <= covered_kinds, f"preparers without rows: {sorted(kinds - covered_kinds)}"
    docs = DOCS.read_text(encoding="utf-8")
    missing = [r.id for r in rows if f"`{r.id}`" not in docs]
    assert not missing, f"rows missing from {DOCS}: {missing}"


def test_building_the_cli_does_not_import_torch():
    """`mgdepth --help` and argument errors answer without loading torch (1.6 s of a 2.3 s start)."""
    import subprocess
    import sys

    code = "import sys; from mgdepth.cli import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "False"
