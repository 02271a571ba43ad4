"""SC-SfMLearner's trained models (JiawangBian/SC-SfMLearner-Release): ``dispnet_model_best.pth.tar``
(DispResNet, ResNet-18 or ResNet-50) and ``exp_pose_model_best.pth.tar`` (PoseResNet, ResNet-18).

Both files are ``{'epoch': N, 'state_dict': ...}`` (its ``utils.save_checkpoint``). Its DispResNet is a
torchvision ResNet (``encoder.encoder.``) and monodepth2's DepthDecoder (``decoder.decoder.<n>``: 3x3
convolutions padded by reflection, ELU, nearest x2 upsampling, widths 16..256) with disparity
``10 sigmoid + 0.01`` and depth ``1 / disparity``; images enter as ``(x / 255 - 0.45) / 0.225``.
Its PoseResNet reads ``cat(target, source)`` and gives ``0.01 x`` (t, Euler r) of the transform from
target to source camera coordinates. Its ``run_inference.py`` resizes a photo with SciPy's
``misc.imresize`` (``input_resize=imresize``), and eval-depth's ``--resize sc-sfmlearner`` is its
``eval_depth.py``.
"""

from __future__ import annotations

from pathlib import Path

from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.peers.convert import Converted, build, file_record, load_into, peer_config
from mgdepth.peers.layouts import depth_map, pose_map
from mgdepth.peers.reader import read_peer_file, state_dict_of

PEER = "SC-SfMLearner"
INPUT_HW = (256, 832)  # its KITTI models (run_inference.py --img-height 256 --img-width 832)


def _depth_encoder(state: dict, path: Path) -> str:
    """ResNet-18 or -50, from the file itself: a Bottleneck block has a conv3."""
    if "encoder.encoder.layer1.0.conv3.weight" in state:
        return "resnet50"
    if "encoder.encoder.layer1.0.conv2.weight" in state:
        return "resnet18"
    raise MgdepthError(
        f"--depth {path} holds no SC-SfMLearner DispResNet encoder (no encoder.encoder.layer1.0.* tensors); "
        "expected its dispnet_model_best.pth.tar or dispnet_checkpoint.pth.tar."
    )


def config(encoder: str, height: int, width: int) -> Config:
    return peer_config(
        depth_encoder=encoder, depth_upsample="nearest", max_disparity=10.01, pose_decoder="sc-sfmlearner",
        rotation_mode="euler", height=height, width=width, input_resize="imresize",
    )


def convert(depth: str | Path, pose: str | Path | None = None, height: int | None = None,
            width: int | None = None) -> Converted:
    """SC-SfMLearner's DispResNet file (and PoseResNet file) -> :class:`Converted`. Its files do not
    record the input size: 832x256 (its KITTI models) unless ``height``/``width`` are given."""
    depth = Path(depth)
    depth_state = state_dict_of(read_peer_file(depth, "--depth"), depth, "--depth")
    encoder = _depth_encoder(depth_state, depth)
    h, w = (height, width) if height is not None and width is not None else INPUT_HW
    cfg = config(encoder, h, w)
    nets = build(cfg)
    load_into(nets.depth, depth_state, depth_map("encoder.encoder.", "decoder.decoder.", "monodepth2"),
              depth, PEER, "--depth", extra_ok=("encoder.encoder.fc.",))
    files = [file_record(depth, f"DispResNet ({encoder})")]
    if pose is not None:
        pose = Path(pose)
        pose_state = state_dict_of(read_peer_file(pose, "--pose"), pose, "--pose")
        load_into(nets.pose, pose_state, pose_map("encoder.encoder.", "decoder.", "monodepth2"),
                  pose, PEER, "--pose", extra_ok=("encoder.encoder.fc.",))
        files.append(file_record(pose, "PoseResNet (resnet18)"))
    return Converted(cfg, nets, ("depth", "pose") if pose is not None else ("depth",), origin(files, h, w))


def origin(files: list[dict], height: int, width: int) -> dict:
    return {
        "peer": PEER,
        "repository": "https://github.com/JiawangBian/SC-SfMLearner-Release",
        "files": files,
        "input": f"{width}x{height} RGB, (x / 255 - 0.45) / 0.225 (run_inference.py), inside the network",
        "resize": "scipy.misc.imresize (bytescale, PIL bilinear) to the network size, as run_inference.py",
        "depth": "disparity = 10 sigmoid + 0.01 (alpha 10, beta 0.01); depth = 1 / disparity",
        "pose": "pose_net(target, source) = 0.01 x (tx, ty, tz, rx, ry, rz); R = Rx Ry Rz (Euler); "
        "[R | t] maps target-camera to source-camera coordinates",
        "not_converted": "none: MaskNet and the discriminator do not exist in SC-SfMLearner",
    }
