"""Plain-tensor kernels behind :class:`~lazy_torchrl.objectives.BPQLUpdater`'s hand-written gradients.

Nothing here is public. :func:`build_fast_plan` inspects a loss's actor and critic and returns a
:class:`FastPlan` (what the kernels read) or the reason why the networks are outside what they
compute, in which case the updater back-propagates the loss with autograd. The kernels:

- the ``N`` critics are one stack of weights (``[N, out, in]``, TorchRL's own layout of
  ``qvalue_network_params``) evaluated with batched matrix products (:func:`torch.bmm`);
- :func:`relu_mlp_backward` back-propagates a ReLU MLP by hand, rows selected for the weights;
- the TanhNormal draw and log-probability are written out (:func:`tanh_normal_draw`: the same
  noise draws, in the same order, as ``Normal.rsample``; the same Jacobian formula as
  ``TanhTransform``);
- activations live in a :class:`Workspace` reused from update to update (at HalfCheetah sizes,
  fresh megabyte-sized activations cost ~375 page faults per update on CPU; reused ones none).

Every tensor they create is made like (``new_empty``, ``empty_like``) the batch or the
parameters, or placed on the parameters' device when the plan is built: nothing lands on torch's
default device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictModule, TensorDictModule
from tensordict.nn.utils import biased_softplus
from torch import nn
from torchrl.modules import MLP, TanhNormal

from ._state import trainable

__all__ = [
    "FastPlan",
    "Workspace",
    "bootstrap_target",
    "build_fast_plan",
    "critic_input",
    "draw_noise",
    "fast_tensors",
    "relu_mlp_backward",
    "stacked_mlp",
    "tanh_normal_draw",
]

_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
# TanhNormal options the kernels reproduce; any other keyword keeps the autograd path.
_TANH_NORMAL_KWARGS = {"low", "high", "tanh_loc", "safe_tanh", "event_dims", "upscale"}


@dataclass
class FastPlan:
    """What the kernels need, resolved once from the loss's networks."""

    actor_names: list  # nested keys of the actor MLP's Linear layers, in forward order
    actor_extractor: NormalParamExtractor  # loc and a biased-softplus scale from the MLP's output
    safe_tanh: bool
    center: torch.Tensor | None  # (high + low) / 2 on the parameters' device, None for the default [-1, 1] box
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
            return None, f"layer {i} is {type(layer).__name__}; the fused gradients need Linear/ReLU alternating"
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
    if (
        len(mods) != 2
        or not isinstance(mods[0], TensorDictModule)
        or not isinstance(mods[1], ProbabilisticTensorDictModule)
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
        return None, f"TanhNormal keywords {sorted(unknown)} are not reproduced by the fused gradients"
    if kwargs.get("tanh_loc", False):
        return None, "TanhNormal(tanh_loc=True) is not reproduced by the fused gradients"
    if kwargs.get("event_dims") not in (None, 1):
        return None, "TanhNormal(event_dims != 1) is not reproduced by the fused gradients"
    td_keys = dict(zip(prob.dist_keys, prob.in_keys))
    if set(td_keys) != {"loc", "scale"} or list(head.out_keys) != [td_keys["loc"], td_keys["scale"]]:
        return None, "the actor's parameter module does not write exactly the distribution's loc and scale"
    net = head.module
    not_mlp = "the actor is not a ReLU MLP followed by a NormalParamExtractor"
    if not (isinstance(net, nn.Sequential) and len(net) == 2 and isinstance(net[1], NormalParamExtractor)):
        return None, not_mlp
    if isinstance(net[0], MLP) and net[0]._reshape_out:
        return None, f"{not_mlp} (its MLP reshapes its output)"
    layers, reason = _relu_mlp_layers(net[0])
    if layers is None:
        return None, f"{not_mlp} (actor: {reason})"
    mapping = net[1].scale_mapping
    if not isinstance(mapping, biased_softplus):
        return None, f"the actor's scale mapping is {mapping!r}, not a biased softplus"
    return dict(names=_layer_names(actor_network, layers), extractor=net[1], kwargs=kwargs), ""


def fast_tensors(loss, plan: FastPlan) -> tuple[list, list, list]:
    """The critics', their targets' and the actor MLP's parameters, as lists of tensors
    (weight, bias per layer), read from the loss's parameter tensordicts."""

    def leaves(params, names):
        return [params.get(name + (leaf,)) for name in names for leaf in ("weight", "bias")]

    return (
        leaves(loss.qvalue_network_params, plan.critic_names),
        leaves(loss.target_qvalue_network_params, plan.critic_names),
        leaves(loss.actor_network_params, plan.actor_names),
    )


def build_fast_plan(loss) -> tuple[FastPlan | None, str]:
    """A :class:`FastPlan` for ``loss`` (a BPQLLoss), or ``(None, reason)``.

    The action bounds are put on the device (and in the dtype) of the actor's parameters.
    """
    if loss.loss_function != "l2":
        return None, f"loss_function={loss.loss_function!r} (the fused gradients compute 'l2')"
    actor, reason = _actor_parts(loss.actor_network)
    if actor is None:
        return None, reason
    names, reason = _critic_names(loss.qvalue_network)
    if names is None:
        return None, reason
    weight = loss.actor_network_params.get(actor["names"][0] + ("weight",))
    kwargs = actor["kwargs"]
    low, high = (
        torch.as_tensor(kwargs.get(name, default), dtype=weight.dtype, device=weight.device)
        for name, default in (("low", -1.0), ("high", 1.0))
    )
    trivial = bool((low == -1.0).all() and (high == 1.0).all())
    half = (high - low) / 2
    plan = FastPlan(
        actor_names=actor["names"],
        actor_extractor=actor["extractor"],
        safe_tanh=bool(kwargs.get("safe_tanh", True)),
        center=None if trivial else (high + low) / 2,
        half_range=None if trivial else half,
        log_half_range_sum=0.0 if trivial else float(half.log().sum()),
        critic_names=names,
    )
    online, _, actor_params = fast_tensors(loss, plan)
    for name, params, used in (
        ("actor", loss.actor_network_params, actor_params),
        ("critic", loss.qvalue_network_params, online),
    ):
        if {id(p) for p in trainable(params)} != {id(p) for p in used}:
            return None, f"the {name}'s trainable parameters are not exactly its MLP's weights and biases"
    return plan, ""


class Workspace:
    """Activation buffers reused from one update to the next (a cache: not pickled nor copied)."""

    def __init__(self):
        self._buffers = {}

    def get(self, key, shape, like: torch.Tensor) -> torch.Tensor:
        buf = self._buffers.get(key)
        if buf is None or buf.shape != shape or buf.dtype != like.dtype or buf.device != like.device:
            buf = self._buffers[key] = like.new_empty(shape)
        return buf

    def clear(self) -> None:
        self._buffers.clear()

    def __getstate__(self):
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
        else:  # the product into the buffer, then bias and ReLU in place (not a bias copy first)
            out = buffer(i, shape)
            h = torch.bmm(h, weight.transpose(1, 2), out=out) if stacked else torch.mm(h, weight.t(), out=out)
            h.add_(bias).relu_()
    return h, inputs


def _buffers(workspace, name, like):
    if workspace is None:
        return lambda i, shape: None if torch.compiler.is_compiling() else like.new_empty(shape)
    return lambda i, shape: workspace.get((name, i), shape, like)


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
        for k, fn, args in (
            (2 * i, torch.matmul, (g.transpose(-1, -2), inputs[i][..., weight_rows, :])),
            (2 * i + 1, torch.sum, (g, -2)),
        ):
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


def bootstrap_target(
    next_in, reward, terminated, next_log_prob, alpha, gamma: float, target: list, workspace: Workspace | None = None
) -> torch.Tensor:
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


def draw_noise(eps: torch.Tensor, n_next: int) -> torch.Tensor:
    """``eps`` filled with standard normal noise: rows ``:n_next`` first, then the others, each as
    ``Normal.rsample`` draws it (``empty(...).normal_()``), so the same RNG state gives the loss's
    draws (the target's ``a'`` first, then ``a~``)."""
    eps[:n_next].normal_()
    eps[n_next:].normal_()
    return eps


def tanh_normal_draw(plan: FastPlan, loc, scale, eps: torch.Tensor):
    """``u, tanh(u), log π``: the Normal draw ``u = loc + eps·scale`` from the noise ``eps``, its
    squashed value in ``[-1, 1]`` (before the action bounds) and TanhNormal's log-probability; no grad."""
    u = torch.addcmul(loc, eps, scale)
    squashed = u.tanh()
    if plan.safe_tanh:  # safetanh_noeps's numbers without its autograd.Function
        lim = 1.0 - torch.finfo(u.dtype).resolution
        squashed.clamp_(-lim, lim)
    # log N(u; loc, scale) - log|d tanh(u)/du|, summed over the action, with (u - loc) / scale = eps
    # and TanhTransform's 2 (log 2 - u - softplus(-2u)).
    log_prob = torch.addcmul(2.0 * (u + nn.functional.softplus(-2.0 * u)) - scale.log(), eps, eps, value=-0.5)
    log_prob = log_prob.sum(-1) - (loc.shape[-1] * (_HALF_LOG_2PI + 2.0 * _LOG2) + plan.log_half_range_sum)
    return u, squashed, log_prob
