"""``UnorderedRetiming``: use arrived states in the order they arrive (Appendix C.3 ablation).

The paper's unordered agent uses the observed states "in the observed order": every arrived state
is used exactly once, one per step, in arrival order (states arriving at the same step: in
generation order); when none is waiting it keeps the last used state. It can go back to an older
state. ``order="latest"`` is a second variant: the most recently arrived state (ties: the newest
generation), skipping the others. With either order the age is at most ``2 * o_max - 1`` (a held
state is replaced by ``s_{m+o_max}`` at the latest when that one arrives). Outputs are those of :class:`~lazy_torchrl.OrderedRetiming` under ``"unordered"``,
with ``2 * o_max`` action slots.
"""

from __future__ import annotations

import numpy as np
import torch

from ._retiming import Retiming

__all__ = ["UNORDERED_ORDERS", "UnorderedRetiming"]

#: the values of ``UnorderedRetiming(order=...)``
UNORDERED_ORDERS = ("arrival", "latest")


class UnorderedRetiming(Retiming):
    """Uses arrived states in arrival order rather than generation order.

    Its rule, ``order="arrival"`` (the paper's): arriving packets join a queue (same-step arrivals
    oldest generation first); each step takes the head of the queue, if any. ``order="latest"``:
    switch to the youngest of the packets arriving now, if any.

    Args:
        o_max (int, optional): half the number of action slots. Defaults to the delay model's
            ``o_max``; larger is allowed, smaller is a ``ValueError``.

    Keyword Args:
        order (str, optional): ``"arrival"`` (every state used once, in arrival order) or
            ``"latest"`` (the most recent arrival). Defaults to ``"arrival"``.
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to ``"unordered"``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write the reward and terminated flag carried by the
            used state. Defaults to False.
        del_keys (bool, optional): remove the consumed inbox keys. Defaults to True.
        pending_key (nested key, optional): actions sent and not applied yet (``LazyActuation``'s
            ``("actuator", "pending")``), appended to the augmented vector (see :class:`Retiming`).

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, TraceDelay, UnorderedRetiming
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> def used(order):
        ...     env = TransformedEnv(StepCountingEnv(), Compose(
        ...         RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), UnorderedRetiming(order=order)))
        ...     return env.rollout(10)["unordered", "observation"].squeeze(-1).long().tolist()
        >>> used("arrival")   # the paper's Appendix E: s0 s1 s2 s4 s5 s3 s3 s6 from step 2 on
        [0, 0, 0, 1, 2, 4, 5, 3, 3, 6]
        >>> used("latest")    # s1 (newest of s0, s1) at 2, s5 at 5, back to s3 at 6, s8 at 9
        [0, 0, 1, 1, 2, 5, 3, 3, 3, 8]
    """

    kind = "unordered"
    # the queue (order="arrival"), by age: the step (+ 1) at which a waiting packet arrived, 0 if none
    _by_age = Retiming._by_age + ("queued",)
    _state_names = Retiming._state_names + ("queued",)

    def __init__(self, o_max: int | None = None, *, order: str = "arrival", **kwargs):
        if order not in UNORDERED_ORDERS:
            raise ValueError(f"order must be one of {UNORDERED_ORDERS}, got order={order!r}.")
        self.order = order
        super().__init__(o_max, **kwargs)

    def slots(self, o):
        return 2 * o

    def max_age(self, o):
        return max(2 * o - 1, 0)

    def _allocate(self, n):
        state = super()._allocate(n)
        state["queued"] = torch.zeros((n, self.layout["ages"]), dtype=torch.int64)
        return state

    def _choose(self, rows, arriving):
        if self.order == "latest":
            return rows & arriving.any(-1), arriving.argmax(-1)  # the first arriving slot is the youngest
        queued = self._np("queued")
        w = arriving.shape[1]
        np.copyto(queued[:, :w], (self._np("steps") + 1)[:, None], where=arriving)
        waiting = queued > 0
        ages = np.arange(queued.shape[1])
        # earliest arrival first; among packets of one step, the largest age (oldest generation)
        order = np.where(waiting, queued * queued.shape[1] - ages, np.iinfo(np.int64).max)
        head = order.argmin(-1)
        switch = rows & waiting.any(-1)
        queued[self._rows()[switch], head[switch]] = 0
        return switch, head

    def __repr__(self) -> str:
        return f"{super().__repr__()[:-1]}, order={self.order!r})"
