"""``OrderedRetiming``: use arrived states in generation order, one new state per step.

The ordered agent of section 3.2 (eq. 4-5): ``tau(s_n) = max(n + o_n, tau(s_{n-1}) + 1)``. It keeps
using ``s_m`` until ``s_{m+1}`` has arrived, so the age ``t - m`` is at most ``o_max`` and never
decreases within an episode. Outputs:

* ``("ordered", "observation")``: ``s_m``;
* ``("ordered", "augmented")``: ``[s_m, o_max action slots right-aligned (newest last, zeros
  before m), age]`` (float32, ``|S| + o_max * |A| + 1``); at age ``o_max`` it is the lazy vector
  plus the age;
* ``("ordered", "age")`` int64 ``[*B, 1]``, ``("ordered", "fresh")`` (a new state this step),
  ``("ordered", "valid")`` (some state has arrived), both bool ``[*B, 1]``.
"""

from __future__ import annotations

import torch

from ._retiming import Retiming, _both

__all__ = ["OrderedRetiming"]


class OrderedRetiming(Retiming):
    """Uses states in the order they were generated, at most one new state per step.

    Its rule: the next state in order, ``s_{m+1}``, is one step younger than the used ``s_m``
    (``s_0`` before any is used); once it has arrived it becomes the used state.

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
        pending_key (nested key, optional): actions sent and not applied yet (``LazyActuation``'s
            ``("actuator", "pending")``), appended to the augmented vector (see :class:`Retiming`).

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

    def max_age(self, o):
        return o

    def _choose(self, rows, arriving):
        age = self.age  # before any state is used, age counts the steps: the age of s_0
        nxt = torch.where(self.valid, age - 1, age)
        arrived = self._at("arrived", nxt.clamp(min=0))
        return _both(rows, (nxt >= 0) & arrived), nxt
