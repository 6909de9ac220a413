"""``UnorderedRetiming``: use the most recently arrived state (Appendix C.3 ablation).

The unordered agent switches to whatever state arrives (ties: the newest generation) and holds it
until another arrives, even if the new one is older than the one it had. Its age is at most
``2 * o_max``. Outputs are those of :class:`~lazy_torchrl.OrderedRetiming` under ``"unordered"``,
with ``2 * o_max`` action slots.
"""
from __future__ import annotations

import numpy as np

from ._held import HeldStateMixin
from ._retiming import PACKET_FIELDS, Retiming

__all__ = ["UnorderedRetiming"]


class UnorderedRetiming(HeldStateMixin, Retiming):
    """Uses the most recently arrived state, in arrival order rather than generation order.

    Args:
        o_max (int, optional): half the number of action slots. Defaults to the delay model's
            ``o_max``; larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"unordered"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write the reward and terminated flag carried by the
            used state. Defaults to False.
        del_keys (bool, optional): remove the consumed inbox keys. Defaults to True.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, TraceDelay, UnorderedRetiming
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> env = TransformedEnv(
        ...     StepCountingEnv(),
        ...     Compose(RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), UnorderedRetiming()),
        ... )
        >>> td = env.rollout(10)
        >>> td["unordered", "observation"].squeeze(-1).tolist()   # s_1 (newest of s_0, s_1) at 2, ...
        [0.0, 0.0, 1.0, 1.0, 2.0, 5.0, 3.0, 3.0, 3.0, 8.0]
        >>> td["unordered", "age"].squeeze(-1).tolist()
        [0, 0, 1, 2, 2, 0, 3, 4, 5, 1]
        >>> td["unordered", "augmented"].shape   # 1 state dim + 2 * 3 actions + age
        torch.Size([10, 8])
    """

    kind = "unordered"
    _extra_state = HeldStateMixin._held_state

    def _slots(self, o: int) -> int:
        return 2 * o

    def _absorb(self, rows, inbox):
        super()._absorb(rows, inbox)
        mask = inbox["mask"]
        arrived = mask.any(-1) & rows
        newest = mask.argmax(-1)  # first True slot = youngest arriving state
        idx = np.arange(len(newest))
        self._hold(arrived, {f: inbox[f][idx, newest] for f in PACKET_FIELDS}, newest)
