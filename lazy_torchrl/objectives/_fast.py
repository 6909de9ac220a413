"""Plain-tensor kernels behind :class:`~lazy_torchrl.objectives.BPQLLoss`'s fast path.

Nothing here is public. :func:`build_fast_plan` inspects a loss's actor and critic and returns a
:class:`FastPlan` (what the fast path reads) or the reason why the networks are outside what it
computes, in which case the loss keeps TorchRL's generic ``SACLoss`` computation. The fast path
gives the same numbers (to float rounding) with fewer, larger operations:

- the ``N`` critics are one stack of weights (``[N, out, in]``, TorchRL's own layout of
  ``qvalue_network_params``) evaluated with batched matrix products (:func:`torch.bmm`);
- :class:`_CriticPass` evaluates ``Q_i(s, a)`` (critic loss) and ``Q_i(s, a~)`` (actor loss) in
  one batched pass whose backward gives the weights the gradient of the first block only and the
  actions that of the second block only: what SACLoss's two passes with live and detached
  parameters give;
- :class:`_ActorPass` evaluates the actor on ``x'`` (target, no gradient) and ``x`` in one pass
  whose backward uses the rows of ``x`` only;
- the TanhNormal draw and log-probability are written out (the same noise draws, in the same
  order, as ``Normal.rsample``; the same Jacobian formula as ``TanhTransform``);
- activations live in a :class:`Workspace` reused from update to update (at HalfCheetah sizes,
  fresh megabyte-sized activations cost ~375 page faults per update on CPU; reused ones none).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictModule, TensorDictModule
from torch import nn
from torch.autograd.function import once_differentiable
from torchrl.modules import MLP, TanhNormal
from torchrl.modules.distributions.utils import safetanh_noeps

__all__ = [
    "FastPlan", "Workspace", "build_fast_plan", "actor_loc_scale", "tanh_normal", "stacked_mlp", "critic_pass",
    "relu_mlp_backward", "tanh_normal_draw", "critic_input", "bootstrap_target", "draw_noise",
]

_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# TanhNormal options the fast path reproduces; any other keyword keeps the generic path.
_ADD_RELU = getattr(getattr(torch.ops.aten, "_add_relu_", None), "Tensor", None)  # a private aten kernel, CPU only
_TANH_NORMAL_KWARGS = {"low", "high", "tanh_loc", "safe_tanh", "event_dims", "upscale"}


@dataclass
class FastPlan:
    """What the fast path needs, resolved once from the loss's networks."""

    actor_net: nn.Module  # maps the actor input to a tuple holding loc and scale
    loc_index: int
    scale_index: int
    actor_names: list | None  # nested keys of the actor MLP's Linear layers, when actor_net is MLP + extractor
    actor_extractor: nn.Module | None  # its NormalParamExtractor
    safe_tanh: bool
    center: torch.Tensor | None  # (high + low) / 2, None for the default [-1, 1] box
    half_range: torch.Tensor | None  # (high - low) / 2
    log_half_range_sum: float  # sum(log(half_range)), 0 for [-1, 1]
    critic_names: list  # nested keys of the critic's Linear layers, in forward order


def _relu_mlp_layers(module: nn.Module) -> tuple[list | None, str]:
    """The Linear layers of a Linear/ReLU/.../Linear stack (nested nn.Sequential allowed)."""

    def flatten(m):
        return [x for child in m for x in flatten(child)] if isinstance(m, nn.Sequential) else [m]

    layers = flatten(module)
    for i, layer in enumerate(layers):
        expected = nn.Linear if i % 2 == 0 else nn.ReLU
        if type(layer) is not expected:
            return None, f"layer {i} is {type(layer).__name__}; the fast path needs Linear/ReLU alternating"
    if len(layers) % 2 == 0:
        return None, "it does not end with a Linear layer"
    if any(layer.bias is None for layer in layers[::2]):
        return None, "a Linear layer has no bias"
    return layers[::2], ""


