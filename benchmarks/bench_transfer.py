"""Does a model travel? Zero-shot depth and trajectories on held-out world variants it never saw.

For every variant (``mgdepth.data.world.style.VARIANTS``: ``default`` is today's demo world; the others
draw textures, light, object sizes and density, camera height, mounting and field of view from their own
ranges, some past the training ranges) a held-out world is rendered with its own seeds (2 train scenes,
which the layout prior and the optional fine-tune use, and 1 test drive). Each model is scored on the test
drive beside the constant-depth and the variant's own average-layout prior:

* depth abs rel over all pixels and over object pixels (car, pole/tree: the report's "objects" group);
* PoseNet's t_err (Sim(3)-aligned) beside a constant-velocity straight line;
* the metric trajectory from the variant's true camera height (``predict-trajectory --camera-height``):
  its path length against the truth and its t_err with no alignment at all.

    python benchmarks/bench_transfer.py --old OLD_CKPT --work /tmp/transfer --json transfer.json \\
        [--new CKPT] [--variants default,randomised] [--finetune-steps 1000] [--only old]

Each model's figures on a variant are kept in ``WORK/VARIANT/NAME.json`` and reused by a rerun (delete one
to score again), so the rows can be made one at a time (``--only``).

``--finetune-steps N`` adds the row "new, fine-tuned N steps": ``mgdepth train --init-from NEW`` on the
variant's two train scenes (the fine-tune defaults of ``mgdepth train``), scored the same way. The JSON
holds every figure; the table printed is the one in docs/shipped_model.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

VARIANT_SEEDS = {"default": 0, "randomised": 1, "tall_narrow": 2, "low_wide": 3, "dusk_clutter": 4}


def gemm_gflops() -> float:
    import torch

    a = torch.randn(1024, 1024)
    torch.mm(a, a)
    start = time.perf_counter()
    for _ in range(10):
        torch.mm(a, a)
    return 10 * 2 * 1024**3 / (time.perf_counter() - start) / 1e9


def render_variant(work: Path, variant: str, height: int, width: int):
    from mgdepth.report.protocol import held_out_data

    return held_out_data(work / variant / "world", height, width, train_seed=0, seed=VARIANT_SEEDS[variant],
                         scenes=(2, 0, 1), variant=variant)  # fmt: skip


def score(checkpoint: Path, data) -> dict:
    """The figures of one model on one variant's test drive."""
    from mgdepth.api import load_model
    from mgdepth.report.protocol import evaluate

    start = time.monotonic()
    ev = evaluate(load_model(checkpoint, device="cpu"), data, refine_steps=0)
    by_class = ev.depth_by_class
    metric = ev.trajectory.get("metric", {})
    row = {
        "abs_rel": ev.depth["model"]["abs_rel"],
        "objects": by_class["model"]["objects"]["abs_rel"],
        "t_err": ev.trajectory["model"]["t_err"],
        "metric_t_err_none": metric.get("t_err"),
        "metric_path_length": metric.get("path_length"),
        "path_length_true": metric.get("path_length_true"),
        "camera_height": metric.get("camera_height"),
        "scale_source": metric.get("scale_source"),
        "scale_source_reason": metric.get("scale_source_reason"),
        "length_ratio": metric.get("length_ratio"),
        "notes": ev.notes,
        "seconds": round(time.monotonic() - start, 1),
    }
    baselines = {
        name: {"abs_rel": ev.depth[name]["abs_rel"], "objects": by_class[name]["objects"]["abs_rel"]}
        for name in ("constant", "layout")
    }
    baselines["straight"] = {"t_err": ev.trajectory["straight"]["t_err"]}
    return {"model": row, "baselines": baselines}


