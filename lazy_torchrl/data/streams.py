"""``Stream``: the layout of one re-timed stream, and its vectors rebuilt from a frame history.

A re-timer (:mod:`lazy_torchrl.transforms`) writes, under its prefix ``p``, vectors that are
functions of the states and actions of the frames before (see ``_retiming.py``):

* lazy: ``(p, "augmented") = [s_{n-o}, a_{n-o}, ..., a_{n-1}]`` and ``(p, "observation") = s_{n-o}``;
* ordered, unordered, newest (with an age ``k`` and ``S`` action slots):
  ``(p, "augmented") = [s_{n-k}, S action slots right-aligned, k]`` where slot ``j`` holds
  ``a_{n-S+j}`` for ``j >= S - k`` and, for the other slots, ``a_{n-S+j} * 0`` (a signed zero,
  as the re-timer masks by multiplying) within the episode and ``+0.0`` before its start;
  ``(p, "observation") = s_{n-k}``, ``(p, "age") = k``;
* ``(p, "valid")``: True for every frame worth storing (the storage checks it).

Their ``("next", p, ...)`` copies are the same at ``n + 1`` with the next frame's age. Given a
frame's history position, its age and its step ``n`` in the episode (stored per row), every
one of these is rebuilt exactly, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["STREAM_LEAVES", "Stream"]

#: the leaves a stream's vectors can be rebuilt for (``"age"`` only for streams with an age)
STREAM_LEAVES = ("augmented", "observation", "valid", "age")


@dataclass(frozen=True)
class Stream:
    """The layout of one re-timed stream (see :mod:`lazy_torchrl.transforms`).

    Args:
        prefix (str): the re-timer's output prefix (``"lazy"``, ``"ordered"``, ...).
        o (int): the agent's ``o_max``.
        slots (int): action slots of the augmented vector (``o``; ``2 * o`` unordered).
        has_age (bool): whether the stream writes an age (every re-timer but the lazy one).

    Examples:
        >>> from lazy_torchrl import OrderedRetiming
        >>> from lazy_torchrl.data import Stream
        >>> Stream("lazy", 3, 3, False).keys()[:2]
        [('lazy', 'augmented'), ('next', 'lazy', 'augmented')]
        >>> Stream("ordered", 3, 3, True).keys()[-1]
        ('next', 'ordered', 'age')
    """

    prefix: str
    o: int
    slots: int
    has_age: bool

    def __post_init__(self):
        if not isinstance(self.prefix, str) or not self.prefix:
            raise ValueError(f"prefix must be a non-empty string, got prefix={self.prefix!r}.")
        for name in ("o", "slots"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be a non-negative int, got {name}={v!r}.")
        if not self.has_age and self.slots != self.o:
            raise ValueError(f"a stream without an age (lazy) has slots == o, got slots={self.slots}, o={self.o}.")

    @classmethod
    def from_retiming(cls, retiming) -> Stream:
        """The layout of a :class:`~lazy_torchrl.Retiming` placed in an env (its ``o_max`` resolved)."""
        o = retiming.layout["o"]
        return cls(retiming.out_prefix, o, retiming.slots(o), retiming.has_age)

    def keys(self) -> list:
        """The keys this stream's vectors are written under, each with its ``"next"`` copy."""
        leaves = STREAM_LEAVES if self.has_age else STREAM_LEAVES[:-1]
        return [k for leaf in leaves for k in ((self.prefix, leaf), ("next", self.prefix, leaf))]

    def state_offsets(self, age: torch.Tensor | None, next_age: torch.Tensor | None):
        """Positions, relative to the frame's, of the used state now and at the next step."""
        if self.has_age:
            return -age, 1 - next_age
        return -self.o, 1 - self.o

    def augmented(self, state, window, back, age, n, nxt=False) -> torch.Tensor:
        """A stream with an age: the augmented vector ``[B, D]`` from the used state ``[B, d]`` and the action window.

        ``window`` ``[B, back + 1, a]`` holds the actions at positions ``p - back ... p``; ``n``
        the frame's step in its episode, clipped to ``back``; ``nxt`` builds the ``"next"`` copy.
        (A lazy stream's two vectors come from :meth:`lazy_augmented`, in one copy.)
        """
        if not self.has_age:
            raise ValueError(f"augmented: the stream {self.prefix!r} has no age; use lazy_augmented.")
        s = self.slots
        first = back - s + int(nxt)
        acts = window[:, first : first + s].to(torch.float32)
        j = torch.arange(s)
        seen = (j >= s - (n + int(nxt))[:, None])[..., None]  # in the episode (else +0.0, as after a reset)
        kept = (j >= s - age[:, None]).to(torch.float32)[..., None]
        acts = torch.where(seen, acts, torch.zeros((), dtype=torch.float32)) * kept
        return torch.cat([state.to(torch.float32), acts.reshape(state.shape[0], -1), age.to(torch.float32)[:, None]], 1)

    def lazy_augmented(self, pair, window, back) -> torch.Tensor:
        """A lazy stream's augmented vector and its ``"next"`` copy, ``[B, 2, D]``, in one copy.

        ``pair`` ``[B, 2, d]`` holds the used states now and at the next step (``s_{p-o}``,
        ``s_{p-o+1}``), ``window`` as for :meth:`augmented`; the two action parts are overlapping
        views of the window (``a_{p-o} ... a_{p-1}`` and ``a_{p-o+1} ... a_p``).
        """
        if self.has_age:
            raise ValueError(f"lazy_augmented: the stream {self.prefix!r} has an age; use augmented.")
        w = window.to(torch.float32).contiguous()
        b, _, a = w.shape
        acts = w.as_strided((b, 2, self.o * a), (w.stride(0), a, 1), w.storage_offset() + (back - self.o) * a)
        return torch.cat([pair.to(torch.float32), acts], 2)
