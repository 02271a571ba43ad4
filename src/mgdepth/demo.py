"""``mgdepth demo``: the whole method in one command, on a fresh held-out part of the built-in world.

Stages, all inside one wall-clock budget (default 10 minutes on a 2-core CPU):

1. render a small prepared dataset (train/val/test scenes) of world seeds no training run has seen;
2. fine-tune the shipped model on it through :func:`mgdepth.train.loop.run_training` (as ``mgdepth train
   --init-from``: at the lr its run ended with, after a warm-up, :mod:`mgdepth.train.finetune`), or train
   a new model with ``from_scratch``, until the budget minus the evaluation's share is spent (the loop's
   ``deadline``);
3. evaluate depth on the held-out test frames and the full trajectory of the test sequence, beside the
   baselines of :mod:`mgdepth.evaluation.baselines`;
4. write the run folder (config, checkpoints, metrics.jsonl, TensorBoard events) plus ``report.html``
   and ``metrics.json`` (:mod:`mgdepth.report`).
"""

from __future__ import annotations

import json
import shlex
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from mgdepth import checkpoint as ckpt
from mgdepth.assets import shipped_checkpoint
from mgdepth.checkpoint import LAST, read_config, resolve_checkpoint
from mgdepth.config import apply_overrides, resolve_config
from mgdepth.data.world import held_out_seed
from mgdepth.defaults import DEMO_MINUTES, DEMO_SCENES, HELD_OUT_FRAMES, HELD_OUT_TEST_FRAMES, REFINE_STEPS
from mgdepth.errors import MgdepthError
from mgdepth.inference.pose_refine import estimate_refine_seconds
from mgdepth.io import atomic_write_json
from mgdepth.perf import fast_bf16, resolve_device
from mgdepth.report import evaluate_run, held_out_data, report_paths, write_outputs
from mgdepth.run_folder import (
    CHECKPOINTS_DIR,
    DEMO_FILE,
    METRICS_FILE,
    WORLD_DIR,
    holds_run,
    write_run_files,
)
from mgdepth.run_lock import run_folder_lock
from mgdepth.train.batches import build_datasets
from mgdepth.train.loop import run_training

DEFAULT_MINUTES = DEMO_MINUTES
DEFAULT_SCENES = DEMO_SCENES  # train, val, test
DEFAULT_FRAMES = HELD_OUT_FRAMES  # frames of each train/val scene
DEFAULT_TEST_FRAMES = HELD_OUT_TEST_FRAMES  # the test drive: about 200 m, for KITTI's 100 m segments
EPOCH_SIZE = 100  # steps between validations, 'best' updates and checkpoint saves
VAL_BATCHES = 8  # 32 images: fewer make the choice of "best" a coin toss
# Wall clock kept for evaluation, the report and the step that crosses the deadline: a multiple of the
# render time, since both scale with the machine's speed and the frame count (measured on 2 shared
# cores: evaluation took 1.1-2.3x the render time, docs/demo.md).
RESERVE_PER_RENDER_S = 2.0
MIN_RESERVE_S = 30.0
# The report's metric trajectory searches each step's translation length (22 forward warps a pair): about
# 0.11 s a pair on one thread, the cost of ~12 pose-refinement steps (docs/performance.md).
METRIC_SEARCH_STEPS = 12
MAX_RESERVE_FRACTION = 0.25  # of the budget
# The demo fine-tunes on 180 frames: at the lr the shipped run ended with (5e-5, finetune_lr=auto) its
# validation abs rel rose after 100 steps (seeds 0, 1: 0.1665 -> 0.1674, 0.1338 -> 0.1411); at 1e-5 less or
# not at all (0.1665 -> 0.1625, 0.1338 -> 0.1374), docs/experiments/demo_finetune.md; with the BatchNorm
# statistics kept, seeds 0-2: 0.1640, 0.1357, 0.2274 (from 0.1665, 0.1338, 0.2281); on two val scenes
# 0.1505, 0.1893, 0.2072 (from 0.1521, 0.1945, 0.2093).
FINETUNE_LR = "1e-5"


# --------------------------------------------------------------------------- progress


