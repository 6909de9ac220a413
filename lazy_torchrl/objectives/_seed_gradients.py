"""BPQL's hand-written gradients for ``K`` seeds at once, for :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater`.

Nothing here is public. :func:`seeds_core` is :func:`~lazy_torchrl.objectives._bpql_gradients.fused_core`
(whose module docstring gives the formulas) with a leading seed dimension on every tensor: the ``K``
actors are one stack of weights ``[K, out, in]`` and the ``K·N`` critics one stack ``[K·N, out, in]``
(seed-major: seed ``k``'s critic ``i`` is entry ``k·N + i``), so every layer of every seed is one
batched matrix product (:func:`torch.bmm`) and the number of operations per update does not grow
with ``K``. Each seed's numbers depend on that seed's batch, noise and parameters only.

One difference in how the work is laid out: the gradient of ``min_i Q_i(s, a~)`` in ``a~`` sends every
row back through every critic, with a zero gradient where the critic is not that row's minimum (what
``fused_core`` does under ``torch.compile``), instead of grouping the rows by their minimum critic:
group sizes differ from seed to seed, so grouped rows cannot be one batched product.
"""

from __future__ import annotations

import torch
from torch import nn

from ._mlp_gradients import _buffers, _forward, _hidden_grad, critic_input, relu_mlp_backward, tanh_normal_draw

__all__ = ["seeds_core"]


def _min_critic_action_grad(argmin, inputs, weights, n_critics: int, action_cols: slice, grad_value: float):
    """``∂/∂a`` of ``grad_value · Σ_b min_i Q_i(s_b, a_b)`` for every seed, ``[K, B, |A|]``.

    ``argmin`` ``[K, B]``; ``inputs[l]`` ``[K·N, B, in]`` layer ``l``'s input; ``weights[l]`` ``[K·N, out, in]``.
    """
    seeds, rows = argmin.shape
    g = nn.functional.one_hot(argmin, n_critics).to(inputs[0].dtype).transpose(1, 2)  # [K, N, B]
    g = (g * grad_value).reshape(seeds * n_critics, rows, 1)
    for i in reversed(range(1, len(weights))):
        g = _hidden_grad(g, weights[i], inputs[i], None)
    grad = torch.bmm(g, weights[0][:, :, action_cols])
    return grad.view(seeds, n_critics, rows, -1).sum(1)


def _stacked_critics(h, n_critics: int):
    """``h`` ``[K, B, in]`` repeated for each of a seed's ``N`` critics: ``[K·N, B, in]``."""
    seeds, rows, width = h.shape
    return h.unsqueeze(1).expand(seeds, n_critics, rows, width).reshape(seeds * n_critics, rows, width)


