"""Does a model between two checkpoints of one lineage keep the best of both? Writes the weights
(1 - alpha) * A + alpha * B, every network and BatchNorm's running statistics included, as a checkpoint.

The two must share their architecture; B is typically a continuation of A (A = the shipped model,
B = it trained on a wider world), as in WiSE-FT (Wortsman et al., 2022, "Robust fine-tuning of
zero-shot models"), which interpolates a fine-tune with its start to keep the start's robustness.

    python tools/interpolate_weights.py A B --alpha 0.5 --out MID
"""

from __future__ import annotations

import argparse
import json

import torch

from mgdepth.checkpoint import (
    Progress,
    architecture_string,
    ended_learning_rates,
    load_networks,
    read_weights,
    resolve_checkpoint,
    save_checkpoint,
)
from mgdepth.errors import MgdepthError


def interpolate_state(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], alpha: float):
    """(1 - alpha) * a + alpha * b for floating tensors; integer buffers (BatchNorm's step counters)
    are taken from ``b``."""
    if a.keys() != b.keys():
        raise MgdepthError(f"the checkpoints hold different tensors: {sorted(a.keys() ^ b.keys())[:5]}")
    return {k: torch.lerp(a[k], b[k], alpha) if a[k].is_floating_point() else b[k] for k in a}


def load_one_architecture(checkpoints: list[str]):
    """The networks and config of each checkpoint (float32 weights); exits where the architectures differ."""
    loaded = [load_networks(c) for c in checkpoints]
    if len({architecture_string(nets, cfg) for nets, cfg in loaded}) != 1:
        raise SystemExit("the checkpoints have different architectures")
    return loaded


def save_combined(nets, cfg, lr_source: str, lr_cfg, out: str) -> str:
    """Write ``nets`` with ``cfg`` as a weights-only checkpoint that records the learning rates the run of
    ``lr_source`` (config ``lr_cfg``) ended with: a fine-tune from it starts there."""
    rates, _ = ended_learning_rates(read_weights(resolve_checkpoint(lr_source))[1], lr_cfg)
    return str(save_checkpoint(out, nets, cfg, Progress(step=0), train_state=None, rates=rates))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="checkpoint (or run folder) at alpha = 0")
    p.add_argument("b", help="checkpoint (or run folder) at alpha = 1")
    p.add_argument("--alpha", type=float, required=True, help="weight of B, 0-1")
    p.add_argument("--out", required=True, help="checkpoint folder to write (weights only)")
    args = p.parse_args()
    if not 0.0 <= args.alpha <= 1.0:
        raise SystemExit("--alpha must lie in 0-1")
    (nets_a, cfg_a), (nets_b, cfg_b) = load_one_architecture([args.a, args.b])
    for name, module in nets_a.modules().items():
        other = nets_b.modules()[name]
        module.load_state_dict(interpolate_state(module.state_dict(), other.state_dict(), args.alpha))
    out = save_combined(nets_a, cfg_a, args.b, cfg_b, args.out)
    print(json.dumps({"a": args.a, "b": args.b, "alpha": args.alpha, "out": out}))


if __name__ == "__main__":
    main()
