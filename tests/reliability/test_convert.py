"""`mgdepth convert` against bad input: its rows of the bad-input table in docs/reliability.md, each run
through the real CLI (tests.reliability.common.run_row).

The peer files are SC-SfMLearner's ResNet-18 DispResNet and PoseResNet and a monodepth2 model folder in
the peers' exact layouts (tests/fixtures/peers/seeded_weights.py), written once per module; the bad
state dicts are that DispResNet's state read with ``torch.load(weights_only=True)``, changed and saved.
Every failing row also asserts that no checkpoint, finished or temporary, was left at ``--out``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from tests.reliability.common import (
    REPO,
    Scenario,
    _fifo,
    class_test,
    row,
    rows_of,
    sentinel,
)

PEERS = REPO / "tests" / "fixtures" / "peers"
DISPNET = "dispnet_model_best.pth.tar"
POSENET = "exp_pose_model_best.pth.tar"

# Filled once per module by the fixture below: the rows' builders take (tmp, shared) only.
FILES: dict[str, Path] = {}


@pytest.fixture(scope="module", autouse=True)
def peer_files(module_tmp):
    from tests.fixtures.peers.seeded_weights import write_peer_files

    base = module_tmp.mktemp("peers")
    for model, folder in (("sc_sfmlearner_resnet18", "sc"), ("monodepth2_mono_640x192", "md2")):
        layout = json.loads((PEERS / f"{model}.layout.json").read_text())
        write_peer_files(layout, str(base / folder))
    FILES.update(dispnet=base / "sc" / DISPNET, posenet=base / "sc" / POSENET, md2=base / "md2")
    yield FILES
    FILES.clear()


def _dispnet_state() -> dict:
    """The DispResNet file's content, read the safe way: ``{'epoch': N, 'state_dict': ...}``."""
    return torch.load(FILES["dispnet"], map_location="cpu", weights_only=True)


def _variant(path: Path, edit) -> Path:
    """The DispResNet file with ``edit`` applied to a copy of its state dict."""
    content = _dispnet_state()
    state = dict(content["state_dict"])
    edit(state)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({**content, "state_dict": state}, path)
    return path


def _no_checkpoint_left(out: Path):
    """A check: nothing at --out, and no temporary or set-aside checkpoint beside it."""

    def check(stdout: str, stderr: str) -> None:
        assert not out.exists(), f"{out} was written"
        if out.parent.is_dir():
            left = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
            assert not left, f"temporaries left beside --out: {left}"

    return check


def _sc(tmp: Path, depth: Path | str, *extra: str, mentions=(), names_depth=True, **kwargs) -> Scenario:
    """``convert --from sc-sfmlearner --depth DEPTH ... --out TMP/ckpt``, refused (naming DEPTH where
    the file is at fault)."""
    out = tmp / "ckpt"
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(depth), *extra, "--out", str(out)]
    named = [str(depth)] if names_depth else []
    return Scenario(argv, mentions=[*named, *mentions], check=_no_checkpoint_left(out), **kwargs)


