"""Property-based tests of every text (and small binary) parser: on any input they either return a value
that satisfies the parser's own contract or raise :class:`MgdepthError` -- never another exception.
Writers round-trip what they write.

Three kinds of input per parser: arbitrary text (``st.text()``), arbitrary bytes (``st.binary()``), and
near-valid files: a valid file with a few mutations (columns dropped or added, tokens replaced by
nan/inf/words/huge numbers, lines dropped, duplicated, swapped or cut). The budget is fixed
(``derandomize=True``), so CI runs the same examples every time; ``EXAMPLES`` below is the count per
test and docs/reliability.md records the total.

Round trips of the KITTI/TUM trajectory writers (mgdepth.poses) are property-tested in
tests/test_poses_io.py and are not repeated here.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mgdepth.errors import MgdepthError
from tests.fixtures_datasets import odom_projection, synthetic_cam_to_cam, synthetic_velo_to_cam

EXAMPLES = 120  # per test; the whole file stays well under a minute on the 2-core sandbox
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

# Tokens a damaged or hostile file might hold in place of a number.
JUNK = [
    "nan", "NaN", "-nan", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e308", "1e-320", "-0", "0",
    "1e200", "-1e200", "9" * 400, "0x1p3", "1_0", "١٢", "abc", "True", "null", "", "\x00", "#", ":",
    "P2:", "..", "../..", "/etc", "\\x", ",", ";", "\t", "ÿ", "{", "[", "]", "'", '"', "\ufeff", "🙂",
]


@st.composite
def mutated(draw, text: str) -> str:
    """``text`` (a valid file) with 1-4 random edits of its whitespace-separated tokens and lines."""
    lines = [line.split(" ") for line in text.splitlines()] or [[""]]
    for _ in range(draw(st.integers(1, 4))):
        op = draw(
            st.sampled_from(
                ["drop_token", "add_token", "replace_token", "drop_line", "dup_line", "swap_lines",
                 "truncate", "junk_line", "join_lines"]
            )
        )
        if not lines:
            lines = [[""]]
        i = draw(st.integers(0, len(lines) - 1))
        line = lines[i]
        j = draw(st.integers(0, max(len(line) - 1, 0)))
        if op == "drop_token" and line:
            del line[j]
        elif op == "add_token":
            line.insert(j, draw(st.sampled_from(JUNK) | st.floats(allow_nan=True).map(repr)))
        elif op == "replace_token" and line:
            line[j] = draw(st.sampled_from(JUNK) | st.floats(allow_nan=True).map(repr) | st.text(max_size=4))
        elif op == "drop_line":
            del lines[i]
        elif op == "dup_line":
            lines.insert(i, list(line))
        elif op == "swap_lines":
            k = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[k] = lines[k], lines[i]
        elif op == "truncate":
            lines = lines[: i + 1]
            lines[i] = line[: j + 1]
        elif op == "junk_line":
            lines.insert(i, draw(st.lists(st.sampled_from(JUNK), max_size=14)))
        elif op == "join_lines" and i + 1 < len(lines):
            lines[i] = line + lines.pop(i + 1)
    ending = draw(st.sampled_from(["\n", "", "\r\n", "\n\n"]))
    return "\n".join(" ".join(tokens) for tokens in lines) + ending


def file_contents(valid: str):
    """Arbitrary text, arbitrary bytes, or a mutation of ``valid`` (as str or bytes)."""
    return st.one_of(st.text(), st.binary(), mutated(valid), st.just(valid))


def write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8", newline="")
    return path


def parse_or_refuse(parser: Callable, *args):
    """The parser's result, or None when it raised MgdepthError; any other exception fails the test."""
    try:
        return parser(*args)
    except MgdepthError as err:
        assert str(err).strip(), "an MgdepthError must say what is wrong"
        return None


@pytest.fixture(scope="module")
def scratch(module_tmp) -> Path:
    return module_tmp.mktemp("fuzz")


# --------------------------------------------------------------------------- valid seed files


