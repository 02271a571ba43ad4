"""DistributedDataParallel on CPU (gloo, 2 processes): ranks stay identical; torchrun runs the real CLI."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.helpers import TINY, plane_batch, tiny_config, write_tiny_dataset

REPO = Path(__file__).resolve().parents[1]
STEPS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, out_dir: str) -> None:
    """One rank: different seed (so DDP's initial broadcast matters) and different data (so the
    gradient all-reduce matters); after a few full G/D steps it writes its parameters."""
    os.environ.update(
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(1)
    from mgdepth.networks import build_networks
    from mgdepth.train import ddp
    from mgdepth.train.step import make_optimizers, train_step

    ctx = ddp.init_distributed("cpu")
    assert ctx.enabled and ctx.backend == "gloo" and ctx.rank == rank
    cfg = tiny_config("bmp", num_scales=2)
    torch.manual_seed(100 + rank)
    nets = build_networks(cfg)
    device = ddp.device_for(ctx, "cpu")
    run_nets = ddp.wrap_networks(nets, ctx, device)
    opts = make_optimizers(run_nets, cfg)
    batch = plane_batch()
    shift = torch.roll(batch["srcs"], shifts=rank + 1, dims=-1)  # each rank sees other sources
    batch = {**batch, "srcs": shift, "tgt": (batch["tgt"] * (0.8 + 0.2 * rank)).clamp(0, 1)}
    losses = []
    for step in range(STEPS):
        result = train_step(run_nets, opts, batch, cfg, step)
        assert not result.skipped
        losses.append(result.losses["total"])
    params = {
        f"{name}.{k}": p.detach().clone()
        for name, m in nets.modules().items()
        for k, p in m.named_parameters()
    }
    torch.save({"params": params, "losses": losses}, Path(out_dir) / f"rank{rank}.pt")
    ddp.barrier(ctx)
    ddp.shutdown(ctx)


@pytest.mark.slow
def test_ranks_hold_identical_weights_after_ddp_steps(tmp_path):
    import torch.multiprocessing as mp

    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["losses"] != r1["losses"]  # the ranks really trained on different data
    assert r0["params"].keys() == r1["params"].keys()
    assert any(k.startswith("disc.") for k in r0["params"])
    differ = [k for k in r0["params"] if not torch.equal(r0["params"][k], r1["params"][k])]
    assert not differ, differ[:5]
    torch.manual_seed(100)  # rank 0's initial weights: training moved them
    from mgdepth.networks import build_networks

    init = build_networks(tiny_config("bmp", num_scales=2))
    moved = [k for k, v in init.depth.named_parameters() if not torch.equal(v, r0["params"][f"depth.{k}"])]
    assert moved


@pytest.mark.slow
def test_torchrun_trains_with_two_processes_and_only_rank0_writes(tmp_path):
    from mgdepth.checkpoint import load_networks, load_training_state

    data = write_tiny_dataset(tmp_path / "data", train_scenes=2, frames=6)
    run = tmp_path / "run"
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [
            str(torchrun),
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "mgdepth.cli",
            "train",
            "--data",
            str(data),
            "--out",
            str(run),
            "--no-progress",
            *[f"{k}={v}" for k, v in TINY.items()],
            "epochs=1",
            "epoch_size=2",
            "num_scales=1",
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines if x["split"] == "train"] == [1, 2]  # one writer
    assert sum(x["split"] == "val" for x in lines) == 1
    state = load_training_state(run / "checkpoints" / "last")
    assert state["world_size"] == 2 and len(state["rng"]) == 2  # each rank's RNG, for exact resume
    assert not torch.equal(state["rng"][0]["torch"], state["rng"][1]["torch"])
    nets, cfg = load_networks(run)
    assert cfg.batch_size == 2 and nets.disc is not None