class SystemPayload:
    """Unpickling this runs ``touch MARKER`` through os.system (the classic malicious pickle)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def evil_pth_tar(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"epoch": 1, "state_dict": {"encoder.encoder.conv1.weight": SystemPayload(marker)}}, path)
    return path


# --------------------------------------------------------------------------- options


@row("convert", "--from monodepth2 without --model-dir", "exit 2, asks for --model-dir")
def row_convert_monodepth2_without_model_dir(tmp, shared):
    out = tmp / "ckpt"
    return Scenario(
        ["convert", "--from", "monodepth2", "--out", str(out)],
        mentions=["--model-dir"],
        check=_no_checkpoint_left(out),
    )


@row("convert", "--from sc-sfmlearner without --depth (only --pose)", "exit 2, asks for --depth")
def row_convert_sc_sfmlearner_without_depth(tmp, shared):
    out = tmp / "ckpt"
    return Scenario(
        ["convert", "--from", "sc-sfmlearner", "--pose", str(FILES["posenet"]), "--out", str(out)],
        mentions=["--depth"],
        check=_no_checkpoint_left(out),
    )


@row("convert", "--from monodepth2 --model-dir DIR --depth FILE (an option of another peer)",
     "exit 2, names the stray option and its peer")  # fmt: skip
def row_convert_option_of_another_peer(tmp, shared):
    out = tmp / "ckpt"
    argv = ["convert", "--from", "monodepth2", "--model-dir", str(FILES["md2"]), "--depth",
            str(FILES["dispnet"]), "--out", str(out)]  # fmt: skip
    return Scenario(argv, mentions=["--depth", "sc-sfmlearner"], check=_no_checkpoint_left(out))


@row("convert", "--from sc-sfmlearner --depth FILE --ckpt FILE (SC-Depth's option)",
     "exit 2, names the stray option and its peer")  # fmt: skip
def row_convert_sc_depth_option_for_sc_sfmlearner(tmp, shared):
    return _sc(tmp, FILES["dispnet"], "--ckpt", str(FILES["dispnet"]), mentions=["--ckpt", "sc-depth"],
               names_depth=False)


@row("convert", "--height 100 (not a multiple of 32)", "exit 2, names the option and the value")
def row_convert_height_not_a_multiple_of_32(tmp, shared):
    return _sc(tmp, FILES["dispnet"], "--height", "100", mentions=["--height 100", "32"], names_depth=False)


# --------------------------------------------------------------------------- the peer's file


@row("convert", "--depth a folder", "exit 2, 'is a folder, not a regular file'")
def row_convert_depth_is_a_folder(tmp, shared):
    return _sc(tmp, FILES["dispnet"].parent, mentions=["is a folder"])


@row("convert", "--depth a FIFO", "exit 2 at once (no open, no hang), names the FIFO")
def row_convert_depth_is_a_fifo(tmp, shared):
    return _sc(tmp, _fifo(tmp / "dispnet.pth.tar"), mentions=["FIFO"], alarm=60)


@row("convert", "--depth that does not exist", "exit 2, 'does not exist'")
def row_convert_depth_missing(tmp, shared):
    return _sc(tmp, tmp / "downloads" / DISPNET, mentions=["does not exist"])


@row("convert", "--depth an empty (0-byte) file", "exit 2, 'is empty', download again")
def row_convert_depth_empty(tmp, shared):
    return _sc(tmp, sentinel(tmp / DISPNET, ""), mentions=["is empty (0 bytes)"])


@row("convert", "--depth cut in half (an interrupted download)", "exit 2, 'truncated, damaged'")
def row_convert_depth_truncated(tmp, shared):
    data = FILES["dispnet"].read_bytes()
    path = tmp / DISPNET
    path.write_bytes(data[: len(data) // 2])
    return _sc(tmp, path, mentions=["cannot be read as a PyTorch checkpoint", "truncated"])


@row("convert", "--depth an HTML error page (not a pickle)",
     "exit 2, 'cannot be read as a PyTorch checkpoint', no advice to load it unsafely")  # fmt: skip
def row_convert_depth_not_a_pickle(tmp, shared):
    path = sentinel(tmp / DISPNET, "<html><body>404 Not Found</body></html>\n")

    def check(stdout: str, stderr: str) -> None:  # torch's advice to load it with weights_only=False
        _no_checkpoint_left(tmp / "ckpt")(stdout, stderr)  # is not passed on
        assert "weights_only" not in stderr, stderr

    scenario = _sc(tmp, path, mentions=["cannot be read as a PyTorch checkpoint"])
    scenario.check = check
    return scenario


@row("convert", "--depth a .pth.tar whose pickle calls os.system (would create a marker)",
     "exit 2, names os.system; payload not run")  # fmt: skip
def row_convert_depth_malicious_pickle(tmp, shared):
    marker = tmp / "pwned"
    evil = evil_pth_tar(tmp / DISPNET, marker)
    return _sc(tmp, evil, mentions=["os.system", "nothing in it was run"], absent=[marker])


@row("convert", "--depth monodepth2's encoder.pth (a layout that matches no known peer)",
     "exit 2, names the file, its non-tensor keys and the layouts expected")  # fmt: skip
def row_convert_depth_is_a_monodepth2_encoder(tmp, shared):
    encoder = FILES["md2"] / "encoder.pth"
    return _sc(
        tmp,
        encoder,
        mentions=["no known checkpoint layout", "'height' (int", "'width' (int", "'state_dict'"],
        protected=[encoder],
    )


@row("convert", "--depth whose state dict holds one tensor of another shape",
     "exit 2, names the tensor and both shapes")  # fmt: skip
def row_convert_depth_wrong_shape(tmp, shared):
    name = "decoder.decoder.0.conv.conv.weight"

    def edit(state: dict) -> None:
        assert name in state
        state[name] = torch.zeros(3, 3)

    path = _variant(tmp / DISPNET, edit)
    return _sc(tmp, path, mentions=["1 with another shape", f"{name} (3, 3) instead of (256, 512, 3, 3)"])


@row("convert", "--depth with NaN weights", "exit 2, names the tensor and its NaN count")
def row_convert_depth_nan_weights(tmp, shared):
    name = "encoder.encoder.layer2.0.conv1.weight"

    def edit(state: dict) -> None:
        state[name] = state[name].clone()
        state[name].view(-1)[:3] = float("nan")

    path = _variant(tmp / DISPNET, edit)
    return _sc(tmp, path, mentions=["NaN or infinite weights", f"{name} (3 NaN, 0 Inf"])


@row("convert", "--model-dir with encoder.pth but no depth.pth", "exit 2, names the missing depth.pth")
def row_convert_model_dir_without_depth_pth(tmp, shared):
    folder = tmp / "mono_640x192"
    folder.mkdir()
    shutil.copy2(FILES["md2"] / "encoder.pth", folder / "encoder.pth")
    out = tmp / "ckpt"
    return Scenario(
        ["convert", "--from", "monodepth2", "--model-dir", str(folder), "--out", str(out)],
        mentions=[str(folder), "depth.pth"],
        protected=[folder],
        check=_no_checkpoint_left(out),
    )


# --------------------------------------------------------------------------- --out


@row("convert", "--out an existing file", "exit 2 before converting; the file unchanged")
def row_convert_out_is_a_file(tmp, shared):
    out = sentinel(tmp / "ckpt", "the user's file\n")
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(FILES["dispnet"]), "--out", str(out)]
    return Scenario(argv, mentions=[str(out), "not a folder"], protected=[out])


@row("convert", "--out an existing folder that is not a checkpoint (the user's files in it)",
     "exit 2, names the files; the folder unchanged")  # fmt: skip
def row_convert_out_is_a_foreign_folder(tmp, shared):
    out = tmp / "thesis"
    sentinel(out / "chapter1.tex", "the user's work\n")
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(FILES["dispnet"]), "--out", str(out)]
    return Scenario(argv, mentions=[str(out), "chapter1.tex"], protected=[out])


@row("convert", "--out inside --model-dir", "exit 2 (aliasing check); the model folder unchanged")
def row_convert_out_inside_model_dir(tmp, shared):
    folder = Path(shutil.copytree(FILES["md2"], tmp / "mono_640x192"))
    out = folder / "converted"
    return Scenario(
        ["convert", "--from", "monodepth2", "--model-dir", str(folder), "--out", str(out)],
        mentions=["--model-dir", str(out), "inside"],
        protected=[folder],
        absent=[out],
    )


@row("convert", "--out the --depth file itself", "exit 2 (aliasing check); the file unchanged")
def row_convert_out_is_the_depth_file(tmp, shared):
    depth = Path(shutil.copy2(FILES["dispnet"], tmp / DISPNET))
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(depth), "--out", str(depth)]
    return Scenario(argv, mentions=["--depth", str(depth)], protected=[depth])


@row("convert", "--out the folder holding --depth and --pose", "exit 2 (aliasing check); the files unchanged")
def row_convert_out_holds_the_inputs(tmp, shared):
    folder = Path(shutil.copytree(FILES["dispnet"].parent, tmp / "sc_kitti"))
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(folder / DISPNET), "--pose",
            str(folder / POSENET), "--out", str(folder)]  # fmt: skip
    return Scenario(argv, mentions=[str(folder), "contains the input"], protected=[folder])


# --------------------------------------------------------------------------- must work


@row("convert", "a valid SC-SfMLearner ResNet-18 DispResNet and PoseResNet",
     "exit 0, a checkpoint of depth and pose that loads")  # fmt: skip
def row_convert_sc_sfmlearner_works(tmp, shared):
    out = tmp / "sc_kitti"
    depth, pose = FILES["dispnet"], FILES["posenet"]

    def check(stdout: str, stderr: str) -> None:
        from mgdepth.api import load_model
        from mgdepth.checkpoint import read_manifest

        assert "depth and pose" in stdout and str(out) in stdout
        manifest = read_manifest(out)
        assert manifest["networks"] == ["depth", "pose"]
        assert [f["file"] for f in manifest["origin"]["files"]] == [DISPNET, POSENET]
        model = load_model(out, device="cpu")
        assert model.config.depth_encoder == "resnet18"
        assert (model.config.height, model.config.width) == (256, 832)  # SC-SfMLearner's KITTI size
        assert not [p.name for p in tmp.iterdir() if p.name.startswith(".")], "temporaries left"

    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(depth), "--pose", str(pose),
            "--out", str(out)]  # fmt: skip
    return Scenario(argv, code=0, check=check, protected=[depth, pose])


test_bad_input = class_test("", __name__)


def test_the_table_lists_its_rows():
    """The table above is what the generated test runs: an empty or duplicated one would test nothing
    (or one row twice) without failing, and a row without its command or outcome documents nothing."""
    rows = [param.values[0] for param in rows_of("", __name__)]
    assert rows and len({r.id for r in rows}) == len(rows)
    assert all(r.command and r.bad_input and r.outcome for r in rows)


def test_the_os_system_payload_is_live(tmp_path):
    """The malicious .pth.tar above does run its command when unpickled freely: only the reader's
    refusal keeps the marker from appearing."""
    marker = tmp_path / "pwned"
    torch.load(evil_pth_tar(tmp_path / DISPNET, marker), weights_only=False)
    assert marker.exists()


def test_a_checkpoint_folder_is_replaced_by_a_new_conversion(tmp_path, capsys):
    """--out an existing checkpoint folder (converting again) is allowed: only its own files are there."""
    from mgdepth.cli import main

    out = tmp_path / "sc_kitti"
    argv = ["convert", "--from", "sc-sfmlearner", "--depth", str(FILES["dispnet"]), "--out", str(out)]
    assert main(argv) == 0
    assert main([*argv, "--pose", str(FILES["posenet"])]) == 0
    assert json.loads((out / "manifest.json").read_text())["networks"] == ["depth", "pose"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc_kitti"]
