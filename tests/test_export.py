"""Exported graphs (ONNX through onnxruntime, TorchScript through torch.jit.load) give the PyTorch
networks' outputs on a batch size other than the traced one; the JSON beside them; the CLI."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from mgdepth.cli import main
from mgdepth.errors import MgdepthError
from mgdepth.inference.export import export_networks, max_relative_difference, run_exported
from tests.helpers import build_tiny_networks, save_tiny_run, tiny_model_config

RTOL = 1e-4


@pytest.fixture(scope="module")
def nets_cfg():
    cfg = tiny_model_config()
    return build_tiny_networks(cfg, seed=2), cfg


def batch_inputs(cfg, batch: int = 3):
    gen = torch.Generator().manual_seed(5)
    h, w = cfg.height, cfg.width
    image = torch.rand(batch, 3, h, w, generator=gen)
    sources = torch.rand(batch, cfg.sequence_length - 1, 3, h, w, generator=gen)
    return image, sources


def reference_outputs(nets, cfg, batch: int = 3):
    """The original (unfused, multi-scale) networks: what the graphs must reproduce."""
    image, sources = batch_inputs(cfg, batch)
    with torch.no_grad():
        disp = nets.depth(image)[0]
        poses, masks = nets.pose(image, sources)
    return (image, sources), disp.numpy(), poses.numpy(), masks[0].numpy()


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_exported_graphs_match_pytorch(nets_cfg, tmp_path, fmt):
    nets, cfg = nets_cfg
    graphs = export_networks(nets, cfg, tmp_path, fmt, with_masks=True, checkpoint="tiny")
    suffix = ".onnx" if fmt == "onnx" else ".pt"
    assert [g.path.name for g in graphs] == [f"depth{suffix}", f"pose{suffix}"]
    (image, sources), disp, poses, mask = reference_outputs(nets, cfg, batch=3)  # traced with batch 2
    (depth_out,) = run_exported(graphs[0].path, (image,))
    assert depth_out.shape == (3, 1, cfg.height, cfg.width)
    assert max_relative_difference(disp, depth_out) < RTOL
    assert float(disp.std()) > 1e-4  # a non-constant output, so the comparison means something
    pose_out, mask_out = run_exported(graphs[1].path, (image, sources))
    assert pose_out.shape == (3, cfg.sequence_length - 1, 6)
    assert max_relative_difference(poses, pose_out) < RTOL
    assert max_relative_difference(mask, mask_out) < RTOL
    assert np.abs(poses).max() > 1e-3

    meta = json.loads((tmp_path / f"depth{suffix}.json").read_text())
    assert meta["format"] == fmt and meta["file"] == f"depth{suffix}"
    assert meta["inputs"][0]["shape"] == ["batch", 3, cfg.height, cfg.width]
    assert meta["inputs"][0]["range"] == [0.0, 1.0] and "1 / disparity" in meta["outputs"][0]["meaning"]
    pose_meta = json.loads((tmp_path / f"pose{suffix}.json").read_text())
    assert [o["name"] for o in pose_meta["outputs"]] == ["poses", "mask"]
    assert "T_target->source" in pose_meta["outputs"][0]["meaning"]
    if fmt == "torchscript":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript
            loaded = torch.jit.load(str(graphs[0].path))
        assert not list(loaded.parameters())  # frozen: weights are constants of the graph
    else:
        import onnx

        model = onnx.load(str(graphs[0].path))
        assert model.opset_import[0].version == 17
        assert not any(n.op_type == "BatchNormalization" for n in model.graph.node)  # BN folded


@pytest.mark.slow
def test_export_command(tmp_path, capsys):
    run_dir = save_tiny_run(tmp_path / "run", nets=build_tiny_networks(tiny_model_config(), seed=4))
    out = tmp_path / "ts"
    rc = main(["export", "--checkpoint", str(run_dir), "--format", "torchscript", "--out", str(out),
               "--networks", "pose", "--height", "64", "--width", "64"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["pose.pt", "pose.pt.json"]
    assert "checked against PyTorch" in capsys.readouterr().out
    meta = json.loads((out / "pose.pt.json").read_text())
    assert meta["inputs"][1]["shape"] == ["batch", 2, 3, 64, 64]
    assert [o["name"] for o in meta["outputs"]] == ["poses"]
    (pose_out,) = run_exported(out / "pose.pt", (torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64)))
    assert pose_out.shape == (1, 2, 6)
    assert main(["export", "--checkpoint", str(run_dir), "--format", "onnx", "--networks", "disc"]) == 2
    assert "choose from depth, pose" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(run_dir), "--format", "onnx", "--height", "40"]) == 2
    assert "multiple of 32" in capsys.readouterr().err


def test_pose_masks_need_a_masknet(tmp_path):
    cfg = tiny_model_config(use_mask=False, mask_processing="none")
    with pytest.raises(MgdepthError, match="no MaskNet"):
        export_networks(build_tiny_networks(cfg), cfg, tmp_path, "onnx", networks=("pose",), with_masks=True)
    with pytest.raises(MgdepthError, match="does not exist"):
        run_exported(Path(tmp_path / "missing.onnx"), ())
