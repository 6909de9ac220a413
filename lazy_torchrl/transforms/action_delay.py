"""``RandomActionDelay``: every action reaches the actuator after a random delay.

Time convention, the action-side counterpart of the observations' (docs/concepts.md, section "Time and
indexing"):

* the agent **sends** ``a_t`` at step ``t``: the action in the step's tensordict (what the policy
  chose from its view at ``t``);
* ``a_t`` gets a delay ``d_t`` from the delay model (support ``{0, ..., a_max}``) and **arrives**
  at the actuator at step ``t + d_t``;
* at every step the actuator **applies** the newest-sent action that has arrived so far and holds
  it until a newer one arrives; an older action arriving after a newer one is discarded; until
  the first arrival of the episode it applies a no-op (zeros). The base env receives the applied
  action ``u_t``; the rollout keeps the sent ``a_t`` under its action key;
* a reset drops the actions still in flight for the rows it resets.

With ``age_key`` the transform also writes, with every state, the **action age** ``β`` of the
action the actuator applied at the step that produced it: ``u_t = a_{t-β_t}`` (how many steps ago
the applied action was sent). The no-op of an episode's start counts as an action sent at step
``-1``, so ``β_t = t + 1`` until the first action arrives; the first state of an episode carries
``β = 1``. This is what rlrd's random-delay wrapper (``rmst/rlrd``, ``rlrd/wrappers_rd.py``) reports
as ``beta``: its initial actions are sent before the episode, the last at ``t = -1``, each applied
one step after it, and its first observation carries ``beta = 1``. At a step ``β`` is at most
``a_max``, or ``a_max + 1`` standing for any older age (only when actions are lost, e.g. under a
:class:`~lazy_torchrl.LossyDelay`).

The transform is an inverse (action) transform: TorchRL runs it before the base env's step. A
re-timer in the same ``Compose`` records the action its ``_step`` sees, which is the applied
``u_t`` (TorchRL runs every inverse before the forward ``_step`` hooks, and unwraps nested
``TransformedEnv`` into one ``Compose`` by default). Under random action delays the agent does
not know ``u_t``: for re-timers that record the sent actions, put the delayed observations in an
outer ``TransformedEnv(inner, Compose(RandomDelay(...), ...), auto_unwrap=False)`` around
``inner = TransformedEnv(base, RandomActionDelay(...))``. :class:`~lazy_torchrl.LazyActuation`
applies every action exactly ``a_max`` steps after it was sent instead, which the agent knows.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded

from ..delays import DelayDistribution
from ._draws import DelayDraws, check_delay
from ._state import check_key

__all__ = ["RandomActionDelay"]


class RandomActionDelay(DelayDraws):
    """Delays each sent action by a random number of steps; the actuator applies the newest arrived one.

    The action ``a_t`` sent at step ``t`` arrives at step ``t + d_t``; at every step the env applies
    the newest-sent action that has arrived and holds it until a newer one arrives (an older one
    arriving later is discarded), zeros until the first arrival of the episode. The state is a ring
    of the last ``a_max + 1`` sent actions per row on the env's device; work is torch ops vectorised
    over the batch; memory is ``O(batch * (a_max + 1) * |A|)``. By default the transform writes no
    key: the env's own observations show the effect of the applied action.

    Args:
        delay (DelayDistribution): the action delay model; its ``o_max`` is the actions' ``a_max``.

    Keyword Args:
        action_key (nested key, optional): the action to delay. Defaults to ``"action"``.
        generator (torch.Generator, "fork" or None, optional): source of the delays, as for
            :class:`~lazy_torchrl.RandomDelay`: ``None`` (default) torch's global RNG; a
            generator used as given, on its device; ``"fork"`` a private generator seeded from the global RNG at
            every full reset (its state, the ``gen_state`` buffer, travels with ``clone()``,
            ``state_dict()`` and pickling).
        age_key (nested key, optional): where to write the action age ``β`` (int64 ``[*B, 1]``)
            with every state: at each step, how many steps ago the action applied at that step
            was sent (``t + 1`` while the episode's no-op is applied); at a reset, ``1`` (see the
            module docstring). Put it in ``RandomDelay(in_keys=[..., age_key])`` to delay it with
            the state it describes. Defaults to ``None``: no key.
        strict (bool, optional): raise faults at the step that finds them (this transform has none;
            :class:`~lazy_torchrl.LazyActuation`'s lost actions). Defaults to ``None``: at once on the
            CPU, at the next ``check()`` on an accelerator.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from lazy_torchrl import RandomActionDelay, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> env = TransformedEnv(StepCountingEnv(echo_action=True), RandomActionDelay(TraceDelay([2, 0, 3, 0, 0])))
        >>> def send_step_index(td):   # a_t = t + 1, so that every applied action names its step
        ...     return td.set("action", td["observation"] + 1)
        >>> td = env.rollout(6, send_step_index)
        >>> td["action"].squeeze(-1).tolist()                      # sent
        [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        >>> td["next", "last_action"].squeeze(-1).tolist()         # applied: a_1 (delay 0) beats a_0 (due at 2)
        [0.0, 2.0, 2.0, 4.0, 5.0, 5.0]

        With ``age_key``, the age of each applied action (the no-op counts as sent at step -1):

        >>> env = TransformedEnv(StepCountingEnv(echo_action=True),
        ...                      RandomActionDelay(TraceDelay([2, 0, 3, 0, 0]), age_key=("actuator", "age")))
        >>> td = env.rollout(6, send_step_index)
        >>> td["actuator", "age"].squeeze(-1).tolist(), td["next", "actuator", "age"].squeeze(-1).tolist()
        ([1, 1, 0, 1, 0, 0], [1, 0, 1, 0, 0, 1])
    """

    _state_names = ("actions", "posted", "held", "held_age") + DelayDraws.draw_names
    _ring_names = ("actions", "posted")  # [W, N, ...]: slot (head - a) % W holds the action sent a steps ago
    _extra_names = DelayDraws.draw_extra
    _host_names = DelayDraws.draw_host

    def __init__(
        self,
        delay: DelayDistribution,
        *,
        action_key="action",
        generator: torch.Generator | str | None = None,
        strict: bool | None = None,
        age_key=None,
    ):
        check_delay(delay)  # before its o_max is read
        self.action_key = check_key("action_key", action_key)
        self.age_key = None if age_key is None else check_key("age_key", age_key)
        self.a_max = self._bound(delay)
        super().__init__(delay, self.a_max + 1, generator=generator, out_keys=self._output_keys(), strict=strict)
        self.in_keys_inv = [self.action_key]
        self.out_keys_inv = [self.action_key]

    # -- what LazyActuation redefines --------------------------------------------------------
    def _bound(self, delay: DelayDistribution) -> int:
        """The largest delay the actuator waits for (the ages kept are ``0 .. a_max``)."""
        return delay.o_max

    def _output_keys(self) -> list:
        return [] if self.age_key is None else [self.age_key]

    def _by_age(self, name: str) -> torch.Tensor:
        """The ring ``name`` by age ``[N, a_max + 1, ...]`` (age 0: sent at this step)."""
        return self._buffers[name].index_select(0, self._slots()).transpose(0, 1)

    def _actuate(self) -> torch.Tensor:
        """The action applied at this step, per row: the newest-sent one that has arrived (held)."""
        arriving = (self.delays == self._ages(self.width)) & self._by_age("posted")  # sent k steps ago, delay k
        age = arriving.to(torch.uint8).argmax(1)  # the smallest age arriving: the newest-sent one
        newer = arriving.any(1) & (age < self.held_age)  # an older one arriving late is discarded
        arrived = self._ring_at("actions", (self.head - age) % self.width)
        self.held.copy_(torch.where(newer.unsqueeze(-1), arrived, self.held))
        self.held_age.copy_(torch.where(newer, age, self.held_age))
        return self.held.clone()

    def _add_specs(self, obs_specs) -> None:
        """Add the specs of the keys :meth:`_write` writes (the action age, with ``age_key``)."""
        if self.age_key is None:
            return
        L = self._layout
        if self.age_key in obs_specs.keys(True, True):
            raise ValueError(f"age_key: {self.age_key!r} is already an observation of the env.")
        obs_specs[self.age_key] = Bounded(
            low=0, high=self.width, shape=L["batch"] + (1,), dtype=torch.int64, device=L["device"]
        )

    def _write(self, td: TensorDictBase, age: torch.Tensor | None = None) -> TensorDictBase:
        """Write the outputs into the step's (or reset's) tensordict: with ``age_key``, ``age``
        (int64 ``[N]``; by default the age of the action applied at this step)."""
        if self.age_key is None:
            return td
        age = self.held_age if age is None else age
        td.set(self.age_key, age.reshape(self.layout["batch"] + (1,)).clone().to(td.device))
        return td

    # -- specs --------------------------------------------------------------------------------
    def transform_output_spec(self, output_spec):
        action_specs = self.parent.full_action_spec if self.parent is not None else None
        if action_specs is None or self.action_key not in action_specs.keys(True, True):
            keys = [] if action_specs is None else list(action_specs.keys(True, True))
            raise ValueError(f"action_key: {self.action_key!r} is not an action key of the env (actions: {keys}).")
        output_spec = output_spec.clone()
        obs_specs = output_spec["full_observation_spec"]
        batch = obs_specs.shape
        spec = action_specs[self.action_key]
        shape = spec.shape[len(batch) :]
        self._set_layout(
            dict(
                batch=batch,
                n=batch.numel(),
                act_shape=shape,
                act_dim=shape.numel(),
                act_dtype=spec.dtype,
                device=spec.device,
            )
        )
        self._add_specs(obs_specs)
        return super().transform_output_spec(output_spec)

    # -- state --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> dict:
        L, w, device = self.layout, self.width, self.device
        dtype = L["act_dtype"]
        return dict(
            actions=torch.zeros((w, n, L["act_dim"]), dtype=dtype, device=device),  # ring: the last w sent
            posted=torch.zeros((w, n), dtype=torch.bool, device=device),  # whether an action was sent in that slot
            held=torch.zeros((n, L["act_dim"]), dtype=dtype, device=device),  # the action the actuator applies
            # its age (the no-op's: 0 at the reset, sent at step -1); w: older than any in flight
            held_age=torch.zeros((n,), dtype=torch.int64, device=device),
            **self._draw_buffers(n),
        )

    def _send(self, action: torch.Tensor) -> None:
        """Step ``t``: every action one step older, ``a_t`` sent with its delay."""
        self._advance_head()
        slot = self._slot()
        self.actions.index_copy_(0, slot, action.to(self.actions.dtype).unsqueeze(0))
        self.posted.index_fill_(0, slot, True)
        self._draw(None)  # every row sends one action, with one delay each
        self.count.add_(1)
        self.held_age.copy_((self.held_age + 1).clamp(max=self.width))

    # -- hooks --------------------------------------------------------------------------------
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.parent is None:
            raise NotImplementedError(
                f"{type(self).__name__} is stateful across steps and only works inside an environment "
                "(TransformedEnv step / reset), not on stored data."
            )
        self._require_state()
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        L = self.layout
        self._send(action.reshape(L["n"], -1).to(self.device))
        applied = self._actuate().reshape(L["batch"] + L["act_shape"]).to(action.device)
        tensordict.set(self.action_key, applied)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        rows = self._reset_rows(tensordict)
        self._zero_rows(rows, ("actions", "posted", "held", "held_age"))  # the no-op, "sent at step -1"
        if self.age_key is None:
            return self._write(tensordict_reset)
        # the first state of an episode carries age 1 (rlrd's first observation: beta = 1); the other rows
        # keep the age of the action applied at their last step
        return self._write(tensordict_reset, torch.where(rows, 1, self.held_age))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def __repr__(self) -> str:
        gen = f", generator={self.generator!r}" if self.forks else ""
        age = "" if self.age_key is None else f", age_key={self.age_key!r}"
        return (
            f"{type(self).__name__}(delay={self.delay!r}, a_max={self.a_max}, action_key={self.action_key!r}{gen}{age})"
        )
