"""``StepCountingEnv``: a tiny deterministic env whose observation is its step index.

With it every delay is visible: the state ``s_n`` is the vector ``[n, n, ...]``, the reward
``r_n`` of step ``n`` is ``n + 1`` (so the packet of ``s_n`` carries reward ``n``), and the
episode ends after ``max_steps`` steps (terminated, or truncated if asked). With
``echo_action=True`` the observation also reveals the action the env applied at the step that
produced it (``"last_action"``), which makes every action delay visible too. Used by the tests
and the docstring examples; it is cheap enough to time the transforms' own overhead.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["StepCountingEnv"]


class StepCountingEnv(EnvBase):
    """Observation = step index within the episode, reward = step index + 1.

    Args:
        max_steps (int, optional): episode length. Defaults to 1000.
        obs_dim (int, optional): size of the observation vector (every entry is the index).
            Defaults to 1.
        action_dim (int, optional): size of the (ignored) continuous action in ``[-1, 1]``.
            Defaults to 1.

    Keyword Args:
        truncate (bool, optional): end episodes with ``truncated`` instead of ``terminated``.
            Defaults to False.
        batch_size (torch.Size, optional): batch of independent counters. Defaults to ``()``.
        echo_action (bool, optional): add the observation ``"last_action"``: the action received at
            the step that produced the observation (zeros after a reset). Defaults to False.
        pixels (tuple of int, optional): add the observation ``"pixels"`` (``uint8`` of this
            shape, every entry the step index modulo 256): a small image env. Defaults to none.

    Examples:
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> env = StepCountingEnv(max_steps=3)
        >>> td = env.rollout(3)
        >>> td["next", "observation"].squeeze(-1).tolist(), td["next", "reward"].squeeze(-1).tolist()
        ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
        >>> td["next", "terminated"].squeeze(-1).tolist()
        [False, False, True]
        >>> env = StepCountingEnv(echo_action=True)
        >>> td = env.rollout(3, lambda td: td.set("action", td["observation"] / 10))
        >>> td["next", "last_action"].squeeze(-1).tolist()   # the actions it was given
        [0.0, 0.10000000149011612, 0.20000000298023224]
    """

    def __init__(
        self,
        max_steps: int = 1000,
        obs_dim: int = 1,
        action_dim: int = 1,
        *,
        truncate: bool = False,
        batch_size=(),
        echo_action: bool = False,
        pixels: tuple | None = None,
    ):
        for name, v in (("max_steps", max_steps), ("obs_dim", obs_dim), ("action_dim", action_dim)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {name}={v!r}.")
        if not isinstance(echo_action, bool):
            raise ValueError(f"echo_action must be a bool, got echo_action={echo_action!r}.")
        super().__init__(batch_size=torch.Size(batch_size))
        self.max_steps = max_steps
        self.truncate = truncate
        self.echo_action = echo_action
        b = self.batch_size
        self.observation_spec = Composite(observation=Unbounded(shape=b + (obs_dim,)), shape=b)
        if echo_action:
            self.observation_spec["last_action"] = Unbounded(shape=b + (action_dim,))
            self.register_buffer("last_action", torch.zeros(b + (action_dim,)))
        if pixels is not None:
            if not isinstance(pixels, tuple) or not pixels or not all(isinstance(k, int) and k > 0 for k in pixels):
                raise ValueError(f"pixels must be a tuple of positive ints, got pixels={pixels!r}.")
            self.observation_spec["pixels"] = Bounded(low=0, high=255, shape=b + pixels, dtype=torch.uint8)
        self.pixels = pixels
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=b + (action_dim,))
        self.reward_spec = Unbounded(shape=b + (1,))
        self.full_done_spec = Composite(
            done=Categorical(2, shape=b + (1,), dtype=torch.bool),
            terminated=Categorical(2, shape=b + (1,), dtype=torch.bool),
            truncated=Categorical(2, shape=b + (1,), dtype=torch.bool),
            shape=b,
        )
        self.obs_dim = obs_dim
        self.register_buffer("count", torch.zeros(b + (1,), dtype=torch.int64))

    def _obs(self) -> torch.Tensor:
        return self.count.to(torch.float32).expand(self.batch_size + (self.obs_dim,)).clone()

    def _observations(self) -> dict:
        out = {"observation": self._obs()}
        if self.pixels is not None:
            image = (self.count % 256).to(torch.uint8).reshape(self.batch_size + (1,) * len(self.pixels))
            out["pixels"] = image.expand(self.batch_size + self.pixels).clone()
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.count = torch.zeros_like(self.count)
        else:
            self.count = torch.where(reset.reshape(self.count.shape), 0, self.count)
        false = torch.zeros_like(self.count, dtype=torch.bool)
        out = TensorDict(
            **self._observations(),
            done=false,
            terminated=false.clone(),
            truncated=false.clone(),
            batch_size=self.batch_size,
        )
        if self.echo_action:
            keep = torch.zeros_like(self.count, dtype=torch.bool) if reset is None else ~reset.reshape(self.count.shape)
            self.last_action = torch.where(keep, self.last_action, 0.0)
            out["last_action"] = self.last_action.clone()
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.count = self.count + 1
        end = self.count >= self.max_steps
        false = torch.zeros_like(end)
        out = TensorDict(
            **self._observations(),
            reward=self.count.to(torch.float32),
            done=end,
            terminated=false if self.truncate else end,
            truncated=end if self.truncate else false,
            batch_size=self.batch_size,
        )
        if self.echo_action:
            self.last_action = tensordict.get("action").to(torch.float32).reshape(self.last_action.shape).clone()
            out["last_action"] = self.last_action.clone()
        return out

    def _set_seed(self, seed: int | None) -> None:
        return None
