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

import numpy as np
import torch

from ._held import HeldStateMixin
from ._received import ReceivedPacketsMixin
from ._retiming import PACKET_FIELDS, Retiming

__all__ = ["OrderedRetiming"]


class OrderedRetiming(HeldStateMixin, ReceivedPacketsMixin, Retiming):
    """Uses states in the order they were generated, at most one new state per step.

    It keeps the packets received during the last ``o_max + 1`` steps by age and the age of the
    next state in order (``s_{m+1}``); when that state is among the received ones it becomes the
    used state.

    Args:
        o_max (int, optional): the number of action slots. Defaults to the delay model's ``o_max``;
            larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"ordered"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write the reward and terminated flag carried by the
            used state. Defaults to False.
        del_keys (bool, optional): remove the consumed inbox keys. Defaults to True.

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
    _extra_state = ReceivedPacketsMixin._recv_state + ("cand",) + HeldStateMixin._held_state

    def _recv_slots(self) -> int:
        return self.layout["width"]  # the next state in order is at most width - 1 steps old

    def _allocate(self, n):
        state = super()._allocate(n)
        state["cand"] = torch.zeros(n, dtype=torch.int64)  # age of s_{m+1}, the next state in order
        return state

    def _advance(self, action):
        super()._advance(action)
        cand = self._np("cand")
        cand += 1

    def _absorb(self, rows, inbox):
        super()._absorb(rows, inbox)  # the arriving packets are now in recv_*
        # the candidate s_{m+1} has age `cand`; every state arrives by age width-1, so cand < width
        cand = np.minimum(self._np("cand"), self.layout["width"] - 1)
        idx = np.arange(len(cand))
        arrived = self._np("seen")[idx, cand] & rows
        packet = {f: self._np(f"recv_{f}")[idx, cand] for f in PACKET_FIELDS}
        self._hold(arrived, packet, cand)
        self._np("cand")[arrived] -= 1  # the next candidate is one step younger
