"""Photometric refinement of relative poses against the model's own depth (not in the paper).

Two tools: :func:`refine_relative_poses` moves all six degrees of freedom of each pose;
:func:`translation_length_factors` only searches the length of each translation against chosen pixels
(the road, for a metric trajectory from the camera height).

The PoseNet regresses a pose from two images in one forward pass; on a 224x64 world it stays far
from the minimum of its own training objective (Eq. (4): 0.109 for the PoseNet's poses, 0.079 after
refinement, docs/method.md). Here each pose is a free 6-vector, started at the PoseNet's estimate and
moved by gradient descent on Eq. (4) between the target and the source warped with the DepthNet's
target depth (Eq. (3), out-of-view pixels left out) -- direct visual odometry on the learned depth.
Only the pose moves; depth and images are constants, so the scale stays the network's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from mgdepth import losses
from mgdepth.errors import MgdepthError
from mgdepth.geometry import inverse_warp, mat_to_pose_vec, pose_vec_to_mat

ROTATION_LR = 1e-3  # radians per Adam step at the start of the cosine schedule
TRANSLATION_LR = 1e-2  # relative to the pair's initial translation length (scale-free)


def refine_relative_poses(
    targets: torch.Tensor,
    sources: torch.Tensor,
    target_depth: torch.Tensor,
    T_init: torch.Tensor,
    K: torch.Tensor,
    steps: int = 30,
    alpha3: float = 0.85,
    rotation_mode: str = "euler",
) -> torch.Tensor:
    """Refined T_target->source (N,4,4) for N independent pairs.

    ``targets``/``sources`` (N,3,h,w) in [0,1], ``target_depth`` (N,1,h,w) > 0, ``T_init`` (N,4,4),
    ``K`` (3,3) or (N,3,3) at (h,w). ``steps`` Adam steps on the per-pair mean of Eq. (4) over in-view
    pixels, learning rate on a cosine from (ROTATION_LR, TRANSLATION_LR) to 0. Rotations move in
    radians; translations move relative to the pair's initial length, so the result does not depend
    on the network's (arbitrary monocular) scale. ``steps=0`` returns ``T_init``.
    """
    if steps < 0:
        raise MgdepthError(f"refinement steps must be >= 0, got {steps}")
    n = T_init.shape[0]
    if not (targets.shape[0] == sources.shape[0] == target_depth.shape[0] == n):
        raise MgdepthError(
            f"refinement needs as many targets, sources, depths and poses: got {targets.shape[0]}, "
            f"{sources.shape[0]}, {target_depth.shape[0]}, {n}"
        )
    if steps == 0 or n == 0:
        return T_init.clone()
    with torch.enable_grad(), torch.autocast(device_type=targets.device.type, enabled=False):
        # Fresh tensors: inputs made under inference_mode cannot take part in autograd.
        targets, sources = targets.detach().float().clone(), sources.detach().float().clone()
        depth = target_depth.detach().float().clone()
        K = K.detach().float().clone().expand(n, 3, 3)
        start = mat_to_pose_vec(T_init.detach().float().clone(), rotation_mode)  # (N,6): t, angles
        length = start[:, :3].norm(dim=1, keepdim=True)
        # A pair that starts at rest still needs a unit to move in: the median length of the batch.
        unit = torch.where(length > 1e-8, length, length.median().clamp(min=1e-3))
        d_trans = torch.zeros_like(start[:, :3], requires_grad=True)
        d_rot = torch.zeros_like(start[:, 3:], requires_grad=True)
        opt = torch.optim.Adam(
            [{"params": [d_rot], "lr": ROTATION_LR}, {"params": [d_trans], "lr": TRANSLATION_LR}]
        )
        for step in range(steps):
            decay = 0.5 * (1.0 + math.cos(math.pi * step / steps))
            for group, lr in zip(opt.param_groups, (ROTATION_LR, TRANSLATION_LR), strict=True):
                group["lr"] = lr * decay
            vec = torch.cat([start[:, :3] + unit * d_trans, start[:, 3:] + d_rot], dim=1)
            synth, valid = inverse_warp(sources, depth, pose_vec_to_mat(vec, rotation_mode), K)  # Eq. (3)
            error = losses.reconstruction_error(targets, synth, alpha3)  # Eq. (4)
            per_pair = (error * valid).flatten(1).sum(1) / valid.flatten(1).sum(1).clamp(min=1.0)
            opt.zero_grad(set_to_none=True)
            per_pair.sum().backward()  # pairs are independent: the sum gives each its own gradient
            opt.step()
        vec = torch.cat([start[:, :3] + unit * d_trans, start[:, 3:] + d_rot], dim=1).detach()
        return pose_vec_to_mat(vec, rotation_mode)


# The searched length factors: a coarse log grid over 0.5x-2x (12 % apart), then a fine one (2.9 % apart)
# around the coarse minimum; the fine minimum is refined by a parabola in log(factor).
COARSE_FACTORS = torch.logspace(math.log10(0.5), math.log10(2.0), 13, dtype=torch.float64)
FINE_STEPS = 9


def _pixel_error(targets, sources, depth, T, K, weights, alpha3):
    synth, valid = inverse_warp(sources, depth, T, K)  # Eq. (3)
    w = weights * valid
    error = losses.reconstruction_error(targets, synth, alpha3)  # Eq. (4)
    return (error * w).flatten(1).sum(1) / w.flatten(1).sum(1).clamp(min=1.0), w.flatten(1).sum(1)


def _search(targets, sources, depth, T, K, weights, alpha3, factors):
    """(N, F) mean Eq. (4) error over the weighted in-view pixels for each factor (N, F), and the
    (N,) smallest weighted pixel count over the factors."""
    errors, counts = [], []
    for j in range(factors.shape[1]):
        Ts = T.clone()
        Ts[:, :3, 3] = T[:, :3, 3] * factors[:, j : j + 1].to(T.dtype)
        e, c = _pixel_error(targets, sources, depth, Ts, K, weights, alpha3)
        errors.append(e.double())
        counts.append(c)
    return torch.stack(errors, 1), torch.stack(counts, 1).min(1).values


@dataclass(frozen=True)
class LengthSearch:
    """What :func:`translation_length_search` found for N pairs: ``factors`` (N,) float64, NaN where
    there is no clear minimum, and ``contrast`` (N,) float64, how deep the minimum is on the coarse
    0.5x-2x curve: ``(mean(error) - min(error)) / min(error)`` -- near 0 where the weighted pixels
    have no texture along the parallax (the length changes nothing), NaN without pixels."""

    factors: torch.Tensor
    contrast: torch.Tensor


def translation_length_factors(*args, **kwargs) -> torch.Tensor:
    """The ``factors`` of :func:`translation_length_search` (same arguments)."""
    return translation_length_search(*args, **kwargs).factors


def translation_length_search(
    targets: torch.Tensor,
    sources: torch.Tensor,
    target_depth: torch.Tensor,
    T: torch.Tensor,
    K: torch.Tensor,
    weights: torch.Tensor,
    alpha3: float = 0.85,
    min_pixels: int = 50,
) -> LengthSearch:
    """The (N,) float64 factor f of each translation: ``T`` with its translation times f minimises the
    mean of Eq. (4) over the ``weights`` pixels (e.g. the road) between the target and the source
    warped with ``target_depth`` (Eq. (3)); rotation and depth are held. NaN where no factor in
    0.5x-2x is a clear minimum (the error curve is flat or keeps falling at an end: a pair at rest,
    too few weighted pixels in view, or motion the depth cannot explain).

    Args:
        targets, sources: (N,3,h,w) in [0, 1].
        target_depth: (N,1,h,w) > 0, the depth of the targets in the units of ``T``'s translation.
        T: (N,4,4) T_target->source.
        K: (3,3) or (N,3,3) at (h, w).
        weights: (N,1,h,w) >= 0, the pixels the error is taken over.
        min_pixels: fewer weighted in-view pixels than this gives NaN.
    """
    n = T.shape[0]
    for name, x in (("targets", targets), ("sources", sources), ("target_depth", target_depth),
                    ("weights", weights)):
        if x.shape[0] != n or x.dim() != 4:
            raise MgdepthError(f"{name} must be (N,C,h,w) with N={n} pairs, got {tuple(x.shape)}")
    if n == 0:
        return LengthSearch(torch.zeros(0, dtype=torch.float64), torch.zeros(0, dtype=torch.float64))
    with torch.inference_mode(), torch.autocast(device_type=targets.device.type, enabled=False):
        targets, sources, depth = targets.float(), sources.float(), target_depth.float()
        weights, T = weights.float(), T.float()
        K = K.float().expand(n, 3, 3)
        coarse = COARSE_FACTORS.to(targets.device).expand(n, -1)
        e, coarse_counts = _search(targets, sources, depth, T, K, weights, alpha3, coarse)
        lowest = e.min(1).values
        contrast = (e.mean(1) - lowest) / lowest.clamp(min=1e-12)
        contrast = torch.where(coarse_counts > 0, contrast, torch.nan).cpu()
        k = e.argmin(1).clamp(1, coarse.shape[1] - 2)
        step = math.log(float(COARSE_FACTORS[1] / COARSE_FACTORS[0]))
        offsets = torch.linspace(-step, step, FINE_STEPS, dtype=torch.float64, device=targets.device)
        fine = coarse.gather(1, k[:, None]) * torch.exp(offsets)[None]
        e, counts = _search(targets, sources, depth, T, K, weights, alpha3, fine)
        j = e.argmin(1)
        inner = j.clamp(1, FINE_STEPS - 2)
        rows = torch.arange(n, device=targets.device)
        y0, y1, y2 = e[rows, inner - 1], e[rows, inner], e[rows, inner + 1]
        curvature = y0 - 2 * y1 + y2
        shift = torch.where(curvature > 0, 0.5 * (y0 - y2) / curvature.clamp(min=1e-12), 0.0).clamp(-1, 1)
        fine_step = float(offsets[1] - offsets[0])
        factor = fine[rows, inner] * torch.exp(shift * fine_step)
        # A clear minimum: inside the fine grid (itself centred inside the coarse one, so a coarse
        # minimum at an end of 0.5x-2x lands on a fine end too), the error rising on both sides.
        clear = (j == inner) & (curvature > 0) & (counts >= min_pixels)
        return LengthSearch(torch.where(clear, factor, torch.nan).cpu(), contrast)


def sequence_length_factor(factors: np.ndarray, lengths: np.ndarray) -> float | None:
    """One factor for a whole sequence: the path-length-weighted mean of the finite per-step factors
    (the factor that makes the summed translation lengths agree), or None when none is finite."""
    factors, lengths = np.asarray(factors, dtype=np.float64), np.asarray(lengths, dtype=np.float64)
    ok = np.isfinite(factors) & (lengths > 0)
    if not ok.any():
        return None
    return float((factors[ok] * lengths[ok]).sum() / lengths[ok].sum())


def estimate_refine_seconds(
    num_pairs: int, steps: int, height: int, width: int, device: torch.device, probe_pairs: int = 8
) -> float:
    """Seconds :func:`refine_relative_poses` will take for ``num_pairs`` pairs on ``device``, timed on
    ``probe_pairs`` random pairs for two steps (a fraction of a second) and scaled up, with 50 % margin.
    The demo keeps this much of its budget for the refinement."""
    import time

    if steps <= 0 or num_pairs <= 0:
        return 0.0
    gen = torch.Generator().manual_seed(0)
    images = torch.rand(2, probe_pairs, 3, height, width, generator=gen).to(device)
    depth = torch.full((probe_pairs, 1, height, width), 10.0, device=device)
    T = torch.eye(4, device=device).repeat(probe_pairs, 1, 1)
    T[:, 2, 3] = -0.5
    K = torch.tensor([[width / 2, 0, width / 2], [0, width / 2, height / 2], [0, 0, 1.0]], device=device)
    refine_relative_poses(images[0], images[1], depth, T, K, steps=1)  # warm-up: allocations, kernels
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    refine_relative_poses(images[0], images[1], depth, T, K, steps=2)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    per_pair_step = (time.perf_counter() - start) / (2 * probe_pairs)
    return 1.5 * per_pair_step * num_pairs * steps
