"""What does the discriminator react to? Its accuracy per augmentation of the training snippets.

For a checkpoint with a discriminator: batches of training snippets drawn with all of the augmentation,
none of it, or one part only (scale-and-crop, flip, colour jitter), run through the generator (eval mode)
and the discriminator as in validation; prints the accuracy on real / fake, with the border removed,
the fraction of half-pixel-shifted real targets it calls real, and the masked L_rec of those batches.
A discriminator whose accuracy follows the resampling of the snippets and not their L_rec tells images
apart by interpolation blur (docs/method.md, ``disc_real_resample``).

    python tools/discriminator_probe.py --checkpoint RUN/checkpoints/last --data world64c [--batches 6]

Diagnostic, not a metric.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

import mgdepth.data.prepared as prepared
from mgdepth.checkpoint import load_networks
from mgdepth.train.batches import build_datasets
from mgdepth.train.step import discriminator_accuracy, forward_generator

NO_COLOUR = dict(brightness=1.0, contrast=1.0, saturation=1.0, hue=0.0)
PARTS = ("all", "none", "scale-crop only", "flip only", "colour only")


def restrict(params, part: str, out_hw):
    """The drawn augmentation with every part but ``part`` undone."""
    no_geometry = dict(flip=False, scaled_hw=tuple(out_hw), top=0, left=0)
    if part == "all":
        return params
    if part == "none":
        return dataclasses.replace(params, **no_geometry, **NO_COLOUR)
    if part == "scale-crop only":
        return dataclasses.replace(params, flip=False, **NO_COLOUR)
    if part == "flip only":
        return dataclasses.replace(params, **{**no_geometry, "flip": params.flip}, **NO_COLOUR)
    return dataclasses.replace(params, **no_geometry)  # colour only


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--batches", type=int, default=6)
    p.add_argument("--batch-size", type=int, default=4)
    args = p.parse_args()
    torch.set_num_threads(1)
    nets, cfg = load_networks(args.checkpoint)
    if nets.disc is None:
        raise SystemExit(f"{args.checkpoint} has no discriminator")
    nets.eval()
    draw = prepared.sample_params
    for part in PARTS:
        prepared.sample_params = lambda rng, out_hw, *a, part=part, **k: restrict(draw(rng, out_hw, *a, **k),
                                                                                  part, out_hw)
        dataset, _ = build_datasets(cfg, args.data)
        picks = np.random.default_rng(0).choice(len(dataset), args.batches * args.batch_size, replace=False)
        rows = []
        for b in range(args.batches):
            items = [dataset[int(i)] for i in picks[b * args.batch_size:(b + 1) * args.batch_size]]
            batch = {k: torch.stack([torch.as_tensor(it[k]) for it in items]) for k in ("tgt", "srcs", "K")}
            with torch.no_grad():
                out = forward_generator(nets, batch, cfg)
                accuracy = discriminator_accuracy(nets.disc, out, batch, cfg)
            rows.append({**accuracy, "rec": float(out.terms["rec"])})
        mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        print(f"{part:16s} " + "  ".join(f"{k} {v:.3f}" for k, v in mean.items()), flush=True)
    prepared.sample_params = draw


if __name__ == "__main__":
    main()
