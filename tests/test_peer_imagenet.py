"""ImageNet initialisation of the encoders (issue 34, point 3) and fine-tuning a converted peer model
(point 4).

The references are torchvision's own ``ResNet`` forward and monodepth2's own 2-image ``ResnetEncoder``
(``resnet_multiimage_input``), run once by tools/peer_fixtures/make_peer_fixtures.py on seeded weights;
the torchvision files are rebuilt here from the recorded layout (tests/fixtures/peers/seeded_weights.py).
The five feature maps must equal the references within 1e-5.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from mgdepth.config import resolve_config
from mgdepth.errors import MgdepthError
from mgdepth.networks import build_networks
from mgdepth.networks.resnet import ResNetEncoder
from mgdepth.peers.imagenet import imagenet_encoder_state, init_encoders
from tests.fixtures.peers.seeded_weights import write_peer_files
from tests.helpers import tiny_config, tiny_train_args, write_tiny_dataset

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "peers"
ATOL = 1e-5
IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _layout(model: str) -> dict:
    return json.loads((FIXTURES / f"{model}.layout.json").read_text())


def _image(name: str) -> torch.Tensor:
    """A fixture PNG as (1, 3, H, W) in [0, 1] (ToTensor's /255)."""
    pixels = np.array(Image.open(FIXTURES / name).convert("RGB"))
    return torch.from_numpy(pixels).permute(2, 0, 1)[None].float() / 255


@pytest.fixture(scope="module")
def torchvision_files(module_tmp) -> dict[str, Path]:
    """encoder -> torchvision's ImageNet file rebuilt from the fixture layout (fc included)."""
    folder = module_tmp.mktemp("torchvision")
    return {name: Path(write_peer_files(_layout(f"torchvision_{name}"), str(folder))[0])
            for name in ("resnet18", "resnet50")}  # fmt: skip


def _max_diff(features: list[torch.Tensor], reference, index: int = 0) -> list[float]:
    """Max |mgdepth - reference| per map over max(1, max |reference|): 1e-5 absolute for maps within
    [-1, 1], relative to the map's largest value above. ResNet-50's deepest maps reach 78, where one
    float32 step is 7.6e-6, so an absolute 1e-5 would test the summation order of the convolutions
    (the thread count), not the weights: measured here, 3.6e-5 absolute with one thread, 0 with two.
    The references are stored without their batch of one."""
    out = []
    for i, f in enumerate(features):
        ref = reference[f"feat{i}"]
        out.append(float(np.abs(f[index].detach().numpy() - ref).max()) / max(1.0, float(np.abs(ref).max())))
    return out


def _captured(module: torch.nn.Module) -> list:
    out: list = []
    module.register_forward_hook(lambda _m, _i, result: out.append(result))
    return out


# --------------------------------------------------------------------------- equal to torchvision's code


def test_resnet50_encoder_equals_torchvision(torchvision_files):
    reference = np.load(FIXTURES / "torchvision_resnet50.outputs.npz")
    encoder = ResNetEncoder("resnet50")
    encoder.load_state_dict(imagenet_encoder_state(torchvision_files["resnet50"], "resnet50"), strict=True)
    x = (_image("torchvision_64x128.input.png") - IMAGENET_MEAN) / IMAGENET_STD
    with torch.no_grad():
        diffs = _max_diff(encoder.eval()(x), reference)
    assert max(diffs) <= ATOL, diffs


def test_init_encoders_equal_torchvision_and_monodepth2(torchvision_files):
    """The config keys on networks built by build_networks: the DepthNet (ImageNet mean/std inside)
    gives torchvision's resnet18 maps, the resnet18 PoseNet ((x - 0.45) / 0.225 inside) monodepth2's
    2-image encoder's for cat(target, source)."""
    file = str(torchvision_files["resnet18"])
    cfg = tiny_config("bmp", pose_encoder="resnet18", height=64, width=128,
                      depth_encoder_init=file, pose_encoder_init=file)  # fmt: skip
    torch.manual_seed(0)
    nets = build_networks(cfg)
    lines = init_encoders(nets, cfg)
    assert lines[0] == f"depth encoder initialised from {file} (ImageNet, torchvision layout)"
    assert lines[1].startswith(f"pose encoder initialised from {file}") and "2 images" in lines[1]
    nets.eval()
    target, source = _image("torchvision_64x128.input.png"), _image("torchvision_64x128.source.png")
    depth_maps, pose_maps = _captured(nets.depth.encoder), _captured(nets.pose.encoder)
    with torch.no_grad():
        nets.depth(target)
        nets.pose(target, torch.stack([source, source], 1))  # pair 0 is cat(target, source)
    depth_diffs = _max_diff(depth_maps[0], np.load(FIXTURES / "torchvision_resnet18.outputs.npz"))
    reference = np.load(FIXTURES / "monodepth2_pose_encoder_from_torchvision18.outputs.npz")
    pose_diffs = _max_diff(pose_maps[0], reference)
    assert max(depth_diffs) <= ATOL, depth_diffs
    assert max(pose_diffs) <= ATOL, pose_diffs
    widened = nets.pose.encoder.conv1.weight.detach().sum(dim=(2, 3)).numpy()
    assert np.abs(widened - reference["conv1_weight_sum"]).max() <= ATOL


def test_no_file_no_change():
    cfg = tiny_config("bmp")
    torch.manual_seed(0)
    nets = build_networks(cfg)
    before = {k: v.clone() for k, v in nets.depth.encoder.state_dict().items()}
    assert init_encoders(nets, cfg) == []
    assert all(torch.equal(before[k], v) for k, v in nets.depth.encoder.state_dict().items())


def test_an_old_file_without_batchnorm_counters_loads(torchvision_files, tmp_path):
    state = torch.load(torchvision_files["resnet18"], weights_only=True)
    old = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    torch.save(old, tmp_path / "resnet18-5c106cde.pth")
    loaded = imagenet_encoder_state(tmp_path / "resnet18-5c106cde.pth", "resnet18")
    assert int(loaded["bn1.num_batches_tracked"]) == 0
    assert torch.equal(loaded["layer4.1.conv2.weight"], state["layer4.1.conv2.weight"])


# --------------------------------------------------------------------------- bad files


def test_a_resnet50_file_for_a_resnet18_encoder_is_refused(torchvision_files):
    path = torchvision_files["resnet50"]
    with pytest.raises(MgdepthError) as err:
        imagenet_encoder_state(path, "resnet18", what="depth_encoder_init")
    text = str(err.value)
    assert str(path) in text and "is torchvision's resnet50" in text and "resnet18-f37072fd.pth" in text
    assert "or set depth_encoder=resnet50" in text
    with pytest.raises(MgdepthError, match="is torchvision's resnet18, but the encoder it should"):
        imagenet_encoder_state(torchvision_files["resnet18"], "resnet50")


def test_a_file_that_is_not_a_resnet_is_refused(tmp_path):
    path = tmp_path / "model.pth"
    torch.save({"features.0.weight": torch.zeros(8, 3, 3, 3), "classifier.weight": torch.zeros(10, 8)}, path)
    with pytest.raises(MgdepthError) as err:
        imagenet_encoder_state(path, "resnet18", what="depth_encoder_init")
    text = str(err.value)
    assert "depth_encoder_init" in text and str(path) in text and "holds no torchvision ResNet" in text
    assert "classifier, features" in text


def test_a_whole_peer_model_is_refused_with_a_hint(tmp_path):
    nested = {f"encoder.encoder.{k}": v for k, v in ResNetEncoder("resnet18").state_dict().items()}
    torch.save({"epoch": 1, "state_dict": nested}, tmp_path / "dispnet_model_best.pth.tar")
    with pytest.raises(MgdepthError, match="'encoder.encoder.'.*mgdepth convert"):
        imagenet_encoder_state(tmp_path / "dispnet_model_best.pth.tar", "resnet18")


def test_missing_tensors_are_listed(torchvision_files, tmp_path):
    state = torch.load(torchvision_files["resnet18"], weights_only=True)
    del state["layer3.1.bn2.running_var"]
    torch.save(state, tmp_path / "cut.pth")
    with pytest.raises(MgdepthError, match=r"1 missing \(layer3\.1\.bn2\.running_var\)"):
        imagenet_encoder_state(tmp_path / "cut.pth", "resnet18")


def test_nan_weights_are_refused(torchvision_files, tmp_path):
    state = torch.load(torchvision_files["resnet18"], weights_only=True)
    state["layer2.0.conv1.weight"][0, 0, 0, 0] = float("nan")
    torch.save(state, tmp_path / "nan.pth")
    with pytest.raises(MgdepthError, match=r"NaN or infinite weights .*layer2\.0\.conv1\.weight \(1 NaN"):
        imagenet_encoder_state(tmp_path / "nan.pth", "resnet18")


def test_a_file_with_code_runs_nothing(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w').close()",))

    torch.save({"conv1.weight": Payload()}, tmp_path / "resnet18-f37072fd.pth")
    with pytest.raises(MgdepthError, match="refers to the Python object builtins.exec"):
        imagenet_encoder_state(tmp_path / "resnet18-f37072fd.pth", "resnet18")
    assert not marker.exists()


# --------------------------------------------------------------------------- config


def test_reflection_padding_needs_64_pixels():
    with pytest.raises(MgdepthError, match="'reflect' needs height and width of at least 64"):
        tiny_config("bmp", depth_padding="reflect")  # 64x32


def test_depth_encoder_init_needs_imagenet_normalisation():
    with pytest.raises(MgdepthError, match="depth_encoder_init.*norm='sc'.*depth_input_norm=imagenet"):
        resolve_config("bmp", {"depth_encoder_init": "resnet50-0676ba61.pth", "depth_input_norm": "sc"})
    assert resolve_config("bmp", {"depth_encoder_init": "r.pth"}).depth_input_norm == "imagenet"
    with pytest.raises(MgdepthError, match="pose_encoder_init.*pose_encoder=resnet18"):
        resolve_config("bmp", {"pose_encoder_init": "resnet18-f37072fd.pth"})


def test_a_fresh_run_initialises_and_a_resumed_one_does_not(torchvision_files, tmp_path, capsys):
    from mgdepth.data.prepared import SnippetDataset
    from mgdepth.train.loop import run_training

    file = tmp_path / "resnet18-f37072fd.pth"
    file.write_bytes(torchvision_files["resnet18"].read_bytes())
    data = write_tiny_dataset(tmp_path / "data")
    cfg = tiny_config("basic", num_scales=1, max_steps=1, epochs=1, val_batches=0,
                      depth_encoder_init=str(file))  # fmt: skip
    train = SnippetDataset(data, "train", cfg.height, cfg.width, cfg.sequence_length, cfg.augment, cfg.seed)
    run_training(cfg, tmp_path / "run", train, progress_bar=False)
    assert f"depth encoder initialised from {file} (ImageNet, torchvision layout)" in capsys.readouterr().err
    file.unlink()  # a resumed run does not read it again
    more = cfg.__class__(**{**cfg.to_dict(), "max_steps": 2})
    done = run_training(more, tmp_path / "run", train, resume=True, progress_bar=False)
    assert done.progress.step == 2 and "initialised from" not in capsys.readouterr().err


# --------------------------------------------------------------------------- fine-tuning a converted model

# What the converted SC-SfMLearner ResNet-18 model needs beyond the bmp preset (its config's values).
PEER_KEYS = {"depth_decoder_widths": "full", "depth_padding": "reflect", "depth_input_norm": "sc",
             "pose_encoder": "resnet18"}  # fmt: skip


@pytest.fixture(scope="module")
def converted(module_tmp) -> Path:
    """SC-SfMLearner's ResNet-18 DispResNet and PoseResNet files, converted: depth and pose, no MaskNet
    and no discriminator."""
    from mgdepth.peers.convert import write_converted
    from mgdepth.peers.sc_sfmlearner import convert

    folder = module_tmp.mktemp("sc")
    peer = folder / "peer"
    write_peer_files(_layout("sc_sfmlearner_resnet18"), str(peer))
    result = convert(peer / "dispnet_model_best.pth.tar", peer / "exp_pose_model_best.pth.tar",
                     height=64, width=224)  # fmt: skip
    return write_converted(result, folder / "converted")


def test_init_from_a_converted_model_keeps_its_weights_and_starts_the_masknet_fresh(converted, capsys):
    from mgdepth.checkpoint import read_weights
    from mgdepth.train.ddp import DistContext
    from mgdepth.train.loop import _init_weights

    cfg = tiny_config("bmp", height=64, **PEER_KEYS)
    torch.manual_seed(0)
    nets = build_networks(cfg)
    fresh_mask = {k: v.clone() for k, v in nets.pose.state_dict().items() if k.startswith("mask_heads.")}
    _init_weights(nets, cfg, converted, None, DistContext())
    err = capsys.readouterr().err
    assert f"MaskNet starts fresh: {converted} has no MaskNet" in err and "it has no disc" in err
    stored = read_weights(converted)[0]
    for name, module in (("depth", nets.depth), ("pose", nets.pose)):
        state = module.state_dict()
        given = {k[len(name) + 1:]: v for k, v in stored.items() if k.startswith(f"{name}.")}
        assert given and all(torch.equal(state[k], v) for k, v in given.items()), name
    assert all(torch.equal(nets.pose.state_dict()[k], v) for k, v in fresh_mask.items())
    assert nets.pose.up_convs is not None and nets.disc is not None
    _init_weights(nets, cfg, converted, ["depth", "pose"], DistContext())  # --init-modules depth,pose
    err = capsys.readouterr().err
    assert "MaskNet starts fresh" in err and f"initialised depth, pose from {converted}" in err


def test_a_config_of_another_architecture_is_one_error_naming_the_keys(converted):
    from mgdepth.train.ddp import DistContext
    from mgdepth.train.loop import _init_weights

    cfg = tiny_config("bmp")
    nets = build_networks(cfg)
    with pytest.raises(MgdepthError) as err:
        _init_weights(nets, cfg, converted, None, DistContext())
    text = str(err.value)
    for key, value in PEER_KEYS.items():
        assert f"{key}: checkpoint {value}, this run " in text, key
    assert f"--init-from {converted} " + " ".join(f"{k}={v}" for k, v in PEER_KEYS.items()) in text
    assert "depth_decoder:" not in text  # auto on resnet18 is the sc-sfmlearner decoder: the same
    # Only the networks taken are compared (--init-modules depth): the DepthNet needs only its own keys.
    depth_only = tiny_config("bmp", height=64, **{k: v for k, v in PEER_KEYS.items() if k != "pose_encoder"})
    _init_weights(build_networks(depth_only), depth_only, converted, ["depth"], DistContext())


def test_mgdepth_train_fine_tunes_a_converted_model(converted, torchvision_files, tmp_path, capsys):
    """The user's command: bmp with the peer's architecture keys, --init-from the converted folder; the
    MaskNet and the discriminator start fresh and say so, --init-from wins over pose_encoder_init."""
    from mgdepth.checkpoint import read_weights
    from mgdepth.cli import main

    data = write_tiny_dataset(tmp_path / "data", frames=4, height=64, width=64)
    # 64x64: reflection padding needs the 1/32 map to be 2x2 at least
    base = ["train", "--config", "bmp", "--data", str(data), "--no-progress", "--init-from", str(converted),
            *tiny_train_args(), "height=64", "width=64", "epochs=1", "epoch_size=2", "lr=0",
            "disc_lr=0", "finetune_lr=config"]  # fmt: skip (lr 0 as configured: the weights stay as loaded)
    assert main([*base, "--out", str(tmp_path / "wrong")]) == 2
    err = capsys.readouterr().err
    assert "depth_padding: checkpoint reflect, this run zeros" in err and "Traceback" not in err
    keys = [f"{k}={v}" for k, v in PEER_KEYS.items()]
    run = tmp_path / "tuned"
    pose_init = f"pose_encoder_init={torchvision_files['resnet18']}"
    assert main([*base, *keys, pose_init, "--out", str(run)]) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert f"MaskNet starts fresh: {converted} has no MaskNet" in err
    assert "it has no disc; those start from scratch" in err and "pose encoder initialised from" in err
    source, tuned = read_weights(converted)[0], read_weights(run / "checkpoints" / "last")[0]
    params = [k for k in source if "running" not in k and "num_batches" not in k]
    assert params and all(torch.equal(source[k], tuned[k]) for k in params)  # lr=0: as loaded
    assert any(k.startswith("pose.mask_heads.") for k in tuned) and any(k.startswith("disc.") for k in tuned)