def _critic_names(qvalue_network: TensorDictModule) -> tuple[list | None, str]:
    """Nested parameter keys of a ReLU MLP critic's Linear layers, or None and the reason."""
    module = qvalue_network.module
    if not isinstance(module, nn.Sequential):
        return None, f"the critic's module is a {type(module).__name__}, not an nn.Sequential / MLP"
    if len(qvalue_network.in_keys) > 1 and not isinstance(module, MLP):
        return None, "the critic has several in_keys but its module is not a torchrl MLP (which concatenates them)"
    if isinstance(module, MLP) and module._reshape_out:
        return None, "the critic's MLP reshapes its output"
    layers, reason = _relu_mlp_layers(module)
    if layers is None:
        return None, f"critic: {reason}"
    if layers[-1].out_features != 1:
        return None, f"the critic's last layer has {layers[-1].out_features} outputs, not 1"
    return _layer_names(qvalue_network, layers), ""


def _layer_names(module: nn.Module, layers: list) -> list:
    names = {id(m): name for name, m in module.named_modules()}
    return [tuple(names[id(layer)].split(".")) for layer in layers]


def _actor_parts(actor_network) -> tuple[dict | None, str]:
    mods = list(actor_network.module)
    if len(mods) != 2 or not isinstance(mods[0], TensorDictModule) or not isinstance(
        mods[1], ProbabilisticTensorDictModule
    ):
        return None, "the actor is not one TensorDictModule followed by its distribution module"
    head, prob = mods
    if len(head.in_keys) != 1:
        return None, "the actor's parameter module does not read exactly one key"
    if prob.distribution_class is not TanhNormal:
        name = getattr(prob.distribution_class, "__name__", prob.distribution_class)
        return None, f"the actor's distribution is {name}, not TanhNormal"
    kwargs = dict(prob.distribution_kwargs or {})
    unknown = set(kwargs) - _TANH_NORMAL_KWARGS
    if unknown:
        return None, f"TanhNormal keywords {sorted(unknown)} are not reproduced by the fast path"
    if kwargs.get("tanh_loc", False):
        return None, "TanhNormal(tanh_loc=True) is not reproduced by the fast path"
    if kwargs.get("event_dims", None) not in (None, 1):
        return None, "TanhNormal(event_dims != 1) is not reproduced by the fast path"
    td_keys = dict(zip(prob.dist_keys, prob.in_keys))
    if set(td_keys) != {"loc", "scale"}:
        return None, f"the distribution reads {sorted(td_keys)}, not loc and scale"
    out_keys = list(head.out_keys)
    try:
        loc_index, scale_index = out_keys.index(td_keys["loc"]), out_keys.index(td_keys["scale"])
    except ValueError:
        return None, "loc and scale are not outputs of the actor's parameter module"
    names = extractor = None
    net = head.module
    if (isinstance(net, nn.Sequential) and len(net) == 2 and isinstance(net[1], NormalParamExtractor)
            and (loc_index, scale_index) == (0, 1) and not (isinstance(net[0], MLP) and net[0]._reshape_out)):
        layers, _ = _relu_mlp_layers(net[0])
        if layers is not None:
            names, extractor = _layer_names(actor_network, layers), net[1]
    return dict(head=head, loc_index=loc_index, scale_index=scale_index, kwargs=kwargs,
                names=names, extractor=extractor), ""


def build_fast_plan(loss) -> tuple[FastPlan | None, str]:
    """A :class:`FastPlan` for ``loss`` (a BPQLLoss), or ``(None, reason)``."""
    if loss.loss_function != "l2":
        return None, f"loss_function={loss.loss_function!r} (the fast path computes 'l2')"
    actor, reason = _actor_parts(loss.actor_network)
    if actor is None:
        return None, reason
    names, reason = _critic_names(loss.qvalue_network)
    if names is None:
        return None, reason
    kwargs = actor["kwargs"]
    low = torch.as_tensor(kwargs.get("low", -1.0), dtype=torch.float32)
    high = torch.as_tensor(kwargs.get("high", 1.0), dtype=torch.float32)
    trivial = bool((low == -1.0).all() and (high == 1.0).all())
    half = (high - low) / 2
    return (
        FastPlan(
            actor_net=actor["head"].module,
            loc_index=actor["loc_index"],
            scale_index=actor["scale_index"],
            actor_names=actor["names"],
            actor_extractor=actor["extractor"],
            safe_tanh=bool(kwargs.get("safe_tanh", True)),
            center=None if trivial else (high + low) / 2,
            half_range=None if trivial else half,
            log_half_range_sum=0.0 if trivial else float(half.log().sum()),
            critic_names=names,
        ),
        "",
    )


