"""BPQL's gradients written by hand, for :class:`~lazy_torchrl.objectives.BPQLUpdater` (no autograd).

Nothing here is public. With a ReLU ``MLP`` critic and a ReLU ``MLP`` + ``NormalParamExtractor``
TanhNormal actor (what :func:`~lazy_torchrl.modules.make_bpql_modules` builds; the conditions
are :func:`~lazy_torchrl.objectives._mlp_gradients.build_fast_plan`'s), :class:`FusedGradients` computes
the same losses as ``BPQLLoss.forward`` and writes ``∂(loss_actor + loss_qvalue + loss_alpha)/∂θ``
straight into every parameter's ``.grad``: what ``forward`` followed by ``backward()`` gives, to
float rounding, from the same noise draws. BPQL's update is one fixed graph, so autograd's engine
and bookkeeping buy nothing here (``benchmarks/update_speed.py`` measures both paths).

:func:`fused_core` does the arithmetic on plain tensors only (the TensorDict reads and the noise
draws stay in :class:`FusedGradients`), so ``torch.compile`` traces it into one graph; eagerly it
reuses activation and gradient memory from call to call, compiled it leaves memory to inductor.

With ``B`` rows, ``N`` critics, ``y`` the target and ``a~ = c + h·tanh(u)``,
``u = loc + eps·scale`` (``c, h``: the action box's centre and half-range) the gradients are:

- critics: ``∂/∂Q_i(s, a) = 2 (Q_i(s, a) − y) / B`` on the data rows, back through every critic
  to its weights; ``∂/∂Q_i(s, a~) = −1/B`` where ``i`` is the row's minimum (``min``'s tie rule),
  else ``0``, so each such row goes back through that one critic only, to ``a~`` (half the work of
  back-propagating both critics' rows when ``N = 2``);
- actor: ``g_a = ∂/∂a~`` from that pass, ``k = α / B``;
  ``∂/∂u = g_a·h·(1 − tanh²u) + 2k·tanh(u)`` (the Jacobian term ``2(u + softplus(−2u))``);
  ``∂/∂loc = ∂/∂u``; ``∂/∂scale = ∂/∂u·eps − k / scale``; through
  ``scale = max(softplus(raw + b) + m, lb)``: ``∂/∂raw = ∂/∂scale·σ(raw + b)`` where the
  bound is not active; then back through the actor on the rows of ``x`` only;
- temperature: ``∂/∂log α = −mean(log π(a~|x) + H̄)`` (none with ``fixed_alpha``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import unravel_key
from torch import nn

from ._mlp_gradients import (
    Workspace,
    _buffers,
    _forward,
    _hidden_grad,
    bootstrap_target,
    build_fast_plan,
    critic_input,
    draw_noise,
    fast_tensors,
    relu_mlp_backward,
    tanh_normal_draw,
)

__all__ = ["FusedGradients", "fused_core", "fused_unsupported"]


def fused_unsupported(loss) -> str:
    """Why :class:`FusedGradients` cannot compute ``loss``'s gradients, or ``""`` if it can."""
    return build_fast_plan(loss)[1]


def _min_critic_action_grad(argmin, inputs, weights, action_cols: slice, grad_value: float):
    """``∂/∂a`` of ``grad_value · Σ_b min_i Q_i(s_b, a_b)``: each row back through its minimum critic.

    ``inputs[l]`` ``[N, B, in]`` is layer ``l``'s input for every critic, ``weights[l]`` ``[N, out, in]``,
    ``argmin`` ``[B]`` each row's minimum critic, ``action_cols`` where the action sits in the input.
    Rows are grouped by critic, so each row costs one critic's backward pass, not ``N``. Under
    ``torch.compile`` (whose graphs cannot have group sizes that depend on the data) every row goes
    back through every critic, with a zero gradient where that critic is not the minimum: the
    same numbers.
    """
    n_critics, rows = weights[0].shape[0], argmin.shape[0]
    if torch.compiler.is_compiling():
        g = (nn.functional.one_hot(argmin, n_critics).t().to(inputs[0].dtype) * grad_value).unsqueeze(-1)
        for i in reversed(range(1, len(weights))):
            g = _hidden_grad(g, weights[i], inputs[i], None)
        return torch.bmm(g, weights[0][:, :, action_cols]).sum(0)
    grad = inputs[0].new_empty(rows, action_cols.stop - action_cols.start)
    groups = torch.argsort(argmin, stable=True).split(torch.bincount(argmin, minlength=n_critics).tolist())
    for c, index in enumerate(groups):
        if index.numel() == 0:
            continue
        g = (weights[-1][c] * grad_value).expand(index.numel(), -1)  # at the one-output layer's input
        for i in reversed(range(1, len(weights))):
            g = torch.ops.aten.threshold_backward(g, inputs[i][c].index_select(0, index), 0)  # layer i-1's output
            w = weights[i - 1][c]
            g = torch.mm(g, w if i > 1 else w[:, action_cols])  # layer i-1's input (only the action's at i = 1)
        grad.index_copy_(0, index, g if len(weights) > 1 else g[:, action_cols])
    return grad


