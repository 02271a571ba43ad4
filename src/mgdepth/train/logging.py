"""What a training run writes besides checkpoints: the JSONL metrics file, TensorBoard events and the
tqdm progress bar. Only rank 0 logs; the other ranks get a logger whose methods do nothing.

``RUN_DIR/metrics.jsonl`` holds one JSON object a line::

    {"split": "train", "step": 120, "epoch": 0, "losses": {...}, "lr": 0.0002, "time": 31.4,
     "samples_per_s": 12.9, "bad_steps": 0}
    {"split": "val", "step": 200, "epoch": 0, "metrics": {"photometric": ..., "abs_rel": ...}, "time": ...}
    {"split": "train", "event": "skipped_step", "step": 57, "epoch": 0, "losses": {...}, "bad_steps": 1}

``time`` is training seconds since the run started (kept across resumes).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.io import atomic_write_text
from mgdepth.run_folder import METRICS_FILE, TENSORBOARD_DIR
from mgdepth.safe_paths import open_marker
from mgdepth.train.step import adversarial_inputs

# Loss names shown in the progress bar, in this order, when present.
PROGRESS_KEYS = ("total", "rec", "smooth", "scale", "mask", "gan", "disc")


def _clean(value: Any) -> Any:
    """JSON has no NaN/Inf: write them as strings so a bad step is still one valid line."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def truncate_metrics(path: Path, last_step: int) -> None:
    """Drop lines logged after ``last_step`` (by a run that died after its last checkpoint) and any
    half-written line, so a resumed run does not repeat steps in the file."""
    if not path.is_file():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        step = record.get("step", 0) if isinstance(record, dict) else None
        if type(step) is int and step <= last_step:  # 1e999 or "x" as a step: a broken line, dropped
            kept.append(line)
    atomic_write_text(path, "".join(f"{line}\n" for line in kept))


class RunningMean:
    """Exponential moving average of each loss, for the progress bar."""

    def __init__(self, decay: float = 0.9) -> None:
        self.decay = decay
        self.values: dict[str, float] = {}

    def update(self, losses: dict[str, float]) -> dict[str, float]:
        for key, value in losses.items():
            if not math.isfinite(value):
                continue
            old = self.values.get(key)
            self.values[key] = value if old is None else self.decay * old + (1 - self.decay) * value
        return self.values


def _to_hwc_image(x, colour_map: str | None = None) -> np.ndarray:
    """(C,H,W) or (1,H,W) tensor -> uint8-ready float (H,W,3) in [0,1]; single channels get a colour map
    (disparity) or stay grey (masks)."""
    arr = x.detach().float().cpu().numpy()
    if arr.shape[0] == 1:
        plane = arr[0]
        if colour_map:
            import matplotlib

            top = float(np.percentile(plane, 95)) or 1.0
            rgb = matplotlib.colormaps[colour_map](np.clip(plane / top, 0, 1))[..., :3]
            return rgb.astype(np.float32)
        return np.repeat(np.clip(plane, 0, 1)[..., None], 3, axis=2)
    return np.clip(arr.transpose(1, 2, 0), 0, 1)


