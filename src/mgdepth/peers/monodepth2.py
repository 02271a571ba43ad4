"""monodepth2's trained models (nianticlabs/monodepth2): a model folder such as ``mono_640x192/`` with
``encoder.pth``, ``depth.pth`` and, for its monocular models, ``pose_encoder.pth`` and ``pose.pth``.

``encoder.pth`` is the ResNet encoder's state dict (``encoder.``, torchvision's names) plus ``height``,
``width`` and ``use_stereo`` (its ``trainer.save_model``); the other files are plain state dicts. Its
encoder normalises inside, ``(x - 0.45) / 0.225``; its DepthDecoder (``decoder.<n>``) is SC-SfMLearner's
layout with a sigmoid output that ``disp_to_depth(disp, 0.1, 100)`` maps to
``depth = 1 / (0.01 + 9.99 sigmoid)`` (``max_disparity=10``). Its separate pose encoder reads two
stacked images and its PoseDecoder (``net.<n>``, 12 outputs, the first 6 used) gives ``0.01 x``
(axis-angle, t); the trainer feeds the pair in temporal order and inverts the transform for a source
before the target (``pose_decoder=monodepth2``). ``test_simple.py`` resizes a photo with PIL's LANCZOS
(``input_resize=lanczos``) and the disparity back bilinearly.
"""

from __future__ import annotations

from pathlib import Path

from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.peers.convert import Converted, build, file_record, load_into, part_of, peer_config
from mgdepth.peers.layouts import depth_map, encoder_map, pose_map
from mgdepth.peers.reader import read_peer_file, state_dict_of

PEER = "monodepth2"
ENCODER_EXTRAS = ("height", "width", "use_stereo")
FILES = ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose.pth")


def _encoder_name(state: dict, path: Path) -> str:
    if "encoder.layer1.0.conv3.weight" in state:
        return "resnet50"
    if "encoder.layer1.0.conv2.weight" in state:
        return "resnet18"
    raise MgdepthError(f"{path} holds no monodepth2 ResnetEncoder (no encoder.layer1.0.* tensors).")


def _input_size(raw: dict, path: Path, height: int | None, width: int | None) -> tuple[int, int]:
    """The size ``encoder.pth`` records (what its test_simple.py feeds), unless given."""
    if height is not None and width is not None:
        return height, width
    stored = raw.get("height"), raw.get("width")
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in stored):
        raise MgdepthError(
            f"{path} records no input size (height/width); give --height and --width of the model."
        )
    return stored


def config(encoder: str, height: int, width: int) -> Config:
    return peer_config(
        depth_encoder=encoder, depth_upsample="nearest", max_disparity=10.0, pose_decoder="monodepth2",
        rotation_mode="axisangle", height=height, width=width, input_resize="lanczos",
    )


def convert(model_dir: str | Path, height: int | None = None, width: int | None = None) -> Converted:
    """A monodepth2 model folder -> :class:`Converted` (the pose networks where the folder has them)."""
    folder = Path(model_dir)
    if not folder.is_dir():
        raise MgdepthError(f"--model-dir {folder} is not a folder; give monodepth2's model folder "
                           "(e.g. mono_640x192/ with encoder.pth and depth.pth).")
    missing = [name for name in FILES[:2] if not (folder / name).exists()]
    if missing:
        raise MgdepthError(f"--model-dir {folder} has no {' or '.join(missing)}; give monodepth2's whole "
                           "model folder, which holds encoder.pth and depth.pth (and pose_encoder.pth, "
                           "pose.pth).")
    enc_path, dec_path = folder / "encoder.pth", folder / "depth.pth"
    enc_raw = read_peer_file(enc_path, "encoder.pth")
    enc_state = state_dict_of(enc_raw, enc_path, "encoder.pth", extras=ENCODER_EXTRAS)
    h, w = _input_size(enc_raw, enc_path, height, width)
    encoder = _encoder_name(enc_state, enc_path)
    with_pose = all((folder / name).exists() for name in FILES[2:])
    cfg = config(encoder, h, w)
    nets = build(cfg)
    dec_state = state_dict_of(read_peer_file(dec_path, "depth.pth"), dec_path, "depth.pth")
    _load_depth(nets.depth, enc_state, dec_state, enc_path, dec_path)
    files = [file_record(enc_path, f"ResnetEncoder ({encoder})"), file_record(dec_path, "DepthDecoder")]
    if with_pose:
        files += _load_pose(nets.pose, folder)
    networks = ("depth", "pose") if with_pose else ("depth",)
    return Converted(cfg, nets, networks, origin(files, h, w, bool(enc_raw.get("use_stereo"))))


def _load_depth(depth, enc_state: dict, dec_state: dict, enc_path: Path, dec_path: Path) -> None:
    load_into(depth.encoder, enc_state, encoder_map("encoder."), enc_path, PEER, "encoder.pth",
              extra_ok=("encoder.fc.",))
    decoder = part_of(iconvs=depth.iconvs, upconvs=depth.upconvs, disp_heads=depth.disp_heads)
    load_into(decoder, dec_state, depth_map("", "decoder.", "monodepth2"), dec_path, PEER, "depth.pth")


def _load_pose(pose, folder: Path) -> list[dict]:
    enc_path, dec_path = folder / "pose_encoder.pth", folder / "pose.pth"
    enc_state = state_dict_of(read_peer_file(enc_path, "pose_encoder.pth"), enc_path, "pose_encoder.pth")
    if "encoder.layer1.0.conv3.weight" in enc_state:
        raise MgdepthError(f"{enc_path} is a ResNet-50 pose encoder; mgdepth's PoseNet encoder is ResNet-18.")
    load_into(pose.encoder, enc_state, encoder_map("encoder."), enc_path, PEER, "pose_encoder.pth",
              extra_ok=("encoder.fc.",))
    dec_state = state_dict_of(read_peer_file(dec_path, "pose.pth"), dec_path, "pose.pth")
    load_into(part_of(pose_decoder=pose.pose_decoder), dec_state, pose_map("", "", "monodepth2"), dec_path,
              PEER, "pose.pth")
    return [
        file_record(enc_path, "pose ResnetEncoder (resnet18, 2 images)"),
        file_record(dec_path, "PoseDecoder"),
    ]


def origin(files: list[dict], height: int, width: int, stereo: bool) -> dict:
    return {
        "peer": PEER,
        "repository": "https://github.com/nianticlabs/monodepth2",
        "files": files,
        "trained_with_stereo": stereo,
        "input": f"{width}x{height} RGB in [0, 1]; (x - 0.45) / 0.225 inside the encoder",
        "resize": "PIL LANCZOS to the network size; disparity back bilinearly (test_simple.py)",
        "depth": "disp_to_depth(sigmoid, min 0.1, max 100): depth = 1 / (0.01 + 9.99 sigmoid)",
        "pose": "PoseDecoder frame 0: 0.01 x (axis-angle, t); pair in temporal order; a source before the "
        "target gives the inverse (trainer.py transformation_from_parameters(invert=frame_id < 0))",
        "not_converted": "none: MaskNet and the discriminator do not exist in monodepth2",
    }

