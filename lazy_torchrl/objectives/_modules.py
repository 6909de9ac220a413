"""Pieces shared by the losses, their factories and updaters (``bpql``, ``dcac``): argument checks
(real numbers, counts, the action spec, hidden sizes), the TanhNormal actor TorchRL's SAC recipe
builds, a network's trainable parameters, and the updaters' checkpoint state."""
from __future__ import annotations

import math
from numbers import Real
from typing import Sequence

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

__all__ = [
    "FIXED_ALPHA", "TUNED_ALPHA_INIT", "UpdaterState", "action_bounds", "alpha_init_or_default", "hidden_sizes",
    "is_count", "is_real", "tanh_normal_actor", "trainable",
]

#: the paper's fixed temperature (Table 10): what ``fixed_alpha=True`` keeps unless ``alpha_init`` is given
FIXED_ALPHA = 0.2
#: where a tuned temperature starts unless ``alpha_init`` is given (the official BPQL code's ``log α = 0``)
TUNED_ALPHA_INIT = 1.0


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
    """``state_dict``/``load_state_dict`` of an updater holding ``optimizer`` and ``target_updater``."""

    def state_dict(self) -> dict:
        """The optimizer's and target updater's state (the networks are in ``loss_module.state_dict()``)."""
        return {"optimizer": self.optimizer.state_dict(), "target_updater": self.target_updater.state_dict()}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.optimizer.load_state_dict(state_dict["optimizer"])
        self.target_updater.load_state_dict(state_dict["target_updater"])
