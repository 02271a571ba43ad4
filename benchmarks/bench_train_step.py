"""Time one full Masked GAN training step (discriminator + generator update) per preset and size.

Prints median step time over >= 10 steps after warm-up, samples/s, model FLOPs per step
(torch.utils.flop_counter), achieved GFLOP/s beside this machine's fp32 GEMM GFLOP/s measured in the
same run, and peak memory. Never asserts on time.

    python benchmarks/bench_train_step.py        # the issue's case: R18 + R50, 416x128, batch 4
    python benchmarks/bench_train_step.py --sizes 128x416 192x640 --presets bmp basic --json out.json
    python benchmarks/bench_train_step.py --presets bmp bmp@use_gan=false bmp@num_scales=1

A preset may carry config overrides after ``@`` (``key=value`` pairs separated by commas), so the
cost of one part of the objective shows as the difference between two rows of one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from mgdepth.config import parse_overrides, resolve_config
from mgdepth.networks import build_networks
from mgdepth.perf import gemm_gflops, peak_rss_mib, resolve_device
from mgdepth.train.step import Precision, make_optimizers, train_step


def synthetic_batch(batch_size: int, sources: int, height: int, width: int, device: torch.device):
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.58 * width, 0, (width - 1) / 2], [0, 1.92 * height, (height - 1) / 2], [0, 0, 1]])
    return {
        "tgt": torch.rand(batch_size, 3, height, width, generator=g).to(device),
        "srcs": torch.rand(batch_size, sources, 3, height, width, generator=g).to(device),
        "K": K.expand(batch_size, 3, 3).clone().to(device),
    }


def bench_case(
    preset: str,
    encoder: str,
    height: int,
    width: int,
    batch_size: int,
    steps: int,
    warmup: int,
    device: torch.device,
    amp: str,
    channels_last: bool,
) -> dict:
    name, _, extra = preset.partition("@")
    overrides = {"depth_encoder": encoder, "height": height, "width": width, "batch_size": batch_size}
    overrides["amp"] = amp
    overrides.update(parse_overrides([item for item in extra.split(",") if item]))
    cfg = resolve_config(name, overrides)
    torch.manual_seed(0)
    nets = build_networks(cfg).to(device)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    for m in nets.modules().values():
        m.to(memory_format=fmt)
    opts = make_optimizers(nets, cfg)
    precision = Precision.create(device, amp)
    batch = synthetic_batch(batch_size, cfg.sequence_length - 1, height, width, device)
    if channels_last:
        batch["tgt"] = batch["tgt"].contiguous(memory_format=torch.channels_last)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for i in range(warmup):
        train_step(nets, opts, batch, cfg, i, precision)
    sync()
    with FlopCounterMode(display=False) as counter:
        train_step(nets, opts, batch, cfg, warmup, precision)
    flops = counter.get_total_flops()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for i in range(steps):
        sync()
        t0 = time.perf_counter()
        train_step(nets, opts, batch, cfg, warmup + 1 + i, precision)
        sync()
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    row = {
        "preset": preset,
        "depth_encoder": encoder,
        "height": height,
        "width": width,
        "batch_size": batch_size,
        "device": str(device),
        "amp": amp,
        "channels_last": channels_last,
        "step_s_median": median,
        "step_s_min": min(times),
        "samples_per_s": batch_size / median,
        "gflop_per_step": flops / 1e9,
        "achieved_gflops": flops / 1e9 / median,
        "peak_rss_mib": peak_rss_mib(),
    }
    if device.type == "cuda":
        row["cuda_max_allocated_mib"] = torch.cuda.max_memory_allocated(device) / 2**20
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["bmp"], help="PRESET or PRESET@key=value,key=value")
    p.add_argument("--encoders", nargs="+", default=["resnet18", "resnet50"])
    p.add_argument("--sizes", nargs="+", default=["128x416"], help="HxW")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--amp", nargs="+", default=["none"], help="none bf16 fp16 (CUDA)")
    p.add_argument("--channels-last", action="store_true")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    gemm = gemm_gflops(device=device)
    print(
        f"device {device}  threads {torch.get_num_threads()}  fp32 GEMM {gemm:.1f} GFLOP/s  "
        f"torch {torch.__version__}"
    )
    rows = []
    for size in args.sizes:
        h, w = (int(v) for v in size.split("x"))
        for preset in args.presets:
            for enc in args.encoders:
                for amp in args.amp:
                    row = bench_case(
                        preset,
                        enc,
                        h,
                        w,
                        args.batch_size,
                        args.steps,
                        args.warmup,
                        device,
                        amp,
                        args.channels_last,
                    )
                    row["gemm_gflops_same_run"] = gemm
                    rows.append(row)
                    mem = (
                        f"cuda max {row['cuda_max_allocated_mib']:.0f} MiB"
                        if "cuda_max_allocated_mib" in row
                        else f"peak RSS {row['peak_rss_mib']:.0f} MiB"
                    )
                    print(
                        f"{preset:36s} {enc:8s} {w}x{h} b{args.batch_size} amp={amp:4s} "
                        f"step {row['step_s_median']:.3f} s (min {row['step_s_min']:.3f})  "
                        f"{row['samples_per_s']:.2f} samples/s  {row['gflop_per_step']:.1f} GFLOP/step  "
                        f"{row['achieved_gflops']:.1f} GFLOP/s achieved  {mem}",
                        flush=True,
                    )
    print(f"fp32 GEMM re-measured at the end: {gemm_gflops(device=device):.1f} GFLOP/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"gemm_gflops": gemm, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
