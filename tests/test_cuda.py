"""The CUDA paths give the CPU's numbers: the warp, one full training step (losses and every gradient),
mixed-precision steps, the photometric pose refinement, and a run trained on the GPU that loads and
predicts on the CPU. Skipped where torch sees no GPU (CI has none); ``tools/gpu_check.sh`` runs them
where the device tool lends one (``python -m pytest -m cuda``)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from tests.helpers import plane_batch, smooth_image, tiny_config, tiny_train_args, write_tiny_dataset

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device (CI has none)"),
]


@pytest.fixture(autouse=True)
def _fp32_on_the_gpu():
    # cuDNN's TF32 convolutions differ from fp32 by ~1e-3; these comparisons want fp32 on both sides.
    saved = torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32
    torch.backends.cudnn.allow_tf32 = torch.backends.cuda.matmul.allow_tf32 = False
    yield
    torch.backends.cudnn.allow_tf32, torch.backends.cuda.matmul.allow_tf32 = saved


def _to(batch: dict[str, torch.Tensor], device: str) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in batch.items()}


def _relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach().double().cpu(), b.detach().double().cpu()
    return float((a - b).norm() / b.norm().clamp_min(1e-12))


def test_the_warp_on_cuda_equals_the_cpus():
    from mgdepth.geometry import inverse_warp
    from tests.plane_scene import two_views

    views = two_views(48, 64, dtype=torch.float32)
    args = (views["img_s"], views["depth_t"], views["T_t2s"], views["K"])
    warped, valid = inverse_warp(*args)
    warped_gpu, valid_gpu = inverse_warp(*(a.cuda() for a in args))
    assert 0.1 < float(valid.mean()) < 1.0  # part of the target falls outside the source
    assert torch.equal(valid, valid_gpu.cpu())
    assert torch.allclose(warped, warped_gpu.cpu(), atol=1e-5)


def _step_on(device: str, nets, cfg, batch, precision_mode: str = "none"):
    from mgdepth.train.step import Precision, make_optimizers, train_step

    nets = nets.to(torch.device(device))
    opts = make_optimizers(nets, cfg)
    precision = Precision.create(torch.device(device), precision_mode)
    result = train_step(nets, opts, _to(batch, device), cfg, 0, precision)
    grads = {
        f"{name}.{p_name}": p.grad
        for name, module in nets.modules().items()
        for p_name, p in module.named_parameters()
        if p.grad is not None
    }
    return result, grads


def test_a_training_step_of_the_full_model_on_cuda_gives_the_cpus_losses_and_gradients():
    from mgdepth.networks import build_networks

    cfg = tiny_config("bmp", rec_valid_mask="max_error", pose_encoder="resnet18")
    torch.manual_seed(0)
    nets = build_networks(cfg)
    batch = plane_batch()
    cpu_result, cpu_grads = _step_on("cpu", copy.deepcopy(nets), cfg, batch)
    gpu_result, gpu_grads = _step_on("cuda", copy.deepcopy(nets), cfg, batch)
    assert not cpu_result.skipped and not gpu_result.skipped
    for key in ("rec", "smooth", "scale", "mask", "gan", "disc", "total"):
        assert gpu_result.losses[key] == pytest.approx(cpu_result.losses[key], rel=1e-4, abs=1e-7), key
    assert set(gpu_grads) == set(cpu_grads)
    assert any(name.startswith("disc.") for name in cpu_grads)  # the discriminator's update too
    worst = max(cpu_grads, key=lambda n: _relative_error(gpu_grads[n], cpu_grads[n]))
    assert _relative_error(gpu_grads[worst], cpu_grads[worst]) < 1e-3, worst


@pytest.mark.parametrize("mode", ["bf16", "fp16"])
def test_mixed_precision_steps_on_cuda_stay_finite_and_train(mode):
    from mgdepth.networks import build_networks
    from mgdepth.train.step import Precision, make_optimizers, train_step

    cfg = tiny_config("bmp", amp=mode)
    torch.manual_seed(0)
    nets = build_networks(cfg).to(torch.device("cuda"))
    before = {k: v.detach().clone() for k, v in nets.depth.state_dict().items()}
    opts = make_optimizers(nets, cfg)
    precision = Precision.create(torch.device("cuda"), mode)
    assert (precision.scaler is not None) == (mode == "fp16")  # fp16 needs the loss scaler
    batch = _to(plane_batch(), "cuda")
    results = [train_step(nets, opts, batch, cfg, i, precision) for i in range(4)]
    # fp16's scaler may skip its first steps while it finds its scale; later ones must apply.
    assert not results[-1].skipped
    assert all(np.isfinite(list(r.losses.values())).all() for r in results)
    after = nets.depth.state_dict()
    assert any(v.is_floating_point() and not torch.equal(v, before[k]) for k, v in after.items())


def test_pose_refinement_on_cuda_equals_the_cpus():
    from mgdepth.inference.pose_refine import refine_relative_poses
    from tests.test_pose_refine import _perturbed, _scene

    tgt, src, depth, truth, K = _scene()
    start = _perturbed(truth)
    cpu = refine_relative_poses(tgt, src, depth, start, K, 20)
    gpu = refine_relative_poses(*(x.cuda() for x in (tgt, src, depth, start, K)), 20)
    assert torch.allclose(cpu, gpu.cpu(), atol=1e-4)
    assert float((cpu - start).abs().max()) > 1e-3  # it did move


def test_a_run_trained_on_cuda_loads_and_predicts_on_the_cpu(tmp_path, capsys):
    from mgdepth.api import load_model
    from mgdepth.cli import main

    data = write_tiny_dataset(tmp_path / "data", frames=6)
    run = tmp_path / "run"
    args = ["train", "--data", str(data), "--out", str(run), "--no-progress", *tiny_train_args()]
    code = main([*args, "device=cuda", "epochs=1", "epoch_size=2", "num_scales=2"])
    assert code == 0, capsys.readouterr().err
    on_gpu, on_cpu = load_model(run, device="cuda"), load_model(run, device="cpu")
    assert on_gpu.device.type == "cuda" and on_cpu.device.type == "cpu"
    frames = [smooth_image((40, 80), seed) for seed in range(3)]
    depth_gpu, depth_cpu = on_gpu.predict_depth(frames[0]), on_cpu.predict_depth(frames[0])
    assert depth_gpu.shape == depth_cpu.shape == (40, 80)
    np.testing.assert_allclose(depth_gpu, depth_cpu, rtol=1e-3)
    poses_gpu, poses_cpu = on_gpu.predict_relative_poses(frames), on_cpu.predict_relative_poses(frames)
    np.testing.assert_allclose(poses_gpu, poses_cpu, atol=1e-5)