def _pose_rows(n: int = 4, seed: int = 0) -> np.ndarray:
    """``n`` random rigid camera-to-world poses."""
    from mgdepth.poses import quaternion_to_matrix

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(q)
        pose[:3, 3] = rng.normal(size=3) * 10
        out.append(pose)
    return np.stack(out)


def _kitti_text() -> str:
    from mgdepth.poses import format_kitti_poses

    return format_kitti_poses(_pose_rows())


def _tum_text() -> str:
    from mgdepth.poses import format_tum_trajectory

    header = "# timestamp tx ty tz qx qy qz qw\n"
    return header + format_tum_trajectory(_pose_rows(), np.arange(4) * 0.1 + 1.5)


KITTI_TEXT = _kitti_text()
TUM_TEXT = _tum_text()
CAM_TO_CAM = synthetic_cam_to_cam((64, 208))
VELO_TO_CAM = synthetic_velo_to_cam()
ODOM_CALIB = "".join(
    f"{k}: {' '.join(f'{v:.6e}' for v in odom_projection((64, 208)).reshape(-1))}\n"
    for k in ("P0", "P1", "P2", "P3", "Tr")
)
CAM_TXT = "104 0 104\n0 104 32\n0 0 1\n"
SPLIT_TXT = "s0\ns1  # comment\n\nsub/s2\n"
KITTI_SPLIT = (
    "2011_09_26/2011_09_26_drive_0002_sync 69 l\n"
    "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000005.png\n"
)
CONFIG_YAML = (
    "preset: cpu-small\nheight: 32\nwidth: 64\nlr: 0.0001\nuse_gan: false\nmask_processing: none\n"
    "use_mask: true\n"
)
CONFIG_JSON = '{"height": 64, "width": 224, "batch_size": 2, "gamma": 1e-3, "amp": "bf16"}'
CAMERA_JSON = (
    '{"extrinsic": {"pitch": 0.05}, "intrinsic": {"fx": 2262.52, "fy": 2265.3, "u0": 1096.98, "v0": 513.137}}'
)


# --------------------------------------------------------------------------- trajectories


