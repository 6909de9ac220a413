"""``LazyActuation``: every action applied exactly ``a_max`` steps after it was sent.

The action-side analogue of :class:`~lazy_torchrl.LazyRetiming`: the actuator buffers the actions
that arrive early and applies ``a_{t-a_max}`` at every step ``t >= a_max`` (zeros before), whatever
the delays were, so random action delays bounded by ``a_max`` become the constant action delay
``a_max``, element for element (Proposition 5.1's analogue). On the observation side the network
(:class:`~lazy_torchrl.RandomDelay`) and the agent's re-timing are two transforms because several
agents can read one inbox; an env has one actuator, so one transform draws the delays and applies
the actions. An action that has not arrived ``a_max`` steps after it was sent (a lost packet) is a
``RuntimeError``, never a silent no-op.

Outputs, at every step ``t`` (the root of the step's frame, written by the previous step or the
reset):

* ``("actuator", "action")`` ``[*B, *A]``: ``u_t = a_{t-a_max}``, the action the env applies at
  this step (zeros for ``t < a_max``);
* ``("actuator", "pending")`` ``[*B, a_max, *A]``: the actions sent and not applied yet,
  ``a_{t-a_max}, ..., a_{t-1}``, oldest first (zeros before the episode): what an agent adds to
  its augmented state (``Retiming(pending_key=("actuator", "pending"))``).

With :class:`~lazy_torchrl.RandomDelay` (``o_max``) and a re-timer after it in the same
``Compose``, the re-timer records the applied actions ``u`` (see
:mod:`lazy_torchrl.transforms.action_delay`): ``LazyRetiming(pending_key=("actuator", "pending"))``
then gives the agent ``x_t = [s_{t-o_max}, a_{t-o_max-a_max}, ..., a_{t-1}]``, and
``LazyRetiming(o_max + a_max)`` the stream of a constant observation delay ``o_max + a_max``
with the applied actions, which lazy-BPQL learns from (``docs/action_delays.md``).
"""

from __future__ import annotations

import numbers

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Unbounded

from ..delays import DelayDistribution
from .action_delay import RandomActionDelay

__all__ = ["ACTUATOR_KEYS", "LazyActuation"]

#: the leaf names LazyActuation writes under its prefix
ACTUATOR_KEYS = ("action", "pending")