def seeds_core(
    plan,
    x_next,
    x,
    parts,
    next_parts,
    action_pos: int,
    reward,
    terminated,
    eps,
    alpha,
    log_alpha,
    target_entropy,
    gamma: float,
    actor: list,
    online: list,
    target: list,
    n_critics: int,
    workspace,
    grads: list,
):
    """The losses and every gradient of ``K`` seeds' batches, from plain tensors.

    Every data tensor has the seed first: ``x``/``x_next`` ``[K, B, in]``, ``parts``/``next_parts``
    (the critic's in-key tensors) ``[K, B, d]``, ``reward``/``terminated`` ``[K, B, 1]``, ``eps`` ``[K, 2B, |A|]``
    (the noise of the actor's draws on ``cat([x', x])``); ``alpha``/``log_alpha`` ``[K]``;
    ``target_entropy`` ``None`` for a fixed temperature. ``actor`` holds ``[K, out, in]``/``[K, out]``
    tensors, ``online``/``target`` ``[K·N, out, in]``/``[K·N, out]`` ones; ``grads`` (critics' then
    actor's, shaped like them) are written into. Returns ``(loss_actor, loss_qvalue, loss_alpha,
    entropy)`` (each ``[K]``), the critics' errors ``Q_i(s, a) − y`` ``[K, N, B]`` and the gradient of
    ``log α`` ``[K]`` (``None`` when fixed).
    """
    seeds, n = x.shape[0], x.shape[1]
    actor_in = torch.cat([x_next, x], 1)
    actor_out, actor_inputs = _forward(actor_in, actor, _buffers(workspace, "actor", actor_in))
    n_act = actor_out.shape[-1] // 2
    loc, raw = actor_out[..., :n_act], actor_out[..., n_act:]
    mapping, scale_lb = plan.actor_extractor.scale_mapping, plan.actor_extractor.scale_lb
    shifted = raw + mapping.bias
    scale = nn.functional.softplus(shifted) + mapping.min_val
    unclamped = scale if mapping.min_val < scale_lb else None
    if unclamped is not None:
        scale = unclamped.clamp_min(scale_lb)
    u, squashed, log_probs = tanh_normal_draw(plan, loc, scale, eps)
    actions = squashed if plan.center is None else torch.addcmul(plan.center, plan.half_range, squashed)

    # the target y = r + γ (1 − terminated) (min_i Q̄_i(s', a') − α log π(a'|x')), [K, B]
    next_in = _stacked_critics(critic_input(next_parts, action_pos, actions[:, :n]), n_critics)
    next_q = _forward(next_in, target, _buffers(workspace, "target", next_in))[0]
    next_q = next_q.view(seeds, n_critics, n, 1).min(1)[0]
    next_value = next_q - alpha.view(seeds, 1, 1) * log_probs[:, :n].unsqueeze(-1)
    target_value = (reward + gamma * next_value.masked_fill_(terminated, 0.0)).squeeze(-1)

    # Q(s, a) (rows :n) and Q(s, a~) (rows n:) of every seed's critics in one stacked pass
    critic_in = torch.cat([torch.cat(parts, -1), critic_input(parts, action_pos, actions[:, n:])], 1)
    critic_in = _stacked_critics(critic_in, n_critics)
    q, critic_inputs = _forward(critic_in, online, _buffers(workspace, "critic", critic_in))
    q = q.view(seeds, n_critics, 2 * n)
    error = q[..., :n] - target_value.unsqueeze(1)
    min_q, argmin = q[..., n:].min(1)
    mean_log_prob = log_probs[:, n:].mean(-1)
    alpha_grad = None if target_entropy is None else -(mean_log_prob + target_entropy)
    losses = (
        alpha * mean_log_prob - min_q.mean(-1),
        error.square().sum((1, 2)) / n,
        torch.zeros_like(mean_log_prob) if alpha_grad is None else log_alpha * alpha_grad,
        -mean_log_prob,
    )

    weights = online[0::2]
    relu_mlp_backward(
        torch.mul(error, 2.0 / n).view(seeds * n_critics, n, 1),
        [h[:, :n] for h in critic_inputs],
        weights,
        slice(None),
        _buffers(workspace, "critic_grad", critic_in),
        grads[: len(online)],
    )
    start = sum(part.shape[-1] for part in parts[:action_pos])
    grad_action = _min_critic_action_grad(
        argmin, [h[:, n:] for h in critic_inputs], weights, n_critics, slice(start, start + n_act), -1.0 / n
    )

    k = (alpha / n).view(seeds, 1, 1)
    if plan.half_range is not None:
        grad_action = grad_action * plan.half_range
    sq = squashed[:, n:]
    grad_u = torch.addcmul(grad_action, grad_action, sq * sq, value=-1.0).addcmul_(sq, k, value=2.0)
    grad_raw = torch.addcmul(-k / scale[:, n:], grad_u, eps[:, n:]).mul_(torch.sigmoid(shifted[:, n:]))
    if unclamped is not None:
        grad_raw.masked_fill_(unclamped[:, n:] < scale_lb, 0.0)
    relu_mlp_backward(
        torch.cat([grad_u, grad_raw], -1),
        [h[:, n:] for h in actor_inputs],
        actor[0::2],
        slice(None),
        _buffers(workspace, "actor_grad", u),
        grads[len(online) :],
    )
    return losses, error, alpha_grad