def _check_trajectory(traj) -> None:
    assert len(traj) > 0 and np.isfinite(traj.poses).all()
    R = traj.poses[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 0.05
    assert (np.linalg.det(R) > 0).all()


@FUZZ
@given(content=file_contents(KITTI_TEXT))
@example(content="1e200 1e200 0 0 -1e200 1e200 0 0 0 0 1 0\n")  # overflows to NaN in R^T R
def test_kitti_pose_file(scratch, content):
    from mgdepth.poses import read_kitti_poses, read_trajectory

    path = write(scratch / "kitti.txt", content)
    for parser in (read_kitti_poses, read_trajectory):
        traj = parse_or_refuse(parser, path)
        if traj is not None:
            _check_trajectory(traj)


@FUZZ
@given(content=file_contents(TUM_TEXT))
def test_tum_trajectory_file(scratch, content):
    from mgdepth.poses import read_trajectory, read_tum_trajectory

    path = write(scratch / "tum.txt", content)
    for parser in (read_tum_trajectory, read_trajectory):
        traj = parse_or_refuse(parser, path)
        if traj is not None:
            _check_trajectory(traj)
            if traj.timestamps is not None:
                assert (np.diff(traj.timestamps) >= 0).all()


@FUZZ
@given(content=file_contents(KITTI_TEXT))
def test_kitti_odometry_gt_pose_file_of_the_preparer(scratch, content):
    from mgdepth.poses import read_kitti_poses  # the odometry preparer's reader (mgdepth.data.kitti)

    traj = parse_or_refuse(read_kitti_poses, write(scratch / "00.txt", content))
    if traj is not None:
        assert all(p.shape == (4, 4) and np.isfinite(p).all() for p in traj.poses)


# --------------------------------------------------------------------------- calibration


def _check_calib(calib) -> None:
    assert all(isinstance(k, str) and v.dtype == np.float64 and v.ndim == 1 for k, v in calib.items())
    assert all(np.isfinite(v).all() for v in calib.values())


@FUZZ
@given(content=file_contents(CAM_TO_CAM))
def test_calib_cam_to_cam(scratch, content):
    from mgdepth.data.calib import raw_camera_intrinsics, read_calib_file, read_raw_velo_to_image

    folder = scratch / "raw_date"
    folder.mkdir(exist_ok=True)
    write(folder / "calib_velo_to_cam.txt", VELO_TO_CAM)
    path = write(folder / "calib_cam_to_cam.txt", content)
    calib = parse_or_refuse(read_calib_file, path)
    if calib is not None:
        _check_calib(calib)
    found = parse_or_refuse(raw_camera_intrinsics, folder, 2)
    if found is not None:
        K, (h, w) = found
        assert K[0, 0] > 0 and K[1, 1] > 0 and h >= 1 and w >= 1
    projection = parse_or_refuse(read_raw_velo_to_image, folder, 3)
    if projection is not None:
        assert projection.matrix().shape == (3, 4) and np.isfinite(projection.matrix()).all()


@FUZZ
@given(content=file_contents(VELO_TO_CAM))
def test_calib_velo_to_cam(scratch, content):
    from mgdepth.data.calib import read_calib_file, read_raw_velo_to_image

    folder = scratch / "raw_date_velo"
    folder.mkdir(exist_ok=True)
    write(folder / "calib_cam_to_cam.txt", CAM_TO_CAM)
    path = write(folder / "calib_velo_to_cam.txt", content)
    calib = parse_or_refuse(read_calib_file, path)
    if calib is not None:
        _check_calib(calib)
    projection = parse_or_refuse(read_raw_velo_to_image, folder, 2)
    if projection is not None:
        assert np.isfinite(projection.velo_to_cam).all()


@FUZZ
@given(content=file_contents(ODOM_CALIB))
def test_odometry_calib_txt(scratch, content):
    from mgdepth.data.calib import odometry_intrinsics, read_calib_file

    path = write(scratch / "calib.txt", content)
    calib = parse_or_refuse(read_calib_file, path)
    if calib is not None:
        _check_calib(calib)
    K = parse_or_refuse(odometry_intrinsics, path, "P2")
    if K is not None:
        assert K.shape == (3, 3) and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])


# --------------------------------------------------------------------------- prepared format


@FUZZ
@given(content=file_contents(CAM_TXT) | mutated("P2: " + ODOM_CALIB.splitlines()[2].split(":", 1)[1]))
def test_cam_txt(scratch, content):
    from mgdepth.camera.cam_txt import read_intrinsics

    K = parse_or_refuse(read_intrinsics, write(scratch / "cam.txt", content))
    if K is not None:
        assert K.shape == (3, 3) and np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0
        assert np.allclose(K[2], [0, 0, 1], atol=1e-6)


@FUZZ
@given(content=file_contents(KITTI_TEXT), expected=st.sampled_from([None, 4]))
def test_prepared_poses_txt(scratch, content, expected):
    from mgdepth.poses import read_poses

    poses = parse_or_refuse(read_poses, write(scratch / "poses.txt", content), expected)
    if poses is not None:
        assert poses.ndim == 3 and poses.shape[1:] == (4, 4) and np.isfinite(poses).all()
        assert expected is None or len(poses) == expected


SPLIT_NAMES = ["s0", "s1", "sub/s2", "../outside", "/etc", "s0/../../outside", "link_out", "sub/../s1",
               "missing", "s0/", "./s1", "s1\x00", "~", "C:\\x", "\\\\server\\share"]


@pytest.fixture(scope="module")
def split_root(module_tmp) -> Path:
    """A dataset root with scenes s0, s1, sub/s2, a folder beside it and a symlink pointing there."""
    base = module_tmp.mktemp("split")
    root = base / "root"
    for name in ("s0", "s1", "sub/s2"):
        (root / name).mkdir(parents=True)
    (base / "outside").mkdir()
    (root / "link_out").symlink_to(base / "outside")
    return root


def _inside(root: Path, path: Path) -> bool:
    root = root.resolve()
    return path == root or root in path.parents


