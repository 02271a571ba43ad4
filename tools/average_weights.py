"""Is the mean of a run's kept copies better than any one of them? Writes the uniform average of N
checkpoints of one run (every network; BatchNorm's running statistics averaged too) as a checkpoint.

The copies should come from a constant-lr stretch of one run (``keep_every``), where they scatter
around one basin: stochastic weight averaging (Izmailov et al., 2018, "Averaging Weights Leads to Wider
Optima and Better Generalization"). SWA re-estimates BatchNorm's statistics for the mean; here they are
averaged, close to that for copies of one run at a small lr.

    python tools/average_weights.py RUN/checkpoints/step_0005000 RUN/checkpoints/step_0005250 ... --out MEAN
"""

from __future__ import annotations

import argparse
import json

import torch
from interpolate_weights import load_one_architecture, save_combined  # the sibling tool (tools/ on sys.path)

from mgdepth.errors import MgdepthError


def average_states(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The mean of floating tensors over ``states``; integer buffers (BatchNorm's step counters) are
    taken from the last."""
    keys = states[0].keys()
    for s in states[1:]:
        if s.keys() != keys:
            raise MgdepthError(f"the checkpoints hold different tensors: {sorted(keys ^ s.keys())[:5]}")
    return {
        k: torch.stack([s[k] for s in states]).mean(0) if states[0][k].is_floating_point() else states[-1][k]
        for k in keys
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", help="checkpoints (or run folders) of one architecture")
    p.add_argument("--out", required=True, help="checkpoint folder to write (weights only)")
    args = p.parse_args()
    if len(args.checkpoints) < 2:
        raise SystemExit("give at least two checkpoints")
    loaded = load_one_architecture(args.checkpoints)
    nets, cfg = loaded[0]
    for name, module in nets.modules().items():
        module.load_state_dict(average_states([n.modules()[name].state_dict() for n, _ in loaded]))
    out = save_combined(nets, cfg, args.checkpoints[-1], loaded[-1][1], args.out)
    print(json.dumps({"checkpoints": args.checkpoints, "out": out}))


if __name__ == "__main__":
    main()