class StageBar:
    """One tqdm bar over the whole budget: the stage name, a detail line (the training step and loss)
    and the time left, refreshed twice a second by a helper thread. Without a budget it shows the
    elapsed time. When stderr is not a terminal (a log file) each stage is one line instead, and the
    detail one more every ``LINE_EVERY_S``; disabled, nothing."""

    LINE_EVERY_S = 30.0

    def __init__(self, budget_s: float | None, enabled: bool) -> None:
        self.start = time.monotonic()
        self.budget_s = budget_s
        self.enabled = enabled
        self.timings: dict[str, float] = {}
        self._stage: str | None = None
        self._stage_start = self.start
        self._detail: Callable[[], str] | None = None
        self._stop = threading.Event()
        self._bar = None
        self._thread = None
        if enabled and sys.stderr.isatty():  # a bar in a log file would be thousands of redraws

            fmt = "{desc} |{bar}| {n:.0f}/{total:.0f} s, {remaining} left{postfix}"
            self._bar = tqdm(
                total=budget_s if budget_s else None,
                file=sys.stderr,
                dynamic_ncols=True,
                bar_format=fmt if budget_s else "{desc} {elapsed}{postfix}",
            )
        if enabled:
            period = 0.5 if self._bar is not None else self.LINE_EVERY_S
            self._thread = threading.Thread(target=self._tick, args=(period,), daemon=True)
            self._thread.start()

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def stage(self, name: str, detail: Callable[[], str] | None = None) -> None:
        self._close_stage()
        self._stage, self._stage_start, self._detail = name, time.monotonic(), detail
        if self._bar is not None:
            self._bar.set_description_str(f"demo: {name}", refresh=False)
            self._refresh()
        elif self.enabled:
            self._line(name)

    def _line(self, text: str) -> None:
        now = self.elapsed()
        left = f", {max(self.budget_s - now, 0):.0f} s left" if self.budget_s else ""
        print(f"[demo {now:6.1f} s{left}] {text}", file=sys.stderr, flush=True)

    def _detail_text(self) -> str:
        detail = self._detail
        if detail is None:
            return ""
        try:
            return detail()
        except (OSError, ValueError):
            return ""

    def say(self, message: str) -> None:
        if self._bar is not None:
            self._bar.write(message, file=sys.stderr)
        elif self.enabled:
            print(message, file=sys.stderr, flush=True)

    def _close_stage(self) -> None:
        if self._stage is not None:
            spent = time.monotonic() - self._stage_start
            self.timings[self._stage] = round(self.timings.get(self._stage, 0.0) + spent, 2)
            self._stage = None

    def _refresh(self) -> None:
        bar = self._bar
        if bar is None:
            return
        now = self.elapsed()
        bar.n = min(now, self.budget_s) if self.budget_s else now
        bar.set_postfix_str(self._detail_text(), refresh=False)
        bar.refresh()

    def _tick(self, period: float) -> None:
        while not self._stop.wait(period):
            if self._bar is not None:
                self._refresh()
            elif self._stage is not None and (detail := self._detail_text()):
                self._line(f"{self._stage}: {detail}")

    def close(self) -> dict[str, float]:
        self._close_stage()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self._bar is not None:
            self._refresh()
            self._bar.close()
            self._bar = None
        return dict(self.timings)


def training_status(run_dir: Path) -> Callable[[], str]:
    """A detail callback: the last logged step and total loss of ``RUN_DIR/metrics.jsonl``."""
    path = run_dir / METRICS_FILE

    def status() -> str:
        if not path.is_file():
            return "starting"
        with open(path, "rb") as f:
            f.seek(max(0, path.stat().st_size - 4096))
            lines = f.read().decode("utf-8", "replace").splitlines()
        for line in reversed(lines):
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if record.get("split") == "train" and isinstance(record.get("losses"), dict):
                total = record["losses"].get("total")
                loss = f", loss {total:.4f}" if isinstance(total, float) else ""
                return f"step {record.get('step')}{loss}"
        return "starting"

    return status


# --------------------------------------------------------------------------- options and config


@dataclass
class DemoOptions:
    out: Path
    minutes: float = DEFAULT_MINUTES
    from_scratch: bool = False
    checkpoint: Path | None = None  # start from this instead of the shipped model
    height: int | None = None  # default: the starting model's resolution (cpu-small's from scratch)
    width: int | None = None
    device: str = "auto"
    seed: int = 0
    scenes: tuple[int, int, int] = DEFAULT_SCENES
    frames: int = DEFAULT_FRAMES
    test_frames: int = DEFAULT_TEST_FRAMES
    max_steps: int = 0  # also stop after this many steps (0 = only the time budget)
    refine_steps: int = REFINE_STEPS  # the report's refined-trajectory row; 0 = PoseNet only
    progress: bool = True

    def check(self) -> None:
        if not self.minutes >= 0:
            raise MgdepthError(f"--minutes must be >= 0, got {self.minutes}")
        if self.from_scratch and self.minutes == 0:
            raise MgdepthError(
                "--from-scratch with --minutes 0 would evaluate an untrained model; give minutes"
            )
        if self.from_scratch and self.checkpoint is not None:
            raise MgdepthError("give either --from-scratch or --checkpoint, not both")
        if (self.height is None) != (self.width is None):
            raise MgdepthError("give --height and --width together (multiples of 32, e.g. 64 and 224)")
        if self.max_steps < 0:
            raise MgdepthError(f"--max-steps must be >= 0, got {self.max_steps}")
        if self.refine_steps < 0:
            raise MgdepthError(f"--refine-steps must be >= 0, got {self.refine_steps}")
        if self.scenes[0] < 1:
            raise MgdepthError(f"the demo needs at least one training scene, got {self.scenes}")