class Workspace:
    """Activation buffers reused from one update to the next.

    A buffer saved for a backward pass belongs to that pass's autograd context until the context
    is freed; while it lives, a fresh tensor is handed out instead, so a graph that is still alive
    (kept for a second backward, or a loss computed twice before one backward) is never
    overwritten.
    """

    def __init__(self):
        self._buffers = {}

    def get(self, key, shape, like: torch.Tensor, owner=None) -> torch.Tensor:
        buf, ref = self._buffers.get(key, (None, None))
        if ref is not None and ref() is not None:  # still saved by a live graph
            return like.new_empty(shape)
        if buf is None or buf.shape != shape or buf.dtype != like.dtype or buf.device != like.device:
            buf = like.new_empty(shape)
        self._buffers[key] = (buf, None if owner is None else weakref.ref(owner))
        return buf

    def clear(self) -> None:
        self._buffers.clear()

    def __getstate__(self):  # buffers are a cache (and weak references do not pickle)
        return {}

    def __setstate__(self, state):
        self._buffers = {}

    def __deepcopy__(self, memo):
        return Workspace()


def _forward(h, params, buffer):
    """ReLU MLP layers on ``h``: plain (weights ``[out, in]``, ``h`` ``[rows, in]``, :func:`torch.mm`)
    or stacked (weights ``[N, out, in]``, ``h`` ``[N, rows, in]``, :func:`torch.bmm`); each hidden
    layer's bias and ReLU in one pass after its product, a one-output last layer as ``N``
    matrix-vector products.

    ``buffer(i, shape)`` gives hidden layer ``i``'s output tensor; returns the output and the
    input of every layer (for the backward pass).
    """
    inputs = []
    last = len(params) // 2 - 1
    for i in range(last + 1):
        inputs.append(h)
        weight, bias = params[2 * i], params[2 * i + 1]
        shape = (*h.shape[:-1], weight.shape[-2])
        stacked = h.dim() == 3
        if stacked and i == last and weight.shape[-2] == 1:
            # one output (a critic): N matrix-vector products, 2-3x faster here than one baddbmm
            h = torch.stack([torch.addmv(bias[c], h[c], weight[c, 0]) for c in range(h.shape[0])]).unsqueeze(-1)
            break
        if stacked:
            bias = bias.unsqueeze(1)
        if i == last:
            h = torch.baddbmm(bias, h, weight.transpose(1, 2)) if stacked else torch.addmm(bias, h, weight.t())
        else:  # the product into the buffer, then bias and ReLU in one pass (not a bias copy first)
            out = buffer(i, shape)
            h = torch.bmm(h, weight.transpose(1, 2), out=out) if stacked else torch.mm(h, weight.t(), out=out)
            _add_relu_(h, bias)
    return h, inputs


def _add_relu_(h, bias):
    """``h = relu(h + bias)`` in place, in one pass where torch has the fused kernel (CPU only)."""
    if _ADD_RELU is None or h.device.type != "cpu" or torch.compiler.is_compiling():
        h.add_(bias).relu_()  # (what the compiler fuses itself)
    else:
        _ADD_RELU(h, bias)


def _buffers(workspace, name, like, owner=None):
    if workspace is None:
        return lambda i, shape: None if torch.compiler.is_compiling() else like.new_empty(shape)
    return lambda i, shape: workspace.get((name, i), shape, like, owner)


def _hidden_grad(grad, weight, hidden, out):
    """``(grad @ weight)`` masked by ReLU's derivative at ``hidden`` (its output), into ``out``
    (``None``: a new tensor)."""
    if weight.shape[-2] == 1:  # a one-row weight (the critic's output layer): a plain product
        out = torch.mul(grad, weight, out=out) if out is not None else grad * weight
    else:
        out = torch.matmul(grad, weight, out=out) if out is not None else grad @ weight
    return torch.ops.aten.threshold_backward.grad_input(out, hidden, 0, grad_input=out)


