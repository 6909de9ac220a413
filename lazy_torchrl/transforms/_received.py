"""State shared by the re-timers that keep every received packet by age (lazy, ordered)."""
from __future__ import annotations

import numpy as np

from ._retiming import PACKET_FIELDS

__all__ = ["ReceivedPacketsMixin"]


class ReceivedPacketsMixin:
    """Adds ``recv_*`` buffers to a :class:`Retiming`: slot ``k`` holds ``s_{t-k}`` once it has arrived.

    Each step makes every slot one step older and writes the arriving packets into the slots of
    their ages; ``seen`` (in :class:`Retiming`) says which slots have arrived.
    """

    _recv_state = tuple(f"recv_{f}" for f in PACKET_FIELDS)

    def _recv_slots(self) -> int:
        """How many ages to keep."""
        raise NotImplementedError

    def _allocate(self, n):
        state = super()._allocate(n)
        state.update(self._packet_buffers(n, self._recv_slots(), "recv"))
        return state

    def _advance(self, action):
        super()._advance(action)
        self._shift(*self._recv_state)

    def _absorb(self, rows, inbox):
        super()._absorb(rows, inbox)
        w = self.layout["width"]
        m = inbox["mask"] & rows[:, None]
        for field in PACKET_FIELDS:
            np.copyto(self._np(f"recv_{field}")[:, :w], inbox[field], where=m if field == "term" else m[..., None])