@FUZZ
@given(
    content=file_contents(SPLIT_TXT)
    | st.lists(st.sampled_from(SPLIT_NAMES), max_size=6).map(lambda names: "\n".join(names) + "\n")
)
def test_split_list_of_a_prepared_dataset(split_root, content):
    from mgdepth.data.prepared import read_split

    write(split_root / "train.txt", content)
    scenes = parse_or_refuse(read_split, split_root, "train")
    if scenes is not None:
        assert len(set(scenes)) == len(scenes)
        for scene in scenes:
            resolved = (split_root / scene).resolve()
            assert _inside(split_root, resolved) and resolved.is_dir(), scene


@FUZZ
@given(
    content=file_contents(KITTI_SPLIT)
    | st.lists(
        st.tuples(st.sampled_from(SPLIT_NAMES + ["2011_09_26/x"]), st.sampled_from(["5", "-1", "x", "0005"]),
                  st.sampled_from(["l", "r", "c"])),
        max_size=4,
    ).map(lambda rows: "".join(" ".join(r) + "\n" for r in rows)),
    with_root=st.booleans(),
)
def test_kitti_split_list(split_root, content, with_root):
    from mgdepth.data.kitti import read_split_list

    path = write(split_root.parent / "split.txt", content)
    entries = parse_or_refuse(read_split_list, path, split_root if with_root else None)
    if entries is not None:
        assert entries and all(e.side in ("l", "r") and e.frame >= 0 for e in entries)
        for e in entries:
            if with_root:
                assert _inside(split_root, (split_root / e.folder).resolve()), e
            else:
                assert not os.path.isabs(e.folder) and ".." not in Path(e.folder).parts, e


# --------------------------------------------------------------------------- configs


def _check_config(cfg) -> None:
    from mgdepth.config import Config

    assert isinstance(cfg, Config)
    cfg.validate()
    assert all(math.isfinite(v) for v in cfg.to_dict().values() if isinstance(v, float))


@FUZZ
@given(content=file_contents(CONFIG_YAML), suffix=st.sampled_from([".yaml", ".yml"]))
@example(content="lr: 2001-13-01\n", suffix=".yaml")  # a YAML date the loader cannot build
@example(content="lr: .inf\n", suffix=".yaml")
def test_yaml_config_file(scratch, content, suffix):
    from mgdepth.config import load_config_file

    cfg = parse_or_refuse(load_config_file, write(scratch / f"config{suffix}", content))
    if cfg is not None:
        _check_config(cfg)


@FUZZ
@given(content=file_contents(CONFIG_JSON))
@example(content='{"lr": Infinity}')
@example(content="[" * 3000 + "]" * 3000)
def test_json_config_file(scratch, content):
    from mgdepth.config import load_config_file

    cfg = parse_or_refuse(load_config_file, write(scratch / "config.json", content))
    if cfg is not None:
        _check_config(cfg)


CONFIG_KEYS = ["lr", "height", "width", "batch_size", "use_gan", "amp", "gamma", "theta", "preset",
               "num_scales", "mask_processing", "epochs", "", " lr", "LR", "batch-size"]


@FUZZ
@given(
    overrides=st.lists(
        st.one_of(
            st.text(max_size=20),
            st.tuples(st.sampled_from(CONFIG_KEYS), st.sampled_from(JUNK) | st.text(max_size=8)).map(
                "=".join
            ),
        ),
        max_size=5,
    ),
    spec=st.sampled_from([None, "cpu-small", "bmp", "basic", "nope"]),
)
def test_config_overrides(overrides, spec):
    from mgdepth.config import resolve_config

    cfg = parse_or_refuse(resolve_config, spec, overrides)
    if cfg is not None:
        _check_config(cfg)


# --------------------------------------------------------------------------- Cityscapes


@FUZZ
@given(
    content=file_contents(CAMERA_JSON)
    | st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.sampled_from(
            ["intrinsic", "fx", "fy", "u0", "v0", "x"]), inner, max_size=5),
        max_leaves=12,
    ).map(lambda obj: __import__("json").dumps(obj))
)
# An integer too large for a float (OverflowError, not ValueError).
@example(content='{"intrinsic": {"fx": 1' + "0" * 400 + ', "fy": 1, "u0": 1, "v0": 1}}')
def test_cityscapes_camera_json(scratch, content):
    from mgdepth.data.cityscapes import read_camera_json

    K = parse_or_refuse(read_camera_json, write(scratch / "camera.json", content))
    if K is not None:
        assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0


