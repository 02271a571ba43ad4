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


# --------------------------------------------------------------------------- physical ranges

# The values a real camera and scene can have. Finite values outside these are typos, unit mix-ups
# (millimetres for metres) or overflowed derivations, never a camera: each is refused with its name,
# value and range instead of producing a black frame or an all-Inf "metric" depth. The bounds are
# conservative: every real calibration lies well inside them. OpenCV's radial coefficients of real
# lenses are O(1) (wide angle: k1 ~ -0.4, k3 up to a few tens in over-fitted calibrations), tangential
# ones O(1e-3), fisheye (Kannala-Brandt) k1..k4 O(0.1).
RANGES: dict[str, tuple[float, float, str]] = {
    # key: (low, high, unit / meaning), both ends included
    "focal_px": (MIN_FOCAL, 1e6, "pixels"),
    # focal length over the image's longer side: 0.01 is a 176-degree pinhole, 1000 a 0.06-degree telephoto
    "focal_relative": (0.01, 1000.0, "times the image's longer side"),
    # principal point: within one image size beyond each edge (cropped or off-axis sensors)
    "principal_point_relative": (-1.0, 2.0, "times the image size along its axis"),
    "image_side": (1, 100_000, "pixels"),
    "radtan_radial": (-1e3, 1e3, "(k1, k2, k3)"),
    "radtan_tangential": (-10.0, 10.0, "(p1, p2)"),
    "fisheye": (-1e2, 1e2, "(k1..k4)"),
    "camera_height": (0.05, 1000.0, "metres"),
    # a road-plane fit with a known mounting: beyond 60 degrees the camera no longer sees the road ahead
    "camera_pitch": (-60.0, 60.0, "degrees"),
    "camera_roll": (-60.0, 60.0, "degrees"),
    # a cap beyond every depth is harmless (1e9: "no cap"); 0 or a denormal would drop every point
    "depth_cap": (1e-6, 1e12, "depth units (metres when metric)"),
    # Time stamps are seconds: a Unix time in milliseconds (1.7e12) or nanoseconds (1.7e18, as ROS bags
    # and EuRoC write them) is refused, as every rate and the 20 ms association tolerance assume seconds.
    "timestamp": (-1e11, 1e11, "seconds"),
    # One camera's frames: strictly increasing (two frames are never taken at the same instant; equal
    # stamps give a TUM trajectory whose poses no time tells apart). 1e-7 s is a 10 MHz camera, 1e6 s
    # eleven days between two frames of one drive.
    "frame_interval": (1e-7, 1e6, "seconds between consecutive frames"),
    # Ground-truth poses: never decreasing, but equal neighbours are real (TUM RGB-D's fr2_desk ground
    # truth rounds two motion-capture stamps to the same 0.1 ms).
    "pose_interval": (0.0, 1e6, "seconds between consecutive poses"),
    # --rate and a video's frame rate: the frame interval's range inverted
    "frame_rate": (1e-6, 1e7, "frames per second"),
}
# What each interval range means for the order of the stamps, for the messages.
INTERVAL_RULES = {
    "frame_interval": "strictly increasing, one stamp a frame in frame order",
    "pose_interval": "never decreasing: sort the file by time",
}

# Undistortion with a calibration's own K: at least this share of the undistorted frame must come from
# inside the input image; a map that points mostly outside gives a (mostly) black frame.
MIN_UNDISTORTED_INSIDE = 0.5


def check_range(key: str, value: float, name: str | None = None) -> float:
    """``value`` as a float when it lies in ``RANGES[key]`` (ends included); otherwise an error naming
    ``name`` (the option or file key; default ``key``), the value and the range."""
    low, high, unit = RANGES[key]
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        number = float("nan")
    if not (low <= number <= high):  # NaN fails too
        raise MgdepthError(
            f"{name or key} = {value!r} is outside the range a real camera or scene can have: "
            f"[{low:g}, {high:g}] {unit}. Check the value and its units."
        )
    return number


def check_intrinsics(K, hw: tuple[int, int] | None, where: str) -> None:
    """A 3x3 camera matrix's focal lengths and principal point within ``RANGES`` (relative to the image
    size ``hw`` = (H, W) where known); ``where`` names the source (an option, a file, a derivation)."""
    fx, fy, cx, cy = float(K[0][0]), float(K[1][1]), float(K[0][2]), float(K[1][2])
    check_range("focal_px", fx, f"{where}: fx")
    check_range("focal_px", fy, f"{where}: fy")
    if hw is None:
        return
    h, w = int(hw[0]), int(hw[1])
    check_range("image_side", h, f"{where}: image height")
    check_range("image_side", w, f"{where}: image width")
    side = max(h, w)
    check_range("focal_relative", fx / side, f"{where}: fx / {side} px (fx = {fx:g})")
    check_range("focal_relative", fy / side, f"{where}: fy / {side} px (fy = {fy:g})")
    check_range("principal_point_relative", cx / w, f"{where}: cx / width {w} (cx = {cx:g})")
    check_range("principal_point_relative", cy / h, f"{where}: cy / height {h} (cy = {cy:g})")


def check_distortion(model: str, coeffs, where: str) -> None:
    """Distortion coefficients (OpenCV order) within ``RANGES`` for their model."""
    values = [float(c) for c in coeffs]
    if model == "fisheye":
        names, keys = ("k1", "k2", "k3", "k4"), ("fisheye",) * 4
    else:
        names = ("k1", "k2", "p1", "p2", "k3")
        keys = ("radtan_radial", "radtan_radial", "radtan_tangential", "radtan_tangential", "radtan_radial")
    for name, key, value in zip(names, keys, values, strict=False):
        check_range(key, value, f"{where}: {model} {name}")


def check_timestamps(stamps, where: str, positions: list[str] | None = None,
                     interval: str = "frame_interval") -> None:  # fmt: skip
    """Each stamp (seconds, in file order) within ``RANGES['timestamp']`` and each step to the next
    within ``RANGES[interval]`` (``frame_interval``: strictly increasing; ``pose_interval``: never
    decreasing). Errors name ``where`` (the file or the derivation), the stamp's position
    (``positions[i]``, default ``line i+1``) and the values."""
    import numpy as np

    t = np.asarray(stamps, dtype=np.float64).reshape(-1)

    def at(i: int) -> str:
        return positions[i] if positions is not None else f"line {i + 1}"

    low, high, unit = RANGES["timestamp"]
    outside = np.flatnonzero(~((t >= low) & (t <= high)))  # NaN is outside too
    if outside.size:
        i = int(outside[0])
        raise MgdepthError(
            f"{where} {at(i)}: timestamp {float(t[i])!r} is outside [{low:g}, {high:g}] {unit}; "
            "time stamps must be seconds (a Unix time in milliseconds or nanoseconds? divide it)."
        )
    low, high, unit = RANGES[interval]
    steps = np.diff(t)
    wrong = np.flatnonzero(~((steps >= low) & (steps <= high)))
    if wrong.size:
        i = int(wrong[0]) + 1
        before, now = float(t[i - 1]), float(t[i])
        how = "repeats" if now == before else "is before" if now < before else f"is {now - before:g} s after"
        raise MgdepthError(
            f"{where} {at(i)}: timestamp {now!r} {how} the previous one ({before!r}); the step must lie in "
            f"[{low:g}, {high:g}] {unit} ({INTERVAL_RULES[interval]}). Use the sequence's own stamps, in "
            "seconds."
        )
