"""Export the DepthNet and the PoseNet to ONNX (opset 17) or TorchScript (trace + freeze).

Written per network, into one folder::

    depth.onnx | depth.pt        input  "image"   (B,3,H,W) float32 RGB in [0,1], dynamic batch
                                 output "disparity" (B,1,H,W); depth = 1 / disparity (relative scale)
    pose.onnx  | pose.pt         inputs "target" (B,3,H,W), "sources" (B,S,3,H,W) float32 RGB in [0,1]
                                 output "poses" (B,S,6) = (tx,ty,tz,rx,ry,rz) of T_target->source,
                                 optionally "mask" (B,S,H,W): the MaskNet's finest-scale masks
    <file>.json                  sizes, normalisation and output meaning (see :func:`describe`)

The DepthNet is exported BatchNorm-folded with only its finest head (``networks/fuse.py``); both graphs
do their own input normalisation, so callers feed plain [0,1] RGB.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.io import atomic_path, atomic_write_json
from mgdepth.networks.depth import MIN_DISP
from mgdepth.networks.fuse import finest_only, prepare_for_inference

FORMATS = ("onnx", "torchscript")
NETWORKS = ("depth", "pose")
OPSET = 17
SUFFIX = {"onnx": ".onnx", "torchscript": ".pt"}


class PoseOnly(nn.Module):
    """PoseMaskNet -> (poses,) or (poses, finest mask): a fixed tuple output, as graphs need."""

    def __init__(self, pose_net: nn.Module, with_mask: bool) -> None:
        super().__init__()
        self.net = pose_net
        self.with_mask = with_mask

    def forward(self, target: torch.Tensor, sources: torch.Tensor):
        poses, masks = self.net(target, sources)
        if self.with_mask and masks is not None:
            return poses, masks[0]
        return poses


@dataclass
class ExportedGraph:
    network: str  # "depth" or "pose"
    fmt: str  # "onnx" or "torchscript"
    path: Path
    meta_path: Path
    module: nn.Module  # the PyTorch module that was exported (for comparisons)
    example: tuple[torch.Tensor, ...]
    input_names: list[str]
    output_names: list[str]


def _check_size(height: int, width: int) -> None:
    for label, value in (("--height", height), ("--width", width)):
        if value < 32 or value % 32:
            raise MgdepthError(
                f"{label} {value} must be a positive multiple of 32 (the encoders downsample x32)"
            )


def export_modules(nets, cfg: Config, with_masks: bool = False) -> dict[str, nn.Module]:
    """The eval-mode modules that are exported: finest-only BN-folded DepthNet, pose-only PoseNet."""
    depth = finest_only(prepare_for_inference(nets.depth, channels_last=False)).eval()
    if with_masks and not cfg.use_mask:
        raise MgdepthError(
            "the checkpoint has no MaskNet (use_mask=false); export the pose network without masks"
        )
    pose = PoseOnly(nets.pose.eval().requires_grad_(False), with_masks).eval()
    return {"depth": depth, "pose": pose}


def example_inputs(
    network: str, cfg: Config, height: int, width: int, batch: int = 2
) -> tuple[torch.Tensor, ...]:
    """Seeded uniform [0,1] inputs of the exported shapes (the tracing example)."""
    gen = torch.Generator().manual_seed(0)
    if network == "depth":
        return (torch.rand(batch, 3, height, width, generator=gen),)
    sources = cfg.sequence_length - 1
    return (
        torch.rand(batch, 3, height, width, generator=gen),
        torch.rand(batch, sources, 3, height, width, generator=gen),
    )


def describe(
    graph_network: str,
    fmt: str,
    cfg: Config,
    height: int,
    width: int,
    file: str,
    with_masks: bool,
    checkpoint: str,
) -> dict[str, Any]:
    """The JSON written beside an exported graph: what every graph's says, then its network's own."""
    common = {
        "format": fmt,
        "file": file,
        "checkpoint": checkpoint,
        "opset": OPSET if fmt == "onnx" else None,
        "config": {
            k: getattr(cfg, k)
            for k in ("depth_encoder", "sequence_length", "use_mask", "rotation_mode", "height", "width")
        },
        "dynamic_axes": ["batch"],
    }
    if graph_network == "depth":
        return {**common, **_depth_description(cfg, height, width)}
    return {**common, **_pose_description(cfg, height, width, with_masks)}


# What each Config.depth_input_norm does to the [0, 1] input (networks/depth.py INPUT_NORMS).
_DEPTH_NORMS = {
    "imagenet": "(image - ImageNet mean) / ImageNet std",
    "sc": "(image - 0.45) / 0.225",
    "none": "none",
}


def _depth_description(cfg: Config, height: int, width: int) -> dict[str, Any]:
    """The DepthNet graph: its image input, its disparity output."""
    return {
        "network": "depth",
        "inputs": [
            {
                "name": "image",
                "shape": ["batch", 3, height, width],
                "dtype": "float32",
                "layout": "NCHW, RGB",
                "range": [0.0, 1.0],
            }
        ],
        "normalisation": f"inside the graph: {_DEPTH_NORMS[cfg.depth_input_norm]}; feed RGB / 255",
        "outputs": [
            {
                "name": "disparity",
                "shape": ["batch", 1, height, width],
                "dtype": "float32",
                "meaning": f"disparity of the finest scale, in ({MIN_DISP:g}, {cfg.max_disparity:g}); "
                "depth = 1 / disparity, in the network's relative (monocular) scale",
            }
        ],
        "batchnorm": "folded into the convolutions",
    }


def _pose_description(cfg: Config, height: int, width: int, with_masks: bool) -> dict[str, Any]:
    """The PoseNet graph: the snippet's target and sources in, the poses (and masks) out."""
    sources = cfg.sequence_length - 1
    return {
        "network": "pose",
        "inputs": [
            {
                "name": "target",
                "shape": ["batch", 3, height, width],
                "dtype": "float32",
                "layout": "NCHW, RGB",
                "range": [0.0, 1.0],
                "meaning": "the middle frame of the snippet",
            },
            {
                "name": "sources",
                "shape": ["batch", sources, 3, height, width],
                "dtype": "float32",
                "layout": "N,S,C,H,W, RGB",
                "range": [0.0, 1.0],
                "meaning": "the other frames of the snippet in temporal order",
            },
        ],
        "normalisation": "inside the graph: " + (
            "(x - 0.45) / 0.225" if cfg.pose_encoder == "resnet18" else "(x - 0.5) / 0.5"
        ),
        "outputs": _pose_outputs(cfg, height, width, with_masks),
    }


