"""Common machinery of the re-timers (lazy, ordered, unordered).

A re-timer reads only the inbox written by :class:`~lazy_torchrl.RandomDelay` (never the
undelayed ``"observation"``) and the action of each step, keeps per-row state in buffers, and
writes under its own prefix which arrived state the agent *uses* now, the augmented vector fed
to the policy, and a ``valid`` flag (False during warm-up, when outputs are zeros).

Subclasses implement ``_advance`` (step ``t`` to ``t + 1``: everything one step older, the new
action recorded), ``_absorb`` (merge the packets arriving now, for a set of rows) and
``_outputs``. A reset zeroes the state of the rows it resets and absorbs their first inbox; the
other rows keep their state untouched, and since outputs are a function of the state they keep
their outputs too.

Every re-timer checks that each state arrives within the delay bound: if ``s_{t-W+1}`` (``W``
the inbox width) has not arrived by step ``t``, the packet was lost and a ``RuntimeError`` is
raised instead of using zeros.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Unbounded

from ._state import StatefulTransform, check_key, fast_get, fast_set, reset_rows, sub_tensordict, to_numpy, to_torch
from .random_delay import INBOX_KEYS

__all__ = ["Retiming", "PACKET_FIELDS"]

#: the fields of a packet as the re-timers store them: state, reward, terminated flag
PACKET_FIELDS = ("obs", "rew", "term")


class Retiming(StatefulTransform):
    """Base class of :class:`LazyRetiming`, :class:`OrderedRetiming`, :class:`UnorderedRetiming`.

    Args:
        o_max (int, optional): the agent's maximum delay. Defaults to the inbox width minus one
            (the delay model's ``o_max``); a larger value makes a more conservative agent, a
            smaller one is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to the re-timer's kind
            (``"lazy"``, ``"ordered"`` or ``"unordered"``).
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write ``(out_prefix, "reward")`` and
            ``(out_prefix, "terminated")``, the reward and flag carried by the used state.
            Defaults to ``False`` (each key costs time at every step).
        del_keys (bool, optional): remove the inbox keys once consumed, as TorchRL's
            ``CatTensors`` does with its inputs; every key left in the tensordict costs time at
            every step. Pass ``False`` to keep them (to inspect them, or to feed a second
            re-timer placed after this one). Defaults to ``True``.
    """

    kind: str = ""
    _common_state = ("steps", "actions", "seen")
    _extra_state: tuple[str, ...] = ()

    def __init__(
        self,
        o_max: int | None = None,
        *,
        in_prefix: str = "delay",
        out_prefix: str | None = None,
        action_key="action",
        with_reward: bool = False,
        del_keys: bool = True,
    ):
        if o_max is not None:
            if isinstance(o_max, bool) or not isinstance(o_max, int):
                raise TypeError(f"o_max must be an int or None, got o_max={o_max!r}.")
            if o_max < 0:
                raise ValueError(f"o_max must be >= 0, got o_max={o_max}.")
        for name, value in (("in_prefix", in_prefix), ("out_prefix", out_prefix)):
            if value is not None and (not isinstance(value, str) or not value):
                raise ValueError(f"{name} must be a non-empty string, got {name}={value!r}.")
        self.o_max = o_max
        self.in_prefix = in_prefix
        self.out_prefix = out_prefix or self.kind
        self.action_key = check_key("action_key", action_key)
        self.with_reward = bool(with_reward)
        self.del_keys = bool(del_keys)
        super().__init__(
            in_keys=[(in_prefix, k) for k in INBOX_KEYS],
            out_keys=[(self.out_prefix, n) for n in self._output_names()],
        )

    @property
    def _state_names(self):  # type: ignore[override]
        return self._common_state + self._extra_state

    def _output_names(self):
        names = ["observation", "augmented", "valid"]
        if self.with_reward:
            names += ["reward", "terminated"]
        return names

    # -- layout and specs ---------------------------------------------------------------------
    def _slots(self, o: int) -> int:
        """Number of action slots in the augmented vector."""
        return o

    def _age_cols(self) -> int:
        """Number of trailing columns (the age) in the augmented vector."""
        return 0

    def _extra_specs(self, obs_specs, batch, device) -> None:
        """Add subclass-specific output specs."""

    def transform_output_spec(self, output_spec):
        output_spec = output_spec.clone()
        obs_specs = output_spec["full_observation_spec"]
        keys = list(obs_specs.keys(True, True))
        for key in self.in_keys:
            if key not in keys:
                raise ValueError(
                    f"in_prefix: the inbox key {key!r} is missing; put RandomDelay(out_prefix="
                    f"{self.in_prefix!r}) before {type(self).__name__}, and give del_keys=False to any "
                    f"re-timer before this one that reads the same inbox (observations: {keys})."
                )
        action_specs = self.parent.full_action_spec if self.parent is not None else None
        if action_specs is None or self.action_key not in action_specs.keys(True, True):
            raise ValueError(f"action_key: {self.action_key!r} is not an action key of the env.")
        batch = obs_specs.shape
        nb = len(batch)
        inbox = obs_specs[(self.in_prefix, "inbox")]
        rew = obs_specs[(self.in_prefix, "inbox_reward")]
        width = inbox.shape[nb]
        o = width - 1 if self.o_max is None else self.o_max
        if o < width - 1:
            raise ValueError(
                f"o_max={o} is below the delay's o_max={width - 1}: the agent would need states that "
                "have not arrived. Use o_max >= the delay model's o_max."
            )
        obs_shape, rew_shape = inbox.shape[nb + 1 :], rew.shape[nb + 1 :]
        self._layout = dict(
            o=o, width=width, batch=batch, n=batch.numel(), obs_shape=obs_shape, obs_dtype=inbox.dtype,
            d=obs_shape.numel(), rew_shape=rew_shape, rew_dtype=rew.dtype, r=max(rew_shape.numel(), 1),
            act_dim=action_specs[self.action_key].shape[nb:].numel(), device=inbox.device,
        )
        if self.del_keys:
            for k in INBOX_KEYS:
                del obs_specs[(self.in_prefix, k)]
            if not list(obs_specs[self.in_prefix].keys()):
                del obs_specs[self.in_prefix]
        device, p = inbox.device, self.out_prefix
        aug = obs_shape.numel() + self._slots(o) * self._layout["act_dim"] + self._age_cols()
        obs_specs[(p, "observation")] = Unbounded(shape=batch + obs_shape, dtype=inbox.dtype, device=device)
        obs_specs[(p, "augmented")] = Unbounded(shape=batch + (aug,), dtype=torch.float32, device=device)
        obs_specs[(p, "valid")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        if self.with_reward:
            obs_specs[(p, "reward")] = Unbounded(shape=batch + rew_shape, dtype=rew.dtype, device=device)
            obs_specs[(p, "terminated")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        self._extra_specs(obs_specs, batch, device)
        return super().transform_output_spec(output_spec)

    # -- inbox --------------------------------------------------------------------------------
    def _read_inbox(self, td: TensorDictBase) -> dict:
        """The arriving packets as NumPy arrays ``[N, W, ...]``; removes them if ``del_keys``."""
        L, p = self.layout, self.in_prefix
        n, w = L["n"], L["width"]
        sub = fast_get(td, p)
        if sub is None:
            raise KeyError(f"{type(self).__name__}: no {p!r} inbox in the tensordict; is RandomDelay before it?")
        inbox = dict(
            obs=to_numpy(fast_get(sub, "inbox"), (n, w, L["d"])),
            rew=to_numpy(fast_get(sub, "inbox_reward"), (n, w, L["r"])),
            term=to_numpy(fast_get(sub, "inbox_terminated"), (n, w)),
            mask=to_numpy(fast_get(sub, "inbox_mask"), (n, w)),
        )
        if self.del_keys:  # the sub-tensordict is RandomDelay's, which rewrites it whole every step
            del td[p]
        return inbox

    # -- state transitions --------------------------------------------------------------------
    def _allocate(self, n: int) -> dict:
        """Shapes and dtypes of the state buffers (subclasses extend)."""
        L = self.layout
        return dict(
            steps=torch.zeros(n, dtype=torch.int64),
            actions=torch.zeros((n, self._slots(L["o"]), L["act_dim"]), dtype=torch.float32),
            seen=torch.zeros((n, L["width"]), dtype=torch.bool),
        )

    def _packet_buffers(self, n: int, slots: int, prefix: str) -> dict:
        """Buffers holding ``slots`` packets per row (``slots=0``: a single packet, no slot dim)."""
        L = self.layout
        lead = (n, slots) if slots else (n,)
        return {
            f"{prefix}_obs": torch.zeros(lead + (L["d"],), dtype=L["obs_dtype"]),
            f"{prefix}_rew": torch.zeros(lead + (L["r"],), dtype=L["rew_dtype"]),
            f"{prefix}_term": torch.zeros(lead, dtype=torch.bool),
        }

    def _shift(self, *names: str) -> None:
        """Make every slot one step older (slot ``k`` -> ``k + 1``), zeroing slot 0."""
        for name in names:
            a = self._np(name)
            a[:, 1:] = a[:, :-1]
            a[:, 0] = 0

    def _advance(self, action: np.ndarray) -> None:
        steps = self._np("steps")
        steps += 1
        acts = self._np("actions")
        if acts.shape[1]:
            acts[:, :-1] = acts[:, 1:]
            acts[:, -1] = action
        self._shift("seen")

    def _absorb(self, rows, inbox: dict) -> None:
        seen = self._np("seen")
        seen |= inbox["mask"] & rows[:, None]

    def _check(self) -> None:
        w = self.layout["width"]
        arrived = self._np("seen")[:, -1]
        if arrived.all():  # the common case: nothing overdue anywhere
            return
        late = (self._np("steps") >= w - 1) & ~arrived
        if late.any():
            raise RuntimeError(
                f"{type(self).__name__}: a state generated {w - 1} steps ago never arrived (lost packet) "
                f"in batch rows {np.nonzero(late)[0].tolist()}; delays must be bounded by the delay "
                f"model's o_max={w - 1}."
            )

    def _write(self, td, packet: tuple, valid: np.ndarray, actions: np.ndarray, extra=None, extra_keys=None) -> TensorDictBase:
        """Write the outputs from the used ``packet`` (obs, rew, term arrays ``[N, ...]``).

        ``extra`` columns are appended to the augmented vector; ``extra_keys`` (name -> tensor)
        are written beside the common outputs. The sub-tensordict under ``out_prefix`` belongs
        to the re-timer and is rewritten whole.
        """
        L, p = self.layout, self.out_prefix
        batch, device = L["batch"], L["device"]
        obs, rew, term = packet
        v = valid[:, None]
        parts = [obs.astype(np.float32), actions.reshape(len(valid), -1)]
        if extra is not None:
            parts.append(extra.astype(np.float32))
        aug = np.concatenate(parts, -1) * v
        out = {
            "observation": to_torch(obs * v, batch + L["obs_shape"], device),
            "augmented": to_torch(aug, batch + aug.shape[-1:], device),
            "valid": to_torch(v, batch + (1,), device),
        }
        if self.with_reward:
            out["reward"] = to_torch(rew * v, batch + L["rew_shape"], device)
            out["terminated"] = to_torch(term[:, None] & v, batch + (1,), device)
        out.update(extra_keys or {})
        # one sub-tensordict set costs less than one nested-key set per output
        fast_set(td, p, sub_tensordict(out, batch, td.device))
        return td

    def _outputs(self, td: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError

    # -- hooks --------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = self.layout["n"]
        if not self.initialized or self.steps.shape[0] != n:
            self._set_state(**self._allocate(n))
            rows = np.ones(n, dtype=bool)
        else:
            rows = reset_rows(tensordict, n)
            for name in self._state_names:
                self._np(name)[rows] = 0
        self._absorb(rows, self._read_inbox(tensordict_reset))
        self._check()
        return self._outputs(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        action = fast_get(tensordict, self.action_key)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        n = self.layout["n"]
        self._advance(to_numpy(action, (n, -1)))
        self._absorb(self._all_rows(n), self._read_inbox(next_tensordict))
        self._check()
        return self._outputs(next_tensordict)

    def _all_rows(self, n: int) -> np.ndarray:
        rows = self.__dict__.get("_ones")
        if rows is None or rows.shape[0] != n:
            rows = self.__dict__["_ones"] = np.ones(n, dtype=bool)
        return rows

    def __repr__(self) -> str:
        return f"{type(self).__name__}(o_max={self.o_max}, in_prefix={self.in_prefix!r}, out_prefix={self.out_prefix!r})"