# --------------------------------------------------------------------------- binary files


def _valid_npz(scratch: Path) -> bytes:
    from mgdepth.data.kitti import save_gt_depths_npz

    path = scratch / "valid_gt.npz"
    save_gt_depths_npz(path, [np.ones((4, 6), np.float32), np.zeros((3, 5), np.float32)])
    return path.read_bytes()


@st.composite
def damaged_bytes(draw, data: bytes) -> bytes:
    """``data`` cut short or with a few bytes flipped."""
    out = bytearray(data[: draw(st.integers(0, len(data)))] if draw(st.booleans()) else data)
    for _ in range(draw(st.integers(0, 4))):
        if out:
            i = draw(st.integers(0, len(out) - 1))
            out[i] ^= draw(st.integers(1, 255))
    return bytes(out)


@FUZZ
@given(data=st.data())
def test_gt_depth_and_prediction_npz(scratch, data):
    from mgdepth.data.kitti import load_gt_depths_npz
    from mgdepth.evaluation.predictions import PredictionFile

    valid = _valid_npz(scratch)
    content = data.draw(st.binary() | damaged_bytes(valid))
    path = write(scratch / "gt.npz", content)
    maps = parse_or_refuse(load_gt_depths_npz, path)
    if maps is not None:
        assert all(isinstance(m, np.ndarray) and m.dtype.kind == "f" for m in maps)
    preds = parse_or_refuse(PredictionFile, path)
    if preds is not None:
        assert len(preds.names) == len(preds)


# --------------------------------------------------------------------------- writers round-trip


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@FUZZ
@given(
    fx=st.floats(1e-3, 1e5), fy=st.floats(1e-3, 1e5), cx=finite, cy=finite, skew=st.floats(-10, 10)
)
def test_intrinsics_round_trip(scratch, fx, fy, cx, cy, skew):
    from mgdepth.camera.cam_txt import read_intrinsics
    from mgdepth.data.prepared_format import format_intrinsics

    K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    back = read_intrinsics(write(scratch / "cam_rt.txt", format_intrinsics(K)))
    np.testing.assert_allclose(back, K, rtol=1e-7, atol=1e-7 * (1 + np.abs(K)).max())


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), scale=st.sampled_from([1e-3, 1.0, 1e3]))
def test_prepared_poses_round_trip(scratch, seed, n, scale):
    from mgdepth.poses import format_kitti_poses, read_poses

    poses = _pose_rows(n, seed)
    poses[:, :3, 3] *= scale
    back = read_poses(write(scratch / "poses_rt.txt", format_kitti_poses(poses)), expected=n)
    np.testing.assert_allclose(back, poses, rtol=1e-8, atol=1e-8 * scale)


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 5))
def test_kitti_pose_writer_round_trips_through_the_preparers_reader(scratch, seed, n):
    from mgdepth.poses import read_kitti_poses, write_kitti_poses

    poses = _pose_rows(n, seed)
    write_kitti_poses(scratch / "gt_rt.txt", poses)
    assert np.array_equal(read_kitti_poses(scratch / "gt_rt.txt").poses, poses)  # bit-exact


@FUZZ
@given(
    maps=st.lists(
        st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(0, 2**32 - 1)), min_size=1, max_size=4
    )
)
def test_gt_depth_npz_round_trip(scratch, maps):
    from mgdepth.data.kitti import load_gt_depths_npz, save_gt_depths_npz

    depths = [
        np.random.default_rng(s).uniform(0, 80, size=(h, w)).astype(np.float32) for h, w, s in maps
    ]
    assert save_gt_depths_npz(scratch / "gt_rt.npz", depths) == len(depths)
    back = load_gt_depths_npz(scratch / "gt_rt.npz")
    assert len(back) == len(depths) and all(np.array_equal(a, b) for a, b in zip(back, depths, strict=True))


