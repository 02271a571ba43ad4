"""Snippets per second delivered by ``build_loader`` over a prepared folder, for several worker counts.

The folder is generated here: random textured PNGs at KITTI's 1242x375 (PNG sizes close to KITTI's
~0.75 MB), so decoding and resizing to the training size cost what they cost on real data. Prints
snippets/s per worker count (augmentation on and off), the per-snippet cost split into PNG decoding
and the rest, the fp32 GEMM GFLOP/s and peak memory. Never asserts on time.

    python benchmarks/bench_loader.py                     # 0 and 2 workers, 416x128, batch 4, 3 frames
    python benchmarks/bench_loader.py --workers 0 1 2 4 --batches 40 --json loader.json
    python benchmarks/bench_loader.py --data /path/to/prepared   # time an existing prepared folder
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mgdepth.camera.intrinsics import resize_intrinsics
from mgdepth.data.prepared import SnippetDataset, build_loader, set_loader_epoch
from mgdepth.data.prepared_format import Frame, write_scene, write_split_files
from mgdepth.io import read_image
from mgdepth.perf import gemm_gflops, peak_rss_mib

KITTI_HW = (375, 1242)
SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL_KITTI_FRAME = SHARED / "data/kitti_sample/kitti_object_vis/training/image_2/000001.png"
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])


def textured_frame(rng: np.random.Generator, hw: tuple[int, int]) -> np.ndarray:
    """Smooth random shapes plus fine grain: compresses about as badly as a real street frame."""
    from PIL import Image

    h, w = hw
    coarse = rng.integers(0, 256, size=(h // 25 + 1, w // 25 + 1, 3), dtype=np.uint8)
    base = np.asarray(Image.fromarray(coarse).resize((w, h), Image.Resampling.BICUBIC), dtype=np.int16)
    grain = rng.normal(0.0, 6.0, size=(h, w, 1))
    return np.clip(base + grain, 0, 255).astype(np.uint8)


def make_prepared(root: Path, scenes: int, frames: int, hw: tuple[int, int], seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    names = [f"bench_{i:02d}" for i in range(scenes)]
    K = resize_intrinsics(KITTI_K, KITTI_HW, hw)
    for name in names:
        write_scene(root, name, (Frame(image=textured_frame(rng, hw)) for _ in range(frames)), K)
    write_split_files(root, {"train": names})


def time_loader(ds: SnippetDataset, workers: int, batch_size: int, batches: int, seed: int) -> dict:
    """Start-up (first batch) and steady-state snippets/s over ``batches`` batches."""
    t0 = time.perf_counter()
    loader = build_loader(ds, batch_size, shuffle=True, num_workers=workers, seed=seed, drop_last=True)
    epoch = 0
    set_loader_epoch(loader, epoch)
    it = iter(loader)
    next(it)
    first = time.perf_counter() - t0
    done, snippets = 0, 0
    t1 = time.perf_counter()
    while done < batches:
        try:
            batch = next(it)
        except StopIteration:
            epoch += 1
            set_loader_epoch(loader, epoch)
            it = iter(loader)  # persistent workers: no restart cost between epochs
            continue
        done += 1
        snippets += batch["tgt"].shape[0]
    elapsed = time.perf_counter() - t1
    del it, loader
    gc.collect()
    return {"workers": workers, "first_batch_s": first, "snippets_per_s": snippets / elapsed,
            "batches": done, "seconds": elapsed}


def component_costs(ds: SnippetDataset, samples: int) -> dict:
    """Single-process ms per snippet: the whole item, and the PNG decoding inside it."""
    idx = np.random.default_rng(0).choice(len(ds), size=min(samples, len(ds)), replace=False)
    item_ms, decode_ms = [], []
    for i in idx:
        t0 = time.perf_counter()
        ds[int(i)]
        item_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        for path in ds.snippet_paths(int(i)):
            read_image(path)
        decode_ms.append((time.perf_counter() - t0) * 1e3)
    return {"item_ms": statistics.median(item_ms), "decode_ms": statistics.median(decode_ms)}


def real_frame_decode_ms() -> float | None:
    """Decoding time of a real KITTI frame, to check the generated frames cost the same (None if absent)."""
    if not REAL_KITTI_FRAME.is_file():
        return None
    read_image(REAL_KITTI_FRAME)
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        read_image(REAL_KITTI_FRAME)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None,
                        help="time an existing prepared folder's train split instead of generating one")
    parser.add_argument("--stored", default="1242x375", help="WxH of the generated frames (default KITTI's)")
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--frames", type=int, default=20, help="frames per generated scene")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=416)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--sequence-length", type=int, default=3)
    parser.add_argument("--batches", type=int, default=25, help="timed batches per case (after the first)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()

    stored_w, stored_h = (int(v) for v in args.stored.lower().split("x"))
    stored_hw = (stored_h, stored_w)
    gflops = gemm_gflops()
    with tempfile.TemporaryDirectory(prefix="bench_loader_") as tmp:
        root = args.data
        gen_s = 0.0
        if root is None:
            root = Path(tmp)
            t0 = time.perf_counter()
            make_prepared(root, args.scenes, args.frames, stored_hw)
            gen_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        datasets = {
            aug: SnippetDataset(root, "train", args.height, args.width, args.sequence_length, augment=aug)
            for aug in (True, False)
        }
        build_s = (time.perf_counter() - t0) / 2
        ds = datasets[True]
        png_mib = statistics.mean(p.stat().st_size for s in ds.scenes for p in s.frames) / 2**20
        costs = {("augment" if aug else "plain"): component_costs(d, 12) for aug, d in datasets.items()}
        real_ms = real_frame_decode_ms()
        results = []
        for workers in args.workers:
            for aug, d in datasets.items():
                r = time_loader(d, workers, args.batch_size, args.batches, seed=0)
                r["augment"] = aug
                results.append(r)
    children_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024

    stored = f"{ds.scene_hw[0][1]}x{ds.scene_hw[0][0]}"
    print(f"bench_loader: {len(ds)} snippets of {args.sequence_length} frames, stored {stored} PNG "
          f"({png_mib:.2f} MiB each) -> {args.width}x{args.height}, batch {args.batch_size}, "
          f"torch {torch.__version__}")
    if real_ms is not None:
        print(f"  a real KITTI 1242x375 PNG ({REAL_KITTI_FRAME.name}) decodes in {real_ms:.1f} ms")
    print(f"fp32 GEMM {gflops:.1f} GFLOP/s; dataset folder generated in {gen_s:.1f} s, "
          f"dataset built (header checks) in {build_s * 1e3:.0f} ms")
    for name, c in costs.items():
        print(f"  1 process, {name:7s}: {c['item_ms']:.1f} ms/snippet, "
              f"of which PNG decoding {c['decode_ms']:.1f} ms")
    print(f"{'workers':>7s} {'augment':>7s} {'snippets/s':>10s} {'first batch s':>13s}")
    for r in results:
        print(f"{r['workers']:7d} {str(r['augment']):>7s} {r['snippets_per_s']:10.1f} "
              f"{r['first_batch_s']:13.2f}")
    print(f"peak RSS: main {peak_rss_mib():.0f} MiB, largest worker {children_rss:.0f} MiB")
    if args.json:
        args.json.write_text(json.dumps({
            "snippets": len(ds), "sequence_length": args.sequence_length, "height": args.height,
            "width": args.width, "batch_size": args.batch_size, "stored_hw": list(ds.scene_hw[0]),
            "png_mib": png_mib, "real_kitti_decode_ms": real_ms, "gemm_gflops": gflops,
            "dataset_build_s": build_s, "costs_ms": costs,
            "results": results, "peak_rss_mib": peak_rss_mib(), "worker_peak_rss_mib": children_rss,
        }, indent=2) + "\n")


if __name__ == "__main__":
    main()
