"""Adam whose fused kernel also runs on channels_last weights without copying them.

``torch.optim.Adam(fused=True)`` makes every non-contiguous tensor contiguous before its kernel and copies
it back after, so with ``channels_last=true`` every 4-D weight, its gradient and both moments are
transposed twice a step (on the ResNet-18 DepthNet + PoseNet, 122 ms instead of 72 ms a step on one
core: docs/performance.md). Adam is elementwise, so the kernel may as well see each tensor in its own
memory order: a channels_last (O, I, H, W) tensor is a contiguous (O, H, W, I) tensor once permuted.
The update, the state and ``state_dict`` are exactly torch's fused Adam; only the views differ. It
also gives the gradient (and moments) the parameter's layout first: torch 2.13's fused CPU kernel
computes a wrong update when a parameter and its gradient differ in memory format.
"""

from __future__ import annotations

import torch
from torch.optim.adam import adam as adam_update


def _like(t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``t`` with the strides of ``like`` (a copy only where they differ)."""
    return t if t.stride() == like.stride() else torch.empty_like(like).copy_(t)


def _dense_order(tensors: list[torch.Tensor]) -> list[torch.Tensor]:
    """Tensors of one layout as contiguous views where that layout is channels_last 4-D."""
    first = tensors[0]
    channels_last = first.dim() == 4 and first.is_contiguous(memory_format=torch.channels_last)
    if channels_last and not first.is_contiguous():
        return [t.permute(0, 2, 3, 1) for t in tensors]
    return tensors


class FusedAdam(torch.optim.Adam):
    """torch's fused Adam (no AMSGrad, no maximize, no capturable, no GradScaler inside the step) handing
    its kernel dense views of channels_last parameters, gradients and moments.

    Args:
        params: parameters or parameter groups, as for :class:`torch.optim.Adam`.
        lr, betas, weight_decay, eps: as for :class:`torch.optim.Adam` (L2 weight decay, not AdamW).
    """

    def __init__(self, params, lr: float, betas: tuple[float, float], weight_decay: float = 0.0,
                 eps: float = 1e-8) -> None:
        super().__init__(params, lr=lr, betas=betas, weight_decay=weight_decay, eps=eps, fused=True)
        # GradScaler must unscale first and call step() plainly, not hand its scale to the kernel.
        self._step_supports_amp_scaling = False

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
            for p in group["params"]:
                if p.grad is None:
                    continue
                if p.grad.is_sparse:
                    raise RuntimeError("FusedAdam does not support sparse gradients")
                state = self.state[p]
                if not state:  # the same state torch's fused Adam creates
                    state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                # torch's fused CPU kernel computes a wrong update when a parameter and its gradient
                # differ in layout (checked in tests/test_step.py), so all four share the parameter's.
                for key in ("exp_avg", "exp_avg_sq"):
                    state[key] = _like(state[key], p)
                views = _dense_order([p, _like(p.grad, p), state["exp_avg"], state["exp_avg_sq"]])
                for out, view in zip((params, grads, exp_avgs, exp_avg_sqs), views, strict=True):
                    out.append(view)
                steps.append(state["step"])
            if not params:
                continue
            beta1, beta2 = group["betas"]
            adam_update(
                params, grads, exp_avgs, exp_avg_sqs, [], steps,
                fused=True, foreach=False, capturable=False, differentiable=False,
                grad_scale=None, found_inf=None, has_complex=False,
                amsgrad=False, beta1=beta1, beta2=beta2, lr=group["lr"],
                weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
            )
        return loss
