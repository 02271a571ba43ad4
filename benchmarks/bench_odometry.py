"""KITTI odometry drift on the real 4541-frame sequence 00: vectorised vs the devkit's loop.

    python benchmarks/bench_odometry.py [--gt FILE] [--pred FILE] [--repeats N] [--json OUT.json]

Defaults: ../shared/data/evo/KITTI_00_gt.txt and KITTI_00_ORB.txt (ORB-SLAM2 stereo). Both
implementations see the same anchored, scale-aligned poses (kitti-odom-eval --align scale); the
script prints seconds (best of ``--repeats``), the speed-up, whether the results agree, the whole
eval-pose pipeline time, the fp32 GEMM GFLOP/s of this machine and the peak RSS.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from mgdepth.evaluation.odometry import (
    align,
    anchor,
    evaluate_trajectory,
    kitti_odometry_errors,
    kitti_odometry_errors_reference,
)
from mgdepth.io import atomic_write_json
from mgdepth.perf import gemm_gflops, peak_rss_mib
from mgdepth.poses import read_kitti_poses

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "evo"


def best_time(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gt", type=Path, default=DATA / "KITTI_00_gt.txt")
    parser.add_argument("--pred", type=Path, default=DATA / "KITTI_00_ORB.txt")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    read_s, (gt_traj, pred_traj) = best_time(
        lambda: (read_kitti_poses(args.gt), read_kitti_poses(args.pred)), args.repeats
    )
    gt = anchor(gt_traj.poses)
    pred, params = align(gt, anchor(pred_traj.poses), "scale")

    fast_s, fast = best_time(lambda: kitti_odometry_errors(gt, pred), args.repeats)
    loop_s, loop = best_time(lambda: kitti_odometry_errors_reference(gt, pred), max(1, args.repeats // 2))
    full_s, full = best_time(lambda: evaluate_trajectory(gt_traj, pred_traj, "scale"), args.repeats)
    same_segments = fast["n_segments"] == loop["n_segments"] and np.array_equal(
        fast["segment_first_frames"], loop["segment_first_frames"]
    )
    t_diff = abs(fast["t_err"] - loop["t_err"]) / abs(loop["t_err"])
    r_diff = abs(fast["r_err"] - loop["r_err"]) / abs(loop["r_err"])
    equal = bool(same_segments and t_diff < 1e-12 and r_diff < 1e-10)
    gflops = gemm_gflops()

    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "frames": len(gt),
        "segments": fast["n_segments"],
        "scale": params["scale"],
        "t_err": fast["t_err"],
        "r_err": fast["r_err"],
        "vectorised_s": fast_s,
        "loop_s": loop_s,
        "speedup": loop_s / fast_s,
        "equal_results": equal,
        "max_rel_diff_t_err": t_diff,
        "max_rel_diff_r_err": r_diff,
        "read_both_files_s": read_s,
        "evaluate_trajectory_s": full_s,
        "ate": full["ate"],
        "fp32_gemm_gflops": gflops,
        "peak_rss_mib": peak_rss_mib(),
    }
    print(f"KITTI 00: {args.pred.name} vs {args.gt.name}, {len(gt)} frames, {fast['n_segments']} segments")
    print(f"t_err {fast['t_err']:.4f} %   r_err {fast['r_err']:.4f} deg/100m   (scale {params['scale']:.6f})")
    print(f"vectorised   {fast_s * 1e3:9.2f} ms")
    print(f"devkit loop  {loop_s * 1e3:9.2f} ms   speed-up x{loop_s / fast_s:.0f}")
    print(f"equal results: {equal} (rel diff t {t_diff:.1e}, r {r_diff:.1e})")
    print(f"eval-pose pipeline (match, anchor, align, drift, ATE, RPE, snippets) {full_s * 1e3:.1f} ms")
    print(f"reading both files {read_s * 1e3:.1f} ms")
    print(f"fp32 GEMM {gflops:.1f} GFLOP/s   peak RSS {result['peak_rss_mib']:.0f} MiB")
    if args.json:
        atomic_write_json(args.json, result)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
