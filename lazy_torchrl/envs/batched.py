"""``BatchedCountingEnv``: a batch of step counters computed with torch ops on any device.

The batched, device-placed twin of :class:`~lazy_torchrl.envs.StepCountingEnv`: row ``i`` of the
batch is a counter whose observation is its step index within the episode, whose reward is the
index it steps to, and whose episodes last ``max_steps[i]`` steps, so that rows end (and are reset)
at different times. Its state is two ``[N, 1]`` int64 buffers on the env's device; a step or a
reset is a handful of elementwise torch ops on them, with no loop over rows and no value read
back to the host, which makes it the env to run the delay transforms on an accelerator with.
With equal lengths its data equal ``StepCountingEnv(max_steps, batch_size=[N])``'s, value for
value, dtype for dtype.
"""

from __future__ import annotations

import numbers

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["BatchedCountingEnv"]


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {name}={value!r}.")
    return int(value)


def _lengths(max_steps, batch_size) -> tuple[list[int], int]:
    """The per-row episode lengths and the batch size they imply (validated, on the host)."""
    if batch_size is not None:
        if isinstance(batch_size, numbers.Integral) and not isinstance(batch_size, bool):
            batch_size = (batch_size,)
        batch_size = tuple(batch_size)
        if len(batch_size) != 1:
            raise ValueError(f"batch_size must be one int [N], got batch_size={batch_size!r}.")
        n = _positive_int("batch_size[0]", batch_size[0])
    if isinstance(max_steps, numbers.Integral) and not isinstance(max_steps, bool):
        length = _positive_int("max_steps", max_steps)
        return [length] * (1 if batch_size is None else n), 1 if batch_size is None else n
    values = max_steps.tolist() if torch.is_tensor(max_steps) else list(max_steps)
    if not values:
        raise ValueError("max_steps must be a positive int or a non-empty sequence of them, got an empty sequence.")
    lengths = [_positive_int(f"max_steps[{i}]", v) for i, v in enumerate(values)]
    if batch_size is not None and n != len(lengths):
        raise ValueError(f"max_steps has {len(lengths)} rows but batch_size is [{n}]: give one length per row.")
    return lengths, len(lengths)


