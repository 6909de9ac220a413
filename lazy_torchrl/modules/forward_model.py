"""A learned forward model ``f(s, a) → s'`` and the policy that acts on its predictions.

Delayed-SAC (delayed-Q of Derman et al., 2021, adapted to continuous control by Kim et al., 2023)
acts on a *predicted* current state: from the re-timed (delayed) state ``s_m`` it applies the
model through the actions taken since ``m``, oldest first, and feeds ``ŝ_t`` to a SAC actor
trained on true states.

* :class:`ForwardModel`: an MLP predicting the state change ``s' − s`` from ``[s, a]``, with
  input and output normalization from running statistics of the training data (buffers, so they
  checkpoint); :meth:`ForwardModel.rollout` applies it ``k`` steps, or a per-row number of steps
  ``age`` over right-aligned action slots, vectorised over the batch;
* :class:`ModelRolloutPolicy`: parses a re-timer's augmented vector (``[s, action slots(, age)]``),
  rolls the model forward and runs the actor on the prediction. It reads only that vector.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP

__all__ = ["STREAM_LAYOUTS", "ForwardModel", "ModelRolloutPolicy"]

#: per re-timer: (whether the augmented vector ends with the age, action slots per unit of o_max)
STREAM_LAYOUTS = {"lazy": (False, 1), "ordered": (True, 1), "unordered": (True, 2), "newest": (True, 1)}


def _positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {name}={value!r}.")
    return value


class ForwardModel(nn.Module):
    """One-step dynamics model ``f(s, a) = s + Δ(s, a)`` with an MLP ``Δ``.

    With ``normalize`` the MLP sees ``[s, a]`` standardized and predicts the standardized change
    ``(s' − s − μ_Δ) / σ_Δ``; the means and standard deviations are running statistics over every
    batch given to :meth:`loss` (or :meth:`update_statistics`), kept in buffers so that they are
    part of :meth:`state_dict`. Before any data they are ``0`` and ``1`` (the identity). Entries
    whose standard deviation is below ``1e-6`` (constant features) are not scaled.

    Args:
        state_dim (int): ``|S|``.
        action_dim (int): ``|A|``.

    Keyword Args:
        hidden (sequence of int, optional): hidden sizes of the MLP. Defaults to ``(256, 256)``.
        activation (type, optional): activation class. Defaults to ``nn.ReLU``.
        normalize (bool, optional): standardize inputs and targets. Defaults to True.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.modules import ForwardModel
        >>> model = ForwardModel(3, 2, hidden=(16,))
        >>> s, a = torch.randn(8, 3), torch.randn(8, 2)
        >>> model(s, a).shape
        torch.Size([8, 3])
        >>> loss = model.loss(s, a, s + 0.1)   # MSE on the (standardized) change; updates the statistics
        >>> loss.shape, int(model.count)
        (torch.Size([]), 8)
        >>> model.rollout(s, torch.randn(8, 4, 2)).shape   # 4 steps, actions oldest first
        torch.Size([8, 3])
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        hidden: Sequence[int] = (256, 256),
        activation: type[nn.Module] = nn.ReLU,
        normalize: bool = True,
    ):
        super().__init__()
        self.state_dim = _positive_int("state_dim", state_dim)
        self.action_dim = _positive_int("action_dim", action_dim)
        hidden = list(hidden) if isinstance(hidden, Sequence) and not isinstance(hidden, str) else hidden
        if (
            not isinstance(hidden, list)
            or not hidden
            or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden)
        ):
            raise ValueError(f"hidden must be a non-empty sequence of positive ints, got hidden={hidden!r}.")
        self.normalize = bool(normalize)
        in_dim = state_dim + action_dim
        self.net = MLP(in_features=in_dim, out_features=state_dim, num_cells=hidden, activation_class=activation)
        # running statistics (float64, Chan et al.'s parallel update) and their float32 use
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        for name, dim in (("in", in_dim), ("out", state_dim)):
            self.register_buffer(f"{name}_mean64", torch.zeros(dim, dtype=torch.float64))
            self.register_buffer(f"{name}_m2", torch.zeros(dim, dtype=torch.float64))
            self.register_buffer(f"{name}_loc", torch.zeros(dim))
            self.register_buffer(f"{name}_scale", torch.ones(dim))

    # -- statistics -----------------------------------------------------------------------------
    @torch.no_grad()
    def update_statistics(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> None:
        """Fold a batch of transitions into the running input and target statistics."""
        x = torch.cat([state, action], -1).reshape(-1, self.state_dim + self.action_dim).double()
        d = (next_state - state).reshape(-1, self.state_dim).double()
        m = x.shape[0]
        if m == 0:
            return
        n = self.count.clone()
        total = n + m
        for name, v in (("in", x), ("out", d)):
            mean, m2 = getattr(self, f"{name}_mean64"), getattr(self, f"{name}_m2")
            b_mean = v.mean(0)
            b_m2 = ((v - b_mean) ** 2).sum(0)
            delta = b_mean - mean
            mean += delta * (m / total)
            m2 += b_m2 + delta**2 * (n * m / total)
            std = (m2 / total).sqrt()
            getattr(self, f"{name}_loc").copy_(mean)
            getattr(self, f"{name}_scale").copy_(torch.where(std < 1e-6, torch.ones_like(std), std))
        self.count.copy_(total)

    # -- prediction -----------------------------------------------------------------------------
    def _delta_normalized(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([state, action], -1)
        if self.normalize:
            x = (x - self.in_loc) / self.in_scale
        return self.net(x)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The predicted next state ``s + Δ(s, a)`` (``[*B, |S|]``)."""
        out = self._delta_normalized(state, action)
        if self.normalize:
            out = out * self.out_scale + self.out_loc
        return state + out

    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One model step; what :meth:`rollout` applies (same as calling the module)."""
        return self(state, action)

    def loss(
        self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor, *, update_statistics: bool = True
    ) -> torch.Tensor:
        """Mean squared error of the predicted change (standardized with ``normalize``).

        Args:
            state, action, next_state (Tensor): true transitions ``[*B, |S|]``, ``[*B, |A|]``, ``[*B, |S|]``.

        Keyword Args:
            update_statistics (bool, optional): fold this batch into the statistics first. Defaults to True.
        """
        self._check(state, "state", self.state_dim)
        self._check(action, "action", self.action_dim)
        self._check(next_state, "next_state", self.state_dim)
        if update_statistics and self.normalize:
            self.update_statistics(state, action, next_state)
        target = next_state - state
        if self.normalize:
            target = (target - self.out_loc) / self.out_scale
        return (self._delta_normalized(state, action) - target).pow(2).mean()

    @staticmethod
    def _check(t, name, dim):
        if not torch.is_tensor(t) or t.ndim < 1 or t.shape[-1] != dim:
            shape = tuple(t.shape) if torch.is_tensor(t) else type(t).__name__
            raise ValueError(f"{name} must be a tensor [..., {dim}], got {name} of shape {shape}.")

    def rollout(self, state: torch.Tensor, actions: torch.Tensor, age: torch.Tensor | None = None) -> torch.Tensor:
        """Apply the model through ``actions``, oldest first: the predicted state after them.

        Args:
            state (Tensor): ``[*B, |S|]``, the state the actions start from.
            actions (Tensor): ``[*B, k, |A|]``, oldest first.
            age (Tensor, optional): ``[*B]`` or ``[*B, 1]`` ints in ``0 … k``: row ``b`` applies only its
                last ``age[b]`` actions (the re-timers' right-aligned slots: the newest action is last,
                unused slots come first). Defaults to all ``k``.

        The loop runs over at most ``k`` steps, each over the whole batch; rows with fewer steps
        keep their state where their slots are unused.

        Examples:
            >>> import torch
            >>> from lazy_torchrl.modules import ForwardModel
            >>> model = ForwardModel(1, 1, hidden=(4,))
            >>> model.step = lambda s, a: s + a          # a hand-made model: s' = s + a
            >>> actions = torch.tensor([[[1.0], [10.0], [100.0]]] * 3)
            >>> model.rollout(torch.zeros(3, 1), actions, age=torch.tensor([0, 1, 3])).squeeze(-1).tolist()
            [0.0, 100.0, 111.0]
        """
        self._check(state, "state", self.state_dim)
        if not torch.is_tensor(actions) or actions.ndim < 2 or actions.shape[-1] != self.action_dim:
            shape = tuple(actions.shape) if torch.is_tensor(actions) else type(actions).__name__
            raise ValueError(f"actions must be a tensor [..., k, {self.action_dim}], got actions of shape {shape}.")
        if actions.shape[:-2] != state.shape[:-1]:
            raise ValueError(
                f"actions must have the batch shape of state {tuple(state.shape[:-1])}, got actions of shape {tuple(actions.shape)}."
            )
        k = actions.shape[-2]
        if age is None:
            for i in range(k):
                state = self.step(state, actions[..., i, :])
            return state
        age = torch.as_tensor(age)
        if age.shape == state.shape[:-1] + (1,):
            age = age.squeeze(-1)
        if age.shape != state.shape[:-1] or age.is_floating_point() or age.dtype == torch.bool:
            raise ValueError(
                f"age must be an integer tensor of shape {tuple(state.shape[:-1])} (or with a trailing 1), "
                f"got age of shape {tuple(age.shape)} and dtype {age.dtype}."
            )
        if age.numel() == 0:
            return state
        lo, hi = int(age.min()), int(age.max())
        if lo < 0 or hi > k:
            raise ValueError(f"age must lie in 0 ... {k} (the number of action slots), got age in {lo} ... {hi}.")
        active_from = k - age.unsqueeze(-1)  # slot index of each row's first used action
        for i in range(k - hi, k):
            state = torch.where(active_from <= i, self.step(state, actions[..., i, :]), state)
        return state


class ModelRolloutPolicy(TensorDictModuleBase):
    """Acts on the model's prediction of the current state from a re-timed augmented vector.

    The augmented vector is ``[s_m, slot_1, …, slot_n(, age)]`` with ``n`` action slots of
    ``|A|`` entries, right-aligned (newest last): with an age entry (ordered/unordered streams)
    only the last ``age`` slots hold actions, without one (lazy stream) all ``n`` do. The policy
    predicts ``ŝ_t = f(…f(f(s_m, a_m), a_{m+1})…, a_{t-1})``, runs ``actor`` on a tensordict holding
    only ``ŝ_t`` (under the actor's in-key) and writes the actor's action. It reads nothing but
    ``in_key``: the undelayed ``"observation"`` of the env never reaches the actor.

    Args:
        model (ForwardModel): the dynamics model (gives ``|S|`` and ``|A|``).
        actor (TensorDictModuleBase): the acting network on true states, with one in-key (e.g. the
            SAC actor on ``"observation"``; deterministic under
            ``set_exploration_type(ExplorationType.DETERMINISTIC)``, random otherwise).

    Keyword Args:
        in_key (nested key): the augmented vector, e.g. ``("ordered", "augmented")``.
        num_slots (int): ``n``, the number of action slots (``o_max``; ``2·o_max`` unordered).
        has_age (bool): whether the vector ends with the age.
        action_key (nested key, optional): the actor's action, written back. Defaults to ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from lazy_torchrl.modules import ForwardModel, ModelRolloutPolicy
        >>> model = ForwardModel(1, 1, hidden=(4,))
        >>> model.step = lambda s, a: s + a                       # s' = s + a
        >>> actor = TensorDictModule(lambda s: -s, in_keys=["observation"], out_keys=["action"])
        >>> policy = ModelRolloutPolicy(model, actor, in_key=("ordered", "augmented"), num_slots=3, has_age=True)
        >>> x = torch.tensor([[5.0, 0.0, 1.0, 2.0, 2.0]])        # s_m = 5, actions 1, 2 in the last slots, age 2
        >>> td = policy(TensorDict({("ordered", "augmented"): x}, [1]))
        >>> td["action"].tolist()                                # -(5 + 1 + 2)
        [[-8.0]]
        >>> policy = ModelRolloutPolicy.from_stream(model, actor, "lazy", augmented_dim=4)
        >>> policy.in_keys, policy.num_slots
        ([('lazy', 'augmented')], 3)
    """

    def __init__(self, model: ForwardModel, actor, *, in_key, num_slots: int, has_age: bool, action_key="action"):
        super().__init__()
        if not isinstance(model, ForwardModel):
            raise ValueError(f"model must be a ForwardModel, got model of type {type(model).__name__}.")
        in_keys = list(getattr(actor, "in_keys", []))
        if len(in_keys) != 1:
            raise ValueError(f"actor must read exactly one key (the state), got actor.in_keys={in_keys!r}.")
        self.model = model
        self.actor = actor
        self.num_slots = _positive_int("num_slots", num_slots, 0)
        self.has_age = bool(has_age)
        self.state_key = in_keys[0]
        self.action_key = action_key
        self.in_keys = [in_key]
        self.out_keys = [action_key]

    @classmethod
    def from_stream(
        cls, model: ForwardModel, actor, retiming: str, augmented_dim: int, *, action_key="action"
    ) -> ModelRolloutPolicy:
        """The policy for re-timer ``retiming``'s ``(retiming, "augmented")`` vector of size ``augmented_dim``.

        Args:
            model (ForwardModel): the dynamics model.
            actor (TensorDictModuleBase): the actor on true states.
            retiming (str): a key of :data:`STREAM_LAYOUTS` (``"lazy"``, ``"ordered"``,
                ``"unordered"``, ``"newest"``).
            augmented_dim (int): the size of the augmented vector (from the env's spec).
        """
        if retiming not in STREAM_LAYOUTS:
            raise ValueError(f"retiming must be one of {sorted(STREAM_LAYOUTS)}, got retiming={retiming!r}.")
        has_age, _ = STREAM_LAYOUTS[retiming]
        if not isinstance(model, ForwardModel):
            raise ValueError(f"model must be a ForwardModel, got model of type {type(model).__name__}.")
        slots, rest = -1, 0
        if isinstance(augmented_dim, int) and not isinstance(augmented_dim, bool):
            slots, rest = divmod(augmented_dim - model.state_dim - int(has_age), model.action_dim)
        if rest or slots < 0:
            raise ValueError(
                f"augmented_dim={augmented_dim!r} is not |S| + n·|A|{' + 1' if has_age else ''} "
                f"for |S|={model.state_dim}, |A|={model.action_dim}."
            )
        return cls(
            model, actor, in_key=(retiming, "augmented"), num_slots=slots, has_age=has_age, action_key=action_key
        )

    @property
    def augmented_dim(self) -> int:
        """The expected size of the augmented vector."""
        return self.model.state_dim + self.num_slots * self.model.action_dim + int(self.has_age)

    def parse(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(state [*B, |S|], actions [*B, n, |A|], age [*B])`` of augmented vectors ``x``."""
        if not torch.is_tensor(x) or x.ndim < 1 or x.shape[-1] != self.augmented_dim:
            shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
            raise ValueError(
                f"{self.in_keys[0]!r} must have {self.augmented_dim} entries in its last dim, got shape {shape}."
            )
        s_dim, a_dim, n = self.model.state_dim, self.model.action_dim, self.num_slots
        state = x[..., :s_dim]
        actions = x[..., s_dim : s_dim + n * a_dim].reshape(*x.shape[:-1], n, a_dim)
        if self.has_age:
            age = x[..., -1].round().long()
        else:
            age = torch.full(x.shape[:-1], n, dtype=torch.int64, device=x.device)
        return state, actions, age

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """The predicted current state ``ŝ_t`` of augmented vectors ``x``."""
        state, actions, age = self.parse(x)
        return self.model.rollout(state, actions, None if not self.has_age else age)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(self.in_keys[0], None)
        if x is None:
            raise ValueError(f"{self.in_keys[0]!r} (the re-timed augmented state) is missing from the tensordict.")
        pred = self.predict(x)
        inner = TensorDict(batch_size=pred.shape[:-1], device=pred.device)
        inner.set(self.state_key, pred)
        inner = self.actor(inner)
        tensordict.set(self.action_key, inner.get(self.action_key))
        return tensordict
