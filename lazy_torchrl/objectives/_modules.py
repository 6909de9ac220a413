"""Pieces shared by the losses, their factories and updaters (``bpql``, ``dcac``): argument checks
(real numbers, counts, the action spec, hidden sizes), the TanhNormal actor TorchRL's SAC recipe
builds, a network's trainable parameters, and the updaters' checkpoint state."""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

__all__ = [
    "FIXED_ALPHA",
    "NONFINITE_MODES",
    "NONFINITE_SKIPPED",
    "TUNED_ALPHA_INIT",
    "NonFiniteError",
    "UpdaterState",
    "action_bounds",
    "all_finite",
    "alpha_init_or_default",
    "check_on_nonfinite",
    "hidden_sizes",
    "is_count",
    "is_real",
    "nonfinite_report",
    "optimizer_grads",
    "tanh_normal_actor",
    "trainable",
]

#: the paper's fixed temperature (Table 10): what ``fixed_alpha=True`` keeps unless ``alpha_init`` is given
FIXED_ALPHA = 0.2
#: where a tuned temperature starts unless ``alpha_init`` is given (the official BPQL code's ``log α = 0``)
TUNED_ALPHA_INIT = 1.0


#: what an updater or the trainer does with a non-finite loss, gradient or stored value:
#: ``"error"`` raises :class:`NonFiniteError`, ``"skip"`` drops it (the update or the frame) and counts
#: it, ``"ignore"`` does not check (what every updater did before the setting existed)
NONFINITE_MODES = ("error", "skip", "ignore")
#: the entry a skipped update's logs carry (``True``), so that the trainer can count it
NONFINITE_SKIPPED = "nonfinite_skipped"


class NonFiniteError(FloatingPointError):
    """A NaN or infinite value where training cannot go on: a stored observation or reward, a loss, a gradient.

    Raised (with ``on_nonfinite="error"``, the default) by the updaters before the optimizer
    step, so that the parameters are those from before the bad update, and by
    :class:`~lazy_torchrl.training.OffPolicyTrainer` before a bad batch is stored; the message
    names the update or the frame and the key.

    Examples:
        >>> from lazy_torchrl.objectives import NonFiniteError
        >>> issubclass(NonFiniteError, FloatingPointError)
        True
    """


def check_on_nonfinite(value, name: str = "on_nonfinite") -> str:
    """``value`` if it is one of :data:`NONFINITE_MODES`, else a ``ValueError`` naming ``name`` and the value.

    Examples:
        >>> from lazy_torchrl.objectives._modules import check_on_nonfinite
        >>> check_on_nonfinite("skip")
        'skip'
    """
    if not isinstance(value, str) or value not in NONFINITE_MODES:
        raise ValueError(f"{name} must be one of {NONFINITE_MODES}, got {name}={value!r}.")
    return value


def all_finite(tensors) -> bool:
    """Whether every entry of every tensor in ``tensors`` is finite, with one reduction per tensor.

    The per-tensor sums are stacked and checked at once: NaN and ±inf propagate through a sum, so
    the sums are all finite when the tensors are. A sum can also overflow on finite entries; only
    then (a non-finite sum) is every tensor checked entry by entry, so the answer is exact. On a
    GPU the ``bool`` is one device-to-host sync.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.objectives._modules import all_finite
        >>> all_finite([torch.ones(3), torch.tensor(2.0)]), all_finite([torch.ones(3), torch.tensor(float("nan"))])
        (True, False)
        >>> all_finite([torch.full((2,), 3e38)])  # the sum overflows, the entries are finite
        True
    """
    tensors = list(tensors)
    if not tensors or bool(torch.stack([t.sum() for t in tensors]).isfinite().all()):
        return True
    return all(bool(t.isfinite().all()) for t in tensors)


def nonfinite_report(losses: dict, optimizer: torch.optim.Optimizer) -> str:
    """Which of ``losses`` (name: tensor) and of ``optimizer``'s gradients are not finite, for an error message."""
    parts = [f"{k}={float(v)}" for k, v in losses.items() if not bool(torch.isfinite(v).all())]
    grads = [
        f"{group.get('name', g)}[{i}]"
        for g, group in enumerate(optimizer.param_groups)
        for i, p in enumerate(group["params"])
        if p.grad is not None and not bool(p.grad.isfinite().all())
    ]
    if grads:
        parts.append(f"non-finite gradients of {', '.join(grads)}")
    return "; ".join(parts)


def optimizer_grads(optimizer: torch.optim.Optimizer) -> list:
    """The gradients the optimizer's next step would apply (those that are not ``None``)."""
    return [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]


def is_real(value) -> bool:
    """A real number, not a bool."""
    return isinstance(value, Real) and not isinstance(value, bool)


