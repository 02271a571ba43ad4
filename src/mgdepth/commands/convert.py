"""`mgdepth convert`: a peer's trained model (SC-SfMLearner, monodepth2, SC-Depth) as an mgdepth
checkpoint folder that every command takes as --checkpoint or --init-from (docs/peer_models.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mgdepth.commands.paths import MAX_PEER_FILE_BYTES, declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import INPUT_FILE, INPUT_FOLDER, OUTPUT_FOLDER

NAME = "convert"
HELP = "convert a peer's trained model (SC-SfMLearner, monodepth2, SC-Depth) into an mgdepth checkpoint"

# Which inputs each peer takes (the others are refused, so a mistyped option does not pass silently).
INPUTS = {"sc-sfmlearner": ("depth", "pose"), "monodepth2": ("model_dir",), "sc-depth": ("ckpt",)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from", dest="peer", choices=tuple(INPUTS), required=True,
                        help="the project the model comes from")
    declare(
        parser.add_argument("--depth", type=Path, default=None, metavar="FILE",
                            help="sc-sfmlearner: its DispResNet file (dispnet_model_best.pth.tar)"),
        INPUT_FILE, max_bytes=MAX_PEER_FILE_BYTES, fmt="torch",
    )
    declare(
        parser.add_argument("--pose", type=Path, default=None, metavar="FILE",
                            help="sc-sfmlearner: its PoseResNet file (exp_pose_model_best.pth.tar); without "
                            "it the checkpoint holds the DepthNet only"),
        INPUT_FILE, max_bytes=MAX_PEER_FILE_BYTES, fmt="torch",
    )
    declare(
        parser.add_argument("--model-dir", type=Path, default=None, metavar="DIR",
                            help="monodepth2: its model folder (encoder.pth, depth.pth, pose_encoder.pth, "
                            "pose.pth)"),
        INPUT_FOLDER,
    )
    declare(
        parser.add_argument("--ckpt", type=Path, default=None, metavar="FILE",
                            help="sc-depth: its Lightning checkpoint (.ckpt) of SC-DepthV1, V2 or V3"),
        INPUT_FILE, max_bytes=MAX_PEER_FILE_BYTES, fmt="torch",
    )
    parser.add_argument("--height", type=int, default=None,
                        help="the model's input height where the file does not record it (SC-SfMLearner: "
                        "default 256; monodepth2 and SC-Depth record theirs)")
    parser.add_argument("--width", type=int, default=None, help="the model's input width (see --height)")
    declare(
        parser.add_argument("--out", type=Path, required=True, help="the checkpoint folder to write"),
        OUTPUT_FOLDER,
    )


def _check_inputs(args: argparse.Namespace) -> None:
    wanted = INPUTS[args.peer]
    given = [name for name in ("depth", "pose", "model_dir", "ckpt") if getattr(args, name) is not None]
    stray = [name for name in given if name not in wanted]
    if stray:
        takes = ", ".join("--" + n.replace("_", "-") for n in wanted)
        shown = ", ".join(
            f"--{n.replace('_', '-')} (of --from {next(p for p, names in INPUTS.items() if n in names)})"
            for n in stray
        )
        raise MgdepthError(f"--from {args.peer} takes {takes}, not {shown}; drop it or choose that --from.")
    first = wanted[0]
    if getattr(args, first) is None:
        raise MgdepthError(f"--from {args.peer} needs --{first.replace('_', '-')}.")


def run(args: argparse.Namespace) -> int:
    from mgdepth.peers.convert import check_out, describe, write_converted
    from mgdepth.peers.formats import convert_peer

    _check_inputs(args)
    check_out(args.out)  # before the conversion (seconds for a ResNet-50), not after it
    converted = convert_peer(args.peer, depth=args.depth, pose=args.pose, model_dir=args.model_dir,
                             ckpt=args.ckpt, height=args.height, width=args.width)
    folder = write_converted(converted, args.out)
    print(f"converted {describe(converted)} -> {folder}")
    if "pose" not in converted.networks:
        print("no pose network given: the checkpoint predicts depth only (add --pose FILE for trajectories)")
    return 0
