"""``UnorderedRetiming``: use arrived states in the order they arrive (Appendix C.3 ablation).

The paper's unordered agent uses the observed states "in the observed order": every arrived state
is used exactly once, one per step, in arrival order (states arriving at the same step: in
generation order); when none is waiting it keeps the last used state. It can go back to an older
state. ``order="latest"`` is a second variant: the most recently arrived state (ties: the newest
generation), skipping the others. With either order the age is at most ``2 * o_max - 1`` (a held
state is replaced by ``s_{m+o_max}`` at the latest when that one arrives). Outputs are those of
:class:`~lazy_torchrl.OrderedRetiming` under ``"unordered"``, with ``2 * o_max`` action slots.

The paper does not say what this agent knows of a state besides its content. ``informed=True``
(the default) is given each state's generation index: its ``age`` is the state's true age and its
actions are exactly those taken since the state was generated, so cause and effect stay intact.
``informed=False`` (the uninformed reading) is not: it takes the ``k``-th distinct state it uses
to be ``s_{k-1}``, as the ordered agent rightly may, so at step ``t`` it reports the age
``t - (k - 1)`` and keeps the actions ``a_{k-1} ... a_{t-1}``. That is exact when the states
arrive in order and wrong whenever arrivals are scrambled (``docs/concepts.md``).
"""

from __future__ import annotations

import torch

from ._retiming import Retiming, _both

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
        informed (bool, optional): whether the agent knows each state's generation index (its true
            age); False: the ``k``-th distinct state used is taken to be ``s_{k-1}`` (the module
            docstring). ``informed=False`` needs ``order="arrival"``. Defaults to True.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, TraceDelay, UnorderedRetiming
        >>> from lazy_torchrl.envs import StepCountingEnv   # observation = step index
        >>> def used(order):
        ...     env = TransformedEnv(StepCountingEnv(), Compose(
        ...         RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), UnorderedRetiming(order=order)))
        ...     return env.rollout(10)["unordered", "observation"].squeeze(-1).long().tolist()
        >>> used("arrival")   # s0 s1 s2 s4 s5 s3 s3 s6 from step 2 on (the delays of Appendix E)
        [0, 0, 0, 1, 2, 4, 5, 3, 3, 6]
        >>> used("latest")    # s1 (newest of s0, s1) at 2, s5 at 5, back to s3 at 6, s8 at 9
        [0, 0, 1, 1, 2, 5, 3, 3, 3, 8]

        The uninformed reading uses the same states, and takes the k-th one to be ``s_{k-1}``:

        >>> env = TransformedEnv(StepCountingEnv(), Compose(
        ...     RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), UnorderedRetiming(informed=False)))
        >>> td = env.rollout(10)
        >>> td["unordered", "observation"].squeeze(-1).long().tolist()
        [0, 0, 0, 1, 2, 4, 5, 3, 3, 6]
        >>> td["unordered", "age"].squeeze(-1).tolist()   # t - (k - 1); the true ages from step 2: 2 2 2 1 1 4 5 3
        [0, 0, 2, 2, 2, 2, 2, 2, 3, 3]
    """

    kind = "unordered"
    # the queue (order="arrival"), by age: the step (+ 1) at which a waiting packet arrived, 0 if none
    _by_age = Retiming._by_age + ("queued",)
    _state_names = Retiming._state_names + ("queued", "used")  # used: distinct states used since the reset
    _ring_names = Retiming._ring_names + ("queued",)
    _cleared = Retiming._cleared + ("queued",)

    def __init__(self, o_max: int | None = None, *, order: str = "arrival", informed: bool = True, **kwargs):
        if order not in UNORDERED_ORDERS:
            raise ValueError(f"order must be one of {UNORDERED_ORDERS}, got order={order!r}.")
        if not isinstance(informed, bool):
            raise TypeError(f"informed must be a bool, got informed={informed!r}.")
        if not informed and order != "arrival":
            raise ValueError(
                f"informed=False (the k-th state used taken to be s_(k-1)) needs order='arrival', got order={order!r}."
            )
        self.order = order
        self.informed = informed
        super().__init__(o_max, **kwargs)

    def slots(self, o):
        return 2 * o

    def max_age(self, o):
        return max(2 * o - 1, 0)

    def _allocate(self, n):
        state = super()._allocate(n)
        state["queued"] = torch.zeros((self.layout["ages"], n), dtype=torch.int64, device=self.device)
        state["used"] = torch.zeros((n,), dtype=torch.int64, device=self.device)
        return state

    def _choose(self, rows, arriving):
        if self.order == "latest":  # the first arriving slot is the youngest
            return _both(rows, arriving.any(-1)), arriving.to(torch.uint8).argmax(-1)
        k = self.layout["ages"]
        slots = self._slots(arriving.shape[1])
        stamp = (self.steps + 1).unsqueeze(-1)
        new = torch.where(arriving, stamp, self.queued.index_select(0, slots).transpose(0, 1))
        self.queued.index_copy_(0, slots, new.transpose(0, 1))
        queued = self.by_age("queued")
        waiting = queued > 0
        # earliest arrival first; among packets of one step, the largest age (oldest generation)
        order = torch.where(waiting, queued * k - self._ages(k), torch.iinfo(torch.int64).max)
        head = order.argmin(-1)
        switch = _both(rows, waiting.any(-1))
        self._put("queued", head, torch.where(switch, 0, self._at("queued", head)))
        self.used.add_(switch.to(torch.int64))
        return switch, head

    def _shown_age(self, age, valid):
        if self.informed:
            return age
        # at most o_max, within the slots: every state up to s_{t-o_max} has arrived by t, and the queue takes
        # one a step, so k >= t - o_max + 1 (tests/transforms/test_unordered.py checks it on random traces)
        return torch.where(valid, self.steps - (self.used - 1), 0)

    def __repr__(self) -> str:
        informed = "" if self.informed else ", informed=False"
        return f"{super().__repr__()[:-1]}, order={self.order!r}{informed})"