def fine_tune(new: Path, data, run: Path, steps: int) -> Path:
    """``mgdepth train --init-from NEW`` on the variant's train scenes for ``steps`` steps."""
    from bench_metric_scale import run_cli  # the sibling script's in-process CLI call

    if not (run / "checkpoints" / "last").exists():
        where = ["--data", str(data.root), "--out", str(run), "--init-from", str(new), "--no-progress"]
        keys = [f"max_steps={steps}", f"checkpoint_every={steps}", "val_batches=0", "amp=none",
                "channels_last=false", "num_workers=1", "keep_every=0"]  # fmt: skip
        run_cli(["train", "--config", "shipped", *where, *keys])
    return run / "checkpoints" / "last"


def cached_score(path: Path, checkpoint: Path, data) -> dict:
    """``score``, kept in ``path`` so that a rerun reuses it."""
    if path.is_file():
        return json.loads(path.read_text())
    scored = score(checkpoint, data) | {"checkpoint": str(checkpoint)}
    path.write_text(json.dumps(scored, indent=1, default=str))
    return scored


def variant_rows(args, variant: str) -> dict:
    data = render_variant(args.work, variant, args.height, args.width)
    models = {"old": args.old, "new": args.new}
    if args.finetune_steps:
        models["new_finetuned"] = args.work / variant / f"ft{args.finetune_steps}" / "checkpoints" / "last"
    scored = {}
    for name, checkpoint in models.items():
        path = args.work / variant / f"{name}.json"
        if args.only and name not in args.only.split(",") and not path.is_file():
            continue
        if name == "new_finetuned":
            fine_tune(args.new, data, checkpoint.parent.parent, args.finetune_steps)
        scored[name] = cached_score(path, checkpoint, data)
    rows = {name: s["model"] for name, s in scored.items()}
    baselines = next(iter(scored.values()))["baselines"] if scored else {}
    return {**baselines, **rows, "description": data.description}


def _f(value, digits=3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


MODELS = {"old": "old shipped", "new": "new shipped", "new_finetuned": "new, fine-tuned"}


def print_table(results: dict) -> None:
    print("| variant (abs rel / objects) | constant | layout prior | " + " | ".join(MODELS.values()) + " |")
    print("|---|---|---|---|---|---|")
    for variant, r in results.items():
        cells = [f"{_f(r[k]['abs_rel'])} / {_f(r[k]['objects'])}" if k in r else "" for k in
                 ["constant", "layout", *MODELS]]  # fmt: skip
        print(f"| {variant} | " + " | ".join(cells) + " |")
    print("\n| variant, model | t_err (Sim(3)) | line | metric path / true (m) (source) | t_err, none |")
    print("|---|---|---|---|---|")
    for variant, r in results.items():
        for key, label in MODELS.items():
            if key not in r:
                continue
            m = r[key]
            path = f"{_f(m['metric_path_length'], 1)} / {_f(m['path_length_true'], 1)}"
            path += f" ({m.get('scale_source')})"
            print(f"| {variant}, {label} | {_f(m['t_err'], 2)} | {_f(r['straight']['t_err'], 2)} | {path} | "
                  f"{_f(m['metric_t_err_none'], 2)} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from mgdepth.assets import shipped_checkpoint
    from mgdepth.data.world.style import VARIANTS

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--old", type=Path, required=True, help="the model to compare with (a checkpoint)")
    parser.add_argument("--new", type=Path, default=None, help="default: the shipped model")
    parser.add_argument("--work", type=Path, required=True, help="folder for the variants' worlds and runs")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated (default: all)")
    parser.add_argument("--finetune-steps", type=int, default=0, help="add the fine-tuned row (0: no)")
    parser.add_argument("--only", default="", help="score only these rows now (comma-separated names)")
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=224)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    args.new = args.new or Path(shipped_checkpoint())
    results = {}
    for variant in args.variants.split(","):
        results[variant] = variant_rows(args, variant)
        print(f"{variant}: done", file=sys.stderr, flush=True)
    print_table(results)
    meta = {"cpu": platform.processor() or platform.machine(), "gemm_gflops_fp32": round(gemm_gflops(), 1),
            "command": " ".join(sys.argv), "old": str(args.old), "new": str(args.new)}  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "variants": results}, indent=1, default=str))
    print(json.dumps(meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