def _pose_outputs(cfg: Config, height: int, width: int, with_masks: bool) -> list[dict[str, Any]]:
    sources = cfg.sequence_length - 1
    outputs = [
        {
            "name": "poses",
            "shape": ["batch", sources, 6],
            "dtype": "float32",
            "meaning": "(tx, ty, tz, r1, r2, r3) of T_target->source for each source; rotation "
            + ("Euler (rx, ry, rz), R = Rx @ Ry @ Rz, radians" if cfg.rotation_mode == "euler"
               else "axis-angle (Rodrigues), radians")
            + "; translation in the depth network's scale; mgdepth.geometry.pose_vec_to_mat builds the "
            f"4x4 (rotation_mode={cfg.rotation_mode})",
        }
    ]
    if with_masks:
        outputs.append(
            {
                "name": "mask",
                "shape": ["batch", sources, height, width],
                "dtype": "float32",
                "meaning": "MaskNet mask at full resolution, in (0,1); M > theta is the Boolean "
                f"mask of Eq. (12), theta = {cfg.theta}",
            }
        )
    return outputs


@contextlib.contextmanager
def _quiet_export():
    """The TorchScript-based ONNX exporter and the tracer warn about things that do not apply here
    (deprecation of dynamo=False, shape values captured as constants in checks skipped when tracing)."""
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        yield


def _export_onnx(
    module: nn.Module,
    example: tuple[torch.Tensor, ...],
    path: Path,
    input_names: list[str],
    output_names: list[str],
) -> None:
    dynamic = {name: {0: "batch"} for name in [*input_names, *output_names]}
    with atomic_path(path) as tmp, _quiet_export(), torch.no_grad():
        torch.onnx.export(
            module,
            example,
            str(tmp),
            input_names=input_names,
            output_names=output_names,
            opset_version=OPSET,
            dynamic_axes=dynamic,
            do_constant_folding=True,
            dynamo=False,
        )


def _export_torchscript(module: nn.Module, example: tuple[torch.Tensor, ...], path: Path) -> None:
    with _quiet_export(), torch.no_grad():
        traced = torch.jit.trace(module, example, check_trace=False)
        frozen = torch.jit.freeze(traced.eval())
        with atomic_path(path) as tmp:
            torch.jit.save(frozen, str(tmp))


