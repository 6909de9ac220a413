"""Common machinery of the re-timers (lazy, ordered, unordered).

A re-timer reads only the inbox written by :class:`~lazy_torchrl.RandomDelay` (never the
undelayed ``"observation"``) and the action of each step, keeps per-row state in buffers, and
writes under its own prefix which arrived state the agent *uses* now, the augmented vector fed
to the policy, and a ``valid`` flag (False during warm-up, when outputs are zeros).

Subclasses implement three pure functions of a state dictionary: ``_blank`` (a new episode
before its first inbox), ``_advance`` (step ``t`` to ``t + 1``: everything one step older, the
new action recorded) and ``_absorb`` (merge the packets arriving now), plus ``_outputs``. A
reset computes ``absorb(blank)`` for every row and keeps it only on the rows being reset; a
step computes ``absorb(advance(state))``. Because outputs are a function of the state, rows not
being reset keep exactly what they had.

Every re-timer checks that each state arrives within the delay bound: if ``s_{t-W+1}`` (``W``
the inbox width) has not arrived by step ``t``, the packet was lost and a ``RuntimeError`` is
raised instead of using zeros.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Unbounded

from ._state import StatefulTransform, check_key, reset_mask

__all__ = ["Retiming"]

_INBOX = ("inbox", "inbox_mask", "inbox_reward", "inbox_terminated")


def _rows(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Broadcast a ``[*B]`` row mask against a ``[*B, ...]`` tensor."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - mask.ndim))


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
    """

    kind: str = ""
    _common_state = ("steps", "actions", "seen")

    def __init__(
        self,
        o_max: int | None = None,
        *,
        in_prefix: str = "delay",
        out_prefix: str | None = None,
        action_key="action",
        with_reward: bool = False,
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
        in_keys = [(in_prefix, k) for k in _INBOX]
        names = list(self._output_names())
        super().__init__(in_keys=in_keys, out_keys=[(self.out_prefix, n) for n in names])
        self._layout = None

    @property
    def _state_names(self):  # type: ignore[override]
        return self._common_state + self._extra_state

    _extra_state: tuple[str, ...] = ()

    def _output_names(self):
        names = ["observation", "augmented", "valid"]
        if self.with_reward:
            names += ["reward", "terminated"]
        return names

    # -- specs --------------------------------------------------------------------------------
    def _slots(self, o: int) -> int:
        """Number of action slots in the augmented vector."""
        return o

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
                    f"{self.in_prefix!r}) before {type(self).__name__} (observations: {keys})."
                )
        action_specs = self.parent.full_action_spec if self.parent is not None else None
        if action_specs is None or self.action_key not in action_specs.keys(True, True):
            raise ValueError(f"action_key: {self.action_key!r} is not an action key of the env.")
        batch = obs_specs.shape
        nb = len(batch)
        inbox = obs_specs[(self.in_prefix, "inbox")]
        width = inbox.shape[nb]
        o = width - 1 if self.o_max is None else self.o_max
        if o < width - 1:
            raise ValueError(
                f"o_max={o} is below the delay's o_max={width - 1}: the agent would need states that "
                "have not arrived. Use o_max >= the delay model's o_max."
            )
        obs_shape = inbox.shape[nb + 1 :]
        rew = obs_specs[(self.in_prefix, "inbox_reward")]
        rew_shape = rew.shape[nb + 1 :]
        act = action_specs[self.action_key]
        act_dim = act.shape[nb:].numel()
        packed = torch.promote_types(torch.promote_types(inbox.dtype, rew.dtype), torch.float32)
        self._layout = dict(
            o=o,
            width=width,
            obs_shape=obs_shape,
            obs_dtype=inbox.dtype,
            rew_shape=rew_shape,
            rew_dtype=rew.dtype,
            act_dim=act_dim,
            packed=packed,
            d=obs_shape.numel(),
            r=max(rew_shape.numel(), 1),
        )
        device = inbox.device
        p = self.out_prefix
        aug = obs_shape.numel() + self._slots(o) * act_dim + self._age_cols()
        obs_specs[(p, "observation")] = Unbounded(shape=batch + obs_shape, dtype=inbox.dtype, device=device)
        obs_specs[(p, "augmented")] = Unbounded(shape=batch + (aug,), dtype=torch.float32, device=device)
        obs_specs[(p, "valid")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        if self.with_reward:
            obs_specs[(p, "reward")] = Unbounded(shape=batch + rew_shape, dtype=rew.dtype, device=device)
            obs_specs[(p, "terminated")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        self._extra_specs(obs_specs, batch, device)
        return super().transform_output_spec(output_spec)

    def _age_cols(self) -> int:
        return 0

    @property
    def layout(self) -> dict:
        if self._layout is None:
            if self.parent is None:
                raise RuntimeError(f"{type(self).__name__} must be used inside a TransformedEnv.")
            self.transform_output_spec(self.parent.output_spec.clone())
        return self._layout

    # -- packets ------------------------------------------------------------------------------
    def _inbox(self, td: TensorDictBase, nb: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The arriving packets as one ``[*B, W, F]`` tensor (state, reward, terminated) and the mask."""
        L = self.layout
        p = self.in_prefix
        obs = td.get((p, "inbox"))
        lead = obs.shape[: nb + 1]
        packets = torch.cat(
            [
                obs.reshape(lead + (-1,)).to(L["packed"]),
                td.get((p, "inbox_reward")).reshape(lead + (-1,)).to(L["packed"]),
                td.get((p, "inbox_terminated")).reshape(lead + (-1,)).to(L["packed"]),
            ],
            -1,
        )
        return packets, td.get((p, "inbox_mask"))

    def _split(self, packet: torch.Tensor, valid: torch.Tensor):
        """Unpack a ``[*B, F]`` packet into (state, reward, terminated), zeroed where not valid."""
        L = self.layout
        packet = torch.where(valid.unsqueeze(-1), packet, 0)
        batch = packet.shape[:-1]
        d, r = L["d"], L["r"]
        obs = packet[..., :d].reshape(batch + L["obs_shape"]).to(L["obs_dtype"])
        rew = packet[..., d : d + r].reshape(batch + L["rew_shape"]).to(L["rew_dtype"])
        term = packet[..., d + r :] != 0
        return obs, rew, term

    def _write(self, td, obs, rew, term, valid, extra_cols=None, slot_mask=None):
        """Write the common outputs; ``extra_cols`` are appended to the augmented vector."""
        L = self.layout
        batch = valid.shape
        actions = self.actions
        if slot_mask is not None:
            actions = torch.where(slot_mask.unsqueeze(-1), actions, 0)
        parts = [obs.reshape(batch + (-1,)).to(torch.float32), actions.reshape(batch + (-1,)).to(torch.float32)]
        if extra_cols is not None:
            parts.append(extra_cols)
        aug = torch.cat(parts, -1)
        aug = torch.where(valid.unsqueeze(-1), aug, 0)
        p = self.out_prefix
        td.set((p, "observation"), obs)
        td.set((p, "augmented"), aug)
        td.set((p, "valid"), valid.unsqueeze(-1))
        if self.with_reward:
            td.set((p, "reward"), rew)
            td.set((p, "terminated"), term.reshape(batch + (1,)))
        return td

    # -- state transitions --------------------------------------------------------------------
    def _blank(self, batch, device) -> dict:
        L = self.layout
        return dict(
            steps=torch.zeros(batch, dtype=torch.int64, device=device),
            actions=torch.zeros(batch + (self._slots(L["o"]), L["act_dim"]), dtype=torch.float32, device=device),
            seen=torch.zeros(batch + (L["width"],), dtype=torch.bool, device=device),
        )

    def _advance(self, state: dict, action: torch.Tensor) -> dict:
        state = dict(state)
        batch = state["steps"].shape
        nb = len(batch)
        state["steps"] = state["steps"] + 1
        acts = state["actions"]
        if acts.shape[nb] > 0:
            a = action.reshape(batch + (1, -1)).to(acts.dtype)
            state["actions"] = torch.cat([acts[..., 1:, :], a], nb)
        seen = state["seen"]
        state["seen"] = torch.cat([torch.zeros_like(seen[..., :1]), seen[..., :-1]], -1)
        return state

    def _absorb(self, state: dict, packets: torch.Tensor, mask: torch.Tensor) -> dict:
        state = dict(state)
        state["seen"] = state["seen"] | mask
        return state

    def _check(self, state: dict) -> None:
        w = self.layout["width"]
        late = (state["steps"] >= w - 1) & ~state["seen"][..., -1]
        if late.any():
            rows = late.nonzero().tolist()
            raise RuntimeError(
                f"{type(self).__name__}: a state generated {w - 1} steps ago never arrived (lost packet) "
                f"in batch rows {rows}; delays must be bounded by the delay model's o_max={w - 1}."
            )

    def _outputs(self, td: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError

    # -- hooks --------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        nb = len(batch)
        packets, mask = self._inbox(tensordict_reset, nb)
        device = packets.device
        new = self._absorb(self._blank(batch, device), packets, mask)
        if not self.initialized or self.steps.shape != batch:
            state = new
        else:
            rows = reset_mask(tensordict, batch, device)
            state = {k: torch.where(_rows(rows, v), v, getattr(self, k)) for k, v in new.items()}
        self._check(state)
        self._set_state(**state)
        return self._outputs(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        nb = self.steps.ndim
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        packets, mask = self._inbox(next_tensordict, nb)
        state = {k: getattr(self, k) for k in self._state_names}
        state = self._absorb(self._advance(state, action), packets, mask)
        self._check(state)
        self._set_state(**state)
        return self._outputs(next_tensordict)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(o_max={self.o_max}, in_prefix={self.in_prefix!r}, out_prefix={self.out_prefix!r})"
