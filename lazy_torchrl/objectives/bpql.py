"""BPQL: a beta critic on the undelayed state, an actor on the augmented state.

Belief projection-based Q-learning (Kim et al., NeurIPS 2023), as used by lazy-BPQL (eqs. 9-10
and Algorithm 1 of the lazy-agent paper). The critic ``Q_β(s, a)`` is trained on the true,
undelayed state ``s`` (``"observation"``), the actor ``π(a | x)`` on the augmented state ``x``
(``("lazy", "augmented")``); only the actor acts.

- :class:`BPQLLoss`: the loss, a TorchRL ``LossModule`` built on :class:`~torchrl.objectives.SACLoss`,
  one method per equation; it works wherever a TorchRL loss does (``Trainer``, ``SoftUpdate``).
- :func:`alpha_init_or_default`: the (initial) temperature when none is given (:data:`FIXED_ALPHA`,
  :data:`TUNED_ALPHA_INIT`).

The actor and critic with the default keys are :func:`~lazy_torchrl.modules.make_bpql_modules`'s.

The update step the recipes run, with its fast path (stacked critics, gradients written by hand),
is :class:`~lazy_torchrl.objectives.BPQLUpdater` in :mod:`lazy_torchrl.objectives.bpql_updater`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    dispatch,
)
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives import SACLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss

from ._checks import is_real

__all__ = ["FIXED_ALPHA", "TUNED_ALPHA_INIT", "BPQLLoss", "alpha_init_or_default"]

_LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")

#: the paper's fixed temperature (Table 10): what ``fixed_alpha=True`` keeps unless ``alpha_init`` is given
FIXED_ALPHA = 0.2


#: where a tuned temperature starts unless ``alpha_init`` is given (the official BPQL code's ``log α = 0``)
TUNED_ALPHA_INIT = 1.0


def alpha_init_or_default(alpha_init, fixed_alpha: bool) -> float:
    """The (initial) temperature: ``alpha_init`` if given, else 0.2 when fixed and 1.0 when tuned.

    The one place where an unset ``alpha_init`` (``None``, the recipes' ``loss.alpha_init: null``)
    is resolved: a fixed temperature defaults to the paper's Table 10 value :data:`FIXED_ALPHA`,
    a tuned one starts from :data:`TUNED_ALPHA_INIT`, as the official BPQL code does.

    Args:
        alpha_init (float or None): the temperature asked for, ``> 0``, or ``None`` for the default.
        fixed_alpha (bool): whether the temperature stays fixed.

    Examples:
        >>> from lazy_torchrl.objectives import alpha_init_or_default
        >>> alpha_init_or_default(None, False), alpha_init_or_default(None, True), alpha_init_or_default(0.5, True)
        (1.0, 0.2, 0.5)
    """
    if not isinstance(fixed_alpha, bool):
        raise TypeError(f"fixed_alpha must be a bool, got {fixed_alpha!r}")
    if alpha_init is None:
        return FIXED_ALPHA if fixed_alpha else TUNED_ALPHA_INIT
    if not (is_real(alpha_init) and math.isfinite(alpha_init) and alpha_init > 0):
        raise ValueError(f"alpha_init must be a finite number > 0 (or None for the default), got {alpha_init!r}")
    return float(alpha_init)


def _as_tuple(key: NestedKey) -> tuple:
    key = unravel_key(key)
    return (key,) if isinstance(key, str) else key


class BPQLLoss(SACLoss):
    """BPQL loss: beta critic ``Q_β(s, a)`` on the undelayed state, actor ``π(a|x)`` on the augmented one.

    With ``a' ~ π(·|x')`` and ``a~ ~ π(·|x)`` drawn by reparametrisation and ``α = exp(log α)``,
    :meth:`forward` returns the three losses, each computed by its own method:

    - :meth:`qvalue_loss` (eq. 9): ``y = r + γ (1 − terminated) (min_i Q̄_i(s', a') − α log π(a'|x'))``,
      ``loss_qvalue = Σ_i mean((Q_i(s, a) − y)²)`` (the official BPQL code's sum of two means);
    - :meth:`actor_loss` (eq. 10): ``loss_actor = mean(α log π(a~|x) − min_i Q_i(s, a~))`` with the
      critic held fixed;
    - :meth:`alpha_loss` (temperature): ``loss_alpha = mean(−log α (log π(a~|x) + H̄))`` with target
      entropy ``H̄ = −|A|`` by default, or ``0`` with ``fixed_alpha=True`` (then ``α = 0.2``, the
      paper's value, unless ``alpha_init`` is given; a tuned ``α`` starts from 1.0);

    plus ``alpha`` and ``entropy`` (``−mean(log π(a~|x))``) for logging, as ``SACLoss`` does. ``a'``
    is drawn before ``a~``, as in ``SACLoss``.

    ``Q̄`` is the target copy of the ``num_qvalue_nets`` critics, to be updated with
    ``SoftUpdate(loss, eps=0.995)`` (:class:`~lazy_torchrl.objectives.BPQLUpdater` does it).
    Bootstrapping stops on ``("next", "terminated")`` only, never on truncation. The three losses
    are computed from the same parameters and each reaches only its own: one backward of their sum
    gives every network its own gradient, so the loss trains as any TorchRL loss does (sum the
    ``loss_*`` entries, ``backward()``, an optimizer step, ``SoftUpdate.step()``).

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
    - only the one-step (TD(0)) value estimator (its ``gamma``); prioritized-replay weights are
      not applied (``td_error`` is still written, as ``SACLoss`` does); the losses are means
      (no ``reduction`` option), and :meth:`alpha_loss` returns the mean too.

    What differs from the official BPQL code: all three losses use the parameters from before the
    update (the official code steps the critic before computing the actor loss); the temperature
    loss is SAC's ``−log α (log π + H̄)`` (the official code uses ``−α (log π + H̄)``: same fixed
    point, gradient scaled by ``α``); the log-probability is TorchRL's exact TanhNormal one.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the actor ``π(a|x)``, typically a
            ``ProbabilisticActor`` with a ``TanhNormal`` reading ``("lazy", "augmented")``.
        qvalue_network (TensorDictModule): the beta critic ``Q_β(s, a)``, reading e.g.
            ``["observation", "action"]`` and writing ``"state_action_value"``. Its parameters
            are copied ``num_qvalue_nets`` times (resampled, as ``SACLoss`` does).

    Keyword Args:
        num_qvalue_nets (int, optional): number of critics whose minimum is used. Defaults to ``2``.
        loss_function (str, optional): ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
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

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from lazy_torchrl.modules import make_bpql_modules
        >>> from lazy_torchrl.objectives import BPQLLoss
        >>> _ = torch.manual_seed(0)
        >>> obs_dim, act_dim, o_max, batch = 3, 2, 2, 8
        >>> aug_dim = obs_dim + o_max * act_dim
        >>> actor, qvalue = make_bpql_modules(obs_dim, aug_dim, act_dim, hidden=(16, 16))
        >>> loss = BPQLLoss(actor, qvalue)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> def frames():
        ...     return {"observation": torch.randn(batch, obs_dim),
        ...             ("lazy", "augmented"): torch.randn(batch, aug_dim)}
        >>> data = TensorDict({**frames(), "action": torch.rand(batch, act_dim) * 2 - 1,
        ...     "next": {**frames(), "reward": torch.randn(batch, 1),
        ...              "terminated": torch.zeros(batch, 1, dtype=torch.bool),
        ...              "truncated": torch.zeros(batch, 1, dtype=torch.bool),
        ...              "done": torch.zeros(batch, 1, dtype=torch.bool)}}, [batch])
        >>> target_updater = SoftUpdate(loss, eps=0.995)
        >>> optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
        >>> out = loss(data.select(*loss.in_keys))  # one update, the TorchRL way
        >>> sorted(out.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        >>> optimizer.step(); optimizer.zero_grad(); target_updater.step()
        >>> ("next", "observation") in loss.in_keys
        True
        >>> loss_q, metadata = loss.qvalue_loss(data)  # one equation at a time
        >>> metadata["td_error"].shape
        torch.Size([8])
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
            if value is not None and not (is_real(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if min_alpha is not None and max_alpha is not None and min_alpha > max_alpha:
            raise ValueError(f"min_alpha ({min_alpha}) must not exceed max_alpha ({max_alpha})")
        if target_entropy != "auto" and not (is_real(target_entropy) and math.isfinite(target_entropy)):
            raise ValueError(f"target_entropy must be 'auto' or a finite number, got {target_entropy!r}")
        self._keys_ready = False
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

    # ----------------------------------------------------------------------------------- keys
    def _resolve_keys(self) -> None:
        """Derive the data keys from the networks' in-keys and ``tensor_keys``; validate them."""
        tk = self.tensor_keys
        action = _as_tuple(tk.action)
        actor_keys = [_as_tuple(k) for k in self.actor_network.in_keys]
        critic_keys = [_as_tuple(k) for k in self.qvalue_network.in_keys]
        if action not in critic_keys:
            raise ValueError(f"qvalue_network must read the action key {action!r}; its in_keys are {critic_keys}")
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
            super()._set_in_keys()
            return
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
        gamma = hyperparams.get("gamma")
        if gamma is not None and not (is_real(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        return super().make_value_estimator(value_type, **hyperparams)

    # ------------------------------------------------------------------------------ the loss
    def _terminated(self, tensordict: TensorDictBase) -> torch.Tensor:
        key = unravel_key(("next", self.tensor_keys.terminated))
        terminated = tensordict.get(key, None)
        if terminated is None:
            raise KeyError(
                f"BPQLLoss bootstraps on {key!r}, which is missing (it never falls back on 'done': "
                "that would also stop bootstrapping on truncation)"
            )
        return terminated

    def _network_view(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict`` with the data keys set by ``set_keys`` also under the keys the networks read."""
        if not self._remap:
            return tensordict
        data = tensordict.select(*self.in_keys, strict=False)
        for module_key, data_key in self._remap.items():
            for prefix in ((), ("next",)):
                data.set(prefix + module_key, tensordict.get(prefix + data_key))
        return data

    def _draw_action(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``a ~ π(·|x)`` by reparametrisation and ``log π(a|x)``, with the actor's current parameters."""
        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network, preserve_module_state=False),
        ):
            return rsample_and_log_prob(self.actor_network.get_dist(tensordict))

    def _critics(self, tensordict: TensorDictBase, action: torch.Tensor, params: TensorDictBase) -> torch.Tensor:
        """``[N, *B]``: ``Q_i(s, action)`` of every critic, ``params`` their stacked parameters
        (online, detached or target), vmapped over the critics as ``SACLoss`` does."""
        inputs = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        inputs.set(self.tensor_keys.action, action)
        return self._vmap_qnetworkN0(inputs, params).get(self.tensor_keys.state_action_value).squeeze(-1)

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Eq. 9: ``Σ_i mean((Q_i(s, a) − y)²)``, ``y = r + γ (1 − terminated) (min_i Q̄_i(s', a') − α log π(a'|x'))``.

        ``a' ~ π(·|x')`` and ``y`` carry no gradient; ``loss_function`` replaces the square. Returns
        the loss and ``{"td_error": max_i |Q_i(s, a) − y|}`` (the batch's shape), as ``SACLoss``'s
        ``qvalue_v2_loss`` does.
        """
        reward = tensordict.get(unravel_key(("next", self.tensor_keys.reward))).squeeze(-1)
        not_terminated = (~self._terminated(tensordict)).squeeze(-1)
        with torch.no_grad():
            next_state = tensordict.get("next")
            next_action, next_log_prob = self._draw_action(next_state)
            next_q = self._critics(next_state, next_action, self.target_qvalue_network_params).min(0)[0]
            target = reward + self.value_estimator.gamma * not_terminated * (next_q - self._alpha * next_log_prob)
        q = self._critics(tensordict, tensordict.get(self.tensor_keys.action), self.qvalue_network_params)
        loss = distance_loss(q, target.expand_as(q), loss_function=self.loss_function).sum(0).mean()
        return loss, {"td_error": (q - target).detach().abs().max(0)[0]}

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """Eq. 10: ``mean(α log π(a~|x) − min_i Q_i(s, a~))``, ``a~ ~ π(·|x)``, the critics held fixed.

        The gradient reaches the actor only (through ``a~`` and ``log π``), not the critics nor
        ``α``. Returns the loss and ``{"log_prob": log π(a~|x)}`` (detached), as ``SACLoss`` does.
        """
        action, log_prob = self._draw_action(tensordict)
        # detached here, not SACLoss's cached copy: a deep copy of the loss would keep reading the
        # original's critics through that cache
        min_q = self._critics(tensordict, action, self.qvalue_network_params.detach()).min(0)[0]
        return (self._alpha * log_prob - min_q).mean(), {"log_prob": log_prob.detach()}

    def alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        """The temperature's loss ``mean(−log α (log π(a~|x) + H̄))``, ``0`` with ``fixed_alpha``.

        ``log_prob`` is :meth:`actor_loss`'s (detached), so the gradient reaches ``log α`` only.
        """
        if self.fixed_alpha or self.target_entropy is None:
            return log_prob.new_zeros(())
        return (-self.log_alpha * (log_prob + self.target_entropy)).mean()

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The losses of one batch: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy``.

        Also writes ``td_error`` (``max_i |Q_i(s, a) − y|``) into ``tensordict``.
        """
        data = self._network_view(tensordict)
        loss_qvalue, value_metadata = self.qvalue_loss(data)  # draws a' first, as SACLoss does
        loss_actor, actor_metadata = self.actor_loss(data)
        log_prob = actor_metadata["log_prob"]
        tensordict.set(self.tensor_keys.priority, value_metadata["td_error"])
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "loss_alpha": self.alpha_loss(log_prob),
                "alpha": self._alpha,
                "entropy": -log_prob.mean(),
            },
            batch_size=[],
        )