def relu_mlp_backward(grad, inputs, weights, weight_rows: slice, buffer, grads: list):
    """Back-propagate ``grad``, the gradient at a ReLU MLP's output, through its layers.

    ``inputs[i]`` is layer ``i``'s input (rows on dim ``-2``, like ``grad``; stacked ``[N, rows, in]``
    or plain ``[rows, in]``), ``weights[i]`` its weight. The weight and bias gradients use the rows
    ``weight_rows`` only and go into ``grads`` (``[w0, b0, w1, b1, ...]``): an entry that is a
    tensor is written into, ``None`` is replaced by a new tensor. ``buffer(i, shape)`` gives the
    tensor for the gradient at layer ``i``'s input. Returns the gradient at the first layer's
    output, for every row (the caller multiplies it by ``weights[0]`` for the input's gradient).
    """
    for i in reversed(range(len(inputs))):
        g = grad[..., weight_rows, :]
        for k, fn, args in ((2 * i, torch.matmul, (g.transpose(-1, -2), inputs[i][..., weight_rows, :])),
                            (2 * i + 1, torch.sum, (g, -2))):
            if grads[k] is None:
                grads[k] = fn(*args)
            else:
                fn(*args, out=grads[k])
        if i > 0:
            grad = _hidden_grad(grad, weights[i], inputs[i], buffer(i, inputs[i].shape))
    return grad


def critic_input(parts: list, action_pos: int, action: torch.Tensor) -> torch.Tensor:
    """The critic's input: its in-keys' tensors ``parts`` concatenated, ``action`` at ``action_pos``."""
    return torch.cat([action if i == action_pos else part for i, part in enumerate(parts)], -1)


def bootstrap_target(next_in, reward, terminated, next_log_prob, alpha, gamma: float, target: list,
                     workspace: Workspace | None = None) -> torch.Tensor:
    """``y = r + γ (1 − terminated) (min_i Q̄_i(s', a') − α log π(a'|x'))`` (eq. 9), shape ``[B]``,
    with ``next_in`` the target critics' input ``[s', a']``; no gradient."""
    next_q = stacked_mlp(next_in, target, workspace).min(0)[0]
    next_value = next_q - alpha * next_log_prob.unsqueeze(-1)
    return (reward + gamma * next_value.masked_fill_(terminated, 0.0)).squeeze(-1)


def stacked_mlp(x: torch.Tensor, params: list, workspace: Workspace | None = None) -> torch.Tensor:
    """``N`` ReLU MLPs with stacked weights ``[N, out, in]`` on a shared input ``[B, in]``, no grad."""
    if torch.is_grad_enabled():
        raise RuntimeError("stacked_mlp computes without autograd; call it under torch.no_grad()")
    h = x.expand(params[0].shape[0], *x.shape)
    return _forward(h, params, _buffers(workspace, "target", h))[0]


def _saved_layers(ctx):
    """What a pass's forward saved: every layer's input, every weight, the split row ``n``, and an
    empty list of parameter gradients (weight, bias per layer)."""
    saved = ctx.saved_tensors
    n_layers = len(saved) // 2
    return saved[:n_layers], saved[n_layers:], ctx.n, [None] * (2 * n_layers)


class _CriticPass(torch.autograd.Function):
    """``stacked_mlp(cat([x_data, x_pi]), params)`` with a split backward (see the module docstring)."""

    @staticmethod
    def forward(ctx, workspace, x_data, x_pi, *params):
        h = torch.cat([x_data, x_pi]).expand(params[0].shape[0], -1, -1)
        out, inputs = _forward(h, params, _buffers(workspace, "critic", h, ctx))
        ctx.n, ctx.workspace = x_data.shape[0], workspace
        ctx.save_for_backward(*inputs, *params[0::2])
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        inputs, weights, n, grads = _saved_layers(ctx)
        grad = relu_mlp_backward(grad, inputs, weights, slice(0, n), _buffers(ctx.workspace, "critic_grad", grad), grads)
        grad_x_pi = torch.bmm(grad[:, n:], weights[0]).sum(0) if ctx.needs_input_grad[2] else None
        return None, None, grad_x_pi, *grads