# --------------------------------------------------------------------------- path-level cases
#
# Outputs aliasing inputs, non-regular files, run-folder locks and damaged resumes, each checked against
# a re-derivation written here (os.path.realpath and string prefixes, hashlib), not the project's code.

# Paths inside a small tree, spelt with '.', '..', trailing slashes and symlinks (l_dir -> a, l_file ->
# a/f, l_up -> ..).
TREE_PATHS = [
    ".", "a", "a/", "./a", "a/b", "a/b/..", "a/f", "a/b/g", "a/./f", "l_dir", "l_dir/b", "l_dir/f", "l_file",
    "a/new", "a/b/new.json", "new", "l_dir/new", "l_up/a", "a/b/../../a/f", "c", "c/x",
]


@pytest.fixture(scope="module")
def tree(module_tmp) -> Path:
    root = module_tmp.mktemp("tree")
    (root / "a" / "b").mkdir(parents=True)
    (root / "c").mkdir()
    for name in ("a/f", "a/b/g", "c/x"):
        (root / name).write_text("x")
    (root / "l_dir").symlink_to(root / "a")
    (root / "l_file").symlink_to(root / "a" / "f")
    (root / "a" / "l_up").symlink_to(root)
    (root / "l_up").symlink_to(root / "a" / "l_up")
    return root


def _expected_clash(out: str, source: str, folder_output: bool) -> bool:
    real_out, real_in = os.path.realpath(out), os.path.realpath(source)
    inside = real_out == real_in or real_out.startswith(real_in.rstrip(os.sep) + os.sep)
    contains = real_in.startswith(real_out.rstrip(os.sep) + os.sep)
    same = os.path.exists(out) and os.path.exists(source) and os.path.samefile(out, source)
    return inside or same or (folder_output and contains)


@FUZZ
@given(
    out=st.sampled_from(TREE_PATHS), sources=st.lists(st.sampled_from(TREE_PATHS), min_size=1, max_size=3),
    folder_output=st.booleans(),
)
def test_outputs_aliasing_inputs_are_refused_exactly(tree, out, sources, folder_output):
    from mgdepth.safe_paths import refuse_aliasing

    inputs = {f"IN{i}": tree / s for i, s in enumerate(sources)}
    expected = any(_expected_clash(str(tree / out), str(tree / s), folder_output) for s in sources)
    try:
        refuse_aliasing("cmd", inputs, {"--out": tree / out}, ("--out",) if folder_output else ())
        refused = False
    except MgdepthError as err:
        assert "--out" in str(err) and "input" in str(err)
        refused = True
    assert refused == expected, (out, sources, folder_output)


def _alarm(signum, frame):
    raise TimeoutError("blocked on a non-regular file")


@FUZZ
@given(
    kind=st.sampled_from(["regular", "fifo", "folder", "link-regular", "link-fifo", "dev-null", "dev-zero",
                          "missing", "dangling", "loop"]),
    data=st.binary(max_size=64), cap=st.integers(0, 80),
)
def test_only_regular_files_are_read_and_never_block(scratch, kind, data, cap):
    import shutil
    import signal

    from mgdepth.safe_paths import read_regular_bytes

    base = scratch / "kinds"
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir()
    path = base / "f"
    if kind in ("regular", "link-regular"):
        (base / "real").write_bytes(data)
    if kind == "regular":
        path = base / "real"
    elif kind == "link-regular":
        path.symlink_to(base / "real")
    elif kind in ("fifo", "link-fifo"):
        os.mkfifo(base / "pipe")
        path = base / "pipe" if kind == "fifo" else path
        if kind == "link-fifo":
            path.symlink_to(base / "pipe")
    elif kind == "folder":
        path.mkdir()
    elif kind in ("dev-null", "dev-zero"):
        path.symlink_to("/dev/" + kind.split("-")[1])
    elif kind == "dangling":
        path.symlink_to(base / "nothing")
    elif kind == "loop":
        path.symlink_to(path)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(20)
    try:
        got = read_regular_bytes(path, "file", max_bytes=cap)
        outcome = "bytes"
    except MgdepthError:
        got, outcome = None, "refused"
    except FileNotFoundError:
        got, outcome = None, "missing"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    if kind in ("regular", "link-regular"):
        assert (outcome, got) == (("bytes", data) if len(data) <= cap else ("refused", None))
    elif kind in ("missing", "dangling"):
        assert outcome == "missing"
    else:
        assert outcome == "refused", kind


