"""`mgdepth convert`: a peer's trained model in mgdepth gives the peer's own depth and poses.

The references are the peers' own code run once by tools/peer_fixtures/make_peer_fixtures.py
(SC-SfMLearner-Release, monodepth2, sc_depth_pl at the commits in tests/fixtures/peers/MANIFEST.json):
their models built by their code with seeded weights, fed one real KITTI frame preprocessed by their
inference scripts. The peer files are rebuilt here in the peers' exact layout from the recorded layout
(tests/fixtures/peers/seeded_weights.py, the same writer the fixture script checked against the peers'
loaders), converted with the command a user runs, loaded with mgdepth.api and compared: depth within
1e-4 relative on every pixel at the peer's input size, the 4x4 relative pose within 1e-5.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from mgdepth.api import load_model
from mgdepth.cli import main
from mgdepth.inference.resize import resize_image
from mgdepth.poses import rigid_inverse
from tests.fixtures.peers.seeded_weights import write_peer_files
from tests.fixtures_datasets import OBJECT_VIS, need

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "peers"
DEPTH_RTOL = 1e-4
POSE_ATOL = 1e-5

# model -> (peer, the convert options given the folder of its rebuilt files, its outputs' depth, PNG stem)
MODELS = {
    "sc_sfmlearner_resnet18": ("sc-sfmlearner", "sc_sfmlearner"),
    "sc_sfmlearner_resnet50": ("sc-sfmlearner", "sc_sfmlearner"),
    "monodepth2_mono_640x192": ("monodepth2", "monodepth2_640x192"),
    "sc_depth_v1_kitti": ("sc-depth", "sc_depth_256x832"),
    "sc_depth_v2_nyu": ("sc-depth", "sc_depth_256x320"),
    "sc_depth_v3_kitti": ("sc-depth", "sc_depth_256x832"),
}


def _layout(model: str) -> dict:
    return json.loads((FIXTURES / f"{model}.layout.json").read_text())


def _convert_args(peer: str, folder: Path, files: list[str]) -> list[str]:
    if peer == "sc-sfmlearner":
        return ["--depth", str(folder / "dispnet_model_best.pth.tar"),
                "--pose", str(folder / "exp_pose_model_best.pth.tar")]  # fmt: skip
    if peer == "monodepth2":
        return ["--model-dir", str(folder)]
    return ["--ckpt", files[0]]


@pytest.fixture(scope="module")
def converted(module_tmp):
    """model -> its converted checkpoint folder, converted once per module (the user's command)."""
    cache: dict[str, Path] = {}

    def get(model: str) -> Path:
        if model not in cache:
            peer = MODELS[model][0]
            folder = module_tmp.mktemp(model)
            files = write_peer_files(_layout(model), str(folder / "peer"))
            out = folder / "converted"
            assert main(["convert", "--from", peer, *_convert_args(peer, folder / "peer", files),
                         "--out", str(out)]) == 0  # fmt: skip
            cache[model] = out
        return cache[model]

    return get


def _png(name: str) -> np.ndarray:
    return np.array(Image.open(FIXTURES / name).convert("RGB"))


def _peer_depth(model: str, outputs) -> np.ndarray:
    """The peer's depth at its input size, as the peer's code maps its output (the layout JSON says)."""
    if model.startswith("sc_sfmlearner"):
        return 1.0 / outputs["disp"]  # test_disp.py: 1 / DispResNet output
    if model.startswith("monodepth2"):
        return 1.0 / (0.01 + 9.99 * outputs["disp"])  # disp_to_depth(disp, 0.1, 100)
    return outputs["depth"]  # SC-Depth's DepthNet returns depth


@pytest.mark.parametrize("model", sorted(MODELS))
def test_converted_depth_equals_the_peers_on_every_pixel(model, converted):
    stem = MODELS[model][1]
    outputs = np.load(FIXTURES / f"{model}.outputs.npz")
    depth = load_model(converted(model), device="cpu").predict_depth(_png(f"{stem}.input.png"))
    want = _peer_depth(model, outputs)
    assert depth.shape == want.shape == tuple(_layout(model)["input_size_hw"])
    assert np.max(np.abs(depth - want) / want) < DEPTH_RTOL


@pytest.mark.parametrize("model", sorted(MODELS))
def test_converted_pose_equals_the_peers_relative_transform(model, converted):
    """Frames (source, target, source): the snippet centred on the target gives T_target->source for
    the later source (relative pose 1) and, for the earlier one, the inverse of relative pose 0."""
    stem = MODELS[model][1]
    outputs = np.load(FIXTURES / f"{model}.outputs.npz")
    target, source = _png(f"{stem}.input.png"), _png(f"{stem}.source.png")
    relative = load_model(converted(model), device="cpu").predict_relative_poses(
        [source, target, source], combine="forward"
    )
    assert np.abs(relative[1] - outputs["pose_T"]).max() < POSE_ATOL
    # monodepth2's trainer feeds an earlier source as (source, target) and inverts (its frame -1)
    earlier = outputs["pose_T_src_first_inverted"] if model.startswith("monodepth2") else outputs["pose_T"]
    assert np.abs(rigid_inverse(relative[0]) - earlier).max() < POSE_ATOL


@pytest.mark.parametrize(
    "method, stem, tolerance",
    [("imresize", "sc_sfmlearner", 0.0), ("lanczos", "monodepth2_640x192", 0.0),
     ("linear", "sc_depth_256x832", 0.51)],  # fmt: skip
)
def test_photo_resized_as_the_peers_inference_script(method, stem, tolerance):
    """The fixtures' inputs are the peers' own resize of the real photo (SC-Depth's float cv2 result was
    rounded to the PNG: 0.5 grey levels)."""
    photo = np.array(Image.open(need(OBJECT_VIS / "image_2" / "000001.png")).convert("RGB"))
    want = _png(f"{stem}.input.png").astype(np.float32)
    got = resize_image(photo, want.shape[:2], method, device=torch.device("cpu"))
    assert np.abs(got[0].permute(1, 2, 0).numpy() * 255 - want).max() <= tolerance + 1e-3


def test_monodepth2_depth_at_the_photo_size_is_test_simples(converted):
    """test_simple.py: LANCZOS down to 640x192, the disparity bilinearly up to the photo (every 4th
    pixel stored), then disp_to_depth."""
    photo = np.array(Image.open(need(OBJECT_VIS / "image_2" / "000001.png")).convert("RGB"))
    outputs = np.load(FIXTURES / "monodepth2_mono_640x192.outputs.npz")
    depth = load_model(converted("monodepth2_mono_640x192"), device="cpu").predict_depth(photo)
    assert depth.shape == tuple(outputs["full_size_hw"])
    want = outputs["depth_full_sub4"]
    assert np.max(np.abs(depth[::4, ::4] - want) / want) < DEPTH_RTOL


def test_the_converted_checkpoint_records_its_origin(converted):
    manifest = json.loads((converted("sc_depth_v2_nyu") / "manifest.json").read_text())
    origin = manifest["origin"]
    assert origin["peer"] == "SC-Depth v2" and origin["dataset"] == "nyu"
    assert origin["not_converted"].startswith("rectify_net")
    assert len(origin["files"][0]["sha256"]) == 64
    assert "depth_padding=reflect" in manifest["architecture"]
    assert "depth_upsample=bilinear" in manifest["architecture"]


def test_a_depth_file_alone_predicts_depth_and_says_why_there_are_no_poses(tmp_path, capsys):
    files = write_peer_files(_layout("sc_sfmlearner_resnet18"), str(tmp_path / "peer"))
    depth_file = next(f for f in files if "dispnet" in f)
    out = tmp_path / "converted"
    assert main(["convert", "--from", "sc-sfmlearner", "--depth", depth_file, "--out", str(out)]) == 0
    assert "depth only" in capsys.readouterr().out
    model = load_model(out, device="cpu")
    assert model.predict_depth(_png("sc_sfmlearner.input.png")).shape == (256, 832)
    frame = _png("sc_sfmlearner.input.png")
    with pytest.raises(Exception, match="DepthNet only"):
        model.predict_relative_poses([frame, frame, frame])


def test_convert_refuses_options_of_another_peer(tmp_path, capsys):
    depth = tmp_path / "x.pth"  # a real file: the one door checks a named file before the options' rules
    torch.save({"state_dict": {}}, depth)
    assert main(["convert", "--from", "monodepth2", "--depth", str(depth), "--out", str(tmp_path / "o")]) == 2
    assert "--from monodepth2 takes --model-dir" in capsys.readouterr().err


# --------------------------------------------------------------------------- a real photo end to end

DRIVE = "2011_09_26/2011_09_26_drive_0005_sync"


def test_eval_depth_of_a_converted_monodepth2_model_is_monodepth2s_own_evaluation(converted, tmp_path):
    """The real KITTI frame and its velodyne scan as a one-frame Eigen-style split: `mgdepth eval-depth
    --checkpoint CONVERTED` gives what monodepth2's evaluate_depth.py gives for its own disparity of the
    frame (re-derived step by step in tests/test_peer_depth_eval.py)."""
    from tests.fixtures_datasets import copy_real_raw_calib, copy_tree_file
    from tests.test_peer_depth_eval import monodepth2_eval, monodepth2_gt

    root = tmp_path / "raw"
    copy_real_raw_calib(root / "2011_09_26")
    copy_tree_file(need(OBJECT_VIS / "velodyne" / "000001.bin"),
                   root / DRIVE / "velodyne_points" / "data" / "0000000000.bin")  # fmt: skip
    copy_tree_file(OBJECT_VIS / "image_2" / "000001.png",
                   root / DRIVE / "image_02" / "data" / "0000000000.png")  # fmt: skip
    split = tmp_path / "test_files.txt"
    split.write_text(f"{DRIVE} 0 l\n")
    out = tmp_path / "metrics.json"
    argv = ["eval-depth", "--checkpoint", str(converted("monodepth2_mono_640x192")), "--data", str(root),
            "--split", str(split), "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    got = json.loads(out.read_text())
    outputs = np.load(FIXTURES / "monodepth2_mono_640x192.outputs.npz")
    gt = monodepth2_gt(root / "2011_09_26", root / DRIVE / "velodyne_points" / "data" / "0000000000.bin")
    want = monodepth2_eval(np.array([0.01 + 9.99 * outputs["disp"]]), [gt])
    keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    metrics = got.get("metrics", got)
    assert np.allclose([metrics[k] for k in keys], want, rtol=1e-4, atol=1e-6)


def test_predict_depth_on_a_real_photo_in_metres_with_a_point_cloud(converted, tmp_path):
    """The real 1242x375 photo with its own calibration (P2): depth at the photo's size equal to the API,
    a point cloud of it, and with --camera-height the road-plane scale, or, where the model's depth has
    no road (these seeded random weights have none), the frame refused with the reason."""
    photo_path = need(OBJECT_VIS / "image_2" / "000001.png")
    calib = (OBJECT_VIS / "calib" / "000001.txt").read_text().splitlines()
    p2 = next(line for line in calib if line.startswith("P2:"))
    cam = tmp_path / "cam.txt"
    cam.write_text(p2 + "\n")
    checkpoint = converted("sc_sfmlearner_resnet18")
    base = ["predict-depth", str(photo_path), "--checkpoint", str(checkpoint), "--intrinsics", str(cam),
            "--no-progress", "--format", "npy"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "rel"), "--pointcloud", str(tmp_path / "rel.ply")]) == 0
    depth = np.load(tmp_path / "rel" / "000001_depth.npy")
    photo = np.array(Image.open(photo_path).convert("RGB"))
    assert depth.shape == photo.shape[:2]
    assert np.allclose(depth, load_model(checkpoint, device="cpu").predict_depth(photo), rtol=1e-5)
    header = (tmp_path / "rel.ply").read_bytes()[:400].decode("ascii", "replace")
    assert "element vertex" in header
    vertices = int(header.split("element vertex")[1].split()[0])
    assert 0.9 * depth.size <= vertices <= depth.size
    assert main([*base, "--out", str(tmp_path / "m"), "--camera-height", "1.65",
                 "--pointcloud", str(tmp_path / "m.ply")]) == 0  # fmt: skip
    info = json.loads((tmp_path / "m" / "depth_info.json").read_text())["frames"]["000001"]
    if info.get("refused"):
        assert "road plane" in info["refused"] and not (tmp_path / "m" / "000001_depth.npy").exists()
    else:
        metric = np.load(tmp_path / "m" / "000001_depth.npy")
        assert np.allclose(metric, depth * info["frame_scale"], rtol=1e-4)


