"""`mgdepth report RUN_DIR`: the self-contained HTML report of any run folder with checkpoints.

    mgdepth report RUN_DIR                    # RUN_DIR/report.html and RUN_DIR/metrics.json
    mgdepth report RUN_DIR --out r.html       # r.html and r.json
    mgdepth report RUN_DIR --checkpoint RUN_DIR/checkpoints/last

It evaluates on the run's own data when its test (else val) scenes have depth and poses, else on a
small held-out world rendered for the report (see docs/demo.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mgdepth.commands import add_refine_steps_argument
from mgdepth.commands.paths import MAX_MODEL_BYTES, declare
from mgdepth.safe_paths import INPUT_ANY, INPUT_FOLDER, OUTPUT_FILE

NAME = "report"
HELP = "write a self-contained HTML report (metrics vs baselines, depth, masks, trajectory, losses) of a run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    declare(
        parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run folder with checkpoints/"),
        INPUT_FOLDER,
    )
    declare(
        parser.add_argument(
            "--out", type=Path, default=None,
            help="report file (default RUN_DIR/report.html; metrics beside it)",
        ),
        OUTPUT_FILE,
    )
    declare(
        parser.add_argument(
            "--checkpoint",
            type=Path,
            default=None,
            help="checkpoint to evaluate (default: the run's best, else last)",
        ),
        INPUT_ANY, max_bytes=MAX_MODEL_BYTES, fmt="safetensors",
    )
    declare(
        parser.add_argument(
            "--data", type=Path, default=None,
            help="prepared folder to evaluate on (default: the run's own data)",
        ),
        INPUT_FOLDER, root=True,
    )
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N (default auto)")
    add_refine_steps_argument(parser)
    parser.add_argument("--no-progress", action="store_true", help="no stage lines on stderr")


def run(args: argparse.Namespace) -> int:
    from mgdepth.errors import MgdepthError
    from mgdepth.report import eval_data_in, evaluate_run, format_summary, report_paths, write_outputs

    if args.refine_steps < 0:
        raise MgdepthError(f"--refine-steps must be >= 0, got {args.refine_steps}")
    html_path, json_path = report_paths(args.run_dir, args.out)
    data = None
    if args.data is not None:
        data = eval_data_in(args.data, "the given data")
        if data is None:
            raise MgdepthError(
                f"--data {args.data} has no test (or val) scene with depth/*.npy and poses.txt; "
                "prepare one, or leave --data out to use the run's data or a rendered held-out world."
            )

    def stage(name: str) -> None:
        if not args.no_progress:
            print(f"[report] {name}", file=sys.stderr, flush=True)

    ev = evaluate_run(
        args.run_dir,
        device=args.device,
        checkpoint=args.checkpoint,
        data=data,
        stage=stage,
        refine_steps=args.refine_steps,
    )
    write_outputs(ev, args.run_dir, html_path, json_path)
    print(f"evaluated on: {ev.data_description}")
    print(format_summary(ev))
    print(f"report:  {html_path}\nmetrics: {json_path}")
    return 0
