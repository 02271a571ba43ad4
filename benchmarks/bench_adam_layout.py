"""Whole training step and generator Adam step with torch's fused Adam against mgdepth's FusedAdam.

Both on channels_last networks (bf16 autocast, ResNet-18 DepthNet, 224x64, batch 4 by default), the
variants alternated ``--rounds`` times in one process so the machine's drift hits both; prints the fp32
GEMM GFLOP/s at the start and the end and the peak RSS beside every row. Never asserts on time.

    python benchmarks/bench_adam_layout.py [--threads 1] [--presets sc-sfmlearner bmp] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from bench_train_step import synthetic_batch  # benchmarks/ is this script's folder

from mgdepth.config import resolve_config
from mgdepth.networks import build_networks
from mgdepth.perf import gemm_gflops, peak_rss_mib
from mgdepth.train import step as train_step_module
from mgdepth.train.step import Precision, make_optimizers, train_step

# The switches of the shipped model's run (E17) on top of the bmp preset.
E17 = {"rec_valid_mask": "max_error", "pose_encoder": "resnet18", "photometric_space": "normalized"}


def torch_fused_adam(params, lr: float, cfg):
    return torch.optim.Adam(list(params), lr=lr, betas=(cfg.adam_beta1, cfg.adam_beta2),
                            weight_decay=cfg.weight_decay, fused=True)


def time_case(preset: str, optimiser: str, args) -> tuple[float, float]:
    """(median whole-step seconds, median generator-Adam seconds)."""
    ours = train_step_module._adam
    if optimiser == "torch fused":
        train_step_module._adam = torch_fused_adam
    try:
        overrides = {**(E17 if preset == "bmp" else {}), "depth_encoder": "resnet18", "height": args.height,
                     "width": args.width, "batch_size": args.batch_size, "amp": "bf16"}
        cfg = resolve_config(preset, overrides)
        torch.manual_seed(0)
        nets = build_networks(cfg)
        for module in nets.modules().values():
            module.to(memory_format=torch.channels_last)
        opts = make_optimizers(nets, cfg)
    finally:
        train_step_module._adam = ours
    precision = Precision.create(torch.device("cpu"), "bf16")
    cpu = torch.device("cpu")
    batch = synthetic_batch(args.batch_size, cfg.sequence_length - 1, args.height, args.width, cpu)
    batch["tgt"] = batch["tgt"].contiguous(memory_format=torch.channels_last)
    for i in range(2):
        train_step(nets, opts, batch, cfg, i, precision)
    steps, adam = [], []
    for i in range(args.steps):
        t0 = time.perf_counter()
        train_step(nets, opts, batch, cfg, 2 + i, precision)
        steps.append(time.perf_counter() - t0)
    for _ in range(5):
        t0 = time.perf_counter()
        opts.gen.step()
        adam.append(time.perf_counter() - t0)
    return statistics.median(steps), statistics.median(adam)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["sc-sfmlearner", "bmp"])
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--width", type=int, default=224)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    gemm_start = gemm_gflops()
    print(f"threads {torch.get_num_threads()}  fp32 GEMM {gemm_start:.1f} GFLOP/s  torch {torch.__version__}")
    rows = []
    for r in range(args.rounds):
        for preset in args.presets:
            for optimiser in ("torch fused", "FusedAdam"):
                step_s, adam_s = time_case(preset, optimiser, args)
                row = dict(round=r, preset=preset, optimiser=optimiser, step_s=step_s, gen_adam_s=adam_s,
                           peak_rss_mib=peak_rss_mib())
                rows.append(row)
                print(f"round {r} {preset:14s} {optimiser:12s} step {step_s:.3f} s  generator Adam "
                      f"{adam_s * 1e3:.0f} ms  peak RSS {row['peak_rss_mib']:.0f} MiB", flush=True)
    gemm_end = gemm_gflops()
    print(f"fp32 GEMM at the end {gemm_end:.1f} GFLOP/s")
    if args.json:
        args.json.write_text(json.dumps({"gemm_gflops": [gemm_start, gemm_end], "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
