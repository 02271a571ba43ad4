"""The Table 1 ablation: train each preset for the same budget, evaluate depth, print the table.

Each preset is an ordinary run folder trained by :func:`mgdepth.train.session.train_run`, as
``mgdepth train`` trains one (so config, logs and checkpoints are all there), evaluated at its *last*
checkpoint: with a fixed step budget, choosing the best checkpoint by ground-truth validation metrics
would leak supervision into the comparison. Reruns skip presets whose result exists and resume
interrupted ones.
"""

from __future__ import annotations

import logging
import shlex
import time
from dataclasses import dataclass, fields
from pathlib import Path

from mgdepth.checkpoint import LAST, MANIFEST_FILE
from mgdepth.config import TABLE1_PRESETS, Config, key_term, resolve_config
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth import METRIC_KEYS, aggregate, evaluate_depth_pair
from mgdepth.evaluation.predictions import predict_depths
from mgdepth.evaluation.samples import generic_samples
from mgdepth.io import atomic_write_json, atomic_write_text
from mgdepth.run_folder import ABLATION_RESULT_FILE, CHECKPOINTS_DIR
from mgdepth.safe_paths import read_json
from mgdepth.train.session import train_run

log = logging.getLogger(__name__)


def row_label(cfg: Config) -> str:
    """Table 1's name of a config's objective, from the ``term`` of the keys that switch its parts on
    (mgdepth.config): e.g. ``L^m_basic + L_scale + L^Mb_GAN + L_mask``."""
    if not cfg.mask_skips:
        return key_term("mask_skips")[False]
    basic, mask = key_term("use_mask")[cfg.use_mask]
    terms = [basic]
    if cfg.use_scale:
        terms.append(key_term("use_scale"))
    if cfg.use_gan:
        terms.append(key_term("mask_processing")[cfg.mask_processing])
    if mask:
        terms.append(mask)
    return " + ".join(terms)


def preset_label(preset: str) -> str:
    """The row label of a Table 1 preset; other presets are named as they are."""
    return row_label(resolve_config(preset)) if preset in TABLE1_PRESETS else preset


@dataclass
class AblationRow:
    preset: str
    label: str
    metrics: dict[str, float]
    steps: int
    train_seconds: float


def run_dir_name(preset: str) -> str:
    return preset.replace("+", "_")


def evaluate_run(run_dir: Path, data: Path, device: str, batch_size: int = 8) -> dict[str, float]:
    """Seven depth metrics of the run's last checkpoint on the data's test (else val) scenes,
    generic protocol: median-scaled, 1e-3 < gt < 80."""
    samples = generic_samples(data, None)
    preds = predict_depths(
        run_dir / CHECKPOINTS_DIR / LAST, [s.load_image() for s in samples], device, batch_size
    )
    pairs = zip(samples, preds, strict=True)
    per_image = [evaluate_depth_pair(pred, s.load_gt(), "generic") for s, pred in pairs]
    summary = aggregate(per_image)
    return {k: float(summary[k]) for k in METRIC_KEYS} | {"n_images": len(per_image)}


def train_preset(
    preset: str, data: Path, run_dir: Path, overrides: list[str], steps: int, progress: bool = False
) -> float:
    """Train (or resume) one preset as ``mgdepth train`` would; returns wall seconds spent here.
    ``progress`` shows the training progress bar."""
    args = [f"max_steps={steps}", *overrides]
    resume = (run_dir / CHECKPOINTS_DIR / LAST / MANIFEST_FILE).is_file()
    if resume:
        command = ["mgdepth", "train", "--resume", str(run_dir), *args]
    else:
        command = ["mgdepth", "train", "--config", preset, "--data", str(data), "--out", str(run_dir), *args]
    t0 = time.perf_counter()
    try:
        cfg = None if resume else resolve_config(preset, args)
        source = None if resume else data  # a resume trains on the data its run.json names
        result = train_run(run_dir, shlex.join(command), cfg, overrides=args, data=source, progress=progress)
    except MgdepthError as err:
        raise MgdepthError(f"training preset {preset} failed: {err} (see {run_dir})") from err
    if result.exit_code != 0:
        raise MgdepthError(f"training preset {preset} failed (exit {result.exit_code}); see {run_dir}")
    return time.perf_counter() - t0


def run_ablation(
    data: Path,
    out: Path,
    presets: list[str] | None = None,
    steps: int = 300,
    overrides: list[str] | None = None,
    device: str = "auto",
    progress: bool = False,
) -> list[AblationRow]:
    """Train and evaluate each preset; with ``progress``, a line per preset on the ``mgdepth`` logger
    (which preset, how far, its figures) and the train command's progress bar."""
    presets = presets or list(TABLE1_PRESETS)
    overrides = overrides or []
    for p in presets:
        resolve_config(p, overrides)  # refuse a bad preset or override before hours of training
    rows = []
    say = log.info if progress else log.debug
    for number, preset in enumerate(presets, start=1):
        run_dir = out / run_dir_name(preset)
        result_path = run_dir / ABLATION_RESULT_FILE
        where = f"ablate [{number}/{len(presets)}] {preset}"
        if result_path.is_file():
            stored = read_json(result_path, "ablation result")
            known = {f.name for f in fields(AblationRow)}
            if not isinstance(stored, dict) or set(stored) != known:
                raise MgdepthError(
                    f"ablation result {result_path} is not one written by mgdepth ablate (keys "
                    f"{', '.join(sorted(known))}); delete it to train this preset again."
                )
            if stored.get("steps") == steps:
                rows.append(AblationRow(**stored))
                say(f"{where}: done earlier ({result_path})")
                continue
        say(f"{where}: training {steps} steps into {run_dir}")
        seconds = train_preset(preset, data, run_dir, overrides, steps, progress)
        say(f"{where}: evaluating depth")
        metrics = evaluate_run(run_dir, data, device)
        row = AblationRow(preset, preset_label(preset), metrics, steps, seconds)
        atomic_write_json(result_path, row.__dict__)
        rows.append(row)
        figures = f"abs rel {metrics['abs_rel']:.3f}, rmse {metrics['rmse']:.3f}"
        say(f"{where}: {figures} ({seconds:.0f} s training)")
    return rows


def format_table(rows: list[AblationRow], resolution: str) -> str:
    """Markdown in the layout of the paper's Table 1."""
    head = "| Method | Resolution | Abs Rel | Sq Rel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        m = r.metrics
        vals = " | ".join(f"{m[k]:.3f}" for k in METRIC_KEYS)
        lines.append(f"| {r.label} | {resolution} | {vals} |")
    return "\n".join(lines)


def write_outputs(rows: list[AblationRow], out: Path, resolution: str, command: str) -> str:
    table = format_table(rows, resolution)
    atomic_write_json(out / "ablation.json", {"command": command, "rows": [r.__dict__ for r in rows]})
    atomic_write_text(out / "ablation.md", f"Command: `{command}`\n\n{table}\n")
    return table