def is_count(value, minimum: int) -> bool:
    """An int (not a bool) of at least ``minimum``."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


def alpha_init_or_default(alpha_init, fixed_alpha: bool) -> float:
    """The (initial) temperature: ``alpha_init`` if given, else 0.2 when fixed and 1.0 when tuned.

    The one place where an unset ``alpha_init`` (``None``, the recipes' ``loss.alpha_init: null``)
    is resolved: a fixed temperature defaults to the paper's Table 10 value :data:`FIXED_ALPHA`,
    a tuned one starts from :data:`TUNED_ALPHA_INIT`, as the official BPQL code does.

    Args:
        alpha_init (float or None): the temperature asked for, ``> 0``, or ``None`` for the default.
        fixed_alpha (bool): whether the temperature stays fixed.

    Examples:
        >>> from lazy_torchrl.objectives._modules import alpha_init_or_default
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


def action_bounds(action_spec: TensorSpec | int, device=None) -> Bounded:
    """A 1-D ``Bounded`` action spec: ``action_spec`` itself, or ``[-1, 1]^n`` for an int ``n``."""
    if isinstance(action_spec, int) and not isinstance(action_spec, bool):
        if action_spec < 1:
            raise ValueError(f"action_spec must be a positive integer or a Bounded spec, got {action_spec!r}")
        return Bounded(-torch.ones(action_spec), torch.ones(action_spec), (action_spec,), device=device)
    if not isinstance(action_spec, Bounded) or len(action_spec.shape) != 1:
        raise ValueError(f"action_spec must be a positive integer or a 1-D Bounded spec, got {action_spec!r}")
    return action_spec


def hidden_sizes(hidden: Sequence[int]) -> list[int]:
    """``hidden`` as a list, checked to be a non-empty sequence of positive ints."""
    sizes = list(hidden) if isinstance(hidden, Sequence) and not isinstance(hidden, str) else hidden
    if not isinstance(sizes, list) or not sizes or not all(is_count(h, 1) for h in sizes):
        raise ValueError(f"hidden must be a non-empty sequence of positive integers, got {hidden!r}")
    return sizes


def tanh_normal_actor(net: nn.Module, in_key, action_key, action_spec: Bounded) -> ProbabilisticActor:
    """``net`` (ending in ``NormalParamExtractor``) on ``in_key`` as a TanhNormal ``ProbabilisticActor``
    on the spec's bounds, random by default (deterministic: ``tanh(loc)``)."""
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[in_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
    )


def trainable(params) -> list:
    """The trainable leaves (``nn.Parameter`` with ``requires_grad``) of a loss's parameter tensordict."""
    return [p for p in params.values(True, True) if isinstance(p, nn.Parameter) and p.requires_grad]


class UpdaterState:
    """``state_dict``/``load_state_dict`` of an updater holding ``optimizer`` and ``target_updater``,
    and the updaters' non-finite check (:meth:`_skip_nonfinite`, before the optimizer step)."""

    def _init_nonfinite(self, on_nonfinite: str) -> None:
        #: ``"error"``, ``"skip"`` or ``"ignore"``: what :meth:`step` does with a non-finite loss or gradient
        self.on_nonfinite = check_on_nonfinite(on_nonfinite)
        #: calls of ``step`` so far (skipped ones included), since the updater was built
        self.updates = 0
        #: the updates skipped for a non-finite loss or gradient (``on_nonfinite="skip"``)
        self.nonfinite_updates = 0

    def _skip_nonfinite(self, losses: dict) -> bool:
        """After the gradients, before the optimizer step: whether this update must be skipped.

        ``losses`` (name: scalar tensor) and every gradient the optimizer would apply are checked
        at once (:func:`all_finite`). Non-finite: ``"error"`` raises :class:`NonFiniteError` naming
        the update and what is not finite; ``"skip"`` clears the gradients, counts the update in
        :attr:`nonfinite_updates` and returns True (no optimizer step, no target update follow).
        """
        if self.on_nonfinite == "ignore" or all_finite([*losses.values(), *optimizer_grads(self.optimizer)]):
            return False
        if self.on_nonfinite == "error":
            raise NonFiniteError(
                f"{type(self).__name__}: non-finite loss or gradient in update {self.updates} (counted from 0 since "
                f"the updater was built): {nonfinite_report(losses, self.optimizer)}. The optimizer was not stepped: "
                "the parameters, the targets and the optimizer state are those from before this update. A NaN or "
                "inf in the batch (the env's observations or rewards) or a diverging run; on_nonfinite='skip' "
                "drops such updates."
            )
        self.optimizer.zero_grad(set_to_none=True)
        self.nonfinite_updates += 1
        self.updates += 1
        return True

    def state_dict(self) -> dict:
        """The optimizer's and target updater's state (the networks are in ``loss_module.state_dict()``)."""
        return {"optimizer": self.optimizer.state_dict(), "target_updater": self.target_updater.state_dict()}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.target_updater.load_state_dict(state_dict["target_updater"])