class RunLogger:
    """Writes metrics.jsonl, TensorBoard scalars/images and drives the progress bar (rank 0 only)."""

    def __init__(
        self,
        run_dir: Path,
        enabled: bool,
        start_step: int,
        total_steps: int,
        elapsed_s: float = 0.0,
        progress: bool = True,
    ) -> None:
        self.enabled = enabled
        self.start_time = time.monotonic() - elapsed_s
        self.running = RunningMean()
        self._writer = None
        self._bar = None
        self._jsonl = None
        if not enabled:
            return
        run_dir.mkdir(parents=True, exist_ok=True)
        metrics = run_dir / METRICS_FILE
        truncate_metrics(metrics, start_step)
        # Appended to, never through a symlink (a dangling RUN/metrics.jsonl would create its target).
        fd = open_marker(metrics, "training log", append=True)
        self._jsonl = os.fdopen(fd, "a", encoding="utf-8")  # noqa: SIM115 - kept open for the run
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops events a killed run wrote after its last checkpoint.
        self._writer = SummaryWriter(str(run_dir / TENSORBOARD_DIR), purge_step=start_step + 1)
        if progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=total_steps,
                initial=start_step,
                unit="step",
                dynamic_ncols=True,
                file=sys.stderr,
                smoothing=0.1,
            )

    def elapsed(self) -> float:
        return time.monotonic() - self.start_time

    def say(self, message: str) -> None:
        """A line for the user that does not break the progress bar."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr, flush=True)

    def _line(self, record: dict[str, Any]) -> None:
        if self._jsonl is not None:
            self._jsonl.write(json.dumps(_clean(record), sort_keys=True) + "\n")
            self._jsonl.flush()

    def step(self, step: int, epoch: int, losses: dict[str, float], bad_steps: int) -> None:
        """Every step: the progress bar and its running losses."""
        if not self.enabled:
            return
        running = self.running.update(losses)
        if self._bar is not None:
            shown = " ".join(f"{k}={running[k]:.4g}" for k in PROGRESS_KEYS if k in running)
            self._bar.set_postfix_str(
                f"ep={epoch} {shown}" + (f" bad={bad_steps}" if bad_steps else ""), refresh=False
            )
            self._bar.update(1)

    def train_scalars(
        self, step: int, epoch: int, losses: dict[str, float], lr: float, samples_per_s: float, bad_steps: int
    ) -> None:
        if not self.enabled:
            return
        self._line(
            {
                "split": "train",
                "step": step,
                "epoch": epoch,
                "losses": losses,
                "lr": lr,
                "time": round(self.elapsed(), 3),
                "samples_per_s": round(samples_per_s, 3),
                "bad_steps": bad_steps,
            }
        )
        for key, value in losses.items():
            if math.isfinite(value):
                self._writer.add_scalar(f"train/{key}", value, step)
        self._writer.add_scalar("train/lr", lr, step)
        self._writer.add_scalar("train/samples_per_s", samples_per_s, step)
        self._writer.add_scalar("train/bad_steps", bad_steps, step)

    def skipped(self, step: int, epoch: int, losses: dict[str, float], bad_steps: int, limit: int) -> None:
        if not self.enabled:
            return
        self._line(
            {
                "split": "train",
                "event": "skipped_step",
                "step": step,
                "epoch": epoch,
                "losses": losses,
                "bad_steps": bad_steps,
                "time": round(self.elapsed(), 3),
            }
        )
        self.say(
            f"step {step}: non-finite loss or gradient, update skipped ({bad_steps}/{limit} bad steps "
            f"tolerated); losses: {_short(losses)}"
        )

    def validation(self, step: int, epoch: int, metrics: dict[str, float]) -> None:
        if not self.enabled:
            return
        self._line(
            {
                "split": "val",
                "step": step,
                "epoch": epoch,
                "metrics": metrics,
                "time": round(self.elapsed(), 3),
            }
        )
        for key, value in metrics.items():
            if isinstance(value, float) and math.isfinite(value):
                self._writer.add_scalar(f"val/{key}", value, step)
        self.say(f"epoch {epoch} validation at step {step}: {_short(metrics)}")

    def images(self, step: int, images: dict[str, Any]) -> None:
        """``images``: name -> (C,H,W) tensor; single-channel disparity gets a colour map."""
        if not self.enabled:
            return
        for name, tensor in images.items():
            picture = _to_hwc_image(tensor, "magma" if name == "disparity" else None)
            self._writer.add_image(f"images/{name}", picture, step, dataformats="HWC")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._writer is not None:
            self._writer.flush()
            self._writer.close()
            self._writer = None
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None


def _short(values: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items())


def training_images(batch: dict, out, cfg) -> dict:
    """The first sample of a batch as pictures: target, predicted disparity, MaskNet mask, synthesised
    target and the discriminator's real/fake inputs after mask processing (Fig. 4/5)."""
    images = {
        "target": batch["tgt"][0],
        "disparity": out.tgt_disps[0][0],
        "synthesized": out.synthesized[0, 0],
    }
    if out.masks is not None:
        images["mask"] = out.masks[0][0, :1]
    if cfg.use_gan and (out.masks is not None or cfg.mask_processing == "none"):
        real, fake = adversarial_inputs(out, batch, cfg)
        images["disc_real"] = real[0]
        images["disc_fake"] = fake[0]
    return images
