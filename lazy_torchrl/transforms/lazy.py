"""``LazyRetiming``: the paper's lazy agent (section 5.1).

At every step ``t >= o_max`` the agent uses ``s_{t-o_max}``, whatever that state's real delay
was, so a random-delay MDP becomes a constant-delay one (Proposition 5.1). Outputs:

* ``("lazy", "observation")``: ``s_{t-o_max}``;
* ``("lazy", "augmented")``: ``x_t = [s_{t-o_max}, a_{t-o_max}, ..., a_{t-1}]`` (float32,
  ``|S| + o_max * |A|``, actions oldest first);
* ``("lazy", "valid")``: ``t >= o_max``. Before that the outputs are zeros (warm-up).
"""
from __future__ import annotations

import torch

from ._retiming import Retiming

__all__ = ["LazyRetiming"]


class LazyRetiming(Retiming):
    """Uses every state exactly ``o_max`` steps after it was generated.

    The transform keeps the packets received during the last ``o_max + 1`` steps, indexed by
    their age, and the last ``o_max`` actions. It reads only the inbox of
    :class:`~lazy_torchrl.RandomDelay`, never the undelayed state.

    Args:
        o_max (int, optional): the agent's delay. Defaults to the delay model's ``o_max``
            (the inbox width minus one); larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"lazy"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write ``("lazy", "reward")`` (``r_{t-o_max-1}``, the
            reward that produced the used state) and ``("lazy", "terminated")``. Defaults to False.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(3)), LazyRetiming()))
        >>> td = env.rollout(7)
        >>> td["lazy", "observation"].squeeze(-1).tolist()   # s_{t-3} from t = 3 on, whatever the delays
        [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
        >>> td["lazy", "valid"].squeeze(-1).tolist()
        [False, False, False, True, True, True, True]
        >>> td["lazy", "augmented"].shape   # 1 state dim + 3 actions of 1 dim
        torch.Size([7, 4])
    """

    kind = "lazy"
    _extra_state = ("recv",)

    def _blank(self, batch, device):
        state = super()._blank(batch, device)
        L = self.layout
        width = L["d"] + L["r"] + 1
        state["recv"] = torch.zeros(batch + (L["o"] + 1, width), dtype=L["packed"], device=device)
        return state

    def _advance(self, state, action):
        state = super()._advance(state, action)
        recv = state["recv"]
        nb = state["steps"].ndim
        state["recv"] = torch.cat([torch.zeros_like(recv[..., :1, :]), recv[..., :-1, :]], nb)
        return state

    def _absorb(self, state, packets, mask):
        state = super()._absorb(state, packets, mask)
        recv = state["recv"]
        w = packets.shape[-2]
        merged = torch.where(mask.unsqueeze(-1), packets, recv[..., :w, :])
        state["recv"] = torch.cat([merged, recv[..., w:, :]], -2) if recv.shape[-2] > w else merged
        return state

    def _outputs(self, td):
        valid = self.steps >= self.layout["o"]
        obs, rew, term = self._split(self.recv[..., -1, :], valid)
        return self._write(td, obs, rew, term, valid)
