"""The core every re-timer shares: received packets kept by age, and one rule choosing which to use.

A re-timer reads only the packets of :class:`~lazy_torchrl.RandomDelay` (its inbox keys, or, with
``RandomDelay(inbox=False)`` in the same ``Compose``, the packets themselves; never the undelayed
``"observation"``) and the action of each step. A packet of several keys is handled as their bytes
(:mod:`._packets`) and written back as the keys. Its state, per batch row (the batch is
flattened to ``N`` rows):

* the packets received so far, in rings **indexed by age**: the slot of age ``k`` of
  ``obs``/``rew``/``term`` (slot ``(head - k) % K``) holds ``s_{t-k}`` (with its reward and
  terminated flag) once it has arrived, and ``arrived`` says whether it has; ``K`` ages are kept
  (the largest age the agent can use, plus one). With ``RandomDelay(inbox=False)`` in the same
  ``Compose`` every generated packet is kept at once and used only once ``arrived`` says so
  (reads are masked by ``arrived``), so a step copies one packet, not the inbox;
* the last ``slots`` actions (a ring, read oldest first);
* the **age of the used state** (``age``), ``valid`` (some state is in use) and ``fresh`` (it was
  chosen at this step).

Each step makes everything one step older (the rings' ``head`` moves on one slot, which is
cleared), records the action, writes the arriving packets into the slots of their ages, checks
that nothing is overdue, and then asks the re-timer's one rule, :meth:`Retiming._choose`, which
rows switch to which age. Everything is torch ops on the env's device, vectorised over rows
(``torch.where``, ``gather``), with no value read back to the host. The five re-timers differ only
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
``action_history=True``), ``valid``, and ``age``/``fresh``; zeros where ``valid`` is False. With
``action_age_key`` (a key of the packet: the action age ``β`` that
:class:`~lazy_torchrl.RandomActionDelay` writes with each state) the last ``age + β`` slots are kept
(the actions sent after the one that produced ``s_m``) and ``β`` is the last column:
``augmented = [s_m, slots, age, β]``. A reset zeroes the
rows it resets and absorbs their first inbox; the other rows keep their state.

A state generated ``W - 1`` steps ago (``W`` the inbox width) that has not arrived is a lost
packet: a ``RuntimeError`` naming the rows, never a silent zero (``LazyRetiming`` can instead
hold or predict it, through the hooks ``_restart``, ``_extra_outputs`` / ``_extra_specs`` and its
own ``_check``). It is raised at the step that finds it on the CPU and with ``strict=True``; on
an accelerator by default at the next :meth:`~lazy_torchrl.transforms._state.StatefulTransform.check`
(see :mod:`lazy_torchrl.transforms._state`).
"""

from __future__ import annotations

import math
import numbers

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from ._packets import Packing
from ._state import StatefulTransform, cast, check_key, in_order, masked, reset_rows, shaped
from .random_delay import INBOX_KEYS, RandomDelay, _path

#: the re-timers' own output names, which a delayed key of a packet may not take ("observation" is the delayed "observation")
_OUTPUT_NAMES = ("augmented", "actions", "valid", "age", "fresh", "reward", "terminated", "missing")


def _nest(out: dict, values: dict, batch) -> None:
    """Put ``{nested key: tensor [N, *shape]}`` into ``out``, nested keys as nested dicts."""
    for key, value in values.items():
        *head, leaf = _path(key)
        node = out
        for name in head:
            node = node.setdefault(name, {})
        node[leaf] = value.reshape(batch + value.shape[1:])


