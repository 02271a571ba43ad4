"""Defaults that a library module and the command line exposing them share, kept in a module without
imports so that ``mgdepth --help`` shows them without importing torch or the library behind them."""

from __future__ import annotations

# The evaluation of a run (mgdepth.report.protocol): photometric refinement of PoseNet's poses for the
# second trajectory row (0 = none).
REFINE_STEPS = 30

# The held-out world (mgdepth.data.world.render_held_out_world) and the demo (mgdepth.demo).
HELD_OUT_FRAMES = 60  # frames of each train/val scene
HELD_OUT_TEST_FRAMES = 240  # the test drive: about 200 m, long enough for KITTI's 100 m segments
DEMO_MINUTES = 10.0  # the demo's whole wall-clock budget
# Two val scenes: with one, the choice of 'best' followed that scene against the 240-frame test drive on
# seed 1 (docs/experiments/demo_finetune.md).
DEMO_SCENES = (3, 2, 1)  # train, val, test scenes of the demo's held-out world
