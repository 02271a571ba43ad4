"""Package a run's checkpoint as the shipped model: weights only, in float16 (half the size),
written with the project's own checkpoint writer.

    python tools/package_model.py RUN_OR_CHECKPOINT src/mgdepth/assets/world_r18_64x224
"""

from __future__ import annotations

import argparse
import json

from mgdepth.checkpoint import (
    Progress,
    ended_learning_rates,
    load_networks,
    read_manifest,
    read_weights,
    resolve_checkpoint,
    save_checkpoint,
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", help="run folder or checkpoint folder")
    p.add_argument("dest", help="checkpoint folder to write")
    args = p.parse_args()
    source = resolve_checkpoint(args.source)
    manifest = read_manifest(source)
    nets, cfg = load_networks(source)
    for module in nets.modules().values():
        module.half()  # integer buffers (BatchNorm counters) stay int64; loading casts back to float32
    progress = Progress(step=int(manifest["step"]), epoch=int(manifest["epoch"]))
    # The lr its run ended with, recorded so that a fine-tune of the shipped model starts there.
    rates, _ = ended_learning_rates(read_weights(source)[1], cfg)
    out = save_checkpoint(args.dest, nets, cfg, progress, train_state=None, rates=rates)
    print(json.dumps({"source": str(source), "dest": str(out), "step": progress.step, "lr": rates.lr}))


if __name__ == "__main__":
    main()
