"""Shared plumbing of the stateful delay transforms: their state in torch buffers on the env's device.

:class:`StatefulTransform` keeps a transform's per-row state in registered buffers created at the
first reset (their shapes depend on the env's batch), on the env's device, with the batch
flattened to one leading dimension ``N``. Histories are fixed-shape rings ``[N, K, ...]`` written
one slot per step (the slot of age ``a`` is ``(head - a) % K``, ``head`` a step counter on the
device), so a step costs the same whatever ``K``; per-row decisions are ``torch.where`` and
``gather``: no value is read back to the host on the step path. Every tensor handed to a
tensordict is a fresh tensor, never a view of the state, so updating the state in place cannot
alter data already collected.

The buffers are deep-copied by :meth:`StatefulTransform.clone`, saved by ``state_dict`` and
adopted by ``load_state_dict`` even in a fresh instance, carried by pickling (which
``ParallelEnv`` uses to ship transforms to its spawned workers) and moved by ``.to(device)``,
except the few host counters a subclass names in ``_host_names`` (which stay on the CPU, where
reading them needs no synchronisation).

**Faults** (a lost packet under ``on_missing="error"``, ...) are computed on the device as a
per-row flag. In *strict* mode the transform raises at the step that finds them, naming the
rows; that is the default on the CPU, where reading the flag costs nothing. On an accelerator the
default defers them: the flags accumulate on the device, and :meth:`StatefulTransform.check` (or
:func:`check_delay_faults` on an env, which a collector or trainer calls at its batch boundary)
raises the first of them, naming the rows. ``strict=True`` checks at every step on any device
(one synchronisation per step).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Compose, Transform

__all__ = [
    "StatefulTransform",
    "cast",
    "check_delay_faults",
    "check_key",
    "in_order",
    "masked",
    "reset_rows",
    "shaped",
]


def in_order(transform):
    """The transforms of ``transform`` (nested ``Compose`` flattened) in the order they run."""
    if isinstance(transform, Compose):
        for t in transform.transforms:
            yield from in_order(t)
    else:
        yield transform


def check_key(name: str, key):
    """Validate a nested key argument (a string or a tuple of strings)."""
    if isinstance(key, str):
        return key
    if isinstance(key, tuple) and key and all(isinstance(k, str) for k in key):
        return key if len(key) > 1 else key[0]
    raise TypeError(f"{name} must be a string or a tuple of strings, got {name}={key!r}.")


def cast(x: torch.Tensor, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``x.to(device, dtype)``, without the call when it already is (a step path of one-row tensors
    pays microseconds per call)."""
    return x if x.dtype == dtype and x.device == device else x.to(device=device, dtype=dtype)


def shaped(x: torch.Tensor, shape: tuple) -> torch.Tensor:
    """``x.reshape(shape)``, without the call when it has that shape."""
    return x if x.shape == shape else x.reshape(shape)


