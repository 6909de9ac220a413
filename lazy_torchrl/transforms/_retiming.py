"""The core every re-timer shares: received packets kept by age, and one rule choosing which to use.

A re-timer reads only the packets of :class:`~lazy_torchrl.RandomDelay` (its inbox keys, or, with
``RandomDelay(inbox=False)`` in the same ``Compose``, the packets themselves; never the undelayed
``"observation"``) and the action of each step. A packet of several keys is handled as their bytes
(:mod:`._packets`) and written back as the keys. Its state, per batch row (the batch is
flattened to ``N`` rows):

* the packets received so far, **indexed by age**: slot ``k`` of ``obs``/``rew``/``term`` holds
  ``s_{t-k}`` (with its reward and terminated flag) once it has arrived, and ``arrived[:, k]``
  says whether it has; ``K`` ages are kept (the largest age the agent can use, plus one);
* the last ``slots`` actions (newest last);
* the **age of the used state** (``age``), ``valid`` (some state is in use) and ``fresh`` (it was
  chosen at this step).

Each step makes everything one step older (a ``roll`` of the by-age buffers, as
``TimeMaxPool``/``CatFrames`` keep their history), records the action, writes the arriving
packets into the slots of their ages, checks that nothing is overdue, and then asks the re-timer's
one rule, :meth:`Retiming._choose`, which rows switch to which age. The five re-timers differ only
in that rule (and in their number of action slots):

==========================  ================================================================
lazy                        age ``o_max`` as soon as ``t >= o_max``
ordered                     the next state in generation order (age − 1) once it has arrived
unordered, ``"arrival"``    the earliest-arrived state not used yet (a queue)
unordered, ``"latest"``     the youngest state arriving now
newest                      the youngest state arriving now, if younger than the used one
==========================  ================================================================

Outputs (under the re-timer's prefix) are functions of the state: the used packet's state,
``augmented = [s_m, action slots right-aligned (the last `age` kept), age]`` (no age column for the
lazy agent; ``augmented=False`` leaves it out), the action slots alone as ``actions`` (with
``action_history=True``), ``valid``, and ``age``/``fresh``; zeros where ``valid`` is False. A reset zeroes the
rows it resets and absorbs their first inbox; the other rows keep their state.

A state generated ``W - 1`` steps ago (``W`` the inbox width) that has not arrived is a lost
packet: a ``RuntimeError``, never a silent zero (``LazyRetiming`` can instead hold or predict it,
through the hooks ``_restart``, ``_extra_outputs`` / ``_extra_specs`` and its own ``_check``).
"""

from __future__ import annotations

import numbers

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from ._packets import Packing
from ._state import (
    StatefulTransform,
    check_key,
    fast_get,
    fast_set,
    in_order,
    reset_rows,
    sub_tensordict,
    to_numpy,
    to_torch,
)
from .random_delay import INBOX_KEYS, RandomDelay, _path

#: the re-timers' own output names, which a delayed key of a packet may not take ("observation" is the delayed "observation")
_OUTPUT_NAMES = ("augmented", "actions", "valid", "age", "fresh", "reward", "terminated", "missing")


def _nest(out: dict, values: dict, batch, device) -> None:
    """Put ``{nested key: array [N, *shape]}`` into ``out``, nested keys as sub-tensordicts of ``batch``."""
    nested: dict = {}
    for key, value in values.items():
        *head, leaf = _path(key)
        node = nested
        for name in head:
            node = node.setdefault(name, {})
        node[leaf] = to_torch(value, batch + value.shape[1:], device)

    def build(node):
        return {k: sub_tensordict(build(v), batch, device) if isinstance(v, dict) else v for k, v in node.items()}

    out.update(build(nested))


__all__ = ["Retiming"]