class LazyActuation(RandomActionDelay):
    """Applies every action exactly ``a_max`` steps after it was sent, whatever its delay.

    Args:
        delay (DelayDistribution): the action delay model (delays are drawn, and checked to
            arrive in time, as :class:`~lazy_torchrl.RandomActionDelay` draws them).
        a_max (int, optional): the actuation delay, ``>= 1``. Defaults to the delay model's
            ``o_max``; larger is allowed (a more conservative actuator), smaller is a ``ValueError``.

    Keyword Args:
        action_key (nested key, optional): the action to delay. Defaults to ``"action"``.
        out_prefix (str, optional): where ``"action"`` and ``"pending"`` go. Defaults to ``"actuator"``.
        generator (torch.Generator, "fork" or None, optional): source of the delays, as for
            :class:`~lazy_torchrl.RandomActionDelay`. Defaults to ``None`` (torch's global RNG).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from lazy_torchrl import LazyActuation, UniformDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> env = TransformedEnv(StepCountingEnv(echo_action=True), LazyActuation(UniformDelay(2)))
        >>> td = env.rollout(6, lambda td: td.set("action", td["observation"] + 1))   # a_t = t + 1
        >>> td["next", "last_action"].squeeze(-1).tolist()   # u_t = a_{t-2}, whatever the delays
        [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]
        >>> td["actuator", "action"].squeeze(-1).tolist()     # known at the root of each step
        [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]
        >>> td["actuator", "pending"][3].squeeze(-1).tolist()   # at t = 3: a_1, a_2 not applied yet
        [2.0, 3.0]

        With random observation delays (``o_max`` 1) and the lazy agent after it, the agent's
        augmented state holds ``s_{t-1}`` and the ``o_max + a_max`` last sent actions:

        >>> from torchrl.envs import Compose
        >>> from lazy_torchrl import LazyRetiming, RandomDelay
        >>> env = TransformedEnv(StepCountingEnv(), Compose(
        ...     LazyActuation(UniformDelay(2)), RandomDelay(UniformDelay(1)), LazyRetiming(pending_key=("actuator", "pending"))))
        >>> td = env.rollout(5, lambda td: td.set("action", td["observation"] + 1))
        >>> td["lazy", "augmented"][4].tolist()   # x_4 = [s_3, a_1, a_2, a_3]
        [3.0, 2.0, 3.0, 4.0]
    """

    def __init__(
        self,
        delay: DelayDistribution,
        a_max: int | None = None,
        *,
        action_key="action",
        out_prefix: str = "actuator",
        generator=None,
        strict: bool | None = None,
    ):
        if a_max is not None:
            if isinstance(a_max, bool) or not isinstance(a_max, numbers.Integral) or type(a_max).__name__ == "bool_":
                raise TypeError(f"a_max must be an int or None, got a_max={a_max!r}.")
            a_max = int(a_max)  # a NumPy integer too
        if not isinstance(out_prefix, str) or not out_prefix:
            raise ValueError(f"out_prefix must be a non-empty string, got out_prefix={out_prefix!r}.")
        self._requested_a_max = a_max
        self.out_prefix = out_prefix
        super().__init__(delay, action_key=action_key, generator=generator, strict=strict)

    def _bound(self, delay: DelayDistribution) -> int:
        a_max = delay.o_max if self._requested_a_max is None else self._requested_a_max
        if a_max < delay.o_max:
            raise ValueError(
                f"a_max={a_max} is below the delay's o_max={delay.o_max}: actions could arrive after they are due. "
                "Use a_max >= the delay model's o_max."
            )
        if a_max < 1:
            raise ValueError(
                f"a_max must be >= 1, got a_max={a_max}: with a_max=0 every action is applied when it is sent "
                "(leave LazyActuation out)."
            )
        return a_max

    def _output_keys(self) -> list:
        return [(self.out_prefix, k) for k in ACTUATOR_KEYS]

    _fault_kinds = ("lost",)

    def _actuate(self) -> torch.Tensor:
        """``a_{t-a_max}`` in every row where it was sent (zeros before), checked to have arrived."""
        a = self.a_max
        slot = self._slot(a)
        posted = self.posted.index_select(0, slot)[0]
        delay = self.delays[:, a]
        self._fault("lost", posted & ~((delay >= 0) & (delay <= a)))
        return self.actions.index_select(0, slot)[0]

    def _fault_message(self, kind, rows):
        return (
            f"{type(self).__name__}: an action sent {self.a_max} steps ago never arrived (lost packet) in batch rows "
            f"{rows}; action delays must be bounded by a_max={self.a_max}."
        )

    def _add_specs(self, obs_specs) -> None:
        L, p = self._layout, self.out_prefix
        batch, device = L["batch"], L["device"]
        obs_specs[(p, "action")] = Unbounded(shape=batch + L["act_shape"], dtype=L["act_dtype"], device=device)
        obs_specs[(p, "pending")] = Unbounded(
            shape=batch + (self.a_max,) + L["act_shape"], dtype=L["act_dtype"], device=device
        )

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        L = self.layout
        batch = L["batch"]
        order = (
            self.head - (self.a_max - 1) + self._ages(self.a_max)
        ) % self.width  # ages a_max - 1 .. 0: oldest first
        pending = self.actions.index_select(0, order).transpose(0, 1)
        out = {
            # the action of age a_max - 1 now is applied at the next step
            "action": pending[:, 0].clone().reshape(batch + L["act_shape"]),
            "pending": pending.reshape(batch + (self.a_max,) + L["act_shape"]),
        }
        td.set(self.out_prefix, TensorDict(out, batch_size=batch, device=td.device))
        return td

    def __repr__(self) -> str:
        gen = f", generator={self.generator!r}" if self.forks else ""
        return (
            f"LazyActuation(delay={self.delay!r}, a_max={self.a_max}, action_key={self.action_key!r}, "
            f"out_prefix={self.out_prefix!r}{gen})"
        )
