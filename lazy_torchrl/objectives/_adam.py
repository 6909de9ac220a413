"""``torch.optim.Adam(fused=True)``'s step without its per-call Python bookkeeping, for the updaters.

Nothing here is public. ``Adam.step`` rebuilds its tensor lists, checks every option and groups
the tensors by device and dtype on every call. For BPQL's networks at HalfCheetah sizes on one CPU
thread that took about 0.15 ms of a 0.35 ms step (the rest is the fused kernel), ~2% of a whole
update. :func:`adam_step` calls the same kernel (``torch._fused_adam_``) with the same arguments
after the same step-count increment. It does so only for a ``torch.optim.Adam`` whose every
group is fused with the default options (no amsgrad, maximize, capturable, differentiable,
decoupled weight decay), whose every parameter has a gradient and an initialised state, with no
step hooks and no grad scaler; anything else is ``optimizer.step()`` itself.
"""
from __future__ import annotations

import torch
from torch.optim.optimizer import _global_optimizer_post_hooks, _global_optimizer_pre_hooks

__all__ = ["adam_step"]

_HAS_KERNEL = hasattr(torch, "_fused_adam_")
_PLAIN = {"fused": True, "amsgrad": False, "maximize": False, "capturable": False, "differentiable": False,
          "decoupled_weight_decay": False}


def adam_step(optimizer: torch.optim.Optimizer) -> None:
    """``optimizer.step()``, with the fused kernel called directly where that is the same."""
    calls = _kernel_calls(optimizer) if type(optimizer) is torch.optim.Adam and _HAS_KERNEL else None
    if calls is None:
        optimizer.step()
        return
    for params, grads, exp_avgs, exp_avg_sqs, steps, group in calls:
        beta1, beta2 = group["betas"]
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
                           beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                           maximize=False, grad_scale=None, found_inf=None)


def _kernel_calls(opt: torch.optim.Adam) -> list | None:
    """The kernel's arguments per group, or None where ``Adam.step`` must run itself."""
    if (_global_optimizer_pre_hooks or _global_optimizer_post_hooks or opt._optimizer_step_pre_hooks
            or opt._optimizer_step_post_hooks or getattr(opt, "grad_scale", None) is not None
            or getattr(opt, "found_inf", None) is not None):
        return None
    calls = []
    for group in opt.param_groups:
        if any(group.get(key) != value for key, value in _PLAIN.items()) or isinstance(group["lr"], torch.Tensor):
            return None
        params = group["params"]
        if not params:
            continue
        kind = (params[0].device, params[0].dtype)
        grads, exp_avgs, exp_avg_sqs, steps = [], [], [], []
        for p in params:
            grad, state = p.grad, opt.state.get(p)
            if (grad is None or not state or grad.is_sparse or p.is_complex()
                    or (p.device, p.dtype) != kind or (grad.device, grad.dtype) != kind):
                return None
            grads.append(grad)
            exp_avgs.append(state["exp_avg"])
            exp_avg_sqs.append(state["exp_avg_sq"])
            steps.append(state["step"])
        calls.append((params, grads, exp_avgs, exp_avg_sqs, steps, group))
    return calls