class Retiming(StatefulTransform):
    """Base class of the re-timers: keeps received packets by age; a subclass chooses which to use.

    A subclass sets ``kind`` (its default prefix) and ``has_age`` (whether it writes ``age`` and
    ``fresh``), and implements :meth:`_choose`; :meth:`slots` and :meth:`max_age` give its layout.

    Args:
        o_max (int, optional): the agent's maximum delay. Defaults to the inbox width minus one
            (the delay model's ``o_max``); a larger value makes a more conservative agent, a
            smaller one is a ``ValueError``.

    Keyword Args:
        in_prefix (str, optional): where the inbox keys are. Defaults to ``"delay"``.
        out_prefix (str, optional): where the outputs go. Defaults to the re-timer's ``kind``.
        action_key (nested key, optional): the action to record. Defaults to ``"action"``.
        with_reward (bool, optional): also write ``(out_prefix, "reward")`` and
            ``(out_prefix, "terminated")``, the reward and flag carried by the used state.
            Defaults to ``False`` (each key costs time at every step).
        del_keys (bool, optional): remove the inbox keys once consumed, as TorchRL's
            ``CatTensors`` does with its inputs. Pass ``False`` to keep them (to inspect them, or
            to feed a second re-timer placed after this one). Defaults to ``True``.
        pending_key (nested key, optional): an observation ``[*B, P, *A]`` of actions the agent
            has sent and the env has not applied yet (``LazyActuation``'s ``("actuator",
            "pending")``), appended, flattened, at the end of the augmented vector. The re-timer
            must then record the applied actions (placed after the actuator in the same
            ``Compose``), and it checks at every step that the action it records is the first
            pending one. Defaults to ``None``.
        augmented (bool, optional): write ``(out_prefix, "augmented")``. Defaults to True. False
            for image observations, where the flattened image in a float vector is large and a
            CNN reads ``(out_prefix, "observation")`` instead.
        action_history (bool, optional): also write ``(out_prefix, "actions")`` ``[*B, slots,
            |A|]`` (float32): the action part of the augmented vector as its own key, oldest
            first, for a network that reads the actions apart from the state. Defaults to False.

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, Retiming, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> class Oldest(Retiming):   # a toy rule: always the oldest state that has arrived
        ...     kind = "oldest"
        ...     def max_age(self, o):
        ...         return o
        ...     def _choose(self, rows, arriving):
        ...         o = self.layout["o"]
        ...         arrived = self._np("arrived")[:, : o + 1]
        ...         return rows & arrived.any(-1), o - arrived[:, ::-1].argmax(-1)
        >>> env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(TraceDelay([1, 0, 2])), Oldest()))
        >>> env.rollout(6)["oldest", "observation"].squeeze(-1).tolist()
        [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
    """

    #: the default output prefix
    kind: str = ""
    #: writes ``age`` and ``fresh`` and appends the age to the augmented vector
    has_age: bool = True
    #: buffers indexed by age (slot ``k``: the state generated ``k`` steps ago); rolled every step
    _by_age: tuple[str, ...] = ("obs", "rew", "term", "arrived")
    _state_names = ("steps", "actions", "age", "valid", "fresh") + _by_age
    #: derived: the linked ``RandomDelay(inbox=False)`` (see :meth:`_link_source`), row caches
    _caches = StatefulTransform._caches + ("_source", "_arange", "_ones")

    def __init__(
        self,
        o_max: int | None = None,
        *,
        in_prefix: str = "delay",
        out_prefix: str | None = None,
        action_key="action",
        with_reward: bool = False,
        del_keys: bool = True,
        pending_key=None,
        augmented: bool = True,
        action_history: bool = False,
    ):
        for name, value in (("augmented", augmented), ("action_history", action_history)):
            if not isinstance(value, bool):
                raise TypeError(f"{name} must be a bool, got {name}={value!r}.")
        if pending_key is not None and not augmented:
            raise ValueError(
                "pending_key appends the pending actions to the augmented vector: it needs augmented=True."
            )
        self.augmented, self.action_history = augmented, action_history
        if o_max is not None:
            if isinstance(o_max, (bool, np.bool_)) or not isinstance(o_max, numbers.Integral):
                raise TypeError(f"o_max must be an int or None, got o_max={o_max!r}.")
            o_max = int(o_max)  # a NumPy integer too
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
        self.pending_key = None if pending_key is None else check_key("pending_key", pending_key)
        names = (
            ["observation"] + (["augmented"] if augmented else []) + (["actions"] if action_history else []) + ["valid"]
        )
        names += ["age", "fresh"] if self.has_age else []
        names += ["reward", "terminated"] if with_reward else []
        super().__init__(in_keys=[(in_prefix, k) for k in INBOX_KEYS], out_keys=[(self.out_prefix, n) for n in names])

    # -- what a subclass defines ---------------------------------------------------------------
    def slots(self, o: int) -> int:
        """Action slots of the augmented vector for an agent of maximum delay ``o``."""
        return o

    def max_age(self, o: int) -> int:
        """The largest age of a used state."""
        raise NotImplementedError

    def _choose(self, rows: np.ndarray, arriving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which rows start using a new state now, and its age.

        Called once per step and at reset, after the arriving packets are stored. ``rows``
        (bool ``[N]``) are the rows being stepped or reset; ``arriving`` (bool ``[N, W]``) the
        packets arriving now, by age. Returns ``(switch, age)``: bool ``[N]`` (only within
        ``rows``) and int ``[N]`` (read where ``switch``).
        """
        raise NotImplementedError

    def _agent_o(self, width: int) -> int:
        """The agent's ``o_max`` given the inbox width (the layout's ``o``)."""
        return width - 1 if self.o_max is None else self.o_max

    def _bound_below_delay_ok(self) -> bool:
        """Whether ``o`` may be below the delay's ``o_max`` (states later than ``o`` then count as missing)."""
        return False

    def _restart(self, rows: np.ndarray) -> None:
        """Called at reset, after the reset rows' state is zeroed and before their first inbox is read."""

    @property
    def rebuildable(self) -> bool:
        """Whether the outputs are functions of the states and actions alone (a fixed rule of the
        delays), which :class:`~lazy_torchrl.data.HistoryStorage` then rebuilds instead of storing
        (one delayed key with its augmented vector: not a packet of several keys)."""
        return self.augmented and not self.packed

    @property
    def packed(self) -> bool:
        """Whether the packets hold several keys (``RandomDelay(in_keys=[...])``, :mod:`._packets`)."""
        return self._layout is not None and self._layout["packing"] is not None

    # -- layout and specs ---------------------------------------------------------------------
    def transform_output_spec(self, output_spec):
        output_spec = output_spec.clone()
        obs_specs = output_spec["full_observation_spec"]
        keys = list(obs_specs.keys(True))  # the inbox of several keys is a sub-spec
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
        width = obs_specs[(self.in_prefix, "inbox_mask")].shape[nb]
        packing = None
        if isinstance(inbox, Composite):  # several keys: one packet of their bytes (_packets.py)
            packing = Packing(
                sorted(((k, v.shape[nb + 1 :], v.dtype) for k, v in inbox.items(True, True)), key=lambda e: _path(e[0]))
            )
            clash = [k for k in packing.keys if _path(k)[0] in _OUTPUT_NAMES]
            if clash:
                raise ValueError(
                    f"in_keys {clash} of RandomDelay would overwrite the re-timer's outputs {_OUTPUT_NAMES}: rename them."
                )
        o = self._agent_o(width)
        if o < width - 1 and not self._bound_below_delay_ok():
            raise ValueError(
                f"o_max={o} is below the delay's o_max={width - 1}: the agent would need states that "
                "have not arrived. Use o_max >= the delay model's o_max."
            )
        rew_shape = rew.shape[nb + 1 :]
        obs_shape = torch.Size([packing.nbytes]) if packing is not None else inbox.shape[nb + 1 :]
        obs_dtype = torch.uint8 if packing is not None else inbox.dtype
        act_dim = action_specs[self.action_key].shape[nb:].numel()
        pending = 0
        if self.pending_key is not None:
            if self.pending_key not in keys:
                raise ValueError(
                    f"pending_key: {self.pending_key!r} is not an observation of the env (observations: {keys})."
                )
            shape = obs_specs[self.pending_key].shape[nb:]
            if len(shape) < 1 or shape[1:].numel() != act_dim:
                raise ValueError(
                    f"pending_key: {self.pending_key!r} must hold actions [*B, P, *A] with |A|={act_dim}, got shape "
                    f"{tuple(obs_specs[self.pending_key].shape)}."
                )
            pending = shape.numel()
        max_age = self.max_age(o)
        self._layout = dict(
            o=o,
            width=width,
            slots=self.slots(o),
            max_age=max_age,
            ages=max(max_age + 2, width),  # the used state can be one step older than max_age before it is replaced
            batch=batch,
            n=batch.numel(),
            obs_shape=obs_shape,
            obs_dtype=obs_dtype,
            packing=packing,
            d=obs_shape.numel(),
            features=obs_shape.numel() if packing is None else packing.numel,
            rew_shape=rew_shape,
            rew_dtype=rew.dtype,
            r=max(rew_shape.numel(), 1),
            act_dim=act_dim,
            pending=pending,
            device=inbox.device,
        )
        if self.del_keys:
            for k in INBOX_KEYS:
                del obs_specs[(self.in_prefix, k)]
            if not list(obs_specs[self.in_prefix].keys()):
                del obs_specs[self.in_prefix]
        L, p = self._layout, self.out_prefix
        device = inbox.device
        aug = L["features"] + L["slots"] * L["act_dim"] + int(self.has_age) + L["pending"]
        if packing is None:
            obs_specs[(p, "observation")] = Unbounded(shape=batch + obs_shape, dtype=inbox.dtype, device=device)
        else:  # each delayed key under the prefix, in its shape and dtype
            for k, shape in zip(packing.keys, packing.shapes):
                obs_specs[(p, *_path(k))] = Unbounded(shape=batch + shape, dtype=inbox[k].dtype, device=device)
            per_key = [(p, *_path(k)) for k in packing.keys]
            self.out_keys = per_key + [k for k in self.out_keys if k != (p, "observation") and k not in per_key]
        if self.augmented:
            obs_specs[(p, "augmented")] = Unbounded(shape=batch + (aug,), dtype=torch.float32, device=device)
        if self.action_history:
            obs_specs[(p, "actions")] = Unbounded(
                shape=batch + (L["slots"], act_dim), dtype=torch.float32, device=device
            )
        obs_specs[(p, "valid")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        if self.has_age:
            obs_specs[(p, "age")] = Bounded(low=0, high=max_age, shape=batch + (1,), dtype=torch.int64, device=device)
            obs_specs[(p, "fresh")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        if self.with_reward:
            obs_specs[(p, "reward")] = Unbounded(shape=batch + rew_shape, dtype=rew.dtype, device=device)
            obs_specs[(p, "terminated")] = Categorical(2, shape=batch + (1,), dtype=torch.bool, device=device)
        for name, spec in self._extra_specs().items():
            obs_specs[(p, name)] = spec
        return super().transform_output_spec(output_spec)

    def _extra_specs(self) -> dict:
        """The specs of :meth:`_extra_outputs` (by leaf name), from the layout."""
        return {}

    # -- state --------------------------------------------------------------------------------
    def _allocate(self, n: int) -> dict:
        """The state buffers, zeroed (a subclass adds its own)."""
        L = self.layout
        k = L["ages"]
        return dict(
            steps=torch.zeros(n, dtype=torch.int64),
            actions=torch.zeros((n, L["slots"], L["act_dim"]), dtype=torch.float32),
            age=torch.zeros(n, dtype=torch.int64),
            valid=torch.zeros(n, dtype=torch.bool),
            fresh=torch.zeros(n, dtype=torch.bool),
            obs=torch.zeros((n, k, L["d"]), dtype=L["obs_dtype"]),
            rew=torch.zeros((n, k, L["r"]), dtype=L["rew_dtype"]),
            term=torch.zeros((n, k), dtype=torch.bool),
            arrived=torch.zeros((n, k), dtype=torch.bool),
        )

    def _link_source(self) -> None:
        """Find the ``RandomDelay(inbox=False)`` before this transform in its ``Compose`` whose packets
        it reads: at the first read after a reset (the ``Compose`` may have changed), or after a clone
        or an unpickling (which drop the link: a copy must read its own)."""
        source = None
        env = self.container  # the env this transform is in (None: outside one, which _call refuses)
        for t in in_order(env.transform) if env is not None else ():
            if t is self:
                break
            if isinstance(t, RandomDelay) and t.out_prefix == self.in_prefix:
                source = t
        self.__dict__["_source"] = source if source is not None and not source.inbox else None

    def _read_inbox(self, td: TensorDictBase) -> dict:
        """The arriving packets as NumPy arrays ``[N, W, ...]``: from the ``RandomDelay(inbox=False)``
        of this ``Compose``, else from the inbox keys (removed if ``del_keys``)."""
        if "_source" not in self.__dict__:
            self._link_source()
        source = self.__dict__["_source"]
        if source is not None:
            return source.packets()
        L, p = self.layout, self.in_prefix
        n, w = L["n"], L["width"]
        sub = fast_get(td, p)
        if sub is None:
            raise KeyError(
                f"{type(self).__name__}: no {p!r} inbox in the tensordict; is RandomDelay before it? (A "
                "RandomDelay(inbox=False) passes its packets only to the re-timers after it in its own Compose.)"
            )
        box = fast_get(sub, "inbox")
        packing = L["packing"]
        if packing is None:
            obs = to_numpy(box, (n, w, L["d"]))
        else:
            obs = packing.pack({k: to_numpy(box.get(k), (n * w, -1)) for k in packing.keys}).reshape(n, w, -1)
        inbox = dict(
            obs=obs,
            rew=to_numpy(fast_get(sub, "inbox_reward"), (n, w, L["r"])),
            term=to_numpy(fast_get(sub, "inbox_terminated"), (n, w)),
            mask=to_numpy(fast_get(sub, "inbox_mask"), (n, w)),
        )
        if self.del_keys:  # the sub-tensordict is RandomDelay's, which rewrites it whole every step
            del td[p]
        return inbox

    def _advance(self, action: np.ndarray, td: TensorDictBase) -> None:
        """Step ``t`` to ``t + 1``: every buffer one step older, the new action recorded."""
        for name in ("steps", "age"):
            a = self._np(name)
            a += 1
        self._np("fresh")[:] = False
        acts = self._np("actions")
        if acts.shape[1]:
            acts[:, :-1] = acts[:, 1:]
            acts[:, -1] = action
        for name in self._by_age:
            a = self._np(name)
            a[:, 1:] = a[:, :-1]
            a[:, 0] = 0

    def _absorb(self, rows: np.ndarray, inbox: dict) -> np.ndarray:
        """Store the packets arriving now (in ``rows``) in the slots of their ages; returns their mask."""
        w = self.layout["width"]
        arriving = inbox["mask"] & rows[:, None]
        for name in ("obs", "rew", "term"):
            where = arriving if name == "term" else arriving[..., None]
            np.copyto(self._np(name)[:, :w], inbox[name], where=where)
        self._np("arrived")[:, :w] |= arriving
        return arriving

    def _check(self) -> None:
        L = self.layout
        w = L["width"]
        arrived = self._np("arrived")[:, w - 1]
        if not arrived.all():  # the common case is that nothing is overdue anywhere
            late = (self._np("steps") >= w - 1) & ~arrived
            if late.any():
                raise RuntimeError(
                    f"{type(self).__name__}: a state generated {w - 1} steps ago never arrived (lost packet) "
                    f"in batch rows {np.nonzero(late)[0].tolist()}; delays must be bounded by the delay "
                    f"model's o_max={w - 1}."
                )

    def _use(self, rows: np.ndarray, arriving: np.ndarray) -> None:
        """Apply the subclass's choice: rows that switch use the packet of the chosen age."""
        switch, age = self._choose(rows, arriving)
        self._np("age")[switch] = age[switch]
        self._np("valid")[switch] = True
        self._np("fresh")[rows] = switch[rows]
        if self._np("age").max() > self.layout["max_age"]:  # guards the age bound the layout relies on
            raise RuntimeError(f"{type(self).__name__}: a used state is older than max_age={self.layout['max_age']}.")

    # -- outputs ------------------------------------------------------------------------------
    def _reward(self, age: np.ndarray) -> np.ndarray:
        """The ``(prefix, "reward")`` output: the reward carried by the used state (of age ``age``)."""
        return self._np("rew")[self._rows(), age]

    def _outputs(self, td: TensorDictBase) -> TensorDictBase:
        L, p = self.layout, self.out_prefix
        batch, device, n = L["batch"], L["device"], L["n"]
        valid = self._np("valid")
        v = valid[:, None]
        age = np.where(valid, self._np("age"), 0)  # the used packet's slot (0 where none is used)
        obs = self._np("obs")[self._rows(), age]
        slots = L["slots"]
        actions = self._np("actions")
        if self._masks_slots():  # keep the last `age` slots: the actions taken since the used state was generated
            actions = actions * (np.arange(slots) >= (slots - age)[:, None])[..., None]
        # (the lazy agent's age is its slot count, every slot kept, unless it estimates its bound)
        packing = L["packing"]
        out = {}
        if packing is None:
            out["observation"] = to_torch(obs * v, batch + L["obs_shape"], device)
        else:
            values = packing.unpack(obs * v)  # zero bytes where not valid: zero values
            _nest(out, values, batch, device)
        if self.augmented:
            parts = [obs.astype(np.float32) if packing is None else packing.floats(values), actions.reshape(n, -1)]
            if self.has_age:
                parts.append(age[:, None].astype(np.float32))
            if self.pending_key is not None:
                parts.append(self._pending(td).astype(np.float32))
            aug = np.concatenate(parts, -1) * v
            out["augmented"] = to_torch(aug, batch + aug.shape[-1:], device)
        if self.action_history:
            out["actions"] = to_torch(actions * v[..., None], batch + actions.shape[1:], device)
        out["valid"] = to_torch(v, batch + (1,), device)
        if self.has_age:
            out["age"] = to_torch(age[:, None], batch + (1,), device)
            out["fresh"] = to_torch(self._np("fresh")[:, None], batch + (1,), device)
        if self.with_reward:
            out["reward"] = to_torch(self._reward(age) * v, batch + L["rew_shape"], device)
            out["terminated"] = to_torch(self._np("term")[self._rows(), age][:, None] & v, batch + (1,), device)
        out.update(self._extra_outputs())
        # one sub-tensordict set costs less than one nested-key set per output
        fast_set(td, p, sub_tensordict(out, batch, td.device))
        return td

    def _masks_slots(self) -> bool:
        """Whether the age can be below the slot count (only the last ``age`` action slots are kept)."""
        return self.has_age

    def _extra_outputs(self) -> dict:
        """More outputs of a subclass (tensors of the batch shape), written with the others."""
        return {}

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
        self.__dict__.pop("_source", None)  # linked again by the read below
        self._restart(rows)
        arriving = self._absorb(rows, self._read_inbox(tensordict_reset))
        self._check()
        self._use(rows, arriving)
        return self._outputs(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        action = fast_get(tensordict, self.action_key)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        n = self.layout["n"]
        action = to_numpy(action, (n, -1))
        if self.pending_key is not None:
            self._check_recorded(action, tensordict)
        self._advance(action, next_tensordict)
        rows = self._all_rows()
        arriving = self._absorb(rows, self._read_inbox(next_tensordict))
        self._check()
        self._use(rows, arriving)
        return self._outputs(next_tensordict)

    def _pending(self, td: TensorDictBase) -> np.ndarray:
        """The pending actions of ``td`` (``[N, P * |A|]``), appended to the augmented vector."""
        pending = fast_get(td, self.pending_key)
        if pending is None:
            raise KeyError(
                f"{type(self).__name__}: no {self.pending_key!r} (pending_key) in the tensordict; is the actuator before it?"
            )
        return to_numpy(pending, (self.layout["n"], -1))

    def _check_recorded(self, action: np.ndarray, tensordict: TensorDictBase) -> None:
        """With a ``pending_key``: the recorded action must be the first pending one (the applied action)."""
        pending = fast_get(tensordict, self.pending_key)
        if pending is None:
            return
        first = to_numpy(pending, (self.layout["n"], -1))[:, : action.shape[-1]]
        if not np.array_equal(first, action, equal_nan=True):
            raise RuntimeError(
                f"{type(self).__name__}: the action it records differs from the first of the pending actions "
                f"{self.pending_key!r}, which the env applies at this step; with pending_key the re-timer must record "
                "the applied actions: put it after the actuator (LazyActuation) in the same Compose (not in an outer "
                "TransformedEnv with auto_unwrap=False, whose re-timers record the sent actions)."
            )

    def _rows(self) -> np.ndarray:
        """``arange(N)``, cached."""
        rows = self.__dict__.get("_arange")
        if rows is None or rows.shape[0] != self.layout["n"]:
            rows = self.__dict__["_arange"] = np.arange(self.layout["n"])
        return rows

    def _all_rows(self) -> np.ndarray:
        """All rows as a bool mask ``[N]``, cached."""
        rows = self.__dict__.get("_ones")
        if rows is None or rows.shape[0] != self.layout["n"]:
            rows = self.__dict__["_ones"] = np.ones(self.layout["n"], dtype=bool)
        return rows

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(o_max={self.o_max}, in_prefix={self.in_prefix!r}, out_prefix={self.out_prefix!r})"
        )
