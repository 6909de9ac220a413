"""The actor and critic networks of the losses (:mod:`lazy_torchrl.objectives`), as TorchRL's SAC recipe builds them.

* :func:`make_bpql_modules`: BPQL's TanhNormal actor ``π(a|x)`` on the augmented state and beta critic
  ``Q_β(s, a)`` on the undelayed state (plain SAC when both read the same key);
* :func:`make_dcac_modules`: DC/AC's actor ``π(a|x)`` and state-value critic ``V(x)``, both on the
  augmented state, with :class:`AgeOneHot` (the age, and under action delays the action age, as
  one-hot vectors, as rlrd encodes its delays).

``action_bounds``, ``hidden_sizes`` and ``tanh_normal_actor`` are the argument checks and the
TanhNormal actor both factories share.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from ..objectives._checks import is_count

__all__ = ["AgeOneHot", "make_bpql_modules", "make_dcac_modules"]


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
    ``"state_action_value"``. With ReLU, :class:`~lazy_torchrl.objectives.BPQLUpdater` computes their gradients by hand.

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
        >>> from lazy_torchrl.modules import make_bpql_modules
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
        return MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=hidden,
            activation_class=activation,
            device=device,
        )

    actor_net = nn.Sequential(mlp(aug_dim, 2 * action_dim), NormalParamExtractor())
    actor = tanh_normal_actor(actor_net, augmented_key, action_key, action_spec)
    qvalue = TensorDictModule(
        mlp(obs_dim + action_dim, 1),
        in_keys=[observation_key, action_key],
        out_keys=["state_action_value"],
    )
    return actor, qvalue


class AgeOneHot(nn.Module):
    """Replaces the last column of ``x`` (the age) by its one-hot encoding over ``0 … max_age``.

    rlrd feeds its delays one-hot encoded; an age near ``o_max`` (e.g. 20) fed as a number would
    also dominate the first layer's input scale. With ``columns=2`` the last two columns (the age,
    then the action age ``β`` of a stream with action delays) are each replaced by their one-hot
    encoding over ``0 … max_age``, in that order, as rlrd encodes its observation and action delays
    over the same classes (its action-buffer length).

    Args:
        max_age (int): the largest age (``o_max`` for the ordered stream); larger ages are clamped.
        columns (int, optional): how many trailing delay columns to encode: 1 (the age, default)
            or 2 (the age and the action age).

    Examples:
        >>> import torch
        >>> from lazy_torchrl.modules import AgeOneHot
        >>> AgeOneHot(3)(torch.tensor([[0.5, 2.0], [0.25, 0.0]])).tolist()
        [[0.5, 0.0, 0.0, 1.0, 0.0], [0.25, 1.0, 0.0, 0.0, 0.0]]
        >>> AgeOneHot(2, columns=2)(torch.tensor([[0.5, 2.0, 1.0]])).tolist()   # [s, age, β]
        [[0.5, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0]]
    """

    def __init__(self, max_age: int, columns: int = 1):
        super().__init__()
        if not is_count(max_age, 0):
            raise ValueError(f"max_age must be an integer >= 0, got {max_age!r}")
        if columns not in (1, 2) or isinstance(columns, bool):
            raise ValueError(f"columns must be 1 (the age) or 2 (the age and the action age), got {columns!r}")
        self.max_age = max_age
        self.columns = columns

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.columns
        delays = x[..., -c:].round().clamp(0, self.max_age).long()
        one_hot = nn.functional.one_hot(delays, self.max_age + 1).to(x.dtype)  # [..., c, max_age + 1]
        return torch.cat([x[..., :-c], one_hot.flatten(-2)], -1)

    def extra_repr(self) -> str:
        return f"max_age={self.max_age}" + (f", columns={self.columns}" if self.columns != 1 else "")


def make_dcac_modules(
    aug_dim: int,
    action_spec: TensorSpec | int,
    num_slots: int,
    *,
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    augmented_key: NestedKey = ("ordered", "augmented"),
    action_key: NestedKey = "action",
    value_key: NestedKey = "state_value",
    age_one_hot: bool = True,
    action_age: bool = False,
    device: torch.device | str | None = None,
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """The DC/AC actor ``π(a|x)`` and state-value critic ``V(x)``, both on the augmented state only.

    Actor: ``[AgeOneHot] → MLP(→ hidden → 2|A|) → NormalParamExtractor`` giving ``loc, scale``, then a
    ``TanhNormal`` on the action bounds (a ``ProbabilisticActor``, random by default; deterministic
    ``tanh(loc)`` under ``ExplorationType.DETERMINISTIC``). Critic: ``[AgeOneHot] → MLP(→ hidden → 1)``
    writing ``value_key``. Neither reads anything but ``augmented_key``.

    Args:
        aug_dim (int): size of the augmented vector (``|S| + num_slots·|A| + 1``, the age last;
            ``+ 2`` with ``action_age``).
        action_spec (TensorSpec or int): a 1-D ``Bounded`` action spec, or ``|A|`` for ``[-1, 1]^|A|``.
        num_slots (int): action slots of the augmented vector (``o_max`` for the ordered stream),
            also the largest age.

    Keyword Args:
        hidden (sequence of int, optional): hidden sizes of both networks. Defaults to ``(256, 256)``.
        activation (type, optional): activation class. Defaults to ``nn.ReLU``.
        augmented_key (NestedKey, optional): the input. Defaults to ``("ordered", "augmented")``.
        action_key (NestedKey, optional): the actor's output. Defaults to ``"action"``.
        value_key (NestedKey, optional): the critic's output. Defaults to ``"state_value"``.
        age_one_hot (bool, optional): one-hot encode the age column. Defaults to ``True``.
        action_age (bool, optional): the augmented vector ends with the action age ``β`` after the
            age (a stream under action delays: ``Retiming(action_age_key=...)``); both delay columns
            are then one-hot encoded with ``age_one_hot`` (``num_slots + 1`` classes each). Defaults
            to ``False``.
        device (torch.device, optional): where the parameters live.

    Examples:
        >>> from lazy_torchrl.modules import make_dcac_modules
        >>> actor, value = make_dcac_modules(4 + 3 * 1 + 1, 1, 3, hidden=(8,))
        >>> actor.in_keys, value.in_keys, value.out_keys
        ([('ordered', 'augmented')], [('ordered', 'augmented')], ['state_value'])
        >>> _, value = make_dcac_modules(4 + 3 * 1 + 2, 1, 3, hidden=(8,), action_age=True)
        >>> value.module[0], value.module[1][0].in_features   # |S| + 3 slots + 2 x 4 one-hot classes
        (AgeOneHot(max_age=3, columns=2), 15)
    """
    if not is_count(num_slots, 1):
        raise ValueError(f"num_slots must be an integer >= 1, got {num_slots!r}")
    action_spec = action_bounds(action_spec, device)
    action_dim = action_spec.shape[-1]
    if not isinstance(action_age, bool):
        raise TypeError(f"action_age must be a bool, got {action_age!r}")
    c = 1 + action_age  # the delay columns: the age (and the action age)
    if not is_count(aug_dim, num_slots * action_dim + 1 + c):
        raise ValueError(
            f"aug_dim must be an integer >= num_slots * |A| + {1 + c} = {num_slots * action_dim + 1 + c} "
            f"(a state, the action slots, the age{' and the action age' if action_age else ''}), got {aug_dim!r}"
        )
    hidden = hidden_sizes(hidden)
    if not isinstance(age_one_hot, bool):
        raise TypeError(f"age_one_hot must be a bool, got {age_one_hot!r}")
    in_dim = aug_dim - c + c * (num_slots + 1) if age_one_hot else aug_dim

    def net(out_features, *tail):
        layers = [AgeOneHot(num_slots, columns=c)] if age_one_hot else []
        layers.append(
            MLP(
                in_features=in_dim,
                out_features=out_features,
                num_cells=hidden,
                activation_class=activation,
                device=device,
            )
        )
        return nn.Sequential(*layers, *tail)

    actor = tanh_normal_actor(net(2 * action_dim, NormalParamExtractor()), augmented_key, action_key, action_spec)
    value = TensorDictModule(net(1), in_keys=[augmented_key], out_keys=[value_key])
    return actor, value
