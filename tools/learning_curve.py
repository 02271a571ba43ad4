"""A run's learning curve on the whole test split: every kept copy (``keep_every=N``,
``RUN/checkpoints/step_NNNNNNN``) scored by ``mgdepth eval-depth --protocol generic`` on the test scenes of
``--data`` (overall, per class, objects visible) and its PoseNet alone on the test drives of every
``--pose-data`` world (``tools/pose_error_probe.py``'s t_err / r_err), beside the run's own validation
abs rel and clock at that step. Validation sees 32 images; this is the curve docs/training.md reports.

Each copy's figures are written to ``--out`` as they are made and reused on a rerun, so it can run beside
the training (``--watch S`` polls for new copies every S seconds until the run stops) and be stopped at
any time.

    python tools/learning_curve.py RUN --data world64c --pose-data world64c world9000 --out RUN/curve
    python tools/learning_curve.py RUN --data world64c --out RUN/curve --table   # print the table only
    python tools/learning_curve.py RUN --data world64c --steps 5000 6000         # only these copies
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import time
from pathlib import Path

import numpy as np

from mgdepth.checkpoint import kept_checkpoints
from mgdepth.run_lock import run_folder_in_use


def validation_by_step(run: Path) -> dict[int, dict]:
    """The run's validation rounds (``metrics.jsonl``): abs rel and the run's clock (s) by step."""
    rows = {}
    path = run / "metrics.jsonl"
    for line in path.read_text().splitlines() if path.exists() else []:
        record = json.loads(line)
        if record.get("split") == "val":
            m = record["metrics"]
            rows[record["step"]] = {"abs_rel": m.get("abs_rel"), "time_s": record.get("time")}
    return rows


def score_depth(checkpoint: Path, data: Path, out: Path) -> dict:
    from mgdepth.cli import main

    if not out.exists():
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(["eval-depth", "--checkpoint", str(checkpoint), "--data", str(data),
                         "--protocol", "generic", "--json", str(out)])
        if code:
            raise SystemExit(f"eval-depth on {checkpoint} exited {code}")
    return json.loads(out.read_text())


def score_pose(checkpoint: Path, world: Path, out: Path) -> list[dict]:
    from pose_error_probe import scene_record  # beside this file

    from mgdepth.api import load_model
    from mgdepth.data.prepared import load_scene, read_split

    if not out.exists():
        model = load_model(checkpoint, device="cpu")
        records = [scene_record(model, load_scene(world / n, n), 1, 0) for n in read_split(world, "test")]
        partial = out.with_suffix(".partial")  # a copy stopped half-way is scored again on a rerun
        partial.write_text(json.dumps(records, indent=1))
        partial.replace(out)
    return json.loads(out.read_text())


def _parked_car_abs_rel(by_class: dict) -> float:
    """abs rel of the parked cars; copies scored before that group existed have it from the pooled cars
    minus the moving ones (abs rel is a mean over pixels)."""
    if "parked car" in by_class:
        return by_class["parked car"]["abs_rel"]
    car, moving = by_class.get("car"), by_class.get("moving car")
    if car is None:
        return float("nan")
    if moving is None:  # no moving-car pixel: every car is parked
        return car["abs_rel"]
    parked = car["n_pixels"] - moving["n_pixels"]
    total = car["abs_rel"] * car["n_pixels"] - moving["abs_rel"] * moving["n_pixels"]
    return total / parked if parked > 0 else float("nan")


def row(step: int, val: dict, depth: dict | None, poses: list[dict]) -> str:
    nan = float("nan")
    cells = [f"{step:,}", f"{val.get('time_s', nan) / 60:.0f}" if val.get("time_s") else "-",
             f"{val['abs_rel']:.3f}" if val.get("abs_rel") is not None else "-"]
    if depth is not None:
        model = depth["by_class"]["model"]
        visible = depth["object_contrast"]["model"]
        def abs_rel(c: str) -> float:
            return _parked_car_abs_rel(model) if c == "parked car" else model.get(c, {}).get("abs_rel", nan)

        cls = [abs_rel(c) for c in ("ground", "building", "car", "parked car", "pole/tree/other", "objects")]
        parked = visible.get("parked car", visible.get("car"))  # copies scored before the rename say "car"
        cars, poles = (100 * v["visible"] for v in (parked, visible["pole/tree/other"]))
        cells += [f"{depth['abs_rel']:.3f}", *(f"{v:.3f}" for v in cls), f"{cars:.0f} % / {poles:.0f} %"]
    else:
        cells += ["-"] * 8
    if poses:
        first, mean = poses[0], np.mean([p["t_err"] for p in poses])
        cells += [f"{first['t_err']:.2f} / {first['r_err']:.2f}", f"{mean:.2f}"]
    else:
        cells += ["-", "-"]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| step | run clock (min) | validation abs rel | abs rel | ground | building | car | parked car "
    "| pole/tree | objects | visible parked cars / poles | first test drive t_err % / r_err "
    "| mean t_err over the test drives |"
)


def figure_files(out: Path, step: int, pose_worlds: list[Path]) -> tuple[Path, list[Path]]:
    """Where one copy's depth figures and its PoseNet figures per world are kept."""
    return out / f"depth_{step:07d}.json", [out / f"pose_{step:07d}_{w.name}.json" for w in pose_worlds]


def table(run: Path, out: Path, pose_worlds: list[Path]) -> str:
    val = validation_by_step(run)
    lines = [HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    for step, _ in kept_checkpoints(run / "checkpoints"):
        depth_file, pose_files = figure_files(out, step, pose_worlds)
        depth = json.loads(depth_file.read_text()) if depth_file.exists() else None
        poses = [p for f in pose_files if f.exists() for p in json.loads(f.read_text())]
        lines.append(row(step, val.get(step, {}), depth, poses))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a run folder trained with keep_every=N")
    ap.add_argument("--data", required=True, type=Path, help="prepared data with test scenes and depth")
    ap.add_argument("--pose-data", type=Path, nargs="*", default=[], help="worlds to score PoseNet on")
    ap.add_argument("--out", type=Path, help="the per-copy figures' folder (default RUN/learning_curve)")
    ap.add_argument("--watch", type=float, default=0.0, help="poll every S seconds until the run stops")
    ap.add_argument("--table", action="store_true", help="only print the table of what is scored")
    ap.add_argument("--steps", type=int, nargs="+", help="score only the copies of these steps")
    args = ap.parse_args()
    wanted = set(args.steps) if args.steps else None
    out = args.out or args.run / "learning_curve"
    out.mkdir(parents=True, exist_ok=True)
    while not args.table:
        for step, checkpoint in kept_checkpoints(args.run / "checkpoints"):
            depth_file, pose_files = figure_files(out, step, args.pose_data)
            skipped = wanted is not None and step not in wanted
            if skipped or all(f.exists() for f in (depth_file, *pose_files)):
                continue
            t0 = time.perf_counter()
            depth = score_depth(checkpoint, args.data, depth_file)
            for world, file in zip(args.pose_data, pose_files, strict=True):
                score_pose(checkpoint, world, file)
            seconds = time.perf_counter() - t0
            print(f"step {step}: abs rel {depth['abs_rel']:.3f} ({seconds:.0f} s)", flush=True)
        if not args.watch or not run_folder_in_use(args.run):
            break
        time.sleep(args.watch)
    print(table(args.run, out, args.pose_data))


if __name__ == "__main__":
    main()