def critic_pass(x_data, x_pi, params: list, workspace: Workspace | None = None) -> torch.Tensor:
    """``[N, 2B, 1]``: rows ``:B`` are ``Q_i(x_data)`` (weight gradients), rows ``B:`` ``Q_i(x_pi)``
    (gradient to ``x_pi`` only)."""
    return _CriticPass.apply(workspace, x_data, x_pi, *params)


class _ActorPass(torch.autograd.Function):
    """An MLP on ``cat([x_next, x])`` whose backward uses the rows of ``x`` only (no input grad)."""

    @staticmethod
    def forward(ctx, workspace, x_next, x, *params):
        h = torch.cat([x_next, x])
        h, inputs = _forward(h, params, _buffers(workspace, "actor", h, ctx))
        ctx.n, ctx.workspace = x_next.shape[0], workspace
        ctx.save_for_backward(*inputs, *params[0::2])
        return h

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        inputs, weights, n, grads = _saved_layers(ctx)
        grad = grad[n:]
        buffer = _buffers(ctx.workspace, "actor_grad", grad)
        relu_mlp_backward(grad, [h[n:] for h in inputs], weights, slice(None), buffer, grads)
        return None, None, None, *grads


def actor_loc_scale(plan: FastPlan, params: list, x_next, x, workspace: Workspace | None = None):
    """``loc, scale`` ``[2B, |A|]`` of the actor's ReLU MLP (``params``: its Linear weights and
    biases in order) and extractor on ``cat([x_next, x])``; only the rows of ``x`` carry
    gradients to the parameters."""
    return plan.actor_extractor(_ActorPass.apply(workspace, x_next, x, *params))


def draw_noise(like: torch.Tensor, n_next: int) -> torch.Tensor:
    """Standard normal noise shaped like ``like``: rows ``:n_next`` first, then the others, each as
    ``Normal.rsample`` draws it (``empty(...).normal_()``)."""
    eps = torch.empty_like(like)
    eps[:n_next].normal_()
    eps[n_next:].normal_()
    return eps


def tanh_normal_draw(plan: FastPlan, loc, scale, n_next: int, eps: torch.Tensor | None = None):
    """``eps, u, tanh(u), log π``: the noise (``draw_noise(loc, n_next)`` unless given), the Normal
    draw ``loc + eps·scale``, its squashed value in ``[-1, 1]`` (before the action bounds) and the
    log-probability (see :func:`tanh_normal`)."""
    if eps is None:
        eps = draw_noise(loc, n_next)
    u = torch.addcmul(loc, eps, scale)
    if not plan.safe_tanh:
        squashed = u.tanh()
    elif torch.is_grad_enabled():
        squashed = safetanh_noeps(u)
    else:  # safetanh_noeps's numbers without its autograd.Function
        lim = 1.0 - torch.finfo(u.dtype).resolution
        squashed = u.tanh().clamp_(-lim, lim)
    # log N(u; loc, scale) - log|d tanh(u)/du|, summed over the action, with (u - loc) / scale = eps
    # and TanhTransform's 2 (log 2 - u - softplus(-2u)).
    log_prob = torch.addcmul(2.0 * (u + nn.functional.softplus(-2.0 * u)) - scale.log(), eps, eps, value=-0.5)
    log_prob = log_prob.sum(-1) - (loc.shape[-1] * (_HALF_LOG_2PI + 2.0 * _LOG2) + plan.log_half_range_sum)
    return eps, u, squashed, log_prob


def tanh_normal(plan: FastPlan, loc, scale, n_next: int):
    """Reparametrised TanhNormal actions and log-probabilities, as ``TanhNormal.rsample_and_log_prob``.

    The noise of rows ``:n_next`` is drawn first, then that of the other rows, each as
    ``Normal.rsample`` draws it (``empty(...).normal_()``), so the same RNG state gives the same
    actions as SACLoss (which samples the target action first).
    """
    _, _, squashed, log_prob = tanh_normal_draw(plan, loc, scale, n_next)
    if plan.center is None:
        return squashed, log_prob
    return torch.addcmul(plan.center.to(loc.device), plan.half_range.to(loc.device), squashed), log_prob
