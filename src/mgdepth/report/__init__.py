"""The self-contained HTML report of a run: metrics beside baselines, depth maps, MaskNet masks with the
Boolean-masked discriminator inputs (the paper's Fig. 4 and 5), the trajectory (Fig. 7) and the loss
curves.

Three parts: :mod:`.protocol` evaluates a run (which data, which metrics, which baselines),
:mod:`.figures` draws its pictures and :mod:`.html` writes the page, ``metrics.json`` beside it and the
terminal summary.
"""

from mgdepth.report.figures import read_training_log
from mgdepth.report.html import format_summary, render_html, report_paths, write_outputs
from mgdepth.report.protocol import (
    DEPTH_FRAMES,
    REFINE_STEPS,
    EvalData,
    Evaluation,
    eval_data_in,
    evaluate,
    evaluate_run,
    held_out_data,
    run_data,
    run_data_problem,
)
from mgdepth.run_folder import REPORT_FILE, SUMMARY_FILE

__all__ = [
    "DEPTH_FRAMES",
    "REFINE_STEPS",
    "EvalData",
    "Evaluation",
    "REPORT_FILE",
    "SUMMARY_FILE",
    "eval_data_in",
    "evaluate",
    "evaluate_run",
    "format_summary",
    "held_out_data",
    "read_training_log",
    "render_html",
    "report_paths",
    "run_data",
    "run_data_problem",
    "write_outputs",
]
