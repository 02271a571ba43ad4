"""SC-Depth's trained models (JiawangBian/sc_depth_pl, SC-DepthV1, V2 and V3): a Lightning ``.ckpt``.

The checkpoint's ``state_dict`` holds ``depth_net.`` (a torchvision ResNet under ``encoder.encoder.`` and
a DepthDecoder of ``upconvs0``, ``upconvs1``, ``dispconvs``: reflection-padded 3x3 convolutions, ELU,
BILINEAR x2 upsampling, depth ``1 / (10 sigmoid + 0.01)``) and ``pose_net.`` (SC-SfMLearner's PoseResNet:
``conv_squeeze``, ``convs_pose``); V2 adds ``rectify_net.``, used in training only (not converted). V1 and
V3 share the architecture. ``hyper_parameters['hparams']`` (an argparse Namespace, read as plain data)
names the version and the dataset, whose training size its ``inference.py`` resizes a photo to with
``cv2.resize(INTER_LINEAR)`` on the float image (``input_resize=linear``); images then enter as
``(x / 255 - 0.45) / 0.225``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.peers.convert import Converted, build, file_record, load_into, peer_config
from mgdepth.peers.layouts import depth_map, pose_map
from mgdepth.peers.reader import read_peer_file, state_dict_of

PEER = "SC-Depth"
# sc_depth_pl config.get_training_size: the size each dataset's models are trained and run at.
TRAINING_SIZE = {"kitti": (256, 832), "ddad": (384, 640), "nyu": (256, 320), "tum": (256, 320),
                 "bonn": (256, 320)}
VERSIONS = ("v1", "v2", "v3")
TRAINING_ONLY = ("rectify_net.",)  # SC-DepthV2's rotation rectification network


def _hparams(raw: dict) -> dict[str, Any]:
    hyper = raw.get("hyper_parameters")
    hparams = hyper.get("hparams", hyper) if isinstance(hyper, dict) else None
    return hparams if isinstance(hparams, dict) else {}


def _input_size(hparams: dict, path: Path, height: int | None, width: int | None) -> tuple[int, int]:
    if height is not None and width is not None:
        return height, width
    dataset = hparams.get("dataset_name")
    if dataset not in TRAINING_SIZE:
        raise MgdepthError(
            f"--ckpt {path} names no dataset of sc_depth_pl's ({', '.join(TRAINING_SIZE)}) in its "
            f"hyper_parameters (dataset_name={dataset!r}); give --height and --width of the model."
        )
    return TRAINING_SIZE[dataset]


def config(encoder: str, height: int, width: int) -> Config:
    return peer_config(
        depth_encoder=encoder, depth_upsample="bilinear", max_disparity=10.01, pose_decoder="sc-sfmlearner",
        rotation_mode="euler", height=height, width=width, input_resize="linear",
    )


def convert(ckpt: str | Path, height: int | None = None, width: int | None = None) -> Converted:
    """An sc_depth_pl Lightning checkpoint -> :class:`Converted` (DepthNet and PoseNet)."""
    path = Path(ckpt)
    raw = read_peer_file(path, "--ckpt")
    hparams = _hparams(raw)
    version = hparams.get("model_version", "v1")
    if version not in VERSIONS:
        known = ", ".join(VERSIONS)
        raise MgdepthError(f"--ckpt {path} is SC-Depth model_version {version!r}; known: {known}.")
    depth_state = state_dict_of(raw, path, "--ckpt", prefix="depth_net.")
    pose_state = state_dict_of(raw, path, "--ckpt", prefix="pose_net.")
    encoder = "resnet50" if "encoder.encoder.layer1.0.conv3.weight" in depth_state else "resnet18"
    h, w = _input_size(hparams, path, height, width)
    cfg = config(encoder, h, w)
    nets = build(cfg)
    load_into(nets.depth, depth_state, depth_map("encoder.encoder.", "decoder.", "sc-depth"), path, PEER,
              "--ckpt depth_net", extra_ok=("encoder.encoder.fc.",))
    load_into(nets.pose, pose_state, pose_map("encoder.encoder.", "decoder.", "sc-depth"), path, PEER,
              "--ckpt pose_net", extra_ok=("encoder.encoder.fc.",))
    skipped = sorted({k.split(".", 1)[0] for k in raw.get("state_dict", {}) if k.startswith(TRAINING_ONLY)})
    return Converted(cfg, nets, ("depth", "pose"), origin(path, version, hparams, h, w, skipped))


def origin(path: Path, version: str, hparams: dict, height: int, width: int, skipped: list[str]) -> dict:
    return {
        "peer": f"{PEER} {version}",
        "repository": "https://github.com/JiawangBian/sc_depth_pl",
        "files": [file_record(path, f"Lightning checkpoint (SC-Depth{version.upper()})")],
        "dataset": hparams.get("dataset_name"),
        "input": f"{width}x{height} RGB, (x / 255 - 0.45) / 0.225 (inference.py), inside the network",
        "resize": "cv2.resize INTER_LINEAR on the float image to the training size (inference.py RescaleTo)",
        "depth": "depth = 1 / (10 sigmoid + 0.01) (DepthDecoder)",
        "pose": "pose_net(target, source) = 0.01 x (tx, ty, tz, rx, ry, rz), Euler as SC-SfMLearner",
        "not_converted": ", ".join(skipped) + " (training only)" if skipped else "none",
    }
