"""Upper bounds of user values that decide how much is allocated (image sizes, batch sizes, counts).

A config key, a checkpoint's stored config and a command-line option of the same name share one bound,
so ``height=100000`` or ``--batch-size 10**9`` is a one-line error naming the value and the limit instead
of an allocation of terabytes.
"""

from __future__ import annotations

from mgdepth.errors import MgdepthError

MIN_FOCAL = 1e-3  # pixels: a zero, negative or denormal focal length makes K singular

LIMITS = {
    "height": 4096,
    "width": 8192,
    "batch_size": 1024,
    "disc_base_channels": 256,
    "num_workers": 64,
    "epochs": 10**6,
    "epoch_size": 10**9,
    "max_steps": 10**12,
    "val_batches": 10**6,
    "num_scales": 4,
    # command-line only
    "frames_per_scene": 10**6,
    "world_frames": 10**6,
    "test_frames": 10**6,
    "refine_steps": 10**5,
    "steps": 10**9,
}


def check_options(command: str, args: object) -> None:
    """Refuse an integer option above its bound (``--height``, ``--batch-size``, ...), naming it."""
    for dest, value in vars(args).items():
        top = LIMITS.get(dest)
        if top is not None and isinstance(value, int) and not isinstance(value, bool) and value > top:
            raise MgdepthError(
                f"{command}: --{dest.replace('_', '-')} {value} is above its limit of {top}; such a value "
                "would allocate more memory than any machine has. Give a smaller value."
            )