def _both(rows: torch.Tensor | None, x: torch.Tensor) -> torch.Tensor:
    """``rows & x`` (``rows`` None: every row)."""
    return x if rows is None else rows & x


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
        action_age_key (nested key, optional): one of the packet's keys (``RandomDelay(in_keys=[...,
            action_age_key])``), an integer ``[*B, 1]``: the action age ``β`` of each state, the
            number of steps between the sending and the applying of the action that produced it
            (``RandomActionDelay(age_key=...)``). The augmented vector then keeps the last
            ``age + β`` action slots (the actions sent after the one that produced the used state)
            and ends with ``β`` after the age: ``[s_m, slots, age, β]``; the key is written under
            the prefix as the packet's other keys are. Needs a re-timer with an age (not the lazy
            one) and ``augmented=True``. Defaults to ``None``.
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
        strict (bool, optional): raise a lost packet at the step that finds it. Defaults to
            ``None``: at once on the CPU; on an accelerator at the next :meth:`check` (no
            synchronisation per step; see :mod:`lazy_torchrl.transforms._state`).

    Examples:
        >>> import torch
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import RandomDelay, Retiming, TraceDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> class Oldest(Retiming):   # a toy rule: always the oldest state that has arrived
        ...     kind = "oldest"
        ...     def max_age(self, o):
        ...         return o
        ...     def _choose(self, rows, arriving):
        ...         o = self.layout["o"]
        ...         arrived = self.by_age("arrived")[:, : o + 1]   # [N, o + 1]
        ...         oldest = o - arrived.flip(-1).to(torch.uint8).argmax(-1)
        ...         return arrived.any(-1) if rows is None else rows & arrived.any(-1), oldest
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
    _ring_names = ("actions",) + _by_age  # time-major rings [K, N, ...] (actions: [slots, N, |A|])
    #: the rings whose newest slot is cleared at every step (the others' stale slots are never read:
    #: a state is read only once its `arrived` flag is set, which the step clears)
    _cleared: tuple[str, ...] = ("arrived",)
    _extra_names = ("head",)
    _fault_kinds = ("lost", "age", "recorded")
    #: derived: the linked ``RandomDelay(inbox=False)`` (see :meth:`_link_source`)
    _caches = StatefulTransform._caches + ("_source",)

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
        strict: bool | None = None,
        action_age_key=None,
    ):
        for name, value in (("augmented", augmented), ("action_history", action_history)):
            if not isinstance(value, bool):
                raise TypeError(f"{name} must be a bool, got {name}={value!r}.")
        if action_age_key is not None:
            action_age_key = check_key("action_age_key", action_age_key)
            if not self.has_age or not augmented:
                raise ValueError(
                    f"action_age_key={action_age_key!r} appends the action age after the age in the augmented vector: "
                    f"it needs a re-timer with an age (not {type(self).__name__}) and augmented=True."
                )
        self.action_age_key = action_age_key
        if pending_key is not None and not augmented:
            raise ValueError(
                "pending_key appends the pending actions to the augmented vector: it needs augmented=True."
            )
        self.augmented, self.action_history = augmented, action_history
        if o_max is not None:
            if isinstance(o_max, bool) or not isinstance(o_max, numbers.Integral) or type(o_max).__name__ == "bool_":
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
        super().__init__(
            in_keys=[(in_prefix, k) for k in INBOX_KEYS], out_keys=[(self.out_prefix, n) for n in names], strict=strict
        )

    # -- what a subclass defines ---------------------------------------------------------------
    def slots(self, o: int) -> int:
        """Action slots of the augmented vector for an agent of maximum delay ``o``."""
        return o

    def max_age(self, o: int) -> int:
        """The largest age of a used state."""
        raise NotImplementedError

    def _choose(self, rows: torch.Tensor | None, arriving: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Which rows start using a new state now, and its age.

        Called once per step and at reset, after the arriving packets are stored. ``rows``
        (bool ``[N]``) are the rows being reset (None at a step: every row); ``arriving`` (bool
        ``[N, W]``) the packets arriving now, by age. Returns ``(switch, age)``: bool ``[N]``
        (only within ``rows``) and int64 ``[N]`` (read where ``switch``). Torch ops only.
        """
        raise NotImplementedError

    def _agent_o(self, width: int) -> int:
        """The agent's ``o_max`` given the inbox width (the layout's ``o``)."""
        return width - 1 if self.o_max is None else self.o_max

    def _bound_below_delay_ok(self) -> bool:
        """Whether ``o`` may be below the delay's ``o_max`` (states later than ``o`` then count as missing)."""
        return False

    def _restart(self, rows: torch.Tensor) -> None:
        """Called at reset, after the reset rows' state is zeroed and before their first inbox is read."""

    @property
    def rebuildable(self) -> bool:
        """Whether the outputs are functions of the states and actions alone (a fixed rule of the
        delays), which :class:`~lazy_torchrl.data.HistoryStorage` then rebuilds instead of storing
        (one delayed key with its augmented vector: not a packet of several keys, no action age)."""
        return self.augmented and not self.packed and self.action_age_key is None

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
        action_age = 0  # the action age's position among the packet's keys, plus one (0: none)
        if self.action_age_key is not None:
            paths = [] if packing is None else [_path(k) for k in packing.keys]
            if _path(self.action_age_key) not in paths:
                raise ValueError(
                    f"action_age_key: {self.action_age_key!r} is not a key of the packets; delay it with the state: "
                    f"RandomDelay(in_keys=[..., {self.action_age_key!r}]) (packet keys: {packing and packing.keys})."
                )
            i = paths.index(_path(self.action_age_key))
            if (
                math.prod(packing.shapes[i]) != 1
                or packing.dtypes[i].is_floating_point
                or packing.dtypes[i] == torch.bool
            ):
                raise ValueError(
                    f"action_age_key: {self.action_age_key!r} must be one integer per row, got shape "
                    f"{packing.shapes[i]} and dtype {packing.dtypes[i]}."
                )
            action_age = i + 1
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
        self._set_layout(
            dict(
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
                features=obs_shape.numel() if packing is None else packing.numel - bool(action_age),
                action_age=action_age,
                rew_shape=rew_shape,
                rew_dtype=rew.dtype,
                r=max(rew_shape.numel(), 1),
                act_dim=act_dim,
                pending=pending,
                device=inbox.device,
            )
        )
        if self.del_keys:
            for k in INBOX_KEYS:
                del obs_specs[(self.in_prefix, k)]
            if not list(obs_specs[self.in_prefix].keys()):
                del obs_specs[self.in_prefix]
        L, p = self._layout, self.out_prefix
        device = inbox.device
        aug = L["features"] + L["slots"] * L["act_dim"] + int(self.has_age) + bool(action_age) + L["pending"]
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
        L, device = self.layout, self.device
        k = L["ages"]
        return dict(
            steps=torch.zeros(n, dtype=torch.int64, device=device),
            actions=torch.zeros((L["slots"], n, L["act_dim"]), dtype=torch.float32, device=device),
            age=torch.zeros(n, dtype=torch.int64, device=device),
            valid=torch.zeros(n, dtype=torch.bool, device=device),
            fresh=torch.zeros(n, dtype=torch.bool, device=device),
            obs=torch.zeros((k, n, L["d"]), dtype=L["obs_dtype"], device=device),
            rew=torch.zeros((k, n, L["r"]), dtype=L["rew_dtype"], device=device),
            term=torch.zeros((k, n), dtype=torch.bool, device=device),
            arrived=torch.zeros((k, n), dtype=torch.bool, device=device),
            head=torch.zeros((), dtype=torch.int64, device=device),
        )

    # -- the rings ------------------------------------------------------------------------------
    def _ring_length(self) -> int:
        return self.layout["ages"]

    def _index_plan(self) -> dict:
        plan = super()._index_plan()
        s = self.layout["slots"]
        if s:  # the action ring: the newest slot (head % slots), and every slot oldest first
            plan["action"] = ((0,), s)
            plan["actions"] = (tuple(range(s - 1, -1, -1)), s)
        return plan

    def _due(self, age: int) -> torch.Tensor:
        """``steps >= age`` (bool ``[N]``): the rows whose state of age ``age`` is one of this episode's (computed
        once per step)."""
        memo = self._step_memo()
        due = memo.get(("due", age))
        if due is None:
            due = memo[("due", age)] = self._buffers["steps"] >= age
        return due

    def by_age(self, name: str, count: int | None = None) -> torch.Tensor:
        """The ring ``name`` ordered by age, ``[N, count, ...]`` (age 0 first; all ``K`` ages by default)."""
        return self._buffers[name].index_select(0, self._slots(count)).transpose(0, 1)

    def _at(self, name: str, age) -> torch.Tensor:
        """The ring ``name`` at each row's age (int64 ``[N]``, or one int for every row): ``[N, ...]``."""
        if isinstance(age, int):
            return self._buffers[name].index_select(0, self._slot(age))[0]
        return self._ring_at(name, (self.head - age) % self.layout["ages"])

    def _put(self, name: str, age: torch.Tensor, value: torch.Tensor) -> None:
        """Write ``value`` ``[N, ...]`` into the ring ``name`` at each row's age (int64 ``[N]``)."""
        self._ring_put(name, (self.head - age) % self.layout["ages"], value)

    def _actions_in_order(self) -> torch.Tensor:
        """The action slots, oldest first ``[N, slots, |A|]`` (the newest is at ``head % slots``)."""
        actions = self._buffers["actions"]
        if not self.layout["slots"]:
            return actions.transpose(0, 1).clone()
        return actions.index_select(0, self._index("actions")).transpose(0, 1)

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
        """The packets of this step: from the ``RandomDelay(inbox=False)`` of this ``Compose`` (the
        newest packet and the arrival mask, ``direct``), else from the inbox keys (removed if
        ``del_keys``): ``obs`` ``[N, W, |S|]``, ``rew``, ``term`` and ``mask`` by age."""
        if "_source" not in self.__dict__:
            self._link_source()
        source = self.__dict__["_source"]
        if source is not None:
            return dict(source.packets(), direct=True)
        L, p = self.layout, self.in_prefix
        n, w = L["n"], L["width"]
        sub = td.get(p, None)
        if sub is None:
            raise KeyError(
                f"{type(self).__name__}: no {p!r} inbox in the tensordict; is RandomDelay before it? (A "
                "RandomDelay(inbox=False) passes its packets only to the re-timers after it in its own Compose.)"
            )
        box = sub.get("inbox")
        packing = L["packing"]
        if packing is None:
            obs = box.reshape(n, w, L["d"])
        else:
            obs = packing.pack({k: box.get(k).reshape(n * w, -1) for k in packing.keys}).reshape(n, w, -1)
        inbox = dict(
            obs=obs,
            rew=sub.get("inbox_reward").reshape(n, w, L["r"]),
            term=sub.get("inbox_terminated").reshape(n, w),
            mask=sub.get("inbox_mask").reshape(n, w),
            direct=False,
        )
        if self.del_keys:  # the sub-tensordict is RandomDelay's, which rewrites it whole every step
            del td[p]
        return inbox

    def _advance(self, action: torch.Tensor, **inputs) -> None:
        """Step ``t`` to ``t + 1``: every buffer one step older, the new action recorded."""
        b = self._buffers
        b["steps"].add_(1)
        b["age"].add_(1)
        if self.has_age:  # (a re-timer without an age never sets fresh: it stays zero)
            b["fresh"].zero_()
        b["head"].add_(1)
        self._moved()
        if self.layout["slots"]:
            b["actions"].index_put_((self._index("action"),), action)
        slot = self._slot()
        for name in self._cleared:
            b[name].index_fill_(0, slot, 0)

    def _absorb(self, rows: torch.Tensor | None, inbox: dict) -> torch.Tensor:
        """Store the packets arriving now (in ``rows``; None: every row) in the slots of their ages;
        returns their mask ``[N, W]`` by age."""
        b, w = self._buffers, self.layout["width"]
        arriving = inbox["mask"] if rows is None else inbox["mask"] & rows[:, None]
        names = ("obs", "rew", "term") if self.with_reward else ("obs",)  # rewards and flags: read only then
        if inbox["direct"]:  # keep the newest packet; it is read once `arrived` says so
            slot = self._slot()
            for name in names:
                ring, value = b[name], inbox[name]
                if value.dtype != ring.dtype:
                    value = value.to(ring.dtype)
                if rows is not None:
                    old = ring.index_select(0, slot)[0]
                    value = torch.where(rows.reshape((-1,) + (1,) * (value.dim() - 1)), value, old)
                ring.index_put_((slot,), value)
            slots = self._slots(w)
        else:
            slots = self._slots(w)
            for name in names:
                ring = b[name]
                where = arriving if name == "term" else arriving.unsqueeze(-1)
                new = torch.where(where, inbox[name].to(ring.dtype), ring.index_select(0, slots).transpose(0, 1))
                ring.index_copy_(0, slots, new.transpose(0, 1))
        arrived = b["arrived"]
        by_age = arrived.index_select(0, slots) | arriving.transpose(0, 1)
        arrived.index_copy_(0, slots, by_age)
        self._step_memo()["arrived"] = by_age  # [W, N]: `arrived` of ages 0 .. W - 1, which _check reads
        return arriving

    def _check(self) -> None:
        w = self.layout["width"]
        by_age = self._step_memo().get("arrived")  # (kept by _absorb)
        arrived = self._at("arrived", w - 1) if by_age is None else by_age[w - 1]
        self._fault("lost", torch.gt(self._due(w - 1), arrived))  # due and not arrived

    def _fault_message(self, kind: str, rows: list) -> str:
        w = self.layout["width"]
        if kind == "lost":
            return (
                f"{type(self).__name__}: a state generated {w - 1} steps ago never arrived (lost packet) "
                f"in batch rows {rows}; delays must be bounded by the delay model's o_max={w - 1}."
            )
        if kind == "age":
            return f"{type(self).__name__}: a used state is older than max_age={self.layout['max_age']}."
        if kind == "recorded":
            return (
                f"{type(self).__name__}: the action it records differs from the first of the pending actions "
                f"{self.pending_key!r}, which the env applies at this step; with pending_key the re-timer must record "
                "the applied actions: put it after the actuator (LazyActuation) in the same Compose (not in an outer "
                "TransformedEnv with auto_unwrap=False, whose re-timers record the sent actions)."
            )
        raise KeyError(kind)

    def _use(self, rows: torch.Tensor | None, arriving: torch.Tensor) -> None:
        """Apply the subclass's choice: rows that switch use the packet of the chosen age."""
        switch, age = self._choose(rows, arriving)
        self.age.copy_(torch.where(switch, age, self.age))
        self.valid.logical_or_(switch)
        if self.has_age:  # (the lazy agent's age is its bound: no fresh flag, nothing to guard)
            self.fresh.copy_(switch if rows is None else torch.where(rows, switch, self.fresh))
            self._fault("age", self.age > self.layout["max_age"])  # guards the age bound the layout relies on

    # -- outputs ------------------------------------------------------------------------------
    def _reward(self, age: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        """The ``(prefix, "reward")`` output: the reward carried by the used state (of age ``age``),
        zero where ``present`` (valid, and the packet arrived) is False."""
        return masked(self._at("rew", age), present.unsqueeze(-1))

    def _output_tensors(self, pending: torch.Tensor | None) -> dict:
        """The outputs (fresh tensors of the batch shape, by leaf name; nested dicts for the keys of a
        packet), from the state and the ``pending`` actions ``[N, P * |A|]`` (with ``pending_key``)."""
        L, b = self.layout, self._buffers
        batch, n = L["batch"], L["n"]
        valid = b["valid"]
        v = valid.unsqueeze(-1)
        at = self._used_age()  # one int where every valid row uses the same age, else None
        if at is None or self.has_age or self._masks_slots():
            age = torch.where(valid, b["age"], 0)  # the used packet's age (0 where none is used)
            at = age if at is None else at
        obs = masked(self._at("obs", at), v)
        if self.has_age:
            age = self._shown_age(age, valid)  # what the agent takes the used state's age to be
        packing = L["packing"]
        values = None if packing is None else packing.unpack(obs)  # zero bytes where not valid: zero values
        state_keys, action_age = None, None
        if L["action_age"]:  # the used state's action age, a key of its packet
            age_key = packing.keys[L["action_age"] - 1]
            state_keys = [k for k in packing.keys if k is not age_key]
            action_age = values[age_key].reshape(n).to(torch.int64)
        slots = L["slots"]
        actions = self._actions_in_order() if self.augmented or self.action_history else None
        if actions is not None and self._masks_slots():
            # keep the last `age` slots: the actions taken since the used state was generated (`age + β`
            # with an action age: the actions sent after the one that produced it)
            kept = age if action_age is None else age + action_age
            keep = self._ages(slots) >= (slots - kept).unsqueeze(-1)
            actions = actions * keep.unsqueeze(-1)
        # (the lazy agent's age is its slot count, every slot kept, unless it estimates its bound)
        out = {}
        if packing is None:
            out["observation"] = shaped(obs, batch + L["obs_shape"])
        else:
            _nest(out, values, batch)
        if self.augmented:
            if packing is None:
                state = cast(obs, torch.float32, obs.device)
            else:
                state = packing.floats(values, state_keys)
            parts = [state, actions.reshape(n, -1)]
            if self.has_age:
                parts.append(age.unsqueeze(-1).to(torch.float32))
            if action_age is not None:
                parts.append(action_age.unsqueeze(-1).to(torch.float32))
            if self.pending_key is not None:
                parts.append(pending.to(torch.float32))
            aug = masked(torch.cat(parts, -1), v)
            out["augmented"] = shaped(aug, batch + aug.shape[-1:])
        if self.action_history:
            out["actions"] = masked(actions, v.unsqueeze(-1)).reshape(batch + actions.shape[1:])
        out["valid"] = shaped(valid, batch + (1,)).clone()
        if self.has_age:
            out["age"] = shaped(age, batch + (1,))
            out["fresh"] = shaped(b["fresh"], batch + (1,)).clone()
        if self.with_reward:
            present = valid & self._at("arrived", at)
            out["reward"] = self._reward(at, present).reshape(batch + L["rew_shape"])
            out["terminated"] = (self._at("term", at) & present).reshape(batch + (1,))
        out.update(self._extra_outputs())
        return out

    def _shown_age(self, age: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """The age the agent is told (its ``age`` output, the actions it keeps): the used packet's own
        age ``age`` (0 where not ``valid``); a re-timer that does not know it overrides this."""
        return age

    def _write_outputs(self, td: TensorDictBase, out: dict) -> TensorDictBase:
        # one sub-tensordict set costs less than one nested-key set per output
        td.set(self.out_prefix, TensorDict(out, batch_size=self.layout["batch"], device=td.device))
        return td

    def _used_age(self) -> int | None:
        """The one age every valid row uses, if a subclass has one (a contiguous read instead of a
        per-row gather); None: each row's own."""
        return None

    def _masks_slots(self) -> bool:
        """Whether the age can be below the slot count (only the last ``age`` action slots are kept)."""
        return self.has_age

    def _extra_outputs(self) -> dict:
        """More outputs of a subclass (fresh tensors of the batch shape), written with the others."""
        return {}

    # -- hooks --------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        n = self.layout["n"]
        if not self.initialized or self.steps.shape[0] != n:
            self._set_state(**self._allocate(n))
            rows = torch.ones(n, dtype=torch.bool, device=self.device)
        else:
            rows = reset_rows(tensordict, n, self.device)
            self._zero_rows(rows, self._state_names)
            self._moved()  # (the per-step values of the state)
        self.__dict__.pop("_source", None)  # linked again by the read below
        self._init_faults(n)
        self._restart(rows)
        arriving = self._absorb(rows, self._read_inbox(tensordict_reset))
        self._check()
        self._use(rows, arriving)
        pending = None if self.pending_key is None else self._pending(tensordict_reset)
        return self._write_outputs(tensordict_reset, self._output_tensors(pending))

    def _step_inputs(self, next_tensordict: TensorDictBase) -> dict:
        """What a subclass's :meth:`_advance` reads from the step's data, as tensors (none here)."""
        return {}

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._require_state()
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(f"{type(self).__name__}: no {self.action_key!r} in the step's tensordict.")
        action = action.reshape(self.layout["n"], -1)
        if self.pending_key is not None:
            self._check_recorded(action, tensordict)
        inputs = self._step_inputs(next_tensordict)
        inbox = self._read_inbox(next_tensordict)
        pending = None if self.pending_key is None else self._pending(next_tensordict)
        action = cast(action, torch.float32, self._buffers["steps"].device)
        out = self._step_kernel(action, inbox, pending, **inputs)
        return self._write_outputs(next_tensordict, out)

    def _step_kernel(self, action: torch.Tensor, inbox: dict, pending: torch.Tensor | None = None, **inputs) -> dict:
        """One step of the state, in torch ops only, with no value read back to the host (what
        ``torch.compile(fullgraph=True)`` compiles into one graph, with ``strict=False``): the
        ``action`` ``[N, |A|]`` recorded, the ``inbox`` packets absorbed, the rule applied; returns
        the outputs (see :meth:`_output_tensors`). The rings are written one slot per step, in place."""
        self._advance(action, **inputs)
        arriving = self._absorb(None, inbox)
        self._check()
        self._use(None, arriving)
        return self._output_tensors(pending)

    def _pending(self, td: TensorDictBase) -> torch.Tensor:
        """The pending actions of ``td`` (``[N, P * |A|]``), appended to the augmented vector."""
        pending = td.get(self.pending_key, None)
        if pending is None:
            raise KeyError(
                f"{type(self).__name__}: no {self.pending_key!r} (pending_key) in the tensordict; is the actuator before it?"
            )
        return pending.reshape(self.layout["n"], -1)

    def _check_recorded(self, action: torch.Tensor, tensordict: TensorDictBase) -> None:
        """With a ``pending_key``: the recorded action must be the first pending one (the applied action)."""
        pending = tensordict.get(self.pending_key, None)
        if pending is None:
            return
        first = pending.reshape(self.layout["n"], -1)[:, : action.shape[-1]]
        same = (first == action) | (first.isnan() & action.isnan()) if first.is_floating_point() else first == action
        self._fault("recorded", ~same.all(-1))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(o_max={self.o_max}, in_prefix={self.in_prefix!r}, out_prefix={self.out_prefix!r})"
        )