def starting_point(opts: DemoOptions):
    """(checkpoint to start from or None, base Config)."""
    if opts.from_scratch:
        return None, resolve_config("cpu-small")
    source = resolve_checkpoint(opts.checkpoint if opts.checkpoint is not None else shipped_checkpoint())
    return source, read_config(source)


def demo_config(base, opts: DemoOptions):
    """The starting config with the demo's run settings: the budget stops it, not the epoch count."""
    overrides: dict[str, Any] = {
        "epochs": 100_000,
        "epoch_size": EPOCH_SIZE,
        "max_steps": opts.max_steps,
        "val_batches": VAL_BATCHES,
        "val_draw": "fixed",  # 'best' is chosen among rounds: they must see the same frames
        "checkpoint_every": 0,
        "keep_every": 0,  # best and last only: a kept copy is 356 MB the demo never reads
        "log_every": 5,
        "image_log_every": 25,
        "seed": opts.seed,
        "device": opts.device,
        "num_workers": min(base.num_workers, 1),
        "compile": False,
        "finetune_lr": FINETUNE_LR,
        "finetune_batchnorm": "keep",  # 180 frames estimate them worse than the model's own run did
    }
    if opts.height is not None:
        overrides.update(height=opts.height, width=opts.width)
    # bf16 where the hardware has it (AMX/AVX-512 bf16 CPUs, CUDA); fp32 elsewhere, where bf16 is slower.
    fast = fast_bf16(resolve_device(opts.device))
    overrides.update(amp="bf16" if fast else "none", channels_last=fast)
    return apply_overrides(base, overrides, source="the demo's settings").validate()


def evaluation_reserve(budget_s: float, render_s: float, refine_s: float = 0.0) -> float:
    """Seconds of the budget kept for evaluation and the report once training stops: the usual
    evaluation (about twice the rendering) plus the pose refinement's estimated time."""
    usual = max(RESERVE_PER_RENDER_S * render_s, MIN_RESERVE_S)
    return min(usual + refine_s, MAX_RESERVE_FRACTION * budget_s)


def default_out() -> Path:
    return Path(f"mgdepth-demo-{time.strftime('%Y%m%d-%H%M%S')}")


def _write_run_files(run_dir: Path, cfg, data: Path, opts: DemoOptions, source: Path | None) -> None:
    """config.yaml, command.txt and run.json as ``mgdepth train`` writes them (so ``--resume`` works),
    plus demo.json with the demo's own settings."""
    command = (
        shlex.join(sys.argv) if "demo" in sys.argv[1:] else f"mgdepth demo --out {shlex.quote(str(run_dir))}"
    )
    data_json = {"data": str(data.resolve()), "world": False}
    write_run_files(run_dir, cfg, command, data_json, append_command=False)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(opts).items()}
    atomic_write_json(run_dir / DEMO_FILE, {**settings, "started_from": str(source) if source else None})


def _check_out(run_dir: Path) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise MgdepthError(f"--out {run_dir} exists and is not a folder; choose another path")
    if holds_run(run_dir):
        raise MgdepthError(f"--out {run_dir} already holds a run; choose another folder or delete it")


# --------------------------------------------------------------------------- the demo


@dataclass
class DemoResult:
    run_dir: Path
    report: Path
    metrics: Path
    evaluation: Any  # mgdepth.report.Evaluation
    timings: dict[str, float]
    training: dict[str, Any]


def _train(cfg, run_dir: Path, data: Path, source: Path | None, deadline: float | None, bar: StageBar):
    train_set, val_set = build_datasets(cfg, data)
    result = run_training(
        cfg, run_dir, train_set, val_set, init_from=source, progress_bar=False, deadline=deadline
    )
    if result.stop_reason == "signal":
        bar.say("fine-tuning stopped by the signal; going on to the evaluation (press Ctrl-C again to abort)")
    p = result.progress
    return {
        "steps": p.step,
        "epochs": p.epoch,
        "stop_reason": result.stop_reason,
        "seconds": round(p.elapsed_s, 1),
    }


def _copy_weights(source: Path, dest: Path) -> None:
    """Put the evaluated model into the run (``--minutes 0``), so ``mgdepth report RUN_DIR`` finds it."""
    if source.is_dir():
        ckpt.copy_checkpoint(source, dest)
    else:  # a bare .safetensors file: rewrite it as a weights-only checkpoint folder
        nets, cfg = ckpt.load_networks(source)
        ckpt.save_checkpoint(dest, nets, cfg, ckpt.Progress())