def test_the_peers_layer_keys_are_checked_where_their_networks_exist():
    """pose_decoder=monodepth2 needs axis-angle poses on the resnet18 PoseNet; the decoder options need the
    sc-sfmlearner decoder; input_resize takes the peers' methods only."""
    from mgdepth.config import Config
    from mgdepth.errors import MgdepthError

    Config(pose_encoder="resnet18", pose_decoder="monodepth2", rotation_mode="axisangle").validate()
    with pytest.raises(MgdepthError, match="rotation_mode=axisangle"):
        Config(pose_encoder="resnet18", pose_decoder="monodepth2").validate()
    with pytest.raises(MgdepthError, match="depth_decoder=sc-sfmlearner"):
        Config(depth_encoder="resnet50", depth_padding="reflect").validate()
    with pytest.raises(MgdepthError, match="input_resize"):
        Config(input_resize="bicubic").validate()


def test_convert_takes_height_and_width_together(tmp_path, capsys):
    torch.save({"state_dict": {}}, tmp_path / "x.ckpt")  # a real file, past the one door
    argv = ["convert", "--from", "sc-depth", "--ckpt", str(tmp_path / "x.ckpt"), "--height", "256",
            "--out", str(tmp_path / "o")]  # fmt: skip
    assert main(argv) == 2
    assert "both --height and --width" in capsys.readouterr().err
