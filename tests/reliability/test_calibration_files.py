"""Path-level rows of the calibration files (``--calibration`` of predict-depth, predict-trajectory and
``prepare video``; ``--colmap``) and of the config files' keys (docs/reliability.md, "Paths between files
and commands"): they are read through ``safe_paths`` (regular file, size cap), YAML without aliases,
anchors or duplicate keys, JSON without duplicate keys or non-finite numbers, and every value is checked
(finite numbers of sane size, integers where integers belong, shapes). Each row runs through the real CLI
(tests.reliability.common.run_row) with an alarm, so a blocking read fails the row instead of the suite."""

from __future__ import annotations

from pathlib import Path

from tests.reliability.common import (
    Scenario,
    _dev_zero_link,
    _fifo,
    class_test,
    frames_folder,
    row,
    train_args,
)

K_YAML = "camera_matrix: {rows: 3, cols: 3, data: [50, 0, 39.5, 0, 50, 19.5, 0, 0, 1]}\n"
K_JSON = '"K": [[50, 0, 39.5], [0, 50, 19.5], [0, 0, 1]]'
OPENCV_YAML = """%YAML:1.0
---
image_width: 80
image_height: 40
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 50., 0., 39.5, 0., 50., 19.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.01, 0., 0., 0., 0. ]
"""
COLMAP_GOOD = "# Camera list with one line of data per camera:\n1 PINHOLE 80 40 50 50 40 20\n"
ALARM = 20  # seconds: each row answers in about one; the FIFO and /dev/zero rows blocked forever before


def _video(tmp: Path, option: str, path: Path) -> list[str]:
    return [
        "prepare", "video", str(frames_folder(tmp)), option, str(path), "--out", str(tmp / "prep"),
        "--height", "32", "--width", "64", "--static-threshold", "0", "--no-progress",
    ]  # fmt: skip


def _predict_depth(tmp: Path, shared: dict, option: str, path: Path) -> list[str]:
    return [
        "predict-depth", str(frames_folder(tmp)), "--checkpoint", str(shared["run"]), option, str(path),
        "--out", str(tmp / "pred"), "--no-progress",
    ]  # fmt: skip


def _predict_trajectory(tmp: Path, shared: dict, option: str, path: Path) -> list[str]:
    return [
        "predict-trajectory", str(frames_folder(tmp)), "--checkpoint", str(shared["run"]), option, str(path),
        "--refine-steps", "1", "--out", str(tmp / "t.txt"), "--no-progress",
    ]  # fmt: skip