def run_demo(opts: DemoOptions) -> DemoResult:
    """Render, fine-tune (or train), evaluate and report; see the module docstring. The run folder is
    locked meanwhile (a second demo or train on it is refused, mgdepth.run_lock)."""
    opts.check()
    _check_out(Path(opts.out))
    with run_folder_lock(Path(opts.out), "demo"):
        return _run_demo(opts)


def _run_demo(opts: DemoOptions) -> DemoResult:
    opts.check()
    run_dir = Path(opts.out)
    _check_out(run_dir)
    budget = opts.minutes * 60.0
    bar = StageBar(budget if budget > 0 else None, opts.progress)
    try:
        bar.stage("prepare")
        source, base = starting_point(opts)
        cfg = demo_config(base, opts)
        data_dir = run_dir / WORLD_DIR
        data, render_s = _render_world(opts, cfg, base, data_dir, bar)
        _write_run_files(run_dir, cfg, data_dir, opts, source)
        training, reserve = _fine_tune_or_copy(opts, cfg, run_dir, source, budget, render_s, bar)
        info = _demo_info(opts, source, base, reserve, training)
        html_path, json_path, ev = _evaluate_and_report(opts, run_dir, data, info, bar)
    finally:
        timings = bar.close()
    timings["total"] = round(bar.elapsed(), 2)
    return DemoResult(run_dir, html_path, json_path, ev, timings, training)


def _render_world(opts: DemoOptions, cfg, base, data_dir: Path, bar: StageBar):
    """Stage "render held-out world": (the held-out data, the seconds it took)."""
    counts = opts.scenes
    total_frames = (counts[0] + counts[1]) * opts.frames + counts[2] * opts.test_frames
    rendered = [0]

    def count(n: int) -> None:
        rendered[0] += n

    bar.stage("render held-out world", lambda: f"{rendered[0]}/{total_frames} frames")
    render_start = time.monotonic()
    data = held_out_data(
        data_dir,
        cfg.height,
        cfg.width,
        train_seed=base.seed,
        seed=opts.seed,
        scenes=counts,
        frames=opts.frames,
        test_frames=opts.test_frames,
        progress=count,
    )
    return data, time.monotonic() - render_start


def _fine_tune_or_copy(
    opts: DemoOptions, cfg, run_dir: Path, source: Path | None, budget: float, render_s: float, bar: StageBar
) -> tuple[dict[str, Any], float]:
    """Stage "fine-tune" (or "train from scratch") within the budget less the evaluation's reserve, or
    with ``--minutes 0`` "copy checkpoint": (the training's summary, the reserve in seconds)."""
    if not opts.minutes > 0:
        bar.stage("copy checkpoint")
        _copy_weights(source, run_dir / CHECKPOINTS_DIR / LAST)
        return {"steps": 0, "stop_reason": "--minutes 0: no training"}, 0.0
    # The refined trajectory's steps and the metric trajectory's length search.
    device = resolve_device(opts.device)
    steps = opts.refine_steps + METRIC_SEARCH_STEPS
    refine_s = estimate_refine_seconds(opts.test_frames - 1, steps, cfg.height, cfg.width, device)
    reserve = evaluation_reserve(budget, render_s, refine_s)
    deadline = bar.start + budget - reserve
    what = "train from scratch" if source is None else "fine-tune"
    bar.stage(what, training_status(run_dir))
    return _train(cfg, run_dir, run_dir / WORLD_DIR, source, deadline, bar), reserve


def _demo_info(opts: DemoOptions, source: Path | None, base, reserve: float, training: dict) -> dict:
    """The ``demo`` entry of the report's files."""
    return {
        "demo": {
            "minutes": opts.minutes,
            "started_from": str(source) if source is not None else "scratch (cpu-small)",
            "world_seed_base": held_out_seed(base.seed, opts.seed),
            "evaluation_reserve_s": round(reserve, 1),
            "training": training,
        }
    }


def _evaluate_and_report(opts: DemoOptions, run_dir: Path, data, info: dict, bar: StageBar):
    """The evaluation's stages and "write report": (the report's HTML path, its JSON path, the evaluation)."""
    ev = evaluate_run(
        run_dir,
        device=opts.device,
        data=data,
        stage=lambda name: bar.stage(name),
        refine_steps=opts.refine_steps,
    )
    bar.stage("write report")
    # The files get every stage but their own writing (a fraction of a second).
    info["timings"] = {**bar.timings, "total": round(bar.elapsed(), 2)}
    html_path, json_path = report_paths(run_dir, None)
    write_outputs(ev, run_dir, html_path, json_path, info)
    return html_path, json_path, ev


__all__ = [
    "DEFAULT_MINUTES",
    "DemoOptions",
    "DemoResult",
    "StageBar",
    "run_demo",
]