@FUZZ
@given(ops=st.lists(st.tuples(st.integers(0, 2), st.booleans()), max_size=12))
def test_run_folder_lock_has_at_most_one_holder(scratch, ops):
    import contextlib
    import shutil

    from mgdepth.run_lock import run_folder_lock

    run = scratch / "locked-run"
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir()
    holders: dict[int, contextlib.ExitStack] = {}
    for who, acquire in ops:
        if acquire:
            stack = contextlib.ExitStack()
            try:
                stack.enter_context(run_folder_lock(run, f"holder {who}"))
                got = True
            except MgdepthError as err:
                assert "in use" in str(err)
                got = False
            assert got == (not holders), (who, sorted(holders))  # free -> taken; held (by anyone) -> refused
            if got:
                holders[who] = stack
        elif who in holders:
            holders.pop(who).close()
        assert (run / ".lock").exists() == bool(holders)
    for stack in holders.values():
        stack.close()
    assert not (run / ".lock").exists() and run.is_dir()


@FUZZ
@given(
    damage=st.sampled_from(["none", "truncate", "flip", "delete", "extra-byte", "manifest-junk",
                            "manifest-1e999", "manifest-escape", "manifest-deleted", "link"]),
    target=st.sampled_from(["model.safetensors", "training_state.pt"]),
    position=st.integers(0, 10**6), payload=st.binary(min_size=1, max_size=300),
)
def test_a_damaged_last_is_resumed_only_when_intact(scratch, damage, target, position, payload):
    import hashlib
    import json
    import shutil

    from mgdepth.checkpoint import resume_point

    parent = scratch / "resume" / "checkpoints"
    shutil.rmtree(parent.parent, ignore_errors=True)
    last = parent / "last"
    last.mkdir(parents=True)
    files = {"model.safetensors": payload, "training_state.pt": payload[::-1] + b"state"}
    for name, content in files.items():
        (last / name).write_bytes(content)
    manifest = {"format": "mgdepth-checkpoint", "version": 1, "step": 3, "epoch": 0, "files": {
        n: {"bytes": len(c), "sha256": hashlib.sha256(c).hexdigest()} for n, c in files.items()}}
    text = json.dumps(manifest)
    victim = last / target
    if damage == "truncate":
        victim.write_bytes(files[target][: position % len(files[target])])
    elif damage == "flip":
        content = bytearray(files[target])
        content[position % len(content)] ^= 1 + position % 255
        victim.write_bytes(bytes(content))
    elif damage == "delete":
        victim.unlink()
    elif damage == "extra-byte":
        victim.write_bytes(files[target] + b"\0")
    elif damage == "manifest-junk":
        text = text[: position % len(text)]
    elif damage == "manifest-1e999":
        text = text.replace(f'"bytes": {len(files[target])}', '"bytes": 1e999')
    elif damage == "manifest-escape":
        text = text.replace(f'"{target}"', '"../../escape"')
    elif damage == "link":
        (scratch / "resume" / "elsewhere").write_bytes(files[target])
        victim.unlink()
        victim.symlink_to(scratch / "resume" / "elsewhere")
    if damage != "manifest-deleted":
        (last / "manifest.json").write_text(text)
    before = {p: p.read_bytes() for p in last.iterdir() if p.is_file()}
    intact = damage == "none"
    try:
        got = resume_point(parent)
    except MgdepthError as err:
        assert str(last) in str(err) and "not restarted" in str(err)
        got = None
    assert (got == last) == intact, damage
    assert {p: p.read_bytes() for p in last.iterdir() if p.is_file()} == before  # nothing changed
