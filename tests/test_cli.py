"""The command line itself: KEY=VALUE overrides wherever they sit, --version."""

from __future__ import annotations

import pytest

from mgdepth import __version__
from mgdepth.cli import build_parser, main, parse_command_line


def test_overrides_are_taken_anywhere_in_order():
    argv = ["train", "height=64", "--config", "bmp", "--data", "D", "width=224", "--out", "R",
            "--no-progress", "amp=bf16", "height=96"]  # fmt: skip
    args = parse_command_line(build_parser(), argv)
    assert args.overrides == ["height=64", "width=224", "amp=bf16", "height=96"]  # the last one wins
    assert (args.config, args.data, args.out, args.no_progress) == ("bmp", "D", "R", True)
    ablate = parse_command_line(build_parser(), ["ablate", "--steps", "3", "--out", "A", "lr=1e-4"])
    assert ablate.overrides == ["lr=1e-4"]


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "a=1", "--out", "R", "stray"],  # not KEY=VALUE
        ["train", "--out", "R", "--no-such-option"],
        ["eval-pose", "--pred", "p.txt", "--gt", "g.txt", "lr=1"],  # a command without overrides
    ],
)
def test_other_stray_arguments_are_still_refused(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse_command_line(build_parser(), argv)
    assert exit_info.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"mgdepth {__version__}"
