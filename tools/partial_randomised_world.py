"""Which part of the randomised world holds back learning from scratch: its look or its camera?

Renders the scenes of ``prepare world --style randomised`` (the same seeds, so the same streets, drives and
traffic) with only one part of the randomisation drawn:

* ``appearance``: textures, colours, light, object sizes and clutter drawn; the camera as the default
  world's (1.65 m, level, fx = 0.58 W);
* ``geometry``: camera height, mounting pitch and roll and field of view drawn; the look as the default's.

    python tools/partial_randomised_world.py appearance --out world_appearance [--train-scenes 40]
    mgdepth train --config shipped --data world_appearance --out RUN max_steps=2000

The ranges are registered as style names in this process only (``appearance_only``, ``geometry_only``), so
world.json and styles.json record what was drawn.
Diagnostic: docs/experiments/randomised_world_from_scratch.md.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from mgdepth.data.world import style
from mgdepth.data.world.sequences import render_world_dataset

CAMERA = ("camera_height", "mount_pitch_deg", "mount_roll_deg", "fx_over_width")


def partial_ranges(part: str) -> style.StyleRanges:
    """The randomised ranges with only ``part`` (appearance | geometry) drawn."""
    default = style.StyleRanges()
    if part == "appearance":
        return replace(style.RANDOMISED, **{k: getattr(default, k) for k in CAMERA})
    return replace(default, **{k: getattr(style.RANDOMISED, k) for k in CAMERA})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("part", choices=("appearance", "geometry"))
    p.add_argument("--out", required=True)
    p.add_argument("--train-scenes", type=int, default=40)
    p.add_argument("--val-scenes", type=int, default=2)
    p.add_argument("--frames-per-scene", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    name = f"{args.part}_only"
    style.VARIANTS[name] = partial_ranges(args.part)  # this process only: styles are looked up by name
    out = render_world_dataset(args.out, 64, 224, args.train_scenes, args.val_scenes, 0,
                               frames_per_scene=args.frames_per_scene, seed=args.seed, style=name)
    print(f"wrote {out} ({name})")


if __name__ == "__main__":
    main()
