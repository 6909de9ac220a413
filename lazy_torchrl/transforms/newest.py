"""``NewestRetiming``: rlrd's observation model, the newest-generated state that has arrived.

The agent of DC/AC (Bouteiller et al., ICLR 2021) as ``rmst/rlrd``'s random-delay wrapper defines
it: among the states that have arrived so far, the most recently *generated* one. It never goes
back to an older state, and it may skip states (its age can decrease). Its reward is the sum of
the rewards of the states it newly covers, 0 when it keeps its state, so that the stream's rewards
add up to the episode's return. Outputs are those of :class:`~lazy_torchrl.OrderedRetiming`
(``o_max`` action slots) under ``"newest"``.
"""

from __future__ import annotations

import torch

from ._retiming import Retiming, _both
from ._state import check_key

__all__ = ["NewestRetiming"]


class NewestRetiming(Retiming):
    """Uses the newest-generated state that has arrived so far.

    Its rule: switch to the youngest of the packets arriving now if it is younger than the used
    state. Its age is at most ``o_max`` (``s_{t-o_max}`` has always arrived).

    With ``with_reward=True``, ``("newest", "reward")`` is, at a step that takes ``s_{m'}`` after
    ``s_m``, ``r_m + ... + r_{m'-1}`` (the rewards that produced ``s_{m+1} ... s_{m'}``), and 0 at
    the other steps; ``("newest", "terminated")`` is the used state's flag. rlrd's packets carry
    the running sum of rewards for this; here the re-timer keeps that running sum per generated
    state from the env's ``reward_key`` and reads it only for states that have arrived.

    Args:
        o_max (int, optional): the number of action slots. Defaults to the delay model's ``o_max``;
            larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"newest"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write the summed reward and the terminated flag.
            Defaults to False.
        reward_key (nested key, optional): the env's reward, summed for ``with_reward``. Defaults
            to ``"reward"``.
        del_keys (bool, optional): remove the consumed inbox keys. Defaults to True.
        pending_key (nested key, optional): actions sent and not applied yet (``LazyActuation``'s
            ``("actuator", "pending")``), appended to the augmented vector (see :class:`Retiming`).

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import NewestRetiming, RandomDelay, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index, packet reward of s_n = n
        >>> env = TransformedEnv(StepCountingEnv(), Compose(
        ...     RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), NewestRetiming(with_reward=True)))
        >>> td = env.rollout(10)
        >>> td["newest", "observation"].squeeze(-1).long().tolist()   # s1 at 2, s5 at 5 (s3, s4 skipped), s8 at 9
        [0, 0, 1, 1, 2, 5, 5, 5, 5, 8]
        >>> td["newest", "age"].squeeze(-1).tolist()
        [0, 0, 1, 2, 2, 0, 1, 2, 3, 1]
        >>> td["newest", "reward"].squeeze(-1).long().tolist()   # 0+1 at 2; 2 at 4; 3+4+5 at 5; 6+7+8 at 9
        [0, 0, 1, 0, 2, 12, 0, 0, 0, 21]
    """

    kind = "newest"
    # the running return of each generated state by age (sum of the rewards before it), and the reward output
    _by_age = Retiming._by_age + ("ret",)
    _state_names = Retiming._state_names + ("ret", "gain")
    _ring_names = Retiming._ring_names + ("ret",)

    def __init__(self, o_max: int | None = None, *, reward_key="reward", **kwargs):
        self.reward_key = check_key("reward_key", reward_key)
        super().__init__(o_max, **kwargs)

    def max_age(self, o):
        return o

    def transform_output_spec(self, output_spec):
        if self.with_reward and self.reward_key not in output_spec["full_reward_spec"].keys(True, True):
            raise ValueError(f"reward_key: {self.reward_key!r} is not a reward key of the env.")
        return super().transform_output_spec(output_spec)

    def _allocate(self, n):
        state = super()._allocate(n)
        L, device = self.layout, self.device
        state["ret"] = torch.zeros((L["ages"], n, L["r"]), dtype=torch.float64, device=device)
        state["gain"] = torch.zeros((n, L["r"]), dtype=torch.float64, device=device)
        return state

    def _step_inputs(self, next_tensordict):
        if not self.with_reward:
            return {}
        reward = next_tensordict.get(self.reward_key, None)
        if reward is None:
            raise KeyError(f"NewestRetiming: no {self.reward_key!r} in the step's tensordict.")
        return {"reward": reward.reshape(self.layout["n"], -1).to(device=self.device, dtype=torch.float64)}

    def _advance(self, action, reward=None):
        super()._advance(action)
        if reward is not None:  # the newest state's return
            ret = self._at("ret", 1) + reward
            self.ret.index_copy_(0, self._slot(), ret.unsqueeze(0))

    def _choose(self, rows, arriving):
        young = arriving.to(torch.uint8).argmax(-1)  # the first arriving slot is the youngest
        valid, age = self.valid, self.age
        switch = _both(rows, arriving.any(-1) & (~valid | (young < age)))
        if self.with_reward:
            covered = self._at("ret", young) - torch.where(valid.unsqueeze(-1), self._at("ret", age), 0.0)
            gain = torch.where(switch.unsqueeze(-1), covered, 0.0)
            self.gain.copy_(gain if rows is None else torch.where(rows.unsqueeze(-1), gain, self.gain))
        return switch, young

    def _reward(self, age, present):
        return self.gain.to(self.rew.dtype) * self.valid.unsqueeze(-1)
