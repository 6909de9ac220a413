"""``OrderedRetiming``: use arrived states in generation order, one new state per step.

The ordered agent of section 3.2 (eq. 4-5): ``tau(s_n) = max(n + o_n, tau(s_{n-1}) + 1)``. It keeps
using ``s_m`` until ``s_{m+1}`` has arrived, so the age ``t - m`` is at most ``o_max``. Outputs:

* ``("ordered", "observation")``: ``s_m``;
* ``("ordered", "augmented")``: ``[s_m, o_max action slots right-aligned (newest last, zeros
  before m), age]`` (float32, ``|S| + o_max * |A| + 1``); at age ``o_max`` it is the lazy vector
  plus the age;
* ``("ordered", "age")`` int64 ``[*B, 1]``, ``("ordered", "fresh")`` (a new state this step),
  ``("ordered", "valid")`` (some state has arrived), both bool ``[*B, 1]``.
"""
from __future__ import annotations

import torch
from torchrl.data import Bounded, Categorical

from ._retiming import Retiming

__all__ = ["OrderedRetiming", "HeldStateMixin"]


class HeldStateMixin:
    """State shared by the re-timers that hold a used packet with an age (ordered, unordered)."""

    _held_state = ("held", "age", "valid", "fresh")

    def _age_cols(self) -> int:
        return 1

    def _max_age(self, o: int) -> int:
        return self._slots(o)

    def _extra_specs(self, obs_specs, batch, device):
        p = self.out_prefix
        high = self._max_age(self.layout["o"])
        obs_specs[(p, "age")] = Bounded(low=0, high=high, shape=batch + (1,), dtype=torch.int64, device=device)
        obs_specs[(p, "fresh")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)

    def _output_names(self):
        return list(super()._output_names()) + ["age", "fresh"]

    def _blank_held(self, state, batch, device):
        L = self.layout
        state["held"] = torch.zeros(batch + (L["d"] + L["r"] + 1,), dtype=L["packed"], device=device)
        state["age"] = torch.zeros(batch, dtype=torch.int64, device=device)
        state["valid"] = torch.zeros(batch, dtype=torch.bool, device=device)
        state["fresh"] = torch.zeros(batch, dtype=torch.bool, device=device)
        return state

    def _hold(self, state, switch, packet, age):
        state["held"] = torch.where(switch.unsqueeze(-1), packet, state["held"])
        state["age"] = torch.where(switch, age, state["age"])
        state["valid"] = state["valid"] | switch
        state["fresh"] = switch
        return state

    def _outputs(self, td):
        valid = self.valid
        age = torch.where(valid, self.age, 0)
        obs, rew, term = self._split(self.held, valid)
        slots = self._slots(self.layout["o"])
        # keep the last `age` action slots: the actions taken since the used state was generated
        slot_mask = torch.arange(slots, device=age.device) >= (slots - age).unsqueeze(-1)
        self._write(td, obs, rew, term, valid, extra_cols=age.unsqueeze(-1).to(torch.float32), slot_mask=slot_mask)
        p = self.out_prefix
        td.set((p, "age"), age.unsqueeze(-1))
        td.set((p, "fresh"), self.fresh.unsqueeze(-1))
        return td


class OrderedRetiming(HeldStateMixin, Retiming):
    """Uses states in the order they were generated, at most one new state per step.

    Args:
        o_max (int, optional): the number of action slots. Defaults to the delay model's ``o_max``;
            larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"ordered"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write the reward and terminated flag carried by the
            used state. Defaults to False.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import OrderedRetiming, RandomDelay, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> env = TransformedEnv(
        ...     StepCountingEnv(),
        ...     Compose(RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), OrderedRetiming()),
        ... )
        >>> td = env.rollout(10)
        >>> td["ordered", "observation"].squeeze(-1).tolist()   # s_0 used at 2, s_1 at 3, s_2 at 4 and 5, ...
        [0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        >>> td["ordered", "age"].squeeze(-1).tolist()
        [0, 0, 2, 2, 2, 3, 3, 3, 3, 3]
        >>> td["ordered", "fresh"].squeeze(-1).tolist()
        [False, False, True, True, True, False, True, True, True, True]
    """

    kind = "ordered"
    _extra_state = ("recv", "cand") + HeldStateMixin._held_state

    def _blank(self, batch, device):
        state = super()._blank(batch, device)
        L = self.layout
        state["recv"] = torch.zeros(batch + (L["width"], L["d"] + L["r"] + 1), dtype=L["packed"], device=device)
        state["cand"] = torch.zeros(batch, dtype=torch.int64, device=device)  # age of s_{m+1}
        return self._blank_held(state, batch, device)

    def _advance(self, state, action):
        state = super()._advance(state, action)
        nb = state["steps"].ndim
        recv = state["recv"]
        state["recv"] = torch.cat([torch.zeros_like(recv[..., :1, :]), recv[..., :-1, :]], nb)
        state["age"] = state["age"] + 1
        state["cand"] = state["cand"] + 1
        return state

    def _absorb(self, state, packets, mask):
        state = super()._absorb(state, packets, mask)
        state["recv"] = torch.where(mask.unsqueeze(-1), packets, state["recv"])
        cand = state["cand"].clamp_max(self.layout["width"] - 1)
        arrived = state["seen"].gather(-1, cand.unsqueeze(-1)).squeeze(-1)
        idx = cand.reshape(cand.shape + (1, 1)).expand(cand.shape + (1, state["recv"].shape[-1]))
        packet = state["recv"].gather(-2, idx).squeeze(-2)
        state = self._hold(state, arrived, packet, cand)
        state["cand"] = torch.where(arrived, cand - 1, state["cand"])
        return state