def export_networks(
    nets,
    cfg: Config,
    out_dir: str | Path,
    fmt: str = "onnx",
    networks: tuple[str, ...] = NETWORKS,
    height: int | None = None,
    width: int | None = None,
    with_masks: bool = False,
    checkpoint: str = "",
) -> list[ExportedGraph]:
    """Export the named networks of ``nets`` as ``fmt`` into ``out_dir``; returns what was written."""
    if fmt not in FORMATS:
        raise MgdepthError(f"export format {fmt!r} is unknown; choose one of {', '.join(FORMATS)}")
    unknown = [n for n in networks if n not in NETWORKS]
    if unknown or not networks:
        raise MgdepthError(f"--networks {','.join(networks)}: choose from {', '.join(NETWORKS)}")
    height = cfg.height if height is None else int(height)
    width = cfg.width if width is None else int(width)
    _check_size(height, width)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise MgdepthError(f"--out {out_dir} exists and is not a folder")
    modules = export_modules(nets, cfg, with_masks)
    written: list[ExportedGraph] = []
    for name in networks:
        module = modules[name]
        example = example_inputs(name, cfg, height, width)
        inputs = ["image"] if name == "depth" else ["target", "sources"]
        outputs = ["disparity"] if name == "depth" else (["poses", "mask"] if with_masks else ["poses"])
        path = out_dir / f"{name}{SUFFIX[fmt]}"
        try:
            if fmt == "onnx":
                _export_onnx(module, example, path, inputs, outputs)
            else:
                _export_torchscript(module, example, path)
        except MgdepthError:
            raise
        except (RuntimeError, ValueError, TypeError, ImportError) as err:
            raise MgdepthError(
                f"exporting the {name} network to {path} failed: {type(err).__name__}: {err}"
            ) from err
        meta = path.with_name(path.name + ".json")
        atomic_write_json(meta, describe(name, fmt, cfg, height, width, path.name, with_masks, checkpoint))
        written.append(ExportedGraph(name, fmt, path, meta, module, example, inputs, outputs))
    return written


# --------------------------------------------------------------------------- running exported graphs


def run_exported(path: str | Path, inputs: tuple[torch.Tensor, ...]) -> list[np.ndarray]:
    """Run an exported graph (.onnx with onnxruntime, .pt with torch.jit) on CPU; outputs as arrays."""
    path = Path(path)
    if not path.is_file():
        raise MgdepthError(f"exported graph {path} does not exist")
    if path.suffix == ".onnx":
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise MgdepthError(
                "running ONNX graphs needs onnxruntime: pip install 'mgdepth[export]'"
            ) from err
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        feed = {i.name: x.cpu().numpy() for i, x in zip(session.get_inputs(), inputs, strict=True)}
        return [np.asarray(o) for o in session.run(None, feed)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # recent torch releases deprecate TorchScript
        module = torch.jit.load(str(path), map_location="cpu")
    with torch.inference_mode():
        out = module(*inputs)
    outs = out if isinstance(out, tuple | list) else (out,)
    return [o.cpu().numpy() for o in outs]


def max_relative_difference(reference: torch.Tensor | np.ndarray, other: np.ndarray) -> float:
    """max |a - b| / max(max |a|, tiny): one figure for "how far the export drifted"."""
    ref = np.asarray(
        reference.detach().cpu() if isinstance(reference, torch.Tensor) else reference, np.float64
    )
    other = np.asarray(other, np.float64)
    if ref.shape != other.shape:
        raise MgdepthError(f"exported output has shape {other.shape}, PyTorch gives {ref.shape}")
    return float(np.abs(ref - other).max() / max(np.abs(ref).max(), 1e-12))


def verify_export(graph: ExportedGraph, batch: int = 3) -> float:
    """Run the exported file on a batch of another size than traced (checks the dynamic batch) and
    return the largest relative difference to the PyTorch module over all outputs."""
    gen = torch.Generator().manual_seed(1)
    inputs = tuple(torch.rand(batch, *x.shape[1:], generator=gen) for x in graph.example)
    with torch.inference_mode():
        ref = graph.module(*inputs)
    refs = ref if isinstance(ref, tuple | list) else (ref,)
    outs = run_exported(graph.path, inputs)
    if len(outs) != len(refs):
        raise MgdepthError(f"{graph.path} gives {len(outs)} outputs, PyTorch {len(refs)}")
    return max(max_relative_difference(r, o) for r, o in zip(refs, outs, strict=True))
