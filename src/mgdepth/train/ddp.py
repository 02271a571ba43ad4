"""Multi-process data-parallel training (DistributedDataParallel), launched by torchrun::

    torchrun --nproc_per_node 2 -m mgdepth.cli train --config bmp --data DIR --out RUN_DIR

torchrun sets RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR / MASTER_PORT; without them (or with
WORLD_SIZE=1) everything here is a no-op and training runs in one process. NCCL is used on CUDA
(one GPU per process, ``cuda:LOCAL_RANK``), gloo on CPU. Only rank 0 logs, validates and saves.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

import torch

from mgdepth.errors import MgdepthError
from mgdepth.perf import resolve_device

ENV_KEYS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _env_int(name: str) -> int:
    raw = os.environ.get(name, "")
    try:
        return int(raw)
    except ValueError:
        raise MgdepthError(
            f"environment variable {name}={raw!r} is not an integer; launch with torchrun."
        ) from None


def launched_distributed() -> bool:
    return "WORLD_SIZE" in os.environ and _env_int("WORLD_SIZE") > 1


def init_distributed(device_name: str = "auto") -> DistContext:
    """Join the process group torchrun describes in the environment; a single process gets the
    default (disabled) context."""
    if not launched_distributed():
        return DistContext()
    import torch.distributed as dist

    missing = [k for k in ENV_KEYS if k not in os.environ]
    if missing:
        raise MgdepthError(
            f"WORLD_SIZE > 1 but {', '.join(missing)} not set; launch with torchrun --nproc_per_node N."
        )
    rank, world, local = _env_int("RANK"), _env_int("WORLD_SIZE"), _env_int("LOCAL_RANK")
    use_cuda = device_name != "cpu" and torch.cuda.is_available()
    if device_name.startswith("cuda") and not torch.cuda.is_available():
        raise MgdepthError(f"device={device_name} was asked for but CUDA is not available; use device=cpu.")
    if use_cuda:
        if local >= torch.cuda.device_count():
            raise MgdepthError(
                f"LOCAL_RANK {local} but only {torch.cuda.device_count()} GPU(s); lower --nproc_per_node."
            )
        torch.cuda.set_device(local)
    backend = "nccl" if use_cuda else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return DistContext(rank=rank, world_size=world, local_rank=local, backend=backend)


def device_for(ctx: DistContext, device_name: str) -> torch.device:
    """The device of this process: ``cuda:LOCAL_RANK`` under NCCL, else ``cfg.device`` resolved."""
    if ctx.enabled and ctx.backend == "nccl":
        return torch.device("cuda", ctx.local_rank)
    return resolve_device(device_name)


def wrap_networks(nets, ctx: DistContext, device: torch.device):
    """A copy of ``nets`` whose depth, pose and disc are DistributedDataParallel (the originals stay
    reachable as ``.module``; step.py unwraps the discriminator for the generator's adversarial pass)."""
    if not ctx.enabled:
        return nets
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None

    def wrap(module):
        if module is None or not any(p.requires_grad for p in module.parameters()):
            return module  # DDP refuses a module with nothing to train
        return DDP(module, device_ids=ids, output_device=ids[0] if ids else None)

    return dataclasses.replace(nets, depth=wrap(nets.depth), pose=wrap(nets.pose), disc=wrap(nets.disc))


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        import torch.distributed as dist

        dist.barrier()


def max_int(ctx: DistContext, value: int, device: torch.device) -> int:
    """The largest ``value`` over all ranks (a stop signal seen by any rank stops them all together)."""
    if not ctx.enabled:
        return value
    import torch.distributed as dist

    box = torch.tensor([value], dtype=torch.int64, device=device)
    dist.all_reduce(box, op=dist.ReduceOp.MAX)
    return int(box.item())


def all_finite(x: torch.Tensor) -> bool:
    """Whether ``x`` is finite on every rank: a NaN guard that skips a step must skip it on all ranks,
    otherwise the ranks that go on block in the gradient all-reduce."""
    flag = torch.isfinite(x.detach()).all().to(torch.int32).reshape(1)
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
    return bool(flag.item())


def all_gather(ctx: DistContext, obj: Any) -> list[Any]:
    """Every rank's ``obj`` (trusted, same program), in rank order; ``[obj]`` without DDP."""
    if not ctx.enabled:
        return [obj]
    import torch.distributed as dist

    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast(ctx: DistContext, obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not ctx.enabled:
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def shutdown(ctx: DistContext) -> None:
    if ctx.enabled:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()