def fused_core(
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
    workspace,
    grads,
):
    """The losses and every gradient of one batch, from plain tensors (the formulas: module docstring).

    ``parts``/``next_parts``: the critic's in-key tensors now and next; ``eps``: the noise of the
    actor's draws on ``cat([x', x])``; ``target_entropy`` ``None`` for a fixed temperature.
    ``workspace`` and ``grads`` (a list of gradient tensors, critics' then actor's, written into)
    make it reuse memory from call to call; with both ``None`` it is a pure function, as
    ``torch.compile`` traces it. Returns ``(loss_actor, loss_qvalue, loss_alpha, entropy)``, the
    critics' errors ``Q_i(s, a) − y`` ``[N, B]``, the critics' and the actor's gradients (each a
    list) and that of ``log α`` (``None`` when fixed).
    """
    n = x.shape[0]
    # actor on cat([x', x]): loc, scale, the draws (x' first, as the loss does)
    actor_in = torch.cat([x_next, x])
    actor_out, actor_inputs = _forward(actor_in, actor, _buffers(workspace, "actor", actor_in))
    n_act = actor_out.shape[-1] // 2
    loc, raw = actor_out[:, :n_act], actor_out[:, n_act:]
    mapping, scale_lb = plan.actor_extractor.scale_mapping, plan.actor_extractor.scale_lb
    shifted = raw + mapping.bias
    scale = nn.functional.softplus(shifted) + mapping.min_val
    # softplus >= 0, so the lower bound can bind (and then stop the gradient) only below min_val
    unclamped = scale if mapping.min_val < scale_lb else None
    if unclamped is not None:
        scale = unclamped.clamp_min(scale_lb)
    u, squashed, log_probs = tanh_normal_draw(plan, loc, scale, eps)
    actions = squashed if plan.center is None else torch.addcmul(plan.center, plan.half_range, squashed)

    # critic: the target, then Q(s, a) (rows :n) and Q(s, a~) (rows n:) in one stacked pass
    target_value = bootstrap_target(
        critic_input(next_parts, action_pos, actions[:n]),
        reward,
        terminated,
        log_probs[:n],
        alpha,
        gamma,
        target,
        workspace,
    )
    critic_in = torch.cat([torch.cat(parts, -1), critic_input(parts, action_pos, actions[n:])])
    critic_in = critic_in.expand(online[0].shape[0], -1, -1)
    q, critic_inputs = _forward(critic_in, online, _buffers(workspace, "critic", critic_in))
    q = q.squeeze(-1)
    error = q[:, :n] - target_value
    min_q, argmin = q[:, n:].min(0)
    mean_log_prob = log_probs[n:].mean()
    # loss_alpha = mean(−log α (log π + H̄)), whose gradient in log α is alpha_grad
    alpha_grad = None if target_entropy is None else -(mean_log_prob + target_entropy)
    losses = (
        alpha * mean_log_prob - min_q.mean(),
        error.square().sum() / n,
        torch.zeros_like(mean_log_prob) if alpha_grad is None else log_alpha * alpha_grad,
        -mean_log_prob,
    )

    # critic backward: the data rows give the critics' weights their gradient; a row of
    # Q(s, a~) reaches a~ through its minimum critic only
    weights = online[0::2]
    critic_grads = [None] * len(online) if grads is None else grads[: len(online)]
    relu_mlp_backward(
        torch.mul(error, 2.0 / n).unsqueeze(-1),
        [h[:, :n] for h in critic_inputs],
        weights,
        slice(None),
        _buffers(workspace, "critic_grad", critic_in),
        critic_grads,
    )
    start = sum(part.shape[-1] for part in parts[:action_pos])
    grad_action = _min_critic_action_grad(
        argmin, [h[:, n:] for h in critic_inputs], weights, slice(start, start + n_act), -1.0 / n
    )

    # actor backward: through the squashing, the draw and the scale mapping, then the MLP
    k = alpha / n
    if plan.half_range is not None:
        grad_action = grad_action * plan.half_range
    sq = squashed[n:]
    grad_u = torch.addcmul(grad_action, grad_action, sq * sq, value=-1.0).addcmul_(sq, k, value=2.0)  # = ∂/∂loc
    grad_raw = torch.addcmul(-k / scale[n:], grad_u, eps[n:]).mul_(torch.sigmoid(shifted[n:]))
    if unclamped is not None:
        grad_raw.masked_fill_(unclamped[n:] < scale_lb, 0.0)
    actor_grads = [None] * len(actor) if grads is None else grads[len(online) :]
    relu_mlp_backward(
        torch.cat([grad_u, grad_raw], -1),
        [h[n:] for h in actor_inputs],
        actor[0::2],
        slice(None),
        _buffers(workspace, "actor_grad", u),
        actor_grads,
    )
    return losses, error, critic_grads, actor_grads, alpha_grad


