"""`mgdepth train` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row)."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

from tests.reliability.common import (
    Payload,
    Scenario,
    _config_row,
    _data_row,
    _rewrite_manifest,
    _truncated_training,
    class_test,
    convert_frames,
    copy_data,
    copy_run,
    evil_pt,
    good_pose_lines,
    huge_png,
    row,
    train_args,
    truncate,
)


@row("train", "an unknown key in a YAML config file", "exit 2, names file and key, suggests the right one")
def row_train_config_unknown_key(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "batch_sise: 4\n", "batch_sise", "batch_size")


@row("train", "invalid YAML", "exit 2, names the file")
def row_train_config_invalid_yaml(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: [0.1\n")


@row("train", "a YAML date where a number belongs (lr: 2001-13-01)", "exit 2, names the file")
def row_train_config_unbuildable_yaml_value(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: 2001-13-01\n")


@row("train", "lr: .inf in a YAML file", "exit 2, names the key")
def row_train_config_inf_value(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "lr: .inf\n", "'lr'")


@row("train", "NaN in a JSON config file", "exit 2, names the key")
def row_train_config_json_nan(tmp, shared):
    return _config_row(tmp, shared, "c.json", '{"gamma": NaN}', "'gamma'")


@row("train", "a config file holding a list", "exit 2, names the file")
def row_train_config_not_a_mapping(tmp, shared):
    return _config_row(tmp, shared, "c.yaml", "- lr\n- 0.1\n")


@row("train", "a config file that does not exist", "exit 2, names the file")
def row_train_config_missing_file(tmp, shared):
    return Scenario(
        ["train", "--config", str(tmp / "nope.yaml"), "--out", str(tmp / "run")],
        mentions=[str(tmp / "nope.yaml")],
        absent=[tmp / "run"],
    )


@row("train", "an unknown preset (--config bmpp)", "exit 2, suggests 'bmp'")
def row_train_unknown_preset(tmp, shared):
    return Scenario(
        ["train", "--config", "bmpp", "--out", str(tmp / "run")],
        mentions=["bmpp", "bmp"],
        absent=[tmp / "run"],
    )


@row("train", "lr=nan on the command line", "exit 2, names the key")
def row_train_nan_override(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "lr=nan"), mentions=["'lr'"], absent=[tmp / "run"]
    )


@row("train", "mask_processing=fuzzy", "exit 2, names key and choices")
def row_train_invalid_choice(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "mask_processing=fuzzy"),
        mentions=["mask_processing", "boolean"],
        absent=[tmp / "run"],
    )


@row("train", "batch_size=0", "exit 2, names the key")
def row_train_zero_batch(tmp, shared):
    return Scenario(
        train_args(shared["data"], tmp / "run", "batch_size=0"), mentions=["batch_size"], absent=[tmp / "run"]
    )


@row("train", "--data that does not exist", "exit 2, names the folder")
def row_train_data_missing(tmp, shared):
    return Scenario(train_args(tmp / "nope", tmp / "run"), mentions=[str(tmp / "nope")], absent=[tmp / "run"])


@row("train", "an empty --data folder", "exit 2, names the missing train.txt")
def row_train_data_empty_folder(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        train_args(tmp / "empty", tmp / "run"),
        mentions=[str(tmp / "empty" / "train.txt")],
        absent=[tmp / "run" / "run.json"],
    )


@row("train", "train.txt naming '../outside' (a folder that exists)", "exit 2, 'escapes the dataset root'")
def row_train_split_escapes_root(tmp, shared):
    def edit(data: Path) -> Path:
        (tmp / "outside").mkdir()
        (data / "train.txt").write_text("tr0\n../outside\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "line 2", "escapes")


@row("train", "train.txt naming an absolute path", "exit 2, names list and line")
def row_train_split_absolute_path(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "train.txt").write_text(f"{data / 'tr0'}\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "line 1")


@row("train", "train.txt naming a symlink that points outside the root", "exit 2, 'escapes'")
def row_train_split_symlink_escape(tmp, shared):
    def edit(data: Path) -> Path:
        shutil.copytree(data / "tr0", tmp / "elsewhere")
        (data / "link").symlink_to(tmp / "elsewhere")
        (data / "train.txt").write_text("link\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit, "escapes")


@row("train", "a binary train.txt", "exit 2, names the list")
def row_train_split_binary(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "train.txt").write_bytes(b"tr0\n\xff\xfe\x00\x81\n")
        return data / "train.txt"

    return _data_row(tmp, shared, edit)


@row("train", "NaN in a scene's cam.txt", "exit 2, names cam.txt")
def row_train_cam_nan(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr1" / "cam.txt").write_text("48 0 40\n0 nan 20\n0 0 1\n")
        return data / "tr1" / "cam.txt"

    return _data_row(tmp, shared, edit)


@row("train", "cam.txt with 8 numbers", "exit 2, names cam.txt and the count")
def row_train_cam_wrong_count(tmp, shared):
    def edit(data: Path) -> Path:
        (data / "tr0" / "cam.txt").write_text("48 0 40\n0 48 20\n0 0\n")
        return data / "tr0" / "cam.txt"

    return _data_row(tmp, shared, edit, "8 numbers")


@row("train", "Inf in a scene's poses.txt", "exit 2, names poses.txt and line")
def row_train_poses_inf(tmp, shared):
    def edit(data: Path) -> Path:
        lines = good_pose_lines().splitlines()
        lines[3] = lines[3].replace(" 3", " inf")
        (data / "tr0" / "poses.txt").write_text("\n".join(lines) + "\n")
        return data / "tr0" / "poses.txt"

    return _data_row(tmp, shared, edit, "line 4")


@row("train", "poses.txt lines with 11 numbers", "exit 2, names poses.txt and line")
def row_train_poses_wrong_columns(tmp, shared):
    def edit(data: Path) -> Path:
        lines = good_pose_lines().splitlines()
        lines[0] = lines[0].rsplit(" ", 1)[0]
        (data / "tr0" / "poses.txt").write_text("\n".join(lines) + "\n")
        return data / "tr0" / "poses.txt"

    return _data_row(tmp, shared, edit, "line 1")


@row("train", "a frame whose header claims 30000x30000", "exit 2, names the frame, 'resize'")
def row_train_huge_header_frame(tmp, shared):
    return _data_row(tmp, shared, lambda data: huge_png(data / "tr1" / "000004.png"), "resize")


@row("train", "truncated frames found while training", "exit 2, names the frame", slow=True)
def row_train_truncated_frame(tmp, shared):
    return _truncated_training(tmp, shared, 0)


@row(
    "train",
    "truncated frames read by a DataLoader worker",
    "exit 2, names the frame, no worker traceback",
    slow=True,
)
def row_train_truncated_frame_in_worker(tmp, shared):
    return _truncated_training(tmp, shared, 1)


@row("train", "one truncated frame among readable ones", "exit 0, logs the frame, trains on", slow=True)
def row_train_one_truncated_frame_is_skipped(tmp, shared):
    data = copy_data(shared, tmp)
    bad = truncate(data / "tr0" / "000002.png")  # 3 of the 8 snippets hold it
    run = tmp / "run"

    def check(out, err):
        assert "skipping snippet" in err and str(bad) in err, err[-2000:]
        assert err.count("skipping snippet") == 1  # logged once, however often it is met
        assert "max_steps at step 6" in err and (run / "checkpoints" / "last" / "manifest.json").is_file()

    return Scenario(train_args(data, run, "max_steps=6"), code=0, check=check)


@row("train", "one truncated frame with skip_bad_frames=false", "exit 2, names the frame", slow=True)
def row_train_one_truncated_frame_stops_when_asked(tmp, shared):
    data = copy_data(shared, tmp)
    bad = truncate(data / "tr0" / "000002.png")
    run = tmp / "run"
    return Scenario(
        train_args(data, run, "max_steps=6", "skip_bad_frames=false"),
        mentions=[str(bad), "corrupt or truncated"],
        absent=[run / "checkpoints" / "last"],
    )


@row("train", "greyscale, RGBA, 16-bit and palette frames", "exit 0, trains", slow=True)
def row_train_grey_rgba_16bit_frames(tmp, shared):
    data = copy_data(shared, tmp)
    convert_frames(sorted((data / "tr0").glob("*.png")) + sorted((data / "tr1").glob("*.png")))
    run = tmp / "run"

    def check(out, err):
        assert "max_steps at step 1" in err and (run / "checkpoints" / "last" / "manifest.json").is_file()

    return Scenario(train_args(data, run, "max_steps=1"), code=0, check=check)


@row("train", "--out holding a run already", "exit 2, suggests --resume; run untouched")
def row_train_out_already_a_run(tmp, shared):
    run = copy_run(shared, tmp)
    return Scenario(train_args(shared["data"], run), mentions=[str(run), "--resume"], protected=[run])


@row("train", "--resume of a folder that does not exist", "exit 2, names the folder")
def row_train_resume_missing(tmp, shared):
    return Scenario(["train", "--resume", str(tmp / "nope")], mentions=[str(tmp / "nope")])


@row("train", "--resume of a folder that is not a run", "exit 2, suggests --out")
def row_train_resume_not_a_run(tmp, shared):
    (tmp / "empty").mkdir()
    return Scenario(
        ["train", "--resume", str(tmp / "empty")],
        mentions=[str(tmp / "empty"), "--out"],
        protected=[tmp / "empty"],
    )


@row(
    "train",
    "--resume with a malicious pickle as training_state.pt (manifest consistent)",
    "exit 2, refused without running the payload; run untouched",
    slow=True,
)
def row_train_resume_malicious_state(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    marker = tmp / "pwned"
    evil_pt(last / "training_state.pt", marker)
    _rewrite_manifest(last, "training_state.pt")
    return Scenario(
        ["train", "--resume", str(run), "--no-progress"],
        mentions=[str(last / "training_state.pt"), "refusing"],
        protected=[last, run / "run.json", run / "config.yaml"],
        absent=[marker],
    )


@row(
    "train",
    "--resume with a pickle renamed model.safetensors (manifest consistent)",
    "exit 2, 'not a readable safetensors file'; payload not run",
)
def row_train_resume_pickle_as_safetensors(tmp, shared):
    run = copy_run(shared, tmp)
    last = run / "checkpoints" / "last"
    marker = tmp / "pwned"
    (last / "model.safetensors").write_bytes(pickle.dumps(Payload(marker)))
    _rewrite_manifest(last, "model.safetensors")
    return Scenario(
        ["train", "--resume", str(run)],
        mentions=[str(last / "model.safetensors")],
        protected=[run],
        absent=[marker],
    )


@row("train", "--resume with one byte of the weights flipped", "exit 2, 'damaged' (SHA-256); run untouched")
def row_train_resume_damaged_weights(tmp, shared):
    run = copy_run(shared, tmp)
    weights = run / "checkpoints" / "last" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x01
    weights.write_bytes(bytes(data))
    return Scenario(["train", "--resume", str(run)], mentions=[str(weights), "damaged"], protected=[run])


@row("train", "--resume with --data pointing at an empty folder", "exit 2; run.json still names the old data")
def row_train_resume_bad_data(tmp, shared):
    run = copy_run(shared, tmp)
    (tmp / "empty").mkdir()
    return Scenario(
        ["train", "--resume", str(run), "--data", str(tmp / "empty")],
        mentions=[str(tmp / "empty" / "train.txt")],
        protected=[run],
    )


@row("train", "--init-from a malicious .pt file", "exit 2, 'not a checkpoint'; payload not run", slow=True)
def row_train_init_from_malicious_pt(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pt(tmp / "weights.pt", marker)
    return Scenario(
        [*train_args(shared["data"], tmp / "run", "max_steps=1"), "--init-from", str(evil)],
        mentions=[str(evil), "not a checkpoint"],
        absent=[marker, tmp / "run" / "checkpoints"],
    )


@row(
    "train",
    "--init-from a folder holding only a malicious training_state.pt",
    "exit 2; payload not run",
    slow=True,
)
def row_train_init_from_state_only_folder(tmp, shared):
    marker = tmp / "pwned"
    folder = tmp / "ckpt"
    evil_pt(folder / "training_state.pt", marker)
    return Scenario(
        [*train_args(shared["data"], tmp / "run", "max_steps=1"), "--init-from", str(folder)],
        mentions=[str(folder)],
        absent=[marker, tmp / "run" / "checkpoints"],
    )


test_bad_input = class_test('', __name__)
