"""The run folder: the name of every file ``train``, ``demo``, ``ablate`` and ``report`` keep in it, and
the writing and reading of its run files. Every user of these names imports them from here.

    RUN_DIR/
      run.json          where the snippets came from (:class:`DataSource`), so a resume sees the same
      config.yaml       the run's config (``mgdepth train --config RUN_DIR/config.yaml`` repeats it)
      command.txt       every command line that trained into the folder, one a line
      checkpoints/      last/ and best/ (mgdepth.checkpoint)
      metrics.jsonl     one JSON record per logged step and validation (mgdepth.train.logging)
      tensorboard/      the same as TensorBoard events
      world_data/       the built-in world, when the run rendered it (``--data`` left out)
      report.html       the report (mgdepth.report), with its figures in metrics.json
      demo.json         the demo's own settings (mgdepth.demo)
      ablation_result.json  one Table 1 row (mgdepth.train.ablation)
      .lock             held while a process writes the folder (mgdepth.run_lock)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_write_json, atomic_write_text
from mgdepth.safe_paths import read_json, read_regular_text

RUN_FILE = "run.json"
CONFIG_FILE = "config.yaml"
COMMAND_FILE = "command.txt"
CHECKPOINTS_DIR = "checkpoints"
METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"
WORLD_DIR = "world_data"
REPORT_FILE = "report.html"
SUMMARY_FILE = "metrics.json"
DEMO_FILE = "demo.json"
ABLATION_RESULT_FILE = "ablation_result.json"
LOCK_FILE = ".lock"


@dataclass
class DataSource:
    """Where a run's snippets come from: a prepared folder, or the built-in world rendered into the run."""

    path: Path
    world: bool
    scenes: tuple[int, int, int] = (4, 1, 1)
    frames: int = 60

    def to_json(self) -> dict:
        if not self.world:
            return {"data": str(self.path.resolve()), "world": False}
        return {
            "data": WORLD_DIR,
            "world": True,
            "world_scenes": list(self.scenes),
            "world_frames": self.frames,
        }


def stored_source(run_dir: Path) -> DataSource | None:
    """The data of an earlier session of this run (run.json), so a resume sees the same snippets."""
    try:
        info = read_json(run_dir / RUN_FILE, "run file")
        if info.get("world"):
            return DataSource(
                run_dir / WORLD_DIR,
                True,
                tuple(int(n) for n in info["world_scenes"]),
                int(info["world_frames"]),
            )
        return DataSource(Path(info["data"]), False)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, OverflowError, MgdepthError):
        return None


def run_data_root(run_dir: Path, checked: bool = True) -> Path | None:
    """The data folder a run's ``run.json`` names (relative names are inside the run), or None when it
    names none. ``checked`` reads it with mgdepth.safe_paths' limits; otherwise as plain JSON."""
    try:
        if checked:
            info = read_json(run_dir / RUN_FILE, "run file")
        else:
            info = json.loads((run_dir / RUN_FILE).read_text(encoding="utf-8"))
        data = Path(info["data"])
    except (OSError, ValueError, KeyError, TypeError, MgdepthError):
        return None
    return data if data.is_absolute() else run_dir / data


def run_exists(run_dir: Path) -> bool:
    """Whether ``run_dir`` already holds a run: a checkpoint, or a training log."""
    checkpoints = run_dir / CHECKPOINTS_DIR
    return (checkpoints.is_dir() and any(checkpoints.iterdir())) or (run_dir / METRICS_FILE).exists()


def holds_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` has a checkpoints folder or a training log (the demo's stricter test)."""
    return (run_dir / CHECKPOINTS_DIR).is_dir() or (run_dir / METRICS_FILE).exists()


def write_config(run_dir: Path, cfg) -> None:
    """``config.yaml``: the run's resolved config (a fine-tune's learning rates once chosen)."""
    atomic_write_text(run_dir / CONFIG_FILE, yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def write_run_files(
    run_dir: Path, cfg, command: str, data: dict[str, Any], append_command: bool = True
) -> None:
    """``config.yaml``, ``command.txt`` (the command appended to the earlier ones, or alone) and
    ``run.json`` (``data``: :meth:`DataSource.to_json`)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    write_config(run_dir, cfg)
    path = run_dir / COMMAND_FILE
    # Guarded (regular file, size cap): a command.txt that is a FIFO or /dev/zero link would hang here.
    history = read_regular_text(path, "command history") if append_command and path.is_file() else ""
    atomic_write_text(path, history + command + "\n")
    atomic_write_json(run_dir / RUN_FILE, data)
