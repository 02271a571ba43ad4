"""Photometric pose refinement (mgdepth.inference.pose_refine) speed: pairs*steps per second
per size and chunk.

Random images, a constant depth and a forward motion: the cost does not depend on the content. Beside
every timing it prints the fp32 GEMM GFLOP/s measured just before (the machine is shared and noisy;
compare rows of the same run) and the peak memory (RSS, or CUDA max allocated). Never asserts on time.

    python benchmarks/bench_pose_refine.py
    python benchmarks/bench_pose_refine.py --sizes 224x64,416x128 --chunks 8,16,32 --json out.json
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from mgdepth.inference.pose_refine import refine_relative_poses
from mgdepth.perf import gemm_gflops, peak_rss_mib, resolve_device


def _inputs(pairs: int, height: int, width: int, device: torch.device):
    gen = torch.Generator().manual_seed(0)
    images = torch.rand(2, pairs, 3, height, width, generator=gen).to(device)
    depth = torch.full((pairs, 1, height, width), 10.0, device=device)
    T = torch.eye(4).repeat(pairs, 1, 1)
    T[:, 2, 3] = -0.5
    K = torch.tensor([[width / 2, 0, width / 2], [0, width / 2, height / 2], [0, 0, 1.0]])
    return images[0], images[1], depth, T.to(device), K.to(device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="224x64,416x128", help="WxH list")
    parser.add_argument("--chunks", default="8,16,32", help="pairs per call")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    device = resolve_device(args.device)
    rows = []
    print(f"device {device}, torch threads {torch.get_num_threads()}")
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.split("x"))
        for chunk in (int(c) for c in args.chunks.split(",")):
            tgt, src, depth, T, K = _inputs(chunk, height, width, device)
            refine_relative_poses(tgt, src, depth, T, K, steps=2)  # warm-up
            gemm = gemm_gflops(device=device)
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            _sync(device)
            start = time.perf_counter()
            refine_relative_poses(tgt, src, depth, T, K, steps=args.steps)
            _sync(device)
            seconds = time.perf_counter() - start
            memory = (
                torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else peak_rss_mib()
            )
            row = dict(
                size=size,
                chunk=chunk,
                steps=args.steps,
                ms_per_pair_step=round(1000 * seconds / (chunk * args.steps), 3),
                frames_per_s_at_30_steps=round(chunk * args.steps / seconds / 30, 2),
                gemm_gflops=round(gemm, 1),
                peak_mib=round(memory, 1),
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"device": str(device), "threads": torch.get_num_threads(), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
