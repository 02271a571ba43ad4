"""Small measurement helpers shared by benchmarks: GEMM speed, peak memory, device choice."""

from __future__ import annotations

import resource
import time

import torch

from mgdepth.errors import MgdepthError


def resolve_device(name: str = "auto") -> torch.device:
    """'auto' -> cuda if available else cpu; otherwise the named device (checked to exist)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise MgdepthError(f"device {name!r} was asked for but CUDA is not available; use device=cpu or auto")
    return dev


def gemm_gflops(n: int = 1024, repeats: int = 5, device: str | torch.device = "cpu") -> float:
    """Measured fp32 matrix-multiply speed (best of ``repeats``), the yardstick printed beside timings."""
    dev = torch.device(device)
    a = torch.randn(n, n, device=dev)
    b = torch.randn(n, n, device=dev)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        t0 = time.perf_counter()
        a @ b
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def peak_rss_mib() -> float:
    """Peak resident set size of this process in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def fast_bf16(device: torch.device, cpuinfo: str | None = None) -> bool:
    """Whether bf16 autocast speeds this device up rather than slowing it down: CUDA GPUs with bf16
    support, and CPUs with AMX or AVX-512 bf16 units (read from /proc/cpuinfo; elsewhere assumed not).
    On the 2-core AMX sandbox a 224x64 training step went from 0.60 s to 0.43 s (docs/performance.md)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
                cpuinfo = f.read()
        except OSError:
            return False
    flags = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[-1].split())
            break
    return bool(flags & {"amx_bf16", "avx512_bf16"})
