"""Path-level rows of class ``silent`` for issue 36's class 3 (docs/reliability.md): finite values no
real camera or scene can have (mgdepth.limits.RANGES) are refused naming the value, the key or option
and the range, checked after every derivation (rescaling to the frames', the network's size; the
undistortion map), instead of a black frame or an all-Inf "metric" result with exit 0. Each row runs
through the real CLI (tests.reliability.common.run_row); the property test draws values at and beyond
the edges of every range of the table."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgdepth.errors import MgdepthError
from mgdepth.limits import RANGES, check_distortion, check_intrinsics, check_range
from tests.reliability.common import Scenario, class_test, frames_folder, row

HW = (40, 80)  # frames_folder's frames


def _list(values: list[float]) -> str:
    return ", ".join(f"{v:.6e}" for v in values)  # YAML 1.1 floats need the dot: 1e300 is a string


def _calibration(tmp: Path, K: list[float], dist: list[float], size=(80, 40), model: str = "") -> Path:
    path = tmp / "calib.yaml"
    lines = [
        f"image_width: {size[0]}",
        f"image_height: {size[1]}",
        f"camera_matrix: {{rows: 3, cols: 3, data: [{_list(K)}]}}",
        f"distortion_coefficients: {{rows: 1, cols: {len(dist)}, data: [{_list(dist)}]}}",
    ]
    if model:
        lines.append(f"distortion_model: {model}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _depth(tmp: Path, shared: dict, *extra: str) -> tuple[list[str], Path]:
    out = tmp / "pred"
    argv = [
        "predict-depth", str(frames_folder(tmp)), "--checkpoint", str(shared["run"]), "--out", str(out),
        "--no-progress", *extra,
    ]  # fmt: skip
    return argv, out


K_GOOD = [50.0, 0.0, 39.5, 0.0, 50.0, 19.5, 0.0, 0.0, 1.0]


@row("predict-depth", "--calibration with radial distortion k1 = 1e300 (the report's reproduction)",
     "exit 2, names k1, the value and the range; no depth written (was a black frame, exit 0)",
     klass="silent")
def row_range_distortion_1e300(tmp, shared):
    calib = _calibration(tmp, K_GOOD, [1e300, 0.0, 0.0, 0.0, 0.0])
    argv, out = _depth(tmp, shared, "--calibration", str(calib), "--camera-height", "1.65")
    return Scenario(argv, mentions=["k1", "1e+300", "[-1000, 1000]"], protected=[calib], absent=[out])


@row("predict-depth", "--calibration fisheye k2 = -500 (beyond the fisheye range)",
     "exit 2, names fisheye k2 and the range", klass="silent")
def row_range_fisheye_coefficient(tmp, shared):
    calib = _calibration(tmp, K_GOOD, [0.1, -500.0, 0.0, 0.0], model="fisheye")
    argv, out = _depth(tmp, shared, "--calibration", str(calib), "--pointcloud", str(tmp / "c.ply"))
    return Scenario(argv, mentions=["fisheye k2", "-500", "[-100, 100]"], absent=[out])


@row("predict-depth", "--calibration k1 = 900, in range but the undistortion map points outside the image",
     "exit 2, names the distortion and the share of the frame outside (was a mostly black frame)",
     klass="silent")
def row_range_degenerate_undistortion(tmp, shared):
    calib = _calibration(tmp, K_GOOD, [900.0, 0.0, 0.0, 0.0, 0.0])
    argv, out = _depth(tmp, shared, "--calibration", str(calib), "--camera-height", "1.65")
    return Scenario(argv, mentions=[str(calib), "radtan distortion 900", "outside the image"], absent=[out])


@row("predict-depth", "--camera-height 1e308 (the report's reproduction)",
     "exit 2, names --camera-height, the value and [0.05, 1000] m (was all-Inf depth, all-65535 PNG)",
     klass="silent")
def row_range_camera_height_1e308(tmp, shared):
    argv, out = _depth(tmp, shared, "--camera-height", "1e308", "--hfov", "60")
    return Scenario(argv, mentions=["--camera-height", "1e+308", "[0.05, 1000]"], absent=[out])


@row("predict-trajectory", "--camera-height 0.001 (millimetres for metres)",
     "exit 2, names --camera-height and the range", klass="silent")
def row_range_trajectory_camera_height(tmp, shared):
    argv = [
        "predict-trajectory", str(frames_folder(tmp)), "--checkpoint", str(shared["run"]),
        "--camera-height", "0.001", "--hfov", "60", "--out", str(tmp / "t.txt"), "--no-progress",
    ]  # fmt: skip
    return Scenario(argv, mentions=["--camera-height", "0.001", "[0.05, 1000]"], absent=[tmp / "t.txt"])


@row("predict-depth", "--camera-pitch 75 (beyond what a road-plane fit can see)",
     "exit 2, names --camera-pitch and [-60, 60] degrees", klass="silent")
def row_range_camera_pitch(tmp, shared):
    argv, out = _depth(tmp, shared, "--camera-height", "1.65", "--hfov", "60", "--camera-pitch", "75")
    return Scenario(argv, mentions=["--camera-pitch", "75", "[-60, 60]"], absent=[out])


@row("predict-depth", "--calibration for 100000x50000 px with fx = 0.002: rescaled to the 80x40 frames, "
     "fx = 1.6e-06 (the report's 'rescaled focal length')",
     "exit 2, names the rescaling, fx and the range (was refused for another reason)", klass="silent")
def row_range_rescaled_focal(tmp, shared):
    calib = _calibration(tmp, [0.002, 0.0, 49999.5, 0.0, 0.002, 24999.5, 0.0, 0.0, 1.0], [0.0] * 5,
                         size=(100000, 50000))
    argv, out = _depth(tmp, shared, "--calibration", str(calib), "--camera-height", "1.65")
    return Scenario(argv, mentions=["rescaled from 100000x50000 to 80x40", "fx", "[0.001, 1e+06]"],
                    absent=[out])


@row("predict-depth", "--intrinsics 50 50 5000 20: the principal point 60 image widths off the frame",
     "exit 2, names cx and the range", klass="silent")
def row_range_principal_point(tmp, shared):
    argv, out = _depth(tmp, shared, "--intrinsics", "50", "50", "5000", "20", "--camera-height", "1.65")
    return Scenario(argv, mentions=["cx", "5000", "[-1, 2]"], absent=[out])


@row("predict-depth", "--intrinsics 5e7 5e7 39.5 19.5: a focal length above 1e6 px",
     "exit 2, names fx and the range", klass="silent")
def row_range_focal_too_long(tmp, shared):
    argv, out = _depth(tmp, shared, "--intrinsics", "5e7", "5e7", "39.5", "19.5", "--pointcloud",
                       str(tmp / "c.ply"))
    return Scenario(argv, mentions=["fx", "5e+07", "1e+06"], absent=[out, tmp / "c.ply"])


@row("predict-depth", "--calibration with realistic wide-angle distortion (k1 -0.4, k2 0.2, k3 -0.05)",
     "works: metric depth written", klass="silent")
def row_range_real_distortion_works(tmp, shared):
    calib = _calibration(tmp, K_GOOD, [-0.4, 0.2, 0.001, -0.001, -0.05])
    argv, out = _depth(tmp, shared, "--calibration", str(calib), "--hfov", "60")
    argv = [a for a in argv if a not in ("--hfov", "60")] + ["--pointcloud", str(tmp / "c.ply")]

    def check(stdout, stderr):
        assert len(list(tmp.glob("c_*.ply"))) == 4, stdout

    return Scenario(argv, code=0, check=check, protected=[calib])


test_no_silent_wrong_results = class_test("silent", __name__)


# --------------------------------------------------------------------------- the table's check function

KEYS = sorted(RANGES)


def _beyond(edge: float, outward: float) -> float:
    """A value just beyond ``edge`` (towards ``outward`` = -1 or +1), and never equal to it."""
    step = max(abs(edge) * 1e-9, 1e-12)
    return edge + outward * step


@settings(max_examples=300, deadline=None)
@given(
    key=st.sampled_from(KEYS),
    where=st.sampled_from(["at-low", "at-high", "inside", "below", "above", "far-below", "far-above",
                           "nan", "inf", "-inf"]),
    t=st.floats(0.0, 1.0),
    far=st.floats(1.0, 1e300),
)
def test_check_range_accepts_the_edges_and_refuses_beyond(key, where, t, far):
    low, high, unit = RANGES[key]
    value = {
        "at-low": low,
        "at-high": high,
        "inside": low + t * (high - low),
        "below": _beyond(low, -1),
        "above": _beyond(high, +1),
        "far-below": low - far,
        "far-above": high + far,
        "nan": math.nan,
        "inf": math.inf,
        "-inf": -math.inf,
    }[where]
    if where in ("at-low", "at-high", "inside"):
        assert check_range(key, value, "--opt") == pytest.approx(value)
        return
    with pytest.raises(MgdepthError) as err:
        check_range(key, value, "--opt")
    text = str(err.value)
    assert "--opt" in text and f"[{low:g}, {high:g}] {unit}" in text and repr(value) in text


@settings(max_examples=200, deadline=None)
@given(
    f=st.floats(1e-6, 1e9, allow_nan=False),
    h=st.integers(1, 5000),
    w=st.integers(1, 5000),
    cx_rel=st.floats(-3.0, 4.0),
    coeff=st.floats(-1e5, 1e5, allow_nan=False),
    fisheye=st.booleans(),
)
def test_intrinsics_and_distortion_are_refused_exactly_outside_the_table(f, h, w, cx_rel, coeff, fisheye):
    """The compound checks agree with the table, value by value."""
    K = [[f, 0.0, cx_rel * w], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]]
    fl, fh, _ = RANGES["focal_px"]
    rl, rh, _ = RANGES["focal_relative"]
    pl, ph, _ = RANGES["principal_point_relative"]
    ok = fl <= f <= fh and rl <= f / max(h, w) <= rh and pl <= cx_rel * w / w <= ph
    ok = ok and pl <= ((h - 1) / 2) / h <= ph
    if ok:
        check_intrinsics(K, (h, w), "calib")
    else:
        with pytest.raises(MgdepthError, match="calib: (fx|fy|cx)"):
            check_intrinsics(K, (h, w), "calib")
    model = "fisheye" if fisheye else "radtan"
    key = "fisheye" if fisheye else "radtan_radial"
    low, high, _ = RANGES[key]
    coeffs = [coeff, 0.0, 0.0, 0.0] + ([] if fisheye else [0.0])
    if low <= coeff <= high:
        check_distortion(model, coeffs, "calib")
    else:
        with pytest.raises(MgdepthError, match=f"calib: {model} k1"):
            check_distortion(model, coeffs, "calib")