class FusedGradients:
    """``fused(tensordict)``: the losses of ``loss`` on a batch (detached), gradients in ``.grad``.

    The gradients overwrite each parameter's ``.grad`` (they are not accumulated). Eagerly they
    live in tensors reused from call to call, so keep no reference to them across calls. With
    ``compile=True`` the computation (:func:`fused_core`, the noise drawn outside it) is
    ``torch.compile``-d on its first call, which takes seconds and needs a C++ compiler on CPU.
    The batch must be on the parameters' device; the noise is drawn there. The parameter tensors
    are read from the loss on the first call and kept; a copy (``copy.deepcopy``, pickle) reads its
    own loss's again.
    """

    def __init__(self, loss, compile: bool = False):
        plan, reason = build_fast_plan(loss)
        if plan is None:
            raise ValueError(f"the fused gradients cannot be computed: {reason}")
        self.loss, self.plan = loss, plan
        self.compiled = bool(compile)
        self._core = torch.compile(fused_core, dynamic=False, fullgraph=True) if compile else fused_core
        self._tensors = None  # the critics', their targets' and the actor's parameter tensors, as lists
        self._workspace = Workspace()
        self._grads = {}  # "critic" / "actor": [(parameter, its gradient tensor)]

    def __getstate__(self):  # the caches hold the loss's tensors, which a deep copy of the loss replaces
        return {**self.__dict__, "_tensors": None, "_grads": {}}

    def _grad_buffers(self, name: str, params: list) -> list:
        """One gradient tensor per parameter, reused while the parameters are the same tensors."""
        cached = self._grads.get(name)
        if (
            cached is None
            or len(cached) != len(params)
            or any(q is not p or g.shape != p.shape or g.device != p.device for (q, g), p in zip(cached, params))
        ):
            cached = self._grads[name] = [
                (p, torch.empty_like(p, memory_format=torch.contiguous_format)) for p in params
            ]
        return [g for _, g in cached]

    @torch.no_grad()
    def __call__(self, tensordict: TensorDictBase) -> TensorDict:
        loss, plan = self.loss, self.plan
        if self._tensors is None:
            self._tensors = fast_tensors(loss, plan)
        online, target, actor = self._tensors
        data = tensordict if tensordict.ndim == 1 else tensordict.reshape(-1)
        x = data.get(loss._actor_keys[0])
        if x.device != actor[0].device:
            raise ValueError(
                f"the batch is on {x.device}, the loss's parameters on {actor[0].device}: "
                f"move it there first (tensordict.to({str(actor[0].device)!r}))"
            )
        parts = [data.get(k) for k in loss._critic_keys]
        next_parts = [data.get(("next", *k)) for k in loss._critic_keys]
        reward = data.get(unravel_key(("next", loss.tensor_keys.reward)))
        n, n_act = x.shape[0], actor[-1].shape[0] // 2
        eps = draw_noise(actor[-1].new_empty(2 * n, n_act), n)  # x' first, as the loss draws them
        fixed, alpha = loss.fixed_alpha or loss.target_entropy is None, loss._alpha
        buffers = None if self.compiled else self._grad_buffers("critic", online) + self._grad_buffers("actor", actor)
        losses, error, critic_grads, actor_grads, alpha_grad = self._core(
            plan,
            data.get(("next", *loss._actor_keys[0])),
            x,
            parts,
            next_parts,
            loss._action_pos,
            reward,
            loss._terminated(data),
            eps,
            alpha,
            loss.log_alpha.detach(),
            None if fixed else loss.target_entropy,
            loss.value_estimator.gamma,
            actor,
            online,
            target,
            None if self.compiled else self._workspace,
            buffers,
        )
        tensordict.set(loss.tensor_keys.priority, error.abs().amax(0).reshape(tensordict.batch_size))
        for p, g in zip((*online, *actor), (*critic_grads, *actor_grads)):
            p.grad = g
        log_alpha = loss.log_alpha
        if alpha_grad is not None and isinstance(log_alpha, nn.Parameter) and log_alpha.requires_grad:
            log_alpha.grad = alpha_grad.reshape(log_alpha.shape)
        names = ("loss_actor", "loss_qvalue", "loss_alpha", "entropy")
        return TensorDict({**dict(zip(names, losses)), "alpha": alpha}, batch_size=[])
