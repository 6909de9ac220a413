"""BPQL: a beta critic on the undelayed state, an actor on the augmented state.

Belief projection-based Q-learning (Kim et al., NeurIPS 2023), as used by lazy-BPQL (eqs. 9-10
and Algorithm 1 of the lazy-agent paper). The critic ``Q_β(s, a)`` is trained on the true,
undelayed state ``s`` (``"observation"``), the actor ``π(a | x)`` on the augmented state ``x``
(``("lazy", "augmented")``); only the actor acts.

- :class:`BPQLLoss`: the loss, a TorchRL ``LossModule`` built on :class:`~torchrl.objectives.SACLoss`.
- :class:`BPQLUpdater`: one full update step (losses, their gradients in one pass, written by
  hand on the fast path, the optimizer, the target update), shared by the recipe and
  ``benchmarks/update_speed.py``.
- :func:`make_bpql_optimizer`: Adam (fused where available) with one group per network.
- :func:`make_bpql_modules`: the actor and critic with the default keys.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    dispatch,
    NormalParamExtractor,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
)
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import MLP, ProbabilisticActor
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from ._modules import action_bounds, alpha_init_or_default, hidden_sizes, is_count, tanh_normal_actor, trainable, UpdaterState
from ._modules import NONFINITE_SKIPPED
from ._modules import is_real as _is_real
from ._fast import actor_loc_scale, bootstrap_target, build_fast_plan, critic_input, critic_pass, tanh_normal, Workspace
from ._adam import adam_step
from ._fused import FusedGradients, fused_unsupported

__all__ = ["BPQLLoss", "BPQLUpdater", "make_bpql_optimizer", "make_bpql_modules"]

_LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")


def _as_tuple(key: NestedKey) -> tuple:
    key = unravel_key(key)
    return (key,) if isinstance(key, str) else key


class BPQLLoss(SACLoss):
    """BPQL loss: beta critic ``Q_β(s, a)`` on the undelayed state, actor ``π(a|x)`` on the augmented one.

    With ``a' ~ π(·|x')`` and ``a~ ~ π(·|x)`` drawn by reparametrisation and ``α = exp(log α)``:

    - critic (eq. 9): ``y = r + γ (1 − terminated) (min_i Q̄_i(s', a') − α log π(a'|x'))``,
      ``loss_qvalue = Σ_i mean((Q_i(s, a) − y)²)`` (the official BPQL code's sum of two means);
    - actor (eq. 10): ``loss_actor = mean(α log π(a~|x) − min_i Q_i(s, a~))`` with the critic held fixed;
    - temperature: ``loss_alpha = mean(−log α (log π(a~|x) + H̄))`` with target entropy
      ``H̄ = −|A|`` by default, or ``0`` with ``fixed_alpha=True`` (then ``α = 0.2``, the paper's
      value, unless ``alpha_init`` is given; a tuned ``α`` starts from 1.0).

    ``Q̄`` is the target copy of the ``num_qvalue_nets`` critics, to be updated with
    ``SoftUpdate(loss, eps=0.995)`` (:class:`BPQLUpdater` does it). Bootstrapping stops on
    ``("next", "terminated")`` only, never on truncation. The three losses are computed from the
    same parameters and each reaches only its own: one backward of their sum gives every network
    its own gradient.

    The numbers are those of ``SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2")``
    with the actor reading the augmented key and the critic ``["observation", "action"]``. What
    differs from ``SACLoss``:

    - no value network (SAC v2 only); ``loss_function`` defaults to ``"l2"``, not ``"smooth_l1"``;
    - ``fixed_alpha=True`` gives ``loss_alpha = 0`` (``SACLoss`` reports a constant);
    - a missing ``("next", "terminated")`` is a ``KeyError`` (``SACLoss`` falls back on ``done``);
    - :attr:`in_keys` lists every key the loss reads, including the ``"next"`` versions of the
      critic's state keys (``SACLoss`` omits ``("next", "observation")``);
    - ``set_keys`` also accepts ``augmented`` (the actor's input) and ``observation`` (the critic's
      state input), read in place of the networks' own in-keys;
    - only the one-step (TD(0)) value estimator; prioritized-replay weights are not applied
      (``td_error`` is still written, as ``SACLoss`` does);
    - a fast path (below).

    What differs from the official BPQL code: all three losses use the parameters from before the
    update (the official code steps the critic before computing the actor loss); the temperature
    loss is SAC's ``−log α (log π + H̄)`` (the official code uses ``−α (log π + H̄)``: same fixed
    point, gradient scaled by ``α``); the log-probability is TorchRL's exact TanhNormal one.

    Fast path: when the critic is a ReLU ``MLP`` (Linear/ReLU layers) reading its in-keys
    concatenated, the actor a module giving ``loc, scale`` followed by a ``TanhNormal`` and
    ``loss_function="l2"``, the loss is computed on plain tensors: the critics as one stack of
    weights (batched matrix products), ``Q(s, a)`` and ``Q(s, a~)`` in one batched pass whose
    backward splits their gradients, the actor on ``x'`` and ``x`` in one pass (when it is a ReLU
    ``MLP`` + ``NormalParamExtractor``, as :func:`make_bpql_modules` builds it), the TanhNormal
    written out, activations kept in buffers reused across updates. It draws the same noise in the
    same order and gives the same numbers as the generic ``SACLoss`` computation (to float
    rounding); ``fast=False`` keeps the generic one (any critic/actor modules), and
    :attr:`uses_fast_path` says which one runs (:attr:`fast_path_reason` why not). One loss
    module should not be run from several threads at once. :class:`BPQLUpdater` goes one step
    further on this path: it writes the gradients by hand, without autograd.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the actor ``π(a|x)``, typically a
            ``ProbabilisticActor`` with a ``TanhNormal`` reading ``("lazy", "augmented")``.
        qvalue_network (TensorDictModule): the beta critic ``Q_β(s, a)``, reading e.g.
            ``["observation", "action"]`` and writing ``"state_action_value"``. Its parameters
            are copied ``num_qvalue_nets`` times (resampled, as ``SACLoss`` does).

    Keyword Args:
        num_qvalue_nets (int, optional): number of critics whose minimum is used. Defaults to ``2``.
        loss_function (str, optional): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``; only ``"l2"``
            runs on the fast path.
        alpha_init (float, optional): the (initial) temperature, ``> 0``. Defaults to ``None``:
            ``0.2`` with ``fixed_alpha=True`` (the paper's Table 10), ``1.0`` when tuned (the
            official BPQL code's ``log α = 0``).
        min_alpha (float, optional): lower bound on the temperature. Defaults to ``None``.
        max_alpha (float, optional): upper bound on the temperature. Defaults to ``None``.
        action_spec (TensorSpec, optional): the action spec, for ``target_entropy="auto"``.
            Defaults to the actor's spec.
        fixed_alpha (bool, optional): keep ``α = alpha_init`` (then ``loss_alpha = 0``; ``α = 0.2``
            unless ``alpha_init`` is given). Defaults to ``False``.
        target_entropy (float or "auto", optional): target entropy; ``"auto"`` is ``−|A|``.
        fast (bool or "auto", optional): ``"auto"`` (default) uses the fast path when the networks
            allow it, ``True`` requires it (``ValueError`` with the reason otherwise), ``False``
            always computes with ``SACLoss``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, make_bpql_modules
        >>> _ = torch.manual_seed(0)
        >>> obs_dim, act_dim, o_max, batch = 3, 2, 2, 8
        >>> aug_dim = obs_dim + o_max * act_dim
        >>> actor, qvalue = make_bpql_modules(obs_dim, aug_dim, act_dim, hidden=(16, 16))
        >>> loss = BPQLLoss(actor, qvalue)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> loss.uses_fast_path
        True
        >>> def frames():
        ...     return {"observation": torch.randn(batch, obs_dim),
        ...             ("lazy", "augmented"): torch.randn(batch, aug_dim)}
        >>> data = TensorDict({**frames(), "action": torch.rand(batch, act_dim) * 2 - 1,
        ...     "next": {**frames(), "reward": torch.randn(batch, 1),
        ...              "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        ...              "truncated": torch.zeros(batch, 1, dtype=torch.bool),
        ...              "done": torch.zeros(batch, 1, dtype=torch.bool)}}, [batch])
        >>> updater = BPQLUpdater(loss)  # Adam(lr=3e-4) and SoftUpdate(eps=0.995)
        >>> out = updater.step(data.select(*loss.in_keys))
        >>> sorted(out.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> ("next", "observation") in loss.in_keys
        True
        >>> round(BPQLLoss(actor, qvalue, fixed_alpha=True).log_alpha.exp().item(), 6)  # the paper's fixed alpha
        0.2
        >>> loss.set_keys(reward="r")  # read ("next", "r") from now on
        >>> ("next", "r") in loss.in_keys
        True
    """

    @dataclass
    class _AcceptedKeys(SACLoss._AcceptedKeys):
        """Configurable tensordict keys (``set_keys``): those of ``SACLoss``, plus

        Attributes:
            augmented (NestedKey): the actor's input. Defaults to the actor network's in-key.
            observation (NestedKey): the critic's state input (and its ``"next"`` version).
                Defaults to the critic's in-key other than the action.
        """

        augmented: NestedKey | None = None
        observation: NestedKey | None = None

    default_keys = _AcceptedKeys
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        num_qvalue_nets: int = 2,
        loss_function: str = "l2",
        alpha_init: float | None = None,
        min_alpha: float | None = None,
        max_alpha: float | None = None,
        action_spec: TensorSpec | None = None,
        fixed_alpha: bool = False,
        target_entropy: float | str = "auto",
        fast: bool | str = "auto",
    ) -> None:
        if not isinstance(actor_network, ProbabilisticTensorDictSequential):
            raise TypeError(
                f"actor_network must be a ProbabilisticTensorDictSequential (e.g. a ProbabilisticActor), "
                f"got {type(actor_network).__name__}"
            )
        if not isinstance(qvalue_network, TensorDictModule):
            raise TypeError(f"qvalue_network must be a TensorDictModule, got {type(qvalue_network).__name__}")
        if not isinstance(num_qvalue_nets, int) or isinstance(num_qvalue_nets, bool) or num_qvalue_nets < 1:
            raise ValueError(f"num_qvalue_nets must be an integer >= 1, got {num_qvalue_nets!r}")
        if loss_function not in _LOSS_FUNCTIONS:
            raise ValueError(f"loss_function must be one of {_LOSS_FUNCTIONS}, got {loss_function!r}")
        alpha_init = alpha_init_or_default(alpha_init, fixed_alpha)  # 0.2 fixed, 1.0 tuned unless given
        for name, value in (("min_alpha", min_alpha), ("max_alpha", max_alpha)):
            if value is not None and not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if min_alpha is not None and max_alpha is not None and min_alpha > max_alpha:
            raise ValueError(f"min_alpha ({min_alpha}) must not exceed max_alpha ({max_alpha})")
        if target_entropy != "auto" and not (_is_real(target_entropy) and math.isfinite(target_entropy)):
            raise ValueError(f"target_entropy must be 'auto' or a finite number, got {target_entropy!r}")
        if fast not in ("auto", True, False):
            raise ValueError(f"fast must be 'auto', True or False, got {fast!r}")
        self._keys_ready = False
        self._fast_cache = None
        super().__init__(
            actor_network,
            qvalue_network,
            None,
            num_qvalue_nets=num_qvalue_nets,
            loss_function=loss_function,
            alpha_init=alpha_init,
            min_alpha=min_alpha,
            max_alpha=max_alpha,
            action_spec=action_spec,
            fixed_alpha=fixed_alpha,
            target_entropy=target_entropy,
            delay_actor=False,
            delay_qvalue=True,
            use_prioritized_weights=False,
        )
        self._keys_ready = True
        self._resolve_keys()
        self._set_in_keys()
        plan, reason = build_fast_plan(self) if fast else (None, "fast=False")
        if fast is True and plan is None:
            raise ValueError(f"fast=True but the fast path cannot compute this loss: {reason}")
        self._plan = plan
        self._workspace = Workspace()
        self.fast_path_reason = reason

    # ----------------------------------------------------------------------------------- keys
    def _resolve_keys(self) -> None:
        """Derive the data keys from the networks' in-keys and ``tensor_keys``; validate them."""
        tk = self.tensor_keys
        action = _as_tuple(tk.action)
        actor_keys = [_as_tuple(k) for k in self.actor_network.in_keys]
        critic_keys = [_as_tuple(k) for k in self.qvalue_network.in_keys]
        if action not in critic_keys:
            raise ValueError(
                f"qvalue_network must read the action key {action!r}; its in_keys are {critic_keys}"
            )
        critic_state = [k for k in critic_keys if k != action]
        remap = {}
        for name, module_keys in (("augmented", actor_keys), ("observation", critic_state)):
            value = getattr(tk, name)
            if value is None:
                if len(module_keys) == 1:
                    setattr(tk, name, module_keys[0])
                continue
            if len(module_keys) != 1:
                raise ValueError(
                    f"set_keys({name}=...) needs a network reading exactly one such key, got {module_keys}"
                )
            remap[module_keys[0]] = _as_tuple(value)
        self._remap = {k: v for k, v in remap.items() if k != v}
        self._actor_keys = [self._remap.get(k, k) for k in actor_keys]
        self._critic_keys = [self._remap.get(k, k) for k in critic_keys]  # data keys, critic order
        self._action_pos = critic_keys.index(action)

    def set_keys(self, **kwargs) -> None:
        """Set tensordict key names (see ``_AcceptedKeys``); a rejected key leaves the loss unchanged."""
        previous = {name: getattr(self.tensor_keys, name) for name in kwargs if hasattr(self.tensor_keys, name)}
        try:
            super().set_keys(**kwargs)
        except ValueError:
            for name, value in previous.items():
                setattr(self.tensor_keys, name, value)
            if self._keys_ready:
                self._resolve_keys()
                self._set_in_keys()
            raise

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if getattr(self, "_keys_ready", False):
            self._resolve_keys()
        super()._forward_value_estimator_keys(**kwargs)

    def _set_in_keys(self):
        if not getattr(self, "_keys_ready", False):
            return super()._set_in_keys()
        tk = self.tensor_keys
        action = _as_tuple(tk.action)
        keys = [action] + [("next", *_as_tuple(k)) for k in (tk.reward, tk.done, tk.terminated)]
        for key in self._actor_keys + [k for k in self._critic_keys if k != action]:
            keys += [key, ("next", *key)]
        keys = [unravel_key(k) for k in keys]  # single names as str, like the networks' keys
        self._in_keys = list(dict.fromkeys(keys))

    # ------------------------------------------------------------------------ value estimator
    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        """Set the one-step (TD(0)) value estimator, e.g. ``loss.make_value_estimator(gamma=0.99)``."""
        if value_type not in (None, ValueEstimators.TD0):
            raise ValueError(f"value_type must be ValueEstimators.TD0 (BPQL bootstraps one step), got {value_type!r}")
        unknown = set(hyperparams) - {"gamma", "device"}
        if unknown:
            raise ValueError(f"make_value_estimator accepts gamma (and device) only, got {sorted(unknown)}")
        gamma = hyperparams.get("gamma", None)
        if gamma is not None and not (_is_real(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        return super().make_value_estimator(value_type, **hyperparams)

    # ------------------------------------------------------------------------------ the loss
    @property
    def uses_fast_path(self) -> bool:
        """Whether :meth:`forward` computes on the fast path (see :attr:`fast_path_reason` if not)."""
        return self._plan is not None

    def _alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        if self.fixed_alpha:
            return torch.zeros_like(log_prob)
        return super()._alpha_loss(log_prob)

    def _erase_cache(self):
        self._fast_cache = None
        if getattr(self, "_workspace", None) is not None:
            self._workspace.clear()
        return super()._erase_cache()

    def _terminated(self, tensordict: TensorDictBase) -> torch.Tensor:
        key = unravel_key(("next", self.tensor_keys.terminated))
        terminated = tensordict.get(key, None)
        if terminated is None:
            raise KeyError(
                f"BPQLLoss bootstraps on {key!r}, which is missing (it never falls back on 'done': "
                "that would also stop bootstrapping on truncation)"
            )
        return terminated

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The losses of one batch: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy``.

        Also writes ``td_error`` (``max_i |Q_i(s, a) − y|``) into ``tensordict``.
        """
        terminated = self._terminated(tensordict)
        if self._plan is not None:
            loss_actor, loss_qvalue, loss_alpha, entropy = self._fast_forward(tensordict, terminated)
            return TensorDict(
                {
                    "loss_actor": loss_actor,
                    "loss_qvalue": loss_qvalue,
                    "loss_alpha": loss_alpha,
                    "alpha": self._alpha,
                    "entropy": entropy,
                },
                batch_size=[],
            )
        data = tensordict
        if self._remap:  # present the data under the keys the networks read
            data = tensordict.select(*self.in_keys, strict=False)
            for module_key, data_key in self._remap.items():
                for prefix in ((), ("next",)):
                    data.set(prefix + module_key, tensordict.get(prefix + data_key))
        out = SACLoss.forward(self, data)
        if data is not tensordict:
            tensordict.set(self.tensor_keys.priority, data.get(self.tensor_keys.priority))
        return out

    def _fast_tensors(self):
        """The critics', their targets' and the actor MLP's parameters, as lists of tensors (cached)."""
        cache = self._fast_cache
        if cache is None or cache[0] != id(self):  # none yet, or copied from another loss
            plan = self._plan

            def leaves(params, names):
                return [params.get(name + (leaf,)) for name in names for leaf in ("weight", "bias")]

            cache = self._fast_cache = (
                id(self),
                leaves(self.qvalue_network_params, plan.critic_names),
                leaves(self.target_qvalue_network_params, plan.critic_names),
                None if plan.actor_names is None else leaves(self.actor_network_params, plan.actor_names),
            )
        return cache[1:]

    def _actor_loc_scale(self, x_next, x, actor_params):
        """``loc, scale`` of the actor on ``cat([x_next, x])``, gradients from the rows of ``x`` only."""
        plan = self._plan
        if actor_params is not None:
            return actor_loc_scale(plan, actor_params, x_next, x, self._workspace)
        with self.actor_network_params.to_module(self.actor_network):
            with torch.no_grad():
                out_next = plan.actor_net(x_next)
            out = plan.actor_net(x)
        i, j = plan.loc_index, plan.scale_index
        return torch.cat([out_next[i], out[i]]), torch.cat([out_next[j], out[j]])

    def _fast_batch(self, tensordict: TensorDictBase, terminated: torch.Tensor):
        """What both fast computations read, with one batch dimension: the terminated flags, the
        critic's in-key tensors now and next (for :func:`critic_input`, the action's slot
        included), the reward."""
        data = tensordict
        if tensordict.ndim != 1:
            data = tensordict.reshape(-1)
            terminated = terminated.reshape(-1, *terminated.shape[tensordict.ndim:])
        parts = [data.get(k) for k in self._critic_keys]
        next_parts = [data.get(("next", *k)) for k in self._critic_keys]
        return data, terminated, parts, next_parts, data.get(("next", *_as_tuple(self.tensor_keys.reward)))

    def _set_priority(self, tensordict: TensorDictBase, error: torch.Tensor) -> None:
        """Write ``td_error = max_i |Q_i(s, a) − y|`` (``error``: ``[N, B]``) into ``tensordict``."""
        tensordict.set(self.tensor_keys.priority, error.detach().abs().amax(0).reshape(tensordict.batch_size))

    def _fast_forward(self, tensordict: TensorDictBase, terminated: torch.Tensor):
        plan, workspace = self._plan, self._workspace
        online, target, actor_params = self._fast_tensors()
        data, terminated, parts, next_parts, reward = self._fast_batch(tensordict, terminated)
        pos = self._action_pos
        alpha = self._alpha
        # the actor on x' (rows :n, for the target) and x (rows n:), x' sampled first as in SACLoss
        x = data.get(self._actor_keys[0])
        n = x.shape[0]
        loc, scale = self._actor_loc_scale(data.get(("next", *self._actor_keys[0])), x, actor_params)
        actions, log_probs = tanh_normal(plan, loc, scale, n)
        with torch.no_grad():
            target_value = bootstrap_target(critic_input(next_parts, pos, actions[:n]), reward, terminated,
                                            log_probs[:n], alpha, self.value_estimator.gamma, target, workspace)
        log_prob = log_probs[n:]
        q = critic_pass(torch.cat(parts, -1), critic_input(parts, pos, actions[n:]), online, workspace).squeeze(-1)
        error = q[:, :n] - target_value
        loss_qvalue = error.square().sum(0).mean()
        loss_actor = (alpha * log_prob - q[:, n:].min(0)[0]).mean()  # min(0): SACLoss's tie rule
        log_prob = log_prob.detach()
        loss_alpha = self._alpha_loss(log_prob).mean()
        self._set_priority(tensordict, error)
        return loss_actor, loss_qvalue, loss_alpha, -log_prob.mean()


def make_bpql_optimizer(
    loss_module: BPQLLoss,
    *,
    lr: float = 3e-4,
    actor_lr: float | None = None,
    critic_lr: float | None = None,
    alpha_lr: float | None = None,
    **adam_kwargs,
) -> torch.optim.Adam:
    """One Adam over the actor, the critics and the temperature, one parameter group each.

    The groups are named ``"actor"``, ``"qvalue"`` and ``"alpha"`` (absent with ``fixed_alpha``);
    Adam is per-parameter, so this is three Adam optimizers stepped by one call. Fused Adam is used
    where torch supports it, else the foreach implementation (pass ``fused``/``foreach`` to choose).

    Args:
        loss_module (BPQLLoss): the loss whose parameters are optimized.

    Keyword Args:
        lr (float, optional): learning rate of every group (paper: 3e-4). Defaults to ``3e-4``.
        actor_lr, critic_lr, alpha_lr (float, optional): per-group learning rates; default ``lr``.
        **adam_kwargs: passed to :class:`torch.optim.Adam` (``betas``, ``eps``, ``fused``, ...).

    Examples:
        >>> from lazy_torchrl.objectives import BPQLLoss, make_bpql_modules, make_bpql_optimizer
        >>> loss = BPQLLoss(*make_bpql_modules(3, 7, 2, hidden=(8,)))
        >>> optimizer = make_bpql_optimizer(loss, critic_lr=1e-3)
        >>> [(g["name"], g["lr"]) for g in optimizer.param_groups]
        [('actor', 0.0003), ('qvalue', 0.001), ('alpha', 0.0003)]
    """
    if not isinstance(loss_module, BPQLLoss):
        raise TypeError(f"loss_module must be a BPQLLoss, got {type(loss_module).__name__}")
    rates = {"lr": lr, "actor_lr": actor_lr, "critic_lr": critic_lr, "alpha_lr": alpha_lr}
    for name, value in rates.items():
        if value is not None and not (_is_real(value) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    groups = [
        {"params": trainable(loss_module.actor_network_params), "lr": actor_lr or lr, "name": "actor"},
        {"params": trainable(loss_module.qvalue_network_params), "lr": critic_lr or lr, "name": "qvalue"},
    ]
    if isinstance(loss_module.log_alpha, nn.Parameter):
        groups.append({"params": [loss_module.log_alpha], "lr": alpha_lr or lr, "name": "alpha"})
    if "fused" in adam_kwargs or "foreach" in adam_kwargs:
        return torch.optim.Adam(groups, **adam_kwargs)
    try:
        return torch.optim.Adam(groups, fused=True, **adam_kwargs)
    except (RuntimeError, ValueError, TypeError):  # fused Adam not available for these tensors
        return torch.optim.Adam(groups, foreach=True, **adam_kwargs)


class BPQLUpdater(UpdaterState):
    """One BPQL update step: losses, one backward of their sum, the optimizer step, the target update.

    ``step(batch)`` computes ``loss_module(batch)``, back-propagates
    ``loss_actor + loss_qvalue + loss_alpha`` once (each term reaches only its own parameters, so
    this is the three separate gradients), steps ``optimizer`` and then the target critics as
    ``SoftUpdate(loss_module, eps=eps).step()`` does, ``θ̄ ← eps·θ̄ + (1 − eps)·θ`` (the paper's
    ξ = 0.995 is ``eps``), in one foreach call (:meth:`update_targets`). The ``SoftUpdate`` is
    :attr:`target_updater`; like any ``SoftUpdate``, building it copies the critics into their
    targets, so build the updater before loading a checkpoint (``loss.load_state_dict``).

    Fused gradients: when the loss is on its fast path with a ReLU ``MLP`` +
    ``NormalParamExtractor`` actor (as :func:`make_bpql_modules` builds it), the losses and their
    gradients are computed by hand, without autograd, and written into the parameters' ``.grad``
    (overwritten, not accumulated): the same numbers as ``forward`` + ``backward()`` from the
    same noise, in fewer operations. :attr:`uses_fused` says whether it runs
    (:attr:`fused_reason` why not). Gradient hooks on the parameters are not called on this path,
    and it reads ``requires_grad`` when the updater is built: build the updater after freezing
    any parameter, or pass ``fused=False``.

    Args:
        loss_module (BPQLLoss): the loss.
        optimizer (torch.optim.Optimizer, optional): defaults to ``make_bpql_optimizer(loss_module, lr=lr)``.

    Keyword Args:
        eps (float, optional): the SoftUpdate decay, in ``[0, 1]``. Defaults to ``0.995``.
        lr (float, optional): learning rate of the default optimizer. Defaults to ``3e-4``.
        fused (bool or "auto", optional): ``"auto"`` (default) uses the fused gradients when the
            loss allows them, ``True`` requires them (``ValueError`` with the reason otherwise),
            ``False`` always back-propagates with autograd.
        compile (bool, optional): ``torch.compile`` the fused gradients' computation (it needs
            them: ``ValueError`` otherwise). The first step then compiles for seconds (on CPU with
            a C++ compiler); the noise is still drawn eagerly, so the numbers stay those of
            ``forward`` + ``backward()``. Defaults to ``False``.
        on_nonfinite (str, optional): what :meth:`step` does when a loss or a gradient is NaN or
            infinite, checked after the gradients and before the optimizer step: ``"error"``
            (default) raises :class:`~lazy_torchrl.objectives.NonFiniteError` naming the update,
            with the parameters, targets and optimizer state untouched; ``"skip"`` leaves them
            untouched too, counts the update in :attr:`nonfinite_updates` and returns its losses
            with ``nonfinite_skipped=True``; ``"ignore"`` does not check. The check is one sum
            per tensor, stacked (``benchmarks/update_speed.py``'s ``*_unchecked`` variants give
            its cost); on a GPU it costs one device-to-host sync per update.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, NonFiniteError, make_bpql_modules
        >>> loss = BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,)))
        >>> updater = BPQLUpdater(loss)
        >>> frames = lambda: {"observation": torch.randn(4, 3), ("lazy", "augmented"): torch.randn(4, 5)}
        >>> flags = {k: torch.zeros(4, 1, dtype=torch.bool) for k in ("terminated", "truncated", "done")}
        >>> batch = TensorDict({**frames(), "action": torch.zeros(4, 1),
        ...                     "next": {**frames(), **flags, "reward": torch.ones(4, 1)}}, [4])
        >>> logs = updater.step(batch)
        >>> sorted(logs.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> loss.log_alpha.item() != 0.0  # alpha_init=1 has moved
        True
        >>> updater.uses_fused, BPQLUpdater(loss, fused=False).uses_fused
        (True, False)
        >>> batch["next", "reward"][0] = float("nan")
        >>> try:
        ...     updater.step(batch)
        ... except NonFiniteError as err:
        ...     print(str(err)[:61])
        BPQLUpdater: non-finite loss or gradient in update 1 (counted
        >>> skipping = BPQLUpdater(loss, on_nonfinite="skip")
        >>> bool(skipping.step(batch)["nonfinite_skipped"]), skipping.nonfinite_updates
        (True, 1)
    """

    def __init__(
        self,
        loss_module: BPQLLoss,
        optimizer: torch.optim.Optimizer | None = None,
        *,
        eps: float = 0.995,
        lr: float = 3e-4,
        fused: bool | str = "auto",
        compile: bool = False,
        on_nonfinite: str = "error",
    ):
        self._init_nonfinite(on_nonfinite)
        if not isinstance(loss_module, BPQLLoss):
            raise TypeError(f"loss_module must be a BPQLLoss, got {type(loss_module).__name__}")
        if fused not in ("auto", True, False):
            raise ValueError(f"fused must be 'auto', True or False, got {fused!r}")
        if not isinstance(compile, bool):
            raise TypeError(f"compile must be a bool, got {compile!r}")
        if not (_is_real(eps) and 0.0 <= eps <= 1.0):
            raise ValueError(f"eps must be a number in [0, 1], got {eps!r}")
        if optimizer is not None and not isinstance(optimizer, torch.optim.Optimizer):
            raise TypeError(f"optimizer must be a torch.optim.Optimizer, got {type(optimizer).__name__}")
        self.loss_module = loss_module
        self.optimizer = make_bpql_optimizer(loss_module, lr=lr) if optimizer is None else optimizer
        self.target_updater = SoftUpdate(loss_module, eps=eps)
        self.eps = eps
        # SoftUpdate.step's update (target.lerp_(source, 1 - eps)) as one foreach call.
        online, target = loss_module.qvalue_network_params, loss_module.target_qvalue_network_params
        keys = list(online.keys(True, True))
        self._soft_pairs = ([target.get(k) for k in keys], [online.get(k) for k in keys])
        self.fused_reason = fused_unsupported(loss_module) if fused else "fused=False"
        if fused is True and self.fused_reason:
            raise ValueError(f"fused=True but {self.fused_reason}")
        if compile and self.fused_reason:
            raise ValueError(f"compile=True compiles the fused gradients, which this loss cannot use: {self.fused_reason}")
        self._fused = None if self.fused_reason else FusedGradients(loss_module, compile=compile)

    @property
    def uses_fused(self) -> bool:
        """Whether :meth:`step` computes the gradients by hand (see :attr:`fused_reason` if not)."""
        return self._fused is not None

    def step(self, batch: TensorDictBase) -> TensorDictBase:
        """One update on ``batch``; returns the (detached) loss tensordict for logging.

        A non-finite loss or gradient is handled as ``on_nonfinite`` says, before the optimizer step.
        """
        self.optimizer.zero_grad(set_to_none=True)
        if self._fused is not None and self._fused.loss is self.loss_module:  # (not if loss_module was replaced)
            losses = self._fused(batch)  # computed without autograd: nothing to detach
        else:
            losses = self.loss_module(batch)
            (losses.get("loss_actor") + losses.get("loss_qvalue") + losses.get("loss_alpha")).backward()
            losses = losses.detach()
        if self._skip_nonfinite({k: losses.get(k) for k in ("loss_actor", "loss_qvalue", "loss_alpha")}):
            losses.set(NONFINITE_SKIPPED, torch.tensor(True))
            return losses
        adam_step(self.optimizer)  # optimizer.step(), calling the fused Adam kernel directly where it can
        self.update_targets()
        self.updates += 1
        return losses

    __call__ = step

    @torch.no_grad()
    def update_targets(self) -> None:
        """``θ̄ ← eps·θ̄ + (1 − eps)·θ``: what ``self.target_updater.step()`` does, in one foreach call."""
        torch._foreach_lerp_(*self._soft_pairs, 1.0 - self.eps)


def make_bpql_modules(
    obs_dim: int,
    aug_dim: int,
    action_spec: TensorSpec | int,
    *,
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    augmented_key: NestedKey = ("lazy", "augmented"),
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    device: torch.device | str | None = None,
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """The BPQL actor ``π(a|x)`` and beta critic ``Q_β(s, a)``, as TorchRL's SAC recipe builds them.

    Actor: ``MLP(aug_dim → hidden → 2|A|)`` and ``NormalParamExtractor`` giving ``loc, scale``,
    then a ``TanhNormal`` on the action bounds (``ProbabilisticActor``, random by default; use
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` to act with ``tanh(loc)``). Critic:
    ``MLP(obs_dim + |A| → hidden → 1)`` on ``[observation_key, action_key]`` concatenated, writing
    ``"state_action_value"``. Both are on the fast path of :class:`BPQLLoss` with ReLU.

    Args:
        obs_dim (int): ``|S|``, the size of the undelayed observation.
        aug_dim (int): the size of the actor's input (``|S| + o_max·|A|`` for the lazy agent).
        action_spec (TensorSpec or int): a 1-D ``Bounded`` action spec, or ``|A|`` for ``[-1, 1]^|A|``.

    Keyword Args:
        hidden (sequence of int, optional): hidden layer sizes of both networks. Defaults to ``(256, 256)``.
        activation (type, optional): activation class. Defaults to ``nn.ReLU``.
        augmented_key (NestedKey, optional): the actor's input. Defaults to ``("lazy", "augmented")``.
        observation_key (NestedKey, optional): the critic's state input. Defaults to ``"observation"``.
        action_key (NestedKey, optional): the action. Defaults to ``"action"``.
        device (torch.device, optional): where the parameters live.

    Examples:
        >>> from lazy_torchrl.objectives import make_bpql_modules
        >>> actor, qvalue = make_bpql_modules(17, 17 + 5 * 6, 6)
        >>> actor.in_keys, qvalue.in_keys
        ([('lazy', 'augmented')], ['observation', 'action'])
    """
    for name, value in (("obs_dim", obs_dim), ("aug_dim", aug_dim)):
        if not is_count(value, 1):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    action_spec = action_bounds(action_spec, device)
    hidden = hidden_sizes(hidden)
    action_dim = action_spec.shape[-1]
    def mlp(in_features, out_features):
        return MLP(in_features=in_features, out_features=out_features, num_cells=hidden,
                   activation_class=activation, device=device)

    actor_net = nn.Sequential(mlp(aug_dim, 2 * action_dim), NormalParamExtractor())
    actor = tanh_normal_actor(actor_net, augmented_key, action_key, action_spec)
    qvalue = TensorDictModule(
        mlp(obs_dim + action_dim, 1),
        in_keys=[observation_key, action_key],
        out_keys=["state_action_value"],
    )
    return actor, qvalue
