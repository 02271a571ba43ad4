"""`mgdepth export`: the DepthNet / PoseNet of a checkpoint as ONNX (opset 17) or TorchScript."""

from __future__ import annotations

import argparse
from pathlib import Path

from mgdepth.commands import add_checkpoint_argument, checkpoint_or_shipped
from mgdepth.commands.paths import declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import OUTPUT_FOLDER

NAME = "export"
HELP = "export the depth and pose networks of a checkpoint to ONNX or TorchScript (+ a JSON description)"

TOLERANCE = 1e-4  # largest relative difference to PyTorch accepted by the check after export


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_checkpoint_argument(parser)
    parser.add_argument("--format", choices=("onnx", "torchscript"), required=True)
    declare(
        parser.add_argument(
            "--out", type=Path, default=Path("exported"), help="output folder (default ./exported)"
        ),
        OUTPUT_FOLDER,
    )
    parser.add_argument("--height", type=int, default=None, help="input height (default: the checkpoint's)")
    parser.add_argument("--width", type=int, default=None, help="input width (default: the checkpoint's)")
    parser.add_argument(
        "--networks", default="depth,pose", help="comma-separated: depth, pose (default both)"
    )
    parser.add_argument(
        "--pose-masks",
        action="store_true",
        help="also output the MaskNet's finest-scale masks from the pose graph",
    )
    parser.add_argument(
        "--no-verify",
        action="store_true",
        help="skip running the exported graph against PyTorch after writing it",
    )


def run(args: argparse.Namespace) -> int:
    from mgdepth.checkpoint import load_networks, resolve_checkpoint
    from mgdepth.inference.export import export_networks, verify_export

    networks = tuple(n.strip() for n in args.networks.split(",") if n.strip())
    checkpoint = resolve_checkpoint(checkpoint_or_shipped(args.checkpoint))
    nets, cfg = load_networks(checkpoint, device="cpu")
    graphs = export_networks(
        nets,
        cfg,
        args.out,
        args.format,
        networks,
        args.height,
        args.width,
        with_masks=args.pose_masks,
        checkpoint=str(checkpoint),
    )
    for graph in graphs:
        line = f"wrote {graph.path} and {graph.meta_path.name}"
        if not args.no_verify:
            diff = verify_export(graph)
            if diff > TOLERANCE:
                raise MgdepthError(
                    f"{graph.path} differs from PyTorch by {diff:.3g} (relative) > {TOLERANCE:g}; "
                    "do not use it, and report this with your torch and onnxruntime versions."
                )
            line += f" (checked against PyTorch: max relative difference {diff:.2g})"
        print(line)
    return 0
