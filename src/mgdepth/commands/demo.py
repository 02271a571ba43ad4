"""`mgdepth demo`: render a held-out world, fine-tune the shipped model within a time budget, evaluate it
beside baselines and write a self-contained HTML report (see docs/demo.md).

    mgdepth demo                          # 10 minutes in all, into ./mgdepth-demo-<date>-<time>
    mgdepth demo --out DEMO --minutes 3   # a shorter budget
    mgdepth demo --minutes 0              # evaluate the shipped model as it is
    mgdepth demo --from-scratch           # train a new cpu-small model instead of fine-tuning

Ctrl-C during the training ends it early (``last`` is saved) and goes on to the report; a second
Ctrl-C aborts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mgdepth.commands import add_refine_steps_argument
from mgdepth.commands.paths import MAX_MODEL_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_ANY, OUTPUT_FOLDER

NAME = "demo"
HELP = "the method end to end in minutes: held-out world, fine-tuning, evaluation, HTML report"


def _counts(text: str) -> tuple[int, int, int]:
    try:
        counts = tuple(int(t) for t in text.split(","))
    except ValueError:
        counts = ()
    if len(counts) != 3 or counts[0] < 1 or counts[2] < 1 or min(counts) < 0:
        raise MgdepthError(
            f"--world-scenes {text!r} must be TRAIN,VAL,TEST counts, e.g. 3,2,1 (TRAIN, TEST >= 1)"
        )
    return counts  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mgdepth.defaults import DEMO_MINUTES as DEFAULT_MINUTES
    from mgdepth.defaults import DEMO_SCENES as DEFAULT_SCENES
    from mgdepth.defaults import HELD_OUT_FRAMES as DEFAULT_FRAMES
    from mgdepth.defaults import HELD_OUT_TEST_FRAMES as DEFAULT_TEST_FRAMES

    declare(
        parser.add_argument(
            "--out", type=Path, default=None, help="run folder (default ./mgdepth-demo-DATE-TIME)"
        ),
        OUTPUT_FOLDER,
    )
    parser.add_argument(
        "--minutes",
        type=float,
        default=DEFAULT_MINUTES,
        help=f"wall-clock budget of the whole demo (default {DEFAULT_MINUTES:g}); training gets what "
        "rendering and evaluation leave; 0 = evaluate the starting model without training",
    )
    parser.add_argument("--from-scratch", action="store_true", help="train a new cpu-small model instead")
    declare(
        parser.add_argument(
            "--checkpoint",
            type=Path,
            default=None,
            help="start from this checkpoint or run instead of the shipped model",
        ),
        INPUT_ANY, max_bytes=MAX_MODEL_BYTES, fmt="safetensors",
    )
    parser.add_argument("--height", type=int, default=None, help="image height (default: the model's, 64)")
    parser.add_argument("--width", type=int, default=None, help="image width (default: the model's, 224)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N (default auto)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the held-out world and the training (default 0)"
    )
    parser.add_argument(
        "--world-scenes",
        default=",".join(map(str, DEFAULT_SCENES)),
        metavar="TRAIN,VAL,TEST",
        help=f"held-out world scenes (default {','.join(map(str, DEFAULT_SCENES))})",
    )
    parser.add_argument(
        "--world-frames",
        type=int,
        default=DEFAULT_FRAMES,
        help=f"frames of each train/val scene ({DEFAULT_FRAMES})",
    )
    parser.add_argument(
        "--test-frames",
        type=int,
        default=DEFAULT_TEST_FRAMES,
        help=f"frames of the test drive whose trajectory is evaluated (default {DEFAULT_TEST_FRAMES})",
    )
    parser.add_argument(
        "--max-steps",
        type=int,
        default=0,
        help="also stop training after N steps (default 0: the budget only)",
    )
    add_refine_steps_argument(parser)
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar or stage lines (a log file gets lines)"
    )


def run(args: argparse.Namespace) -> int:
    from mgdepth.demo import DemoOptions, default_out, run_demo
    from mgdepth.report import format_summary

    opts = DemoOptions(
        out=args.out if args.out is not None else default_out(),
        minutes=args.minutes,
        from_scratch=args.from_scratch,
        checkpoint=args.checkpoint,
        height=args.height,
        width=args.width,
        device=args.device,
        seed=args.seed,
        scenes=_counts(args.world_scenes),
        frames=args.world_frames,
        test_frames=args.test_frames,
        max_steps=args.max_steps,
        refine_steps=args.refine_steps,
        progress=not args.no_progress,
    )
    result = run_demo(opts)
    training = result.training
    print(format_summary(result.evaluation))
    print(
        f"\ntrained {training.get('steps', 0)} steps ({training.get('stop_reason')}); "
        + ", ".join(f"{k} {v:.0f} s" for k, v in result.timings.items())
    )
    print(f"report:  {result.report}\nmetrics: {result.metrics}\nrun:     {result.run_dir}")
    print(f"open the report in a browser, e.g. xdg-open {result.report}", file=sys.stderr)
    return 0