class BatchedCountingEnv(EnvBase):
    """``N`` independent step counters: observation = the row's step index, its own episode length.

    At step ``n`` of its episode row ``i`` observes ``[n, ..., n]`` (float32, ``obs_dim`` entries),
    the step to ``n + 1`` gives reward ``n + 1``, and the episode ends (``done``, and
    ``terminated`` or ``truncated``) when ``n + 1`` reaches ``max_steps[i]``. A reset with a
    ``"_reset"`` mask restarts the masked rows only; one without restarts every row. The action
    (``[N, action_dim]`` in ``[-1, 1]``) does not change the dynamics.

    Args:
        max_steps (int or sequence of int, optional): the episode length of every row, or one per
            row (rows then end at different steps). Defaults to 1000.
        obs_dim (int, optional): size of the observation vector (every entry is the index).
            Defaults to 1.
        action_dim (int, optional): size of the continuous action. Defaults to 1.

    Keyword Args:
        batch_size (int or sequence of one int, optional): ``[N]``. Defaults to one row per entry
            of ``max_steps`` (one row for an int).
        device (torch.device or str, optional): where the state, specs and outputs live.
            Defaults to the CPU.
        truncate (bool, optional): end episodes with ``truncated`` instead of ``terminated``.
            Defaults to False.
        echo_action (bool, optional): add the observation ``"last_action"``: the action received
            at the step that produced the observation (zeros after a reset). Defaults to False.
        pixels (tuple of int, optional): add the observation ``"pixels"`` (``uint8`` of this
            shape, every entry the step index modulo 256). Defaults to none.

    Examples:
        >>> from lazy_torchrl.envs import BatchedCountingEnv
        >>> env = BatchedCountingEnv(max_steps=[2, 3])   # two rows, episodes of 2 and 3 steps
        >>> env.batch_size, env.device
        (torch.Size([2]), device(type='cpu'))
        >>> td = env.rollout(5, break_when_any_done=False)   # [rows, time]; done rows are reset
        >>> td["observation"].squeeze(-1).tolist()
        [[0.0, 1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 2.0, 0.0, 1.0]]
        >>> td["next", "done"].squeeze(-1).tolist()
        [[False, True, False, True, False], [False, False, True, False, False]]

        A partial reset restarts the masked rows and leaves the others counting:

        >>> import torch
        >>> env = BatchedCountingEnv(max_steps=10, obs_dim=2, batch_size=3)
        >>> td = env.reset()
        >>> for _ in range(4):
        ...     td = env.step(env.rand_action(td))["next"]
        >>> td["_reset"] = torch.tensor([[True], [False], [True]])
        >>> env.reset(td)["observation"].tolist()
        [[0.0, 0.0], [4.0, 4.0], [0.0, 0.0]]
    """

    def __init__(
        self,
        max_steps=1000,
        obs_dim: int = 1,
        action_dim: int = 1,
        *,
        batch_size=None,
        device=None,
        truncate: bool = False,
        echo_action: bool = False,
        pixels: tuple | None = None,
    ):
        lengths, n = _lengths(max_steps, batch_size)
        obs_dim, action_dim = _positive_int("obs_dim", obs_dim), _positive_int("action_dim", action_dim)
        for name, flag in (("truncate", truncate), ("echo_action", echo_action)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be a bool, got {name}={flag!r}.")
        if pixels is not None and (
            not isinstance(pixels, tuple) or not pixels or not all(isinstance(k, int) and k > 0 for k in pixels)
        ):
            raise ValueError(f"pixels must be a tuple of positive ints, got pixels={pixels!r}.")
        device = torch.device("cpu") if device is None else torch.device(device)
        super().__init__(batch_size=torch.Size([n]), device=device)
        device = self.device  # with its index (cuda -> cuda:0)
        b = self.batch_size
        self.max_steps = lengths
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.truncate, self.echo_action, self.pixels = truncate, echo_action, pixels
        self.observation_spec = Composite(
            observation=Unbounded(shape=b + (obs_dim,), device=device), shape=b, device=device
        )
        if echo_action:
            self.observation_spec["last_action"] = Unbounded(shape=b + (action_dim,), device=device)
        if pixels is not None:
            self.observation_spec["pixels"] = Bounded(
                low=0, high=255, shape=b + pixels, dtype=torch.uint8, device=device
            )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=b + (action_dim,), device=device)
        self.reward_spec = Unbounded(shape=b + (1,), device=device)
        flag = Categorical(2, shape=b + (1,), dtype=torch.bool, device=device)
        self.full_done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=b, device=device
        )
        self.register_buffer("lengths", torch.tensor(lengths, dtype=torch.int64, device=device).reshape(b + (1,)))
        self.register_buffer("count", torch.zeros(b + (1,), dtype=torch.int64, device=device))
        self.register_buffer("last_action", torch.zeros(b + (action_dim,), device=device) if echo_action else None)

    def _observations(self, count: torch.Tensor) -> dict:
        out = {"observation": count.to(torch.float32).expand(self.batch_size + (self.obs_dim,)).clone()}
        if self.pixels is not None:
            image = (count % 256).to(torch.uint8).reshape(self.batch_size + (1,) * len(self.pixels))
            out["pixels"] = image.expand(self.batch_size + self.pixels).clone()
        if self.echo_action:
            out["last_action"] = self.last_action.clone()
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.count = torch.zeros_like(self.count)
            keep = torch.zeros_like(self.count, dtype=torch.bool)
        else:
            keep = ~reset.to(self.device).reshape(self.count.shape)
            self.count = torch.where(keep, self.count, 0)
        if self.echo_action:
            self.last_action = torch.where(keep, self.last_action, 0.0)
        false = torch.zeros_like(self.count, dtype=torch.bool)
        return TensorDict(
            **self._observations(self.count),
            done=false,
            terminated=false.clone(),
            truncated=false.clone(),
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.count = self.count + 1
        end = self.count >= self.lengths
        false = torch.zeros_like(end)
        if self.echo_action:
            self.last_action = tensordict.get("action").to(torch.float32).reshape(self.last_action.shape).clone()
        return TensorDict(
            **self._observations(self.count),
            reward=self.count.to(torch.float32),
            done=end,
            terminated=false if self.truncate else end,
            truncated=end if self.truncate else false,
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        return None
