"""``RandomDelay``: turn an env's states into delayed packets that arrive in an inbox.

At every step ``t`` the transform writes the packets that arrive exactly at ``t``:

* ``("delay", "inbox")`` ``[*B, o_max + 1, *obs]``: slot ``k`` holds ``s_{t-k}`` if it arrives
  now (its delay is ``k``), zeros otherwise;
* ``("delay", "inbox_mask")`` ``[*B, o_max + 1]`` bool: which slots hold a packet;
* ``("delay", "inbox_reward")`` ``[*B, o_max + 1, 1]``: the reward ``r_{t-k-1}`` that produced
  ``s_{t-k}`` (0 for ``s_0``);
* ``("delay", "inbox_terminated")`` ``[*B, o_max + 1, 1]`` bool: that state's terminated flag.

``"observation"`` itself is left untouched: it stays the true, undelayed (privileged) state.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Unbounded

from ..delays import DelayDistribution
from ._state import StatefulTransform, check_key, reset_mask

__all__ = ["RandomDelay"]


class RandomDelay(StatefulTransform):
    """Delays each generated state by a random number of steps drawn from ``delay``.

    The state ``s_n`` (with its reward ``r_{n-1}`` and terminated flag, a *packet*) gets a delay
    ``o_n`` from the delay model and arrives at step ``n + o_n``. The transform keeps the last
    ``o_max + 1`` packets of every batch row and writes, at each step, those that arrive then.
    A reset drops the packets still in flight for the rows it resets. Work is vectorised over the
    batch; memory is ``O(batch * (o_max + 1) * |S|)``.

    Args:
        delay (DelayDistribution): the delay model, e.g. :class:`~lazy_torchrl.UniformDelay`.
        in_keys (list of one nested key, optional): the state to delay. Defaults to
            ``["observation"]``.

    Keyword Args:
        out_prefix (str, optional): the sub-tensordict the inbox keys go to. Defaults to ``"delay"``.
        reward_key (nested key, optional): the reward travelling with each state. Defaults to ``"reward"``.
        terminated_key (nested key, optional): the flag travelling with each state. Defaults to
            ``"terminated"``.
        generator (torch.Generator, optional): source of the delays. Defaults to torch's global RNG,
            which ``ParallelEnv`` seeds per worker.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, UniformDelay
        >>> env = TransformedEnv(GymEnv("InvertedPendulum-v5"), RandomDelay(UniformDelay(3)))
        >>> _ = torch.manual_seed(0); _ = env.set_seed(0)
        >>> td = env.rollout(5)
        >>> td["next", "delay", "inbox"].shape
        torch.Size([5, 4, 4])
        >>> td["next", "delay", "inbox_mask"].dtype
        torch.bool
    """

    _state_names = ("packets", "delays", "count", "model_state")

    def __init__(
        self,
        delay: DelayDistribution,
        in_keys=None,
        *,
        out_prefix: str = "delay",
        reward_key="reward",
        terminated_key="terminated",
        generator: torch.Generator | None = None,
    ):
        if not isinstance(delay, DelayDistribution):
            raise TypeError(f"delay must be a DelayDistribution (e.g. UniformDelay(5)), got delay={delay!r}.")
        if in_keys is None:
            in_keys = ["observation"]
        if isinstance(in_keys, (str, tuple)):
            in_keys = [in_keys]
        in_keys = list(in_keys)
        if len(in_keys) != 1:
            raise ValueError(f"in_keys must name exactly one state key, got in_keys={in_keys}.")
        check_key("in_keys[0]", in_keys[0])
        if not isinstance(out_prefix, str) or not out_prefix:
            raise ValueError(f"out_prefix must be a non-empty string, got out_prefix={out_prefix!r}.")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got generator={generator!r}.")
        self.delay = delay
        self.o_max = delay.o_max
        self.width = delay.o_max + 1
        self.out_prefix = out_prefix
        self.reward_key = check_key("reward_key", reward_key)
        self.terminated_key = check_key("terminated_key", terminated_key)
        self.generator = generator
        out_keys = [(out_prefix, k) for k in ("inbox", "inbox_mask", "inbox_reward", "inbox_terminated")]
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self._layout = None  # (obs shape, obs dtype, reward shape, reward dtype, packed dtype)

    # -- specs --------------------------------------------------------------------------------
    def transform_output_spec(self, output_spec):
        output_spec = output_spec.clone()
        obs_specs = output_spec["full_observation_spec"]
        key = self.in_keys[0]
        if key not in obs_specs.keys(True, True):
            raise ValueError(
                f"in_keys: {key!r} is not an observation of the env (observations: "
                f"{list(obs_specs.keys(True, True))})."
            )
        reward_specs = output_spec["full_reward_spec"]
        if self.reward_key not in reward_specs.keys(True, True):
            raise ValueError(f"reward_key: {self.reward_key!r} is not a reward key of the env.")
        done_specs = output_spec["full_done_spec"]
        if self.terminated_key not in done_specs.keys(True, True):
            raise ValueError(f"terminated_key: {self.terminated_key!r} is not a done key of the env.")
        batch = obs_specs.shape
        nb = len(batch)
        obs_spec = obs_specs[key]
        rew_spec = reward_specs[self.reward_key]
        obs_shape, rew_shape = obs_spec.shape[nb:], rew_spec.shape[nb:]
        packed = torch.promote_types(torch.promote_types(obs_spec.dtype, rew_spec.dtype), torch.float32)
        self._layout = (obs_shape, obs_spec.dtype, rew_shape, rew_spec.dtype, packed)
        device = obs_spec.device
        w = (self.width,)
        obs_specs[(self.out_prefix, "inbox")] = Unbounded(shape=batch + w + obs_shape, dtype=obs_spec.dtype, device=device)
        obs_specs[(self.out_prefix, "inbox_mask")] = Categorical(2, shape=batch + w, dtype=torch.bool, device=device)
        obs_specs[(self.out_prefix, "inbox_reward")] = Unbounded(shape=batch + w + rew_shape, dtype=rew_spec.dtype, device=device)
        obs_specs[(self.out_prefix, "inbox_terminated")] = Categorical(
            2, shape=batch + w + (1,), dtype=torch.bool, device=device
        )
        return super().transform_output_spec(output_spec)

    def _ensure_layout(self):
        if self._layout is None:
            if self.parent is None:
                raise RuntimeError("RandomDelay must be used inside a TransformedEnv.")
            self.transform_output_spec(self.parent.output_spec.clone())
        return self._layout

    # -- packets ------------------------------------------------------------------------------
    def _packet(self, td: TensorDictBase, nb: int, first: bool) -> torch.Tensor:
        obs_shape, _, rew_shape, _, packed = self._ensure_layout()
        obs = td.get(self.in_keys[0])
        batch = obs.shape[:nb]
        parts = [obs.reshape(batch + (-1,)).to(packed)]
        rew = None if first else td.get(self.reward_key, None)
        if rew is None:
            parts.append(torch.zeros(batch + (max(rew_shape.numel(), 1),), dtype=packed, device=obs.device))
        else:
            parts.append(rew.reshape(batch + (-1,)).to(packed))
        term = td.get(self.terminated_key, None)
        if term is None:
            parts.append(torch.zeros(batch + (1,), dtype=packed, device=obs.device))
        else:
            parts.append(term.reshape(batch + (-1,))[..., :1].to(packed))
        return torch.cat(parts, -1)

    def _write(self, td: TensorDictBase, packets: torch.Tensor, delays: torch.Tensor) -> TensorDictBase:
        obs_shape, obs_dtype, rew_shape, rew_dtype, _ = self._layout
        batch = delays.shape[:-1]
        ages = torch.arange(self.width, device=delays.device)
        mask = delays == ages
        inbox = torch.where(mask.unsqueeze(-1), packets, 0)
        d = obs_shape.numel()
        r = max(rew_shape.numel(), 1)
        w = (self.width,)
        p = self.out_prefix
        td.set((p, "inbox"), inbox[..., :d].reshape(batch + w + obs_shape).to(obs_dtype))
        td.set((p, "inbox_mask"), mask)
        td.set((p, "inbox_reward"), inbox[..., d : d + r].reshape(batch + w + rew_shape).to(rew_dtype))
        td.set((p, "inbox_terminated"), inbox[..., d + r :] != 0)
        return td

    # -- hooks --------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        nb = len(batch)
        packet = self._packet(tensordict_reset, nb, first=True)
        device = packet.device
        if not self.initialized or self.packets.shape[:nb] != batch:
            self._set_state(
                packets=torch.zeros(batch + (self.width, packet.shape[-1]), dtype=packet.dtype, device=device),
                delays=torch.full(batch + (self.width,), -1, dtype=torch.int64, device=device),
                count=torch.zeros(batch, dtype=torch.int64, device=device),
                model_state=self.delay.init_state(batch, self.generator).to(device),
            )
            mask = torch.ones(batch, dtype=torch.bool, device=device)
        else:
            mask = reset_mask(tensordict, batch, device)
        count = torch.zeros(batch, dtype=torch.int64, device=device)
        d0, model_state = self.delay.draw(count, self.model_state, self.generator)
        packets = torch.cat([packet.unsqueeze(nb), torch.zeros_like(self.packets[..., 1:, :])], nb)
        delays = torch.cat([d0.to(device).unsqueeze(-1), torch.full_like(self.delays[..., 1:], -1)], -1)
        m = mask.unsqueeze(-1)
        self._set_state(
            packets=torch.where(m.unsqueeze(-1), packets, self.packets),
            delays=torch.where(m, delays, self.delays),
            count=torch.where(mask, count, self.count),
            model_state=torch.where(mask, model_state.to(device), self.model_state),
        )
        return self._write(tensordict_reset, self.packets, self.delays)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        nb = self.delays.ndim - 1
        packet = self._packet(next_tensordict, nb, first=False)
        count = self.count + 1
        d, model_state = self.delay.draw(count, self.model_state, self.generator)
        packets = torch.cat([packet.unsqueeze(nb), self.packets[..., :-1, :]], nb)
        delays = torch.cat([d.to(count.device).unsqueeze(-1), self.delays[..., :-1]], -1)
        self._set_state(packets=packets, delays=delays, count=count, model_state=model_state)
        return self._write(next_tensordict, packets, delays)

    def __repr__(self) -> str:
        return f"RandomDelay(delay={self.delay!r}, in_keys={self.in_keys}, out_prefix={self.out_prefix!r})"
