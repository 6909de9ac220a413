"""A delayed ``done``, as rlrd's random-delay wrapper has it: :class:`HoldTerminal` and :class:`DelayedDone`.

In ``rmst/rlrd`` the episode ends when the agent *receives* the terminal state: after the env
terminates, the remote side sends its last observation again at every step (each copy with a new
delay) until the agent's stream reaches it. Two transforms give that semantics around the delay
transforms, without changing them:

* :class:`HoldTerminal`, right after the env (before ``RandomDelay``): once a row's env has
  terminated, every later step shows that row's terminal observation again, with reward 0 and
  ``terminated`` set, and the env's own later output is discarded (TorchRL steps the base env, whose
  physics then no longer matter);
* :class:`DelayedDone`, after the re-timer (built ``with_reward=True``, so that it writes the
  terminated flag of the state it uses): the env's ``terminated`` and ``done`` become those of the
  used state, so the episode ends, and is reset, when the agent's stream shows the terminal state.

``truncated`` (a time limit) is left as the env reports it. :func:`~lazy_torchrl.envs.make_env`
builds both with ``delayed_done=True``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.envs.transforms import Transform

__all__ = ["DelayedDone", "HoldTerminal"]


def _key(name: str, value):
    try:
        return unravel_key(value)
    except Exception as e:  # any malformed key is reported the same way
        raise TypeError(f"{name} must be a nested key (a str or a tuple of str), got {name}={value!r}") from e


class HoldTerminal(Transform):
    """After a row's env terminates, repeats its terminal observation, reward 0, ``terminated`` True.

    Place it directly after the env, before ``RandomDelay``: the packets the env sends after its
    termination are then copies of the terminal state, each with its own delay, as rlrd resends
    its last observation until the agent receives it. Without a :class:`DelayedDone` after the
    re-timer the episode ends at the env's termination and this transform never holds.

    Args:
        in_keys (list of nested keys, optional): the observation entries to hold. Defaults to
            ``["observation"]``.

    Keyword Args:
        reward_key (nested key, optional): set to 0 while held. Defaults to ``"reward"``.
        terminated_key (nested key, optional): the env's termination flag. Defaults to ``"terminated"``.
        done_key (nested key, optional): set with ``terminated`` while held. Defaults to ``"done"``.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> from lazy_torchrl.transforms import HoldTerminal
        >>> env = TransformedEnv(StepCountingEnv(max_steps=3), HoldTerminal())
        >>> td = env.reset()
        >>> obs, rewards = [], []
        >>> for _ in range(5):  # step past the termination at step 3 (a rollout would stop there)
        ...     td = env.step(td.set("action", torch.zeros(1)))
        ...     obs.append(td["next", "observation"].item()); rewards.append(td["next", "reward"].item())
        ...     td = td["next"].exclude("reward", "done", "terminated", "truncated")
        >>> obs, rewards
        ([1.0, 2.0, 3.0, 3.0, 3.0], [1.0, 2.0, 3.0, 0.0, 0.0])
    """

    def __init__(self, in_keys=None, *, reward_key="reward", terminated_key="terminated", done_key="done"):
        in_keys = ["observation"] if in_keys is None else in_keys
        if isinstance(in_keys, (str, tuple)):
            in_keys = [in_keys]
        if not isinstance(in_keys, list) or not in_keys:
            raise TypeError(f"in_keys must be a non-empty list of nested keys, got in_keys={in_keys!r}")
        super().__init__(in_keys=[_key("in_keys", k) for k in in_keys])
        self.reward_key = _key("reward_key", reward_key)
        self.terminated_key = _key("terminated_key", terminated_key)
        self.done_key = _key("done_key", done_key)
        self._held = None  # [*B, 1] bool: the row's env has terminated in this episode
        self._last = {}  # in_key -> the row's terminal observation

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        flag = tensordict_reset.get(self.terminated_key)
        if self._held is None or reset is None or self._held.shape != flag.shape:
            self._held = torch.zeros_like(flag, dtype=torch.bool)
            self._last = {}
        else:
            self._held = self._held & ~reset.reshape(self._held.shape)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        terminated = next_tensordict.get(self.terminated_key)
        if self._held is None or self._held.shape != terminated.shape:
            self._held = torch.zeros_like(terminated, dtype=torch.bool)
        held = self._held
        if held.any():
            for key in self.in_keys:
                value = next_tensordict.get(key)
                rows = held.reshape(held.shape[:-1] + (1,) * (value.dim() - held.dim() + 1))
                next_tensordict.set(key, torch.where(rows, self._last[key], value))
            reward = next_tensordict.get(self.reward_key)
            next_tensordict.set(self.reward_key, torch.where(held, torch.zeros_like(reward), reward))
            next_tensordict.set(self.terminated_key, terminated | held)
            next_tensordict.set(self.done_key, next_tensordict.get(self.done_key) | held)
        newly = next_tensordict.get(self.terminated_key) & ~held
        if newly.any():
            for key in self.in_keys:
                value = next_tensordict.get(key)
                rows = newly.reshape(newly.shape[:-1] + (1,) * (value.dim() - newly.dim() + 1))
                last = self._last.get(key)
                self._last[key] = value.clone() if last is None else torch.where(rows, value, last)
        self._held = held | next_tensordict.get(self.terminated_key)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(f"{type(self).__name__} holds an env's terminal state: use it in a TransformedEnv.")


class DelayedDone(Transform):
    """The episode ends when the agent's stream shows the terminal state (rlrd's delayed ``done``).

    Place it after the re-timer writing ``(prefix, "terminated")`` (built ``with_reward=True``),
    with a :class:`HoldTerminal` before the delay: it sets the env's ``terminated`` to that flag
    and ``done`` to ``terminated | truncated``.

    Args:
        prefix (str): the re-timer's output prefix, e.g. ``"newest"``.

    Keyword Args:
        terminated_key, truncated_key, done_key (nested keys, optional): the env's flags. Default to
            ``"terminated"``, ``"truncated"`` and ``"done"``.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import ConstantDelay, NewestRetiming, RandomDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> from lazy_torchrl.transforms import DelayedDone, HoldTerminal
        >>> env = TransformedEnv(StepCountingEnv(max_steps=3), Compose(
        ...     HoldTerminal(), RandomDelay(ConstantDelay(2)), NewestRetiming(with_reward=True), DelayedDone("newest")))
        >>> td = env.rollout(10)   # the env terminates at step 3; its stream shows s_3 two steps later
        >>> td["next", "newest", "observation"].squeeze(-1).tolist(), td["next", "done"].squeeze(-1).tolist()
        ([0.0, 0.0, 1.0, 2.0, 3.0], [False, False, False, False, True])
    """

    def __init__(self, prefix: str, *, terminated_key="terminated", truncated_key="truncated", done_key="done"):
        if not isinstance(prefix, str) or not prefix:
            raise TypeError(f"prefix must be a non-empty str (the re-timer's out_prefix), got prefix={prefix!r}")
        super().__init__()
        self.prefix = prefix
        self.terminated_key = _key("terminated_key", terminated_key)
        self.truncated_key = _key("truncated_key", truncated_key)
        self.done_key = _key("done_key", done_key)

    def transform_observation_spec(self, observation_spec):
        if (self.prefix, "terminated") not in observation_spec.keys(True, True):
            raise ValueError(
                f"DelayedDone: the env has no ({self.prefix!r}, 'terminated'); build the re-timer with "
                f"out_prefix={self.prefix!r} and with_reward=True before this transform"
            )
        return observation_spec

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        terminated = next_tensordict.get((self.prefix, "terminated")).reshape(
            next_tensordict.get(self.terminated_key).shape
        )
        next_tensordict.set(self.terminated_key, terminated.clone())
        next_tensordict.set(self.done_key, terminated | next_tensordict.get(self.truncated_key))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(f"{type(self).__name__} rewrites an env's done flags: use it in a TransformedEnv.")
