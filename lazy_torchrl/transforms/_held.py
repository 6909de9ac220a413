"""State shared by the re-timers that hold one used packet with an age (ordered, unordered)."""
from __future__ import annotations

import numpy as np
import torch
from torchrl.data import Bounded, Categorical

from ._retiming import PACKET_FIELDS
from ._state import to_torch

__all__ = ["HeldStateMixin"]


class HeldStateMixin:
    """Adds the held packet, its ``age``, ``valid`` and ``fresh`` to a :class:`Retiming`.

    The augmented vector is ``[s_m, action slots right-aligned (newest last, zeros before m), age]``.
    """

    _held_state = ("held_obs", "held_rew", "held_term", "age", "valid", "fresh")

    def _age_cols(self) -> int:
        return 1

    def _output_names(self):
        return list(super()._output_names()) + ["age", "fresh"]

    def _extra_specs(self, obs_specs, batch, device):
        p = self.out_prefix
        high = self._slots(self.layout["o"])
        obs_specs[(p, "age")] = Bounded(low=0, high=high, shape=batch + (1,), dtype=torch.int64, device=device)
        obs_specs[(p, "fresh")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)

    def _allocate(self, n):
        state = super()._allocate(n)
        state.update(self._packet_buffers(n, 0, "held"))
        state.update(
            age=torch.zeros(n, dtype=torch.int64),
            valid=torch.zeros(n, dtype=torch.bool),
            fresh=torch.zeros(n, dtype=torch.bool),
        )
        return state

    def _advance(self, action):
        super()._advance(action)
        age = self._np("age")
        age += 1
        self._np("fresh")[:] = False

    def _hold(self, switch: np.ndarray, packet: dict, age: np.ndarray) -> None:
        """Rows in ``switch`` start using ``packet`` (arrays ``[N, ...]``), whose age is ``age``."""
        for f in PACKET_FIELDS:
            self._np(f"held_{f}")[switch] = packet[f][switch]
        self._np("age")[switch] = age[switch]
        self._np("valid")[switch] = True
        self._np("fresh")[switch] = True

    def _outputs(self, td):
        valid = self._np("valid")
        age = np.where(valid, self._np("age"), 0)
        slots = self._slots(self.layout["o"])
        # keep the last `age` action slots: the actions taken since the used state was generated
        keep = np.arange(slots) >= (slots - age)[:, None]
        actions = self._np("actions") * keep[..., None]
        packet = tuple(self._np(f"held_{f}") for f in PACKET_FIELDS)
        L = self.layout
        extra_keys = {
            "age": to_torch(age[:, None], L["batch"] + (1,), L["device"]),
            "fresh": to_torch(self._np("fresh")[:, None], L["batch"] + (1,), L["device"]),
        }
        return self._write(td, packet, valid, actions, extra=age[:, None], extra_keys=extra_keys)
