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

import numpy as np
import torch
from tensordict import TensorDictBase

from ..delays import DelayDistribution
from ._draws import DelayDraws, check_delay
from ._state import check_key, fast_get, to_numpy, to_torch

__all__ = ["RandomActionDelay"]


class RandomActionDelay(DelayDraws):
    """Delays each sent action by a random number of steps; the actuator applies the newest arrived one.

    The action ``a_t`` sent at step ``t`` arrives at step ``t + d_t``; at every step the env applies
    the newest-sent action that has arrived and holds it until a newer one arrives (an older one
    arriving later is discarded), zeros until the first arrival of the episode. Work is vectorised
    over the batch; memory is ``O(batch * (a_max + 1) * |A|)``. The transform writes no key: the
    env's own observations show the effect of the applied action.

    Args:
        delay (DelayDistribution): the action delay model; its ``o_max`` is the actions' ``a_max``.

    Keyword Args:
        action_key (nested key, optional): the action to delay. Defaults to ``"action"``.
        generator (torch.Generator, "fork" or None, optional): source of the delays, as for
            :class:`~lazy_torchrl.RandomDelay`: ``None`` (default) torch's global RNG; a CPU
            generator used as given; ``"fork"`` a private generator seeded from the global RNG at
            every full reset (its state, the ``gen_state`` buffer, travels with ``clone()``,
            ``state_dict()`` and pickling).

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
    """

    _state_names = ("actions", "posted", "held", "held_age") + DelayDraws.draw_names

    def __init__(
        self, delay: DelayDistribution, *, action_key="action", generator: torch.Generator | str | None = None
    ):
        check_delay(delay)  # before its o_max is read
        self.action_key = check_key("action_key", action_key)
        self.a_max = self._bound(delay)
        super().__init__(delay, self.a_max + 1, generator=generator, out_keys=self._output_keys())
        self.in_keys_inv = [self.action_key]
        self.out_keys_inv = [self.action_key]

    # -- what LazyActuation redefines --------------------------------------------------------
    def _bound(self, delay: DelayDistribution) -> int:
        """The largest delay the actuator waits for (the ages kept are ``0 .. a_max``)."""
        return delay.o_max

    def _output_keys(self) -> list:
        return []

    def _actuate(self) -> np.ndarray:
        """The action applied at this step, per row: the newest-sent one that has arrived (held)."""
        arriving = (self._np("delays") == self._ages) & self._np("posted")  # sent k steps ago, delay k
        age = arriving.argmax(1)  # the smallest age arriving: the newest-sent one
        newer = arriving.any(1) & (age < self._np("held_age"))  # an older one arriving late is discarded
        if newer.any():
            rows = np.nonzero(newer)[0]
            self._np("held")[rows] = self._np("actions")[rows, age[rows]]
            self._np("held_age")[rows] = age[rows]
        return self._np("held")

    def _add_specs(self, obs_specs) -> None:
        """Add the specs of the keys :meth:`_write` writes (none)."""

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        """Write the outputs into the step's (or reset's) tensordict (none)."""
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
        self._layout = dict(
            batch=batch,
            n=batch.numel(),
            act_shape=shape,
            act_dim=shape.numel(),
            act_dtype=spec.dtype,
            device=spec.device,
        )
        self._add_specs(obs_specs)
        return super().transform_output_spec(output_spec)

    # -- state --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> dict:
        L, w = self.layout, self.width
        dtype = L["act_dtype"]
        return dict(
            actions=torch.zeros((n, w, L["act_dim"]), dtype=dtype),  # slot k: the action sent k steps ago
            posted=torch.zeros((n, w), dtype=torch.bool),  # whether an action was sent k steps ago
            held=torch.zeros((n, L["act_dim"]), dtype=dtype),  # the action the actuator applies
            held_age=torch.full((n,), w, dtype=torch.int64),  # its age; w: none, or older than any in flight
            **self._draw_buffers(n),
        )

    def _send(self, action: np.ndarray) -> None:
        """Step ``t``: every action one step older, ``a_t`` sent with its delay."""
        for name in ("actions", "posted", "delays"):
            a = self._np(name)
            a[:, 1:] = a[:, :-1]
        self._np("actions")[:, 0] = action
        self._np("posted")[:, 0] = True
        self._draw(slice(None))  # every row sends one action, with one delay each
        count = self._np("count")
        count += 1
        held_age = self._np("held_age")
        np.minimum(held_age + 1, self.width, out=held_age)

    # -- hooks --------------------------------------------------------------------------------
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.parent is None:
            raise NotImplementedError(
                f"{type(self).__name__} is stateful across steps and only works inside an environment "
                "(TransformedEnv step / reset), not on stored data."
            )
        self._require_state()
        action = fast_get(tensordict, self.action_key)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        L = self.layout
        self._send(to_numpy(action, (L["n"], -1)))
        applied = to_torch(self._actuate(), L["batch"] + L["act_shape"], action.device)
        tensordict.set(self.action_key, applied)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        rows = self._reset_rows(tensordict)
        for name in ("actions", "posted", "held"):
            self._np(name)[rows] = 0
        self._np("held_age")[rows] = self.width
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def __repr__(self) -> str:
        gen = f", generator={self.generator!r}" if self.forks else ""
        return f"{type(self).__name__}(delay={self.delay!r}, a_max={self.a_max}, action_key={self.action_key!r}{gen})"