def masked(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x * mask`` (``mask`` bool, broadcast): ``x`` where ``mask``, zeros of ``x``'s dtype elsewhere
    (a non-finite value times False stays non-finite), as a fresh tensor. A product, not
    ``torch.where``, which costs several times more on the CPU."""
    return x * mask


def reset_rows(tensordict: TensorDictBase | None, n: int, device) -> torch.Tensor:
    """The rows a reset touches, as a bool tensor ``[N]`` on ``device`` (all rows without ``"_reset"``)."""
    reset = None if tensordict is None else tensordict.get("_reset", None)
    if reset is None:
        return torch.ones(n, dtype=torch.bool, device=device)
    return reset.to(device, non_blocking=True).reshape(n, -1).any(-1)


def full_reset(tensordict: TensorDictBase | None, rows: torch.Tensor) -> bool:
    """Whether a reset restarts every row: no ``"_reset"`` mask, or (on the CPU) one that sets every row.

    On an accelerator a reset with a ``"_reset"`` mask counts as partial even when every row is
    set, so that no value is read back to the host.
    """
    if tensordict is None or tensordict.get("_reset", None) is None:
        return True
    return rows.device.type == "cpu" and bool(rows.all())


def check_delay_faults(env) -> None:
    """Raise the first fault (a lost packet, ...) that the delay transforms of ``env`` deferred.

    On an accelerator the transforms record faults on the device instead of raising at the step
    that finds them (see :mod:`lazy_torchrl.transforms._state`); call this at a batch boundary
    (one synchronisation). Does nothing on an env without delay transforms.

    Args:
        env: a ``TransformedEnv`` (or any env; its ``transform`` is searched, nested ones too).

    Examples:
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> from lazy_torchrl.transforms import check_delay_faults
        >>> env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(2)), LazyRetiming()))
        >>> _ = env.rollout(5)
        >>> check_delay_faults(env)   # nothing was lost
    """
    while env is not None:
        transform = getattr(env, "transform", None)
        if transform is not None:
            for t in in_order(transform):
                if isinstance(t, StatefulTransform):
                    t.check()
        env = getattr(env, "base_env", None)


class StatefulTransform(Transform):
    """A :class:`~torchrl.envs.transforms.Transform` whose state lives in lazily created buffers.

    Subclasses list their per-row buffers (first dimension ``N``) in ``_state_names`` and the
    others (a ring's ``head``, counters) in ``_extra_names``, create them with :meth:`_set_state`
    and read them as attributes. What is derived and kept between calls (the ``__dict__`` entries
    named in ``_caches``) is dropped by pickling and :meth:`clone`: it is rebuilt on use, and a
    copy must not read the original's.

    Args:
        in_keys, out_keys: as for :class:`~torchrl.envs.transforms.Transform`.

    Keyword Args:
        strict (bool, optional): raise faults (a lost packet, ...) at the step that finds them.
            Defaults to ``None``: strict on the CPU, deferred to :meth:`check` on an accelerator.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.transforms._state import StatefulTransform
        >>> class Counter(StatefulTransform):
        ...     _state_names = ("count",)
        >>> t = Counter()
        >>> t.initialized
        False
        >>> t._set_state(count=torch.zeros(3))
        >>> t.count[1] = 5.0
        >>> c = t.clone()
        >>> c.count is t.count, c.count.tolist()
        (False, [0.0, 5.0, 0.0])
    """

    #: per-row buffers (rows on the first dimension, or the second for the rings of ``_ring_names``):
    #: zeroed for the rows a reset restarts
    _state_names: tuple[str, ...] = ()
    #: the time-major rings among them, ``[K, N, ...]`` (one contiguous slot per step)
    _ring_names: tuple[str, ...] = ()
    #: other buffers created at the first reset (a ring's head, ...)
    _extra_names: tuple[str, ...] = ()
    #: buffers kept on the CPU (host counters read without synchronisation)
    _host_names: tuple[str, ...] = ()
    #: the faults a subclass can report, in the order :meth:`check` raises them
    _fault_kinds: tuple[str, ...] = ()
    #: derived ``__dict__`` entries (rebuilt on use), never pickled or cloned
    _caches: tuple[str, ...] = ("_views", "_table")

    def __init__(self, in_keys=None, out_keys=None, *, strict: bool | None = None):
        if strict is not None and not isinstance(strict, bool):
            raise TypeError(f"strict must be a bool or None, got strict={strict!r}.")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.strict = strict
        for name in self._state_names + self._extra_names:
            self.register_buffer(name, None)
        if self._fault_kinds:
            self.register_buffer("faults", None)  # [kinds, N] bool: the rows of each deferred fault
        self._layout = None  # shapes and dtypes, recorded by transform_output_spec

    @property
    def layout(self) -> dict:
        """Shapes, dtypes and device of the data, recorded when the env's specs are built."""
        if self._layout is None:
            if self.parent is None:
                raise NotImplementedError(f"{type(self).__name__} must be used inside a TransformedEnv.")
            self.transform_output_spec(self.parent.output_spec.clone())
        return self._layout

    def _set_layout(self, layout: dict) -> None:
        """Record the layout; the constants derived from the previous one are built again at their next use."""
        self._layout = layout
        self.__dict__.pop("_views", None)
        self.__dict__.pop("_table", None)

    @property
    def device(self) -> torch.device:
        """The device the state lives on: its buffers' (after ``.to()``), else the env's (the CPU if none)."""
        for name in self._state_names:
            t = self._buffers.get(name)
            if t is not None:
                return t.device
        device = self.layout.get("device")
        return torch.device("cpu") if device is None else torch.device(device)

    @property
    def initialized(self) -> bool:
        return all(self._buffers.get(n) is not None for n in self._state_names + self._extra_names)

    def _set_state(self, **tensors: torch.Tensor) -> None:
        for name, value in tensors.items():
            self._buffers[name] = value
        if "head" in tensors:
            self._moved()

    # -- rings ----------------------------------------------------------------------------------
    def _ring_length(self) -> int:
        """``K``, the slots of the subclass's rings (those ``head`` indexes)."""
        raise NotImplementedError

    def _moved(self) -> None:
        """The rings' ``head`` moved: the slot indices are computed again at their next use."""
        self.__dict__["_table"] = None

    def _index_plan(self) -> dict:
        """The ring indices computed together, once per step: ``{name: (offsets, modulus)}``, each
        index ``(head - offset) % modulus``. ``"table"`` (the slot of every age ``0 .. K - 1``) is
        always there; a subclass adds the indices of its other rings (one computation for all)."""
        k = self._ring_length()
        return {"table": (tuple(range(k)), k)}

    def _build_plan(self) -> tuple:
        """:meth:`_index_plan` as ``(spans {name: (start, stop)}, offsets, moduli, indices, views)``: the
        offsets and moduli on the device, ``indices`` the buffer the indices are computed into at each
        step, and ``views`` ``{key: view of indices}`` (filled by :meth:`_index`)."""
        spans, offsets, moduli = {}, [], []
        plan = self._index_plan()
        for name in sorted(plan, key=lambda name: name == "table"):  # the table last: ages past it are empty
            offs, modulus = plan[name]
            spans[name] = (len(offsets), len(offsets) + len(offs))
            offsets += offs
            moduli += [modulus] * len(offs)
        device = self.device
        offsets = torch.tensor(offsets, dtype=torch.int64, device=device)
        return spans, offsets, torch.tensor(moduli, device=device), torch.empty_like(offsets), {}

    def _step_memo(self) -> dict:
        """Values derived from the state that hold until ``head`` moves (or a reset changes the state):
        whether the ring indices of :meth:`_index` are up to date, and a subclass's per-step values."""
        memo = self.__dict__.get("_table")
        if memo is None:
            memo = self.__dict__["_table"] = {}
        return memo

    def _index(self, key) -> torch.Tensor:
        """The ring index ``key`` at the current ``head``: a name of :meth:`_index_plan`, ``("slot", a)``
        (the slot of age ``a``, ``[1]``) or ``("slots", c)`` (ages ``0 .. c - 1``). Every index of the plan
        is computed at the first use after ``head`` moves (two torch ops, into one buffer whose views are
        the indices: read them at once, the next step rewrites them)."""
        spans, offsets, moduli, indices, views = self._cached(("plan",), self._build_plan)
        memo = self._step_memo()
        if "" not in memo:
            torch.sub(self.head, offsets, out=indices).remainder_(moduli)
            memo[""] = True
        hit = views.get(key)
        if hit is None:
            if key in spans:
                start, stop = spans[key]
            else:  # an age, or the first ages, of the table
                start = spans["table"][0] + (key[1] if key[0] == "slot" else 0)
                stop = start + (1 if key[0] == "slot" else key[1])
            hit = views[key] = indices if (start, stop) == (0, indices.shape[0]) else indices[start:stop]
        return hit

    def _slot_table(self) -> torch.Tensor:
        """``(head - arange(K)) % K``: the ring slot of each age ``0 .. K - 1`` (computed once per step)."""
        return self._index("table")

    def _slot(self, age: int = 0) -> torch.Tensor:
        """The ring slot of age ``age``, ``[1]``."""
        return self._index(("slot", age))

    def _slots(self, count: int | None = None) -> torch.Tensor:
        """The ring slots of ages ``0 .. count - 1`` (all ``K`` by default), ``[count]``."""
        return self._index("table" if count is None else ("slots", count))

    def _zero_rows(self, rows: torch.Tensor, names) -> None:
        """Zero the given per-row buffers in the rows ``rows`` (bool ``[N]``), in place."""
        for name in names:
            t = self._buffers[name]
            lead = (1,) if name in self._ring_names else ()
            t.masked_fill_(rows.reshape(lead + (-1,) + (1,) * (t.dim() - 1 - len(lead))), 0)

    def _row_index(self, slot: torch.Tensor) -> torch.Tensor:
        """The flat index ``slot * N + row`` of each row's slot (int64 ``[N]``) in a ring ``[K, N, ...]``
        viewed as ``[K * N, ...]``."""
        n = slot.shape[0]
        return slot * n + self._cached(("rows", n), lambda: torch.arange(n, device=slot.device))

    def _ring_at(self, name: str, slot: torch.Tensor) -> torch.Tensor:
        """Each row's entry of the ring ``name`` ``[K, N, ...]`` at its slot (int64 ``[N]``): ``[N, ...]``."""
        ring = self._buffers[name]
        return ring.flatten(0, 1).index_select(0, self._row_index(slot))

    def _ring_put(self, name: str, slot: torch.Tensor, value: torch.Tensor) -> None:
        """Write ``value`` ``[N, ...]`` into the ring ``name`` ``[K, N, ...]`` at each row's slot, in place."""
        ring = self._buffers[name]
        ring.view((-1,) + ring.shape[2:]).index_copy_(0, self._row_index(slot), value.to(ring.dtype))

    def _cached(self, key, build: Callable):
        """A derived constant (e.g. an ``arange`` on the device), built once per key."""
        cache = self.__dict__.setdefault("_views", {})
        hit = cache.get(key)
        if hit is None:
            hit = cache[key] = build()
        return hit

    def _ages(self, count: int) -> torch.Tensor:
        """``arange(count)`` on the state's device (int64), cached."""
        return self._cached(("ages", count), lambda: torch.arange(count, device=self.device))

    def _require_state(self) -> None:
        if not self.initialized:
            raise RuntimeError(
                f"{type(self).__name__}: the env was stepped before it was reset; call env.reset() first."
            )

    # -- faults ---------------------------------------------------------------------------------
    @property
    def strict_now(self) -> bool:
        """Whether faults raise at the step that finds them (``strict``, by default: on the CPU)."""
        return self.device.type == "cpu" if self.strict is None else self.strict

    def _init_faults(self, n: int) -> None:
        """Create the deferred faults' flags of ``n`` rows (at reset, so that a step only updates them)."""
        if not self._fault_kinds or self.strict_now:
            return
        faults = self._buffers.get("faults")
        if faults is None or faults.shape[1] != n or faults.device != self.device:
            self.faults = torch.zeros((len(self._fault_kinds), n), dtype=torch.bool, device=self.device)

    def _fault(self, kind: str, rows: torch.Tensor) -> None:
        """Report the rows (bool ``[N]``) where fault ``kind`` happened: raise now (strict) or record them."""
        if self.strict_now:
            none = self._cached(("none", rows.shape[0]), lambda: torch.zeros_like(rows))
            if not torch.equal(rows, none):  # (one call: cheaper than bool(rows.any()))
                raise RuntimeError(self._fault_message(kind, rows.nonzero().flatten().tolist()))
            return
        self._init_faults(rows.shape[0])
        self.faults[self._fault_kinds.index(kind)] |= rows

    def _fault_message(self, kind: str, rows: list) -> str:
        """The error message of fault ``kind`` in the batch rows ``rows``."""
        raise NotImplementedError

    def check(self) -> None:
        """Raise the first fault recorded since the last check (on an accelerator, where faults are
        deferred), naming its rows; a no-op when nothing went wrong or faults raise at once.

        Examples:
            >>> from lazy_torchrl import LazyRetiming
            >>> LazyRetiming().check()   # nothing recorded
        """
        faults = self._buffers.get("faults")
        if faults is None:
            return
        found = faults.any(-1).tolist()  # one synchronisation
        for i, kind in enumerate(self._fault_kinds):
            if found[i]:
                rows = faults[i].nonzero().flatten().tolist()
                faults.zero_()
                raise RuntimeError(self._fault_message(kind, rows))

    # -- copies ---------------------------------------------------------------------------------
    def _apply(self, fn, recurse=True):
        host = {n: self._buffers[n] for n in self._host_names if self._buffers.get(n) is not None}
        out = super()._apply(fn, recurse)
        self._buffers.update(host)  # host counters stay on the CPU
        self.__dict__.pop("_views", None)  # cached constants on the old device
        self.__dict__.pop("_table", None)
        return out

    def __getstate__(self):
        state = super().__getstate__()
        for name in self._caches:
            state.pop(name, None)
        return state

    def clone(self):
        copy = super().clone()
        for name in self._caches:
            copy.__dict__.pop(name, None)
        copy._buffers = {k: (None if v is None else v.clone()) for k, v in self._buffers.items()}
        return copy

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        # buffers created at the first reset do not exist yet in a fresh instance: adopt them
        names = self._state_names + self._extra_names + (("faults",) if self._fault_kinds else ())
        for name in names:
            key = prefix + name
            if key in state_dict and (
                self._buffers.get(name) is None or self._buffers[name].shape != state_dict[key].shape
            ):
                value = state_dict[key].detach().clone()
                if name in self._host_names:
                    value = value.cpu()
                elif self._layout is not None:
                    value = value.to(self.device)
                self._buffers[name] = value
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        self.__dict__.pop("_table", None)  # the loaded head

    def forward(self, tensordict):
        # NotImplementedError, as TorchRL's env-only transforms raise from forward()
        raise NotImplementedError(
            f"{type(self).__name__} is stateful across steps and only works inside an environment "
            "(TransformedEnv step / reset), not on stored data."
        )

    # TorchRL applies a transform to data outside an env through ``_call`` (e.g. in a replay
    # buffer or a Compose called directly): the same clear error as ``forward``, not TorchRL's
    # generic "_apply_transform is not coded"
    _call = forward