def _file(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


def _calibration_row(tmp: Path, name: str, text: str, *mentions: str, option="--calibration") -> Scenario:
    """``prepare video --calibration FILE`` (or ``--colmap``) with ``text`` as the file: exit 2 at once,
    naming the file and what the row says, nothing written, the file unchanged."""
    path = _file(tmp, name, text)
    return Scenario(
        _video(tmp, option, path),
        mentions=[str(path), *mentions],
        protected=[path],
        absent=[tmp / "prep"],
        alarm=ALARM,
    )


# --------------------------------------------------------------------------- non-regular


@row("prepare video", "--calibration a FIFO", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_calibration_video_fifo(tmp, shared):
    fifo = _fifo(tmp / "calib.yaml")
    return Scenario(_video(tmp, "--calibration", fifo), mentions=[str(fifo), "FIFO"], alarm=ALARM,
                    absent=[tmp / "prep"])


@row("predict-depth", "--calibration a FIFO", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_calibration_predict_depth_fifo(tmp, shared):
    fifo = _fifo(tmp / "calib.json")
    return Scenario(_predict_depth(tmp, shared, "--calibration", fifo), mentions=[str(fifo), "FIFO"],
                    alarm=ALARM, absent=[tmp / "pred"])


@row("predict-trajectory", "--calibration a symlink to /dev/zero", "exit 2 at once, 'character device'",
     klass="non-regular")
def row_calibration_predict_trajectory_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "calib.yaml")
    return Scenario(_predict_trajectory(tmp, shared, "--calibration", link),
                    mentions=[str(link), "character device"], alarm=ALARM, absent=[tmp / "t.txt"])


@row("prepare video", "--calibration a symlink to /dev/zero", "exit 2 at once, 'character device'",
     klass="non-regular")
def row_calibration_video_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "calib.yaml")
    return Scenario(_video(tmp, "--calibration", link), mentions=[str(link), "character device"],
                    alarm=ALARM, absent=[tmp / "prep"])


@row("predict-depth", "--colmap a FIFO", "exit 2 at once, 'FIFO'", klass="non-regular")
def row_colmap_predict_depth_fifo(tmp, shared):
    fifo = _fifo(tmp / "cameras.txt")
    return Scenario(_predict_depth(tmp, shared, "--colmap", fifo), mentions=[str(fifo), "FIFO"],
                    alarm=ALARM, absent=[tmp / "pred"])


@row("prepare video", "--colmap a symlink to /dev/zero", "exit 2 at once, 'character device'",
     klass="non-regular")
def row_colmap_video_dev_zero(tmp, shared):
    link = _dev_zero_link(tmp / "cameras.txt")
    return Scenario(_video(tmp, "--colmap", link), mentions=[str(link), "character device"], alarm=ALARM,
                    absent=[tmp / "prep"])


@row("prepare video", "--calibration a folder", "exit 2, 'folder'", klass="non-regular")
def row_calibration_video_folder(tmp, shared):
    folder = tmp / "calib.yaml"
    folder.mkdir()
    return Scenario(_video(tmp, "--calibration", folder), mentions=[str(folder), "folder"], alarm=ALARM,
                    absent=[tmp / "prep"])


# --------------------------------------------------------------------------- bounded


@row("prepare video", "--calibration whose distortion is a YAML alias bomb (10**9 values)",
     "exit 2 within seconds, 'anchors'; nothing expanded", klass="bounded")
def row_calibration_alias_bomb(tmp, shared):
    # 26 s and 1.9 GB before: np.asarray expanded the 10**9 shared leaves.
    levels = ["&a0 [" + ", ".join(["0.1"] * 10) + "]"]
    levels += [f"&a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    text = K_YAML + "distortion_coefficients: [" + ", ".join(levels) + "]\n"
    return _calibration_row(tmp, "bomb.yaml", text, "anchors")


@row("predict-depth", "--calibration a 2 MB file (above the 1 MiB cap of calibration files)",
     "exit 2, names the limit", klass="bounded")
def row_calibration_predict_depth_too_big(tmp, shared):
    path = _file(tmp, "calib.yaml", K_YAML + "# " + "x" * 2_000_000 + "\n")
    return Scenario(_predict_depth(tmp, shared, "--calibration", path), mentions=[str(path), "limit"],
                    alarm=ALARM, absent=[tmp / "pred"])


@row("prepare video", "--calibration a 1 GB sparse file", "exit 2 at once, names the limit",
     klass="bounded")
def row_calibration_sparse_gigabyte(tmp, shared):
    path = tmp / "calib.json"
    with open(path, "wb") as f:
        f.truncate(1 << 30)
    return Scenario(_video(tmp, "--calibration", path), mentions=[str(path), "limit"], alarm=ALARM,
                    absent=[tmp / "prep"])


# --------------------------------------------------------------------------- clear-errors


@row("prepare video", "--calibration with a 400-digit image_width", "exit 2, names image_width",
     klass="clear-errors")
def row_calibration_huge_integer(tmp, shared):
    return _calibration_row(tmp, "calib.yaml", K_YAML + f"image_width: {'9' * 400}\nimage_height: 40\n",
                            "image_width", "integer")


@row("prepare video", "--calibration with camera_matrix rows: 1e999 (YAML: a string)",
     "exit 2, names 'rows' and 'integer'", klass="clear-errors")
def row_calibration_rows_1e999_yaml(tmp, shared):
    text = "camera_matrix: {rows: 1e999, cols: 3, data: [50, 0, 39.5, 0, 50, 19.5, 0, 0, 1]}\n"
    return _calibration_row(tmp, "calib.yaml", text, "'rows'", "integer")


@row("prepare video", "--calibration JSON with camera_matrix rows: 1e999 (infinity)",
     "exit 2, 'not a finite number'", klass="clear-errors")
def row_calibration_rows_1e999_json(tmp, shared):
    text = '{"camera_matrix": {"rows": 1e999, "cols": 3, "data": [50, 0, 39.5, 0, 50, 19.5, 0, 0, 1]}}'
    return _calibration_row(tmp, "calib.json", text, "1e999", "finite")


@row("prepare video", "--calibration with a float rows: 3.5", "exit 2, names 'rows'", klass="clear-errors")
def row_calibration_rows_float(tmp, shared):
    text = "camera_matrix: {rows: 3.5, cols: 3, data: [50, 0, 39.5, 0, 50, 19.5, 0, 0, 1]}\n"
    return _calibration_row(tmp, "calib.yaml", text, "'rows'", "integer")


@row("prepare video", "--calibration with a string in the matrix data", "exit 2, names the value",
     klass="clear-errors")
def row_calibration_string_in_data(tmp, shared):
    text = "camera_matrix: {rows: 3, cols: 3, data: [fifty, 0, 39.5, 0, 50, 19.5, 0, 0, 1]}\n"
    return _calibration_row(tmp, "calib.yaml", text, "'data' value 1", "fifty")


@row("prepare video", "--calibration with image_width a string", "exit 2, names image_width",
     klass="clear-errors")
def row_calibration_string_width(tmp, shared):
    return _calibration_row(tmp, "calib.json", f'{{{K_JSON}, "image_width": "80", "image_height": 40}}',
                            "image_width", "integer")


@row("prepare video", "--calibration with image_width a list", "exit 2, names image_width",
     klass="clear-errors")
def row_calibration_list_width(tmp, shared):
    return _calibration_row(tmp, "calib.yaml", K_YAML + "image_width: [80]\nimage_height: 40\n",
                            "image_width")


@row("prepare video", "--calibration with a list inside the distortion list", "exit 2, names the value",
     klass="clear-errors")
def row_calibration_list_in_distortion(tmp, shared):
    return _calibration_row(tmp, "calib.yaml", K_YAML + "distortion_coefficients: [0.1, [0.2], 0, 0]\n",
                            "distortion coefficients value 2")


@row("prepare video", "--calibration with a one-element image_size", "exit 2, names image_size",
     klass="clear-errors")
def row_calibration_one_element_image_size(tmp, shared):
    return _calibration_row(tmp, "calib.json", f'{{{K_JSON}, "image_size": [80]}}', "image_size",
                            "[width, height]")


@row("prepare video", "--calibration with a ragged camera matrix", "exit 2, 'rows of different lengths'",
     klass="clear-errors")
def row_calibration_ragged_matrix(tmp, shared):
    text = '{"K": [[50, 0, 39.5], [0, 50], [0, 0, 1, 5]]}'
    return _calibration_row(tmp, "calib.json", text, "camera matrix", "different lengths")


@row("prepare video", "--calibration whose rows x cols disagree with data", "exit 2, names rows x cols",
     klass="clear-errors")
def row_calibration_rows_cols_disagree(tmp, shared):
    text = "camera_matrix: {rows: 3, cols: 3, data: [50, 0, 39.5, 0, 50, 19.5, 0, 0]}\n"
    return _calibration_row(tmp, "calib.yaml", text, "3x3", "8 values")


@row("predict-trajectory", "--calibration with distortion_model a number", "exit 2, names distortion_model",
     klass="clear-errors")
def row_calibration_predict_trajectory_model_number(tmp, shared):
    path = _file(tmp, "calib.yaml", K_YAML + "distortion_model: 5\n")
    return Scenario(_predict_trajectory(tmp, shared, "--calibration", path),
                    mentions=[str(path), "distortion_model"], alarm=ALARM, absent=[tmp / "t.txt"])


@row("prepare video", "--calibration nested 100000 levels deep", "exit 2, 'nested too deeply'",
     klass="clear-errors")
def row_calibration_deep_nesting(tmp, shared):
    text = "K: " + "[" * 100_000 + "]" * 100_000 + "\n"
    return _calibration_row(tmp, "calib.yaml", text, "nested too deeply")


@row("prepare video", "--calibration holding a python/object tag", "exit 2, not valid YAML; nothing run",
     klass="clear-errors")
def row_calibration_python_tag(tmp, shared):
    marker = tmp / "pwned"
    text = K_YAML + f"x: !!python/object/apply:os.system ['touch {marker}']\n"
    scenario = _calibration_row(tmp, "calib.yaml", text, "not valid YAML")
    scenario.absent.append(marker)
    return scenario


@row("prepare video", "--colmap with a 400-digit WIDTH", "exit 2, names the line and WIDTH",
     klass="clear-errors")
def row_colmap_huge_integer(tmp, shared):
    return _calibration_row(tmp, "cameras.txt", f"1 PINHOLE {'9' * 400} 40 50 50 40 20\n", "line 1", "WIDTH",
                            option="--colmap")


@row("prepare video", "--colmap with fx = 1e999", "exit 2, names the line and fx", klass="clear-errors")
def row_colmap_infinite_focal(tmp, shared):
    return _calibration_row(tmp, "cameras.txt", "1 PINHOLE 80 40 1e999 50 40 20\n", "line 1", "fx",
                            option="--colmap")


@row("prepare video", "--colmap with cx = nan", "exit 2, names the line and cx", klass="clear-errors")
def row_colmap_nan_centre(tmp, shared):
    return _calibration_row(tmp, "cameras.txt", "1 PINHOLE 80 40 50 50 nan 20\n", "line 1", "cx",
                            option="--colmap")


@row("prepare video", "--colmap with a word for fx", "exit 2, names the line", klass="clear-errors")
def row_colmap_word_for_number(tmp, shared):
    return _calibration_row(tmp, "cameras.txt", "1 PINHOLE 80 40 fifty 50 40 20\n", "line 1", "expected",
                            option="--colmap")


@row("prepare video", "--colmap with a width of 80.5", "exit 2, names the line", klass="clear-errors")
def row_colmap_float_width(tmp, shared):
    return _calibration_row(tmp, "cameras.txt", "1 PINHOLE 80.5 40 50 50 40 20\n", "line 1",
                            option="--colmap")


# --------------------------------------------------------------------------- silent


@row("prepare video", "--calibration YAML giving camera_matrix twice", "exit 2, names the key and both lines",
     klass="silent")
def row_calibration_duplicate_key_yaml(tmp, shared):
    text = K_YAML + K_YAML.replace("data: [50, 0", "data: [60, 0")
    return _calibration_row(tmp, "calib.yaml", text, "'camera_matrix' appears twice", "lines 1 and 2")


@row("predict-depth", "--calibration JSON giving K twice", "exit 2, names the key", klass="silent")
def row_calibration_duplicate_key_json(tmp, shared):
    path = _file(tmp, "calib.json", f"{{{K_JSON}, {K_JSON.replace('[50, 0', '[60, 0')}}}")
    return Scenario(_predict_depth(tmp, shared, "--calibration", path),
                    mentions=[str(path), "'K' appears twice"], alarm=ALARM, absent=[tmp / "pred"])


@row("prepare video", "--calibration giving K and k (one name in two cases)", "exit 2, names the key",
     klass="silent")
def row_calibration_key_in_two_cases(tmp, shared):
    text = f'{{{K_JSON}, {K_JSON.replace(chr(34) + "K", chr(34) + "k").replace("[50, 0", "[60, 0")}}}'
    return _calibration_row(tmp, "calib.json", text, "'k'", "twice")


@row("prepare video", "--colmap listing camera 1 twice", "exit 2, names both lines", klass="silent")
def row_colmap_duplicate_camera(tmp, shared):
    text = "1 PINHOLE 80 40 50 50 40 20\n1 PINHOLE 80 40 60 60 40 20\n"
    return _calibration_row(tmp, "cameras.txt", text, "camera 1 twice", "lines 1 and 2", option="--colmap")


@row("train", "--config YAML giving a key twice", "exit 2, names the key and both lines", klass="silent")
def row_config_duplicate_key_yaml(tmp, shared):
    path = _file(tmp, "cfg.yaml", "preset: cpu-small\nlr: 0.001\nbatch_size: 2\nlr: 0.1\n")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(path)
    return Scenario(argv, mentions=[str(path), "'lr' appears twice", "lines 2 and 4"], protected=[path],
                    absent=[tmp / "run"], alarm=ALARM)


@row("train", "--config JSON giving a key twice", "exit 2, names the key", klass="silent")
def row_config_duplicate_key_json(tmp, shared):
    path = _file(tmp, "cfg.json", '{"preset": "cpu-small", "lr": 0.001, "lr": 0.1}')
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(path)
    return Scenario(argv, mentions=[str(path), "'lr' appears twice"], protected=[path], absent=[tmp / "run"],
                    alarm=ALARM)


@row("train", "--config YAML with an anchor and an alias", "exit 2, 'anchors'", klass="silent")
def row_config_anchor(tmp, shared):
    path = _file(tmp, "cfg.yaml", "preset: cpu-small\nlr: &rate 0.001\ndisc_lr: *rate\n")
    argv = train_args(shared["data"], tmp / "run")
    argv[argv.index("--config") + 1] = str(path)
    return Scenario(argv, mentions=[str(path), "anchors"], absent=[tmp / "run"], alarm=ALARM)


# --------------------------------------------------------------------------- must work


@row("prepare video", "--calibration a cv::FileStorage YAML (%YAML:1.0, !!opencv-matrix)",
     "exit 0: read, the frames prepared", klass="clear-errors")
def row_calibration_opencv_yaml_works(tmp, shared):
    path = _file(tmp, "calib.yaml", OPENCV_YAML)
    out = tmp / "prep"

    def check(stdout, stderr):
        assert len(list((out / "frames").glob("*.png"))) == 4

    return Scenario(_video(tmp, "--calibration", path), code=0, check=check, protected=[path])


@row("prepare video", "--colmap a cameras.txt with comments", "exit 0: read, the frames prepared",
     klass="clear-errors")
def row_colmap_works(tmp, shared):
    path = _file(tmp, "cameras.txt", COLMAP_GOOD)
    out = tmp / "prep"

    def check(stdout, stderr):
        assert len(list((out / "frames").glob("*.png"))) == 4

    return Scenario(_video(tmp, "--colmap", path), code=0, check=check, protected=[path])


test_only_regular_files_are_read = class_test("non-regular", __name__)
test_user_values_are_bounded = class_test("bounded", __name__)
test_bad_paths_and_values_are_clear_errors = class_test("clear-errors", __name__)
test_no_silent_wrong_results = class_test("silent", __name__)
