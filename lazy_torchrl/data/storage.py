"""``HistoryStorage``: a replay storage that keeps each state and action once.

Today's buffer stores, per frame, the state, the next state, the action and the re-timed
vectors ``x_n`` and ``x_{n+1}`` (``("lazy", "augmented")`` and its ``"next"`` copy), which are
constant shifts of states and actions stored anyway: 68-86% of the bytes of a frame.
:class:`HistoryStorage` stores, per kept frame, only the keys it cannot rebuild (reward, flags,
episode ids, ...) plus the frame's position in a :class:`~lazy_torchrl.data.history.FrameHistory`
(and its age and episode step for streams with an age), and rebuilds the rest at every ``get``,
as frame-stacking replay buffers do. A sample is bit for bit the one a ``LazyTensorStorage``
holding the same kept frames returns.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import LazyTensorStorage
from torchrl.envs import Compose, EnvBase, TransformedEnv

from .history import NO_BOUND, FrameHistory, bit_equal
from .streams import Stream

__all__ = ["HistoryStorage"]

#: the storage's per-row bookkeeping (never returned by ``get``): ``position * workers + worker``
HIDDEN = "_history"
#: and, for streams with an age, the episode step (clipped) and each stream's age and next age (int16)
HIDDEN_AGES = "_history_ages"


def _transforms_of(env, built: list) -> list:
    """The transforms of ``env`` (nested ``TransformedEnv`` and ``Compose`` flattened, outermost last).

    For a batched env one worker's env is built and appended to ``built`` (for the caller to close
    once it has read the transforms, whose layouts need their env alive).
    """
    from torchrl.envs.batched_envs import BatchedEnvBase

    if isinstance(env, BatchedEnvBase):  # the transforms live in the workers: build one worker's env
        fns, kwargs = env.create_env_fn, env.create_env_kwargs
        fn = fns[0] if isinstance(fns, Sequence) else fns
        kw = kwargs[0] if isinstance(kwargs, Sequence) else kwargs
        one = fn(**(kw or {}))
        built.append(one)
        return _transforms_of(one, built)
    if isinstance(env, TransformedEnv):
        out = _transforms_of(env.base_env, built)

        def flat(t):
            return [u for s in t.transforms for u in flat(s)] if isinstance(t, Compose) else [t]

        return out + flat(env.transform)
    return []


class HistoryStorage(LazyTensorStorage):
    """A ``LazyTensorStorage`` whose rows rebuild their states, actions and re-timed vectors.

    Written by :meth:`extend_frames` with whole collected batches (every frame, valid or not);
    read like any TorchRL storage, through a ``TensorDictReplayBuffer`` and its sampler
    (``RandomSampler``, :class:`~lazy_torchrl.data.WindowSampler`, ...). Capacity counts
    stored frames, overwritten first in, first out, as with ``LazyTensorStorage``.

    Rebuilt (when listed in ``buffer_keys``): ``state_key`` and ``("next", state_key)``,
    ``action_key``, and for every stream ``(p, "augmented")``, ``(p, "observation")``,
    ``(p, "valid")``, ``(p, "age")`` (streams with an age) and their ``("next", p, ...)`` copies.
    Every other key is stored as it is. With ``check=True`` every :meth:`extend_frames` compares
    the rebuilt keys of the new rows with the batch's, bit for bit, before storing them.

    Memory: the history holds every frame of each worker from the oldest stored row's delayed
    state on (invalid frames too; episodes that end with no frame kept are skipped), plus one
    entry per episode end, and grows by an eighth when it must. With long episodes that is about
    one state and one action per stored frame (HalfCheetah-v5, ``o_max`` 20: 128 B a frame instead
    of 1,270; ``benchmarks/replay_memory.py``); with episodes barely longer than ``o_max`` most of
    an episode is warm-up whose states its few stored frames still need.

    Args:
        max_size (int): capacity, in stored frames.
        buffer_keys (sequence of nested keys): the keys a sample holds.

    Keyword Args:
        state_key (nested key): the delayed state (``RandomDelay``'s in-key). Defaults to ``"observation"``.
        action_key (nested key): the action the re-timers record. Defaults to ``"action"``.
        streams (sequence of Stream): the re-timed streams to rebuild. Defaults to none.
        done_key (nested key or None): ends episodes in the history. Defaults to ``("next", "done")``.
        check (bool): verify the rebuilt keys of every new row. Defaults to True.
        device: as for ``LazyTensorStorage`` (the history stays on the CPU). Defaults to ``"cpu"``.

    Examples:
        >>> import torch
        >>> from torchrl.data import TensorDictReplayBuffer
        >>> from torchrl.envs import Compose, TransformedEnv
        >>> from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
        >>> from lazy_torchrl.data import HistoryStorage
        >>> from lazy_torchrl.envs import StepCountingEnv
        >>> env = TransformedEnv(StepCountingEnv(max_steps=10), Compose(RandomDelay(UniformDelay(2)), LazyRetiming()))
        >>> keys = ["observation", "action", ("lazy", "augmented"), ("next", "lazy", "augmented"), ("next", "reward")]
        >>> storage = HistoryStorage.from_env(env, keys, 100)
        >>> rb = TensorDictReplayBuffer(storage=storage, batch_size=4)
        >>> batch = env.rollout(10)
        >>> rb.storage.extend_frames(batch, batch["lazy", "valid"].squeeze(-1))   # frames 2 .. 9
        8
        >>> row = rb.storage[0]   # frame 2: x_2 = [s_0, a_0, a_1], rebuilt from the history
        >>> row["lazy", "augmented"][0].item(), torch.equal(row["lazy", "augmented"], batch[2]["lazy", "augmented"])
        (0.0, True)
        >>> sample = rb.sample()
        >>> sorted(map(str, sample.keys(True, True)))
        ["('lazy', 'augmented')", "('next', 'lazy', 'augmented')", "('next', 'reward')", 'action', 'index', 'observation']
        >>> storage.stored_keys   # what the rows hold besides their place in the history
        [('next', 'reward')]
    """

    def __init__(
        self,
        max_size: int,
        buffer_keys: Sequence,
        *,
        state_key="observation",
        action_key="action",
        streams: Sequence[Stream] = (),
        done_key=("next", "done"),
        check: bool = True,
        device="cpu",
    ):
        if isinstance(max_size, bool) or not isinstance(max_size, int) or max_size < 1:
            raise ValueError(f"max_size must be a positive int, got max_size={max_size!r}.")
        if isinstance(buffer_keys, (str, tuple)) or not isinstance(buffer_keys, Sequence) or not buffer_keys:
            raise ValueError(f"buffer_keys must be a non-empty list of keys, got buffer_keys={buffer_keys!r}.")
        streams = tuple(streams)
        for s in streams:
            if not isinstance(s, Stream):
                raise ValueError(f"streams must hold Stream objects, got {s!r} in streams={streams!r}.")
        if len({s.prefix for s in streams}) != len(streams):
            raise ValueError(f"streams must have distinct prefixes, got streams={streams!r}.")
        if not isinstance(check, bool):
            raise ValueError(f"check must be a bool, got check={check!r}.")
        super().__init__(max_size, device=device)
        self.buffer_keys = [unravel_key(k) for k in buffer_keys]
        if {HIDDEN, HIDDEN_AGES} & {k if isinstance(k, str) else k[0] for k in self.buffer_keys}:
            raise ValueError(f"buffer_keys: {HIDDEN!r} and {HIDDEN_AGES!r} are reserved for the storage's bookkeeping.")
        self.state_key = unravel_key(state_key)
        self.action_key = unravel_key(action_key)
        self.done_key = None if done_key is None else unravel_key(done_key)
        self.check = check
        wanted = set(self.buffer_keys)
        self._next_state_key = unravel_key(("next", self.state_key))
        own = [self.state_key, self._next_state_key, self.action_key]
        self.streams = tuple(s for s in streams if wanted & set(s.keys()))
        rebuilt = set(own) | {k for s in self.streams for k in s.keys()}
        #: the buffer keys rebuilt at every get
        self.rebuilt_keys = [k for k in self.buffer_keys if k in rebuilt]
        self._wanted = set(self.rebuilt_keys)
        #: the buffer keys stored in the rows as they are
        self.stored_keys = [k for k in self.buffer_keys if k not in rebuilt]
        self.back = max([s.slots for s in self.streams], default=0)
        self._ages = [s for s in self.streams if s.has_age]
        self._lazy = [s for s in self.streams if not s.has_age]
        # where _rebuild's state pairs start, counted from a row's window start p - back: s_p, then s_{p-o} per lazy stream
        self._pair_offsets = torch.tensor([self.back] + [self.back - s.o for s in self._lazy])[:, None]
        self._specs = {}  # rebuilt key -> (dtype, shape of one frame), from the first batch
        self._live_from = None  # [W] lower bound of the positions the stored rows need (None: unknown)
        self.history = None

    @classmethod
    def from_env(cls, env: EnvBase, buffer_keys: Sequence, max_size: int, **kwargs) -> HistoryStorage:
        """A storage for ``env``'s frames: the state, action and streams its transforms define.

        Finds the ``RandomDelay`` and the re-timers among the transforms of ``env`` (a
        ``TransformedEnv``, possibly nested, or a ``ParallelEnv``/``SerialEnv`` of them, one of
        whose envs is then built and closed). Streams whose delay reads another state, whose
        re-timer records another action, that append pending actions (``pending_key``), or whose
        re-timer is not :attr:`~lazy_torchrl.Retiming.rebuildable` (a ``LazyRetiming`` with
        ``o_max="auto"`` or an ``on_missing`` policy) are stored as they are. Under action delays
        (``LazyActuation``) the re-timers record the applied actions: the frames must then hold them
        under ``action_key`` (``Agent.prepare``, :func:`~lazy_torchrl.agents.store_action`).

        Args:
            env (EnvBase): the delayed env (batched or not).
            buffer_keys (sequence of nested keys): the keys a sample holds.
            max_size (int): capacity, in stored frames.
            **kwargs: the other keyword arguments of :class:`HistoryStorage`.
        """
        from ..transforms import RandomDelay, Retiming

        if not isinstance(env, EnvBase):
            raise ValueError(f"env must be a TorchRL EnvBase, got env={env!r}.")
        built = []
        try:
            transforms = _transforms_of(env, built)
            delays = {t.out_prefix: t for t in transforms if isinstance(t, RandomDelay)}
            retimers = [t for t in transforms if isinstance(t, Retiming) and t.in_prefix in delays]
            state_key = kwargs.pop("state_key", None)
            if state_key is None:
                source = retimers[0].in_prefix if retimers else next(iter(delays), None)
                state_key = delays[source].in_keys[0] if source is not None else "observation"
            state_key = unravel_key(state_key)
            action_key = unravel_key(kwargs.pop("action_key", retimers[0].action_key if retimers else "action"))
            streams = [  # a re-timer appending pending actions (pending_key) holds what the history does not
                Stream.from_retiming(t)
                for t in retimers
                if t.rebuildable
                and getattr(t, "pending_key", None) is None
                and unravel_key(delays[t.in_prefix].in_keys[0]) == state_key
                and unravel_key(t.action_key) == action_key
            ]
        finally:
            for one in built:
                one.close()
        return cls(max_size, buffer_keys, state_key=state_key, action_key=action_key, streams=streams, **kwargs)

    # -- writing ------------------------------------------------------------------------------
    @property
    def buffer(self):
        """The replay buffer this storage is attached to (the one ``extend_frames`` writes through)."""
        owners = list(self._attached_entities)
        if len(owners) != 1:
            raise RuntimeError(
                f"HistoryStorage.extend_frames writes through its replay buffer; the storage is attached to "
                f"{len(owners)} (build exactly one TensorDictReplayBuffer(storage=...) with it)."
            )
        return owners[0]

    def extend_frames(self, batch: TensorDictBase, keep: torch.Tensor) -> int:
        """Store the frames of a collected batch where ``keep`` is True; returns how many.

        Args:
            batch (TensorDictBase): a whole collected batch, ``[workers, steps]`` (a batched env)
                or ``[steps]`` (one env), every frame in time order, valid or not, with the state,
                next state, action and re-timer keys. Each worker's frames continue those of the
                previous call (or start new episodes).
            keep (bool tensor): the frames to store, of ``batch``'s shape; they must be valid for
                every rebuilt stream (e.g. ``("lazy", "valid")``, and finite).

        Rows are stored in the order ``batch.reshape(-1)[keep.reshape(-1)]`` (worker-major), through
        the attached replay buffer's writer (so its sampler sees them), exactly as
        ``rb.extend(batch.reshape(-1)[keep.reshape(-1)].select(*buffer_keys))`` would.
        """
        buffer = self.buffer
        rows = self.frame_rows(batch, keep)
        if rows is None:
            return 0
        buffer.extend(rows)
        return rows.shape[0]

    def frame_rows(self, batch: TensorDictBase, keep: torch.Tensor) -> TensorDictBase | None:
        """Write every frame of ``batch`` into the history and return the rows of the kept ones
        (their stored keys and their place in the history), for the caller to extend the buffer
        with; ``None`` if none is kept. :meth:`extend_frames` is this plus that ``extend``: a
        replay buffer with its own ``extend`` (``DelayReplayBuffer``) calls this instead.
        """
        if not isinstance(batch, TensorDictBase):
            raise ValueError(f"batch must be a TensorDict, got batch={type(batch).__name__}.")
        if batch.ndim not in (1, 2):
            raise ValueError(f"batch must be [workers, steps] or [steps], got batch.shape={tuple(batch.shape)}.")
        if not isinstance(keep, torch.Tensor) or keep.dtype != torch.bool or keep.shape != batch.shape:
            what = (
                f"a {keep.dtype} tensor of shape {tuple(keep.shape)}" if isinstance(keep, torch.Tensor) else repr(keep)
            )
            raise ValueError(f"keep must be a bool tensor of batch's shape {tuple(batch.shape)}, got keep={what}.")
        frames = batch if batch.ndim == 2 else batch.unsqueeze(0)
        keep = keep.reshape(frames.shape).cpu()
        w, t = frames.shape
        obs = self._frame_key(frames, self.state_key, w, t)
        nxt = self._frame_key(frames, ("next", self.state_key), w, t)
        act = self._frame_key(frames, self.action_key, w, t)
        done = None
        if self.done_key is not None and self.done_key in frames.keys(True, True):
            done = frames.get(self.done_key).reshape(w, t, -1).any(-1).cpu()
        if self.history is None:
            self._start(frames, w, obs, act)
        elif (
            w != self.history.workers
            or obs.shape[-1] != self.history.obs.shape[1]
            or act.shape[-1] != self.history.act.shape[1]
        ):
            raise ValueError(
                f"batch: shape {tuple(batch.shape)} with states of {obs.shape[-1]} and actions of {act.shape[-1]} "
                f"values; this storage holds {self.history.workers} workers, states of {self.history.obs.shape[1]} "
                f"and actions of {self.history.act.shape[1]} values."
            )
        h = self.history
        plan = h.plan(obs, nxt, done, keep)
        flat_keep = keep.reshape(-1)
        count = int(flat_keep.sum())
        worker = torch.arange(w).repeat_interleave(t)[flat_keep]
        pos = plan["pos"].reshape(-1)[flat_keep]
        hidden = {HIDDEN: pos * w + worker}
        if self._ages:
            cols = [plan["n"].reshape(-1)[flat_keep].clamp_max(self.back)]
            for s in self._ages:
                cols.append(self._frame_key(frames, (s.prefix, "age"), w, t).reshape(-1)[flat_keep])
                cols.append(self._frame_key(frames, ("next", s.prefix, "age"), w, t).reshape(-1)[flat_keep])
            hidden[HIDDEN_AGES] = torch.stack(cols, -1).to(torch.int16)
        flat = frames.reshape(-1)
        # keep every position a stored or new row needs: grow the rings first if needed
        need = self._need_from(pos, hidden[HIDDEN_AGES].long() if self._ages else None)
        oldest = h.oldest()
        if count and bool((need < oldest[worker]).any()):
            bad = int((need < oldest[worker]).nonzero()[0])
            place = int(flat_keep.nonzero()[bad])
            raise ValueError(
                f"keep: the kept frame at worker {place // t}, step {place % t} of the batch needs the state "
                f"{int(plan['pos'].reshape(-1)[place] - need[bad])} steps before it, which this storage never saw "
                "(keep only frames whose re-timed state is valid, and give extend_frames every collected batch)."
            )
        new_from = torch.full((w,), NO_BOUND, dtype=torch.int64).scatter_reduce(0, worker.long(), need, "amin")
        live = self._live_from
        if live is None or bool((plan["end"] - torch.minimum(live, new_from) > h.size).any()):
            live = self._live_from_rows(w)  # the cached bound may be stale (rows overwritten since)
        self._live_from = torch.minimum(live, new_from)
        h.reserve(self._live_from, plan["end"])
        h.write(plan, obs, nxt, act)
        if not count:
            return None
        kept = flat.select(*self.buffer_keys)[flat_keep]  # only the keys a row holds or is checked on
        rows = kept.select(*self.stored_keys)
        rows.update(hidden)
        if self.check:
            self._verify(rows, kept, flat_keep, t)
        return rows

    def _frame_key(self, frames, key, w, t) -> torch.Tensor:
        value = frames.get(key, None)
        if value is None:
            raise KeyError(f"batch: no {key!r}; extend_frames needs every frame's {key!r} to rebuild its rows.")
        return value.reshape(w, t, -1).cpu()

    def _start(self, frames, w, obs, act) -> None:
        """First batch: allocate the history and record the rebuilt keys' dtypes and shapes."""
        for key in self.rebuilt_keys:
            value = frames.get(key, None)
            if value is None:
                raise KeyError(f"batch: no {key!r} (a buffer key); the batch must hold every buffer key.")
            self._specs[key] = (value.dtype, tuple(value.shape[2:]))
        size = -(-self.max_size // w) + self.back + 2
        self.history = FrameHistory(size, self.back)
        self.history.allocate(w, obs.shape[-1], obs.dtype, act.shape[-1], act.dtype)

    def _unpack(self, rows):
        """A row's worker and position, and (streams with an age) its episode step and ages."""
        code = rows.get(HIDDEN)
        w = self.history.workers
        worker, pos = code.remainder(w), code.div(w, rounding_mode="floor")
        ages = rows.get(HIDDEN_AGES).long() if self._ages else None
        return worker, pos, ages

    def _need_from(self, pos, ages) -> torch.Tensor:
        """The oldest position each row reads (its rebuilt vectors reach ``back`` steps, or to the episode's start)."""
        return pos - ages[:, 0] if ages is not None else pos - self.back

    def _live_from_rows(self, w: int) -> torch.Tensor:
        n = len(self)
        out = torch.full((w,), NO_BOUND, dtype=torch.int64)
        if not n:
            return out
        worker, pos, ages = self._unpack(self._storage[:n].select(*self._hidden_keys()))
        return out.scatter_reduce(0, worker, self._need_from(pos, ages), "amin")

    def _hidden_keys(self) -> list:
        return [HIDDEN, HIDDEN_AGES] if self._ages else [HIDDEN]

    def _verify(self, rows, kept, flat_keep, t) -> None:
        rebuilt = self._rebuild(rows.clone(False))  # fresh containers: rows is stored as it is
        for key in self.rebuilt_keys:
            a, b = rebuilt.get(key), kept.get(key).cpu()
            same = (
                a.dtype == b.dtype
                and a.shape == b.shape
                and bit_equal(a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1))
            )
            if not (same if isinstance(same, bool) else bool(same.all())):
                bad = 0 if isinstance(same, bool) else int((~same).nonzero()[0])
                place = int(flat_keep.nonzero()[bad])
                raise RuntimeError(
                    f"HistoryStorage: the rebuilt {key!r} of the kept frame at worker {place // t}, step {place % t} "
                    f"differs from the batch's ({b[bad].reshape(-1)[:8].tolist()} ... vs rebuilt "
                    f"{a[bad].reshape(-1)[:8].tolist()} ...): the frames are not what this storage's layout "
                    f"(state {self.state_key!r}, action {self.action_key!r}, streams {list(self.streams)}) assumes, "
                    "or keep holds frames that are not valid. Store this key as it is (leave it out of the streams)."
                )

    # -- reading ------------------------------------------------------------------------------
    def get(self, index):
        if (
            isinstance(index, torch.Tensor)
            and index.ndim == 1
            and index.numel()
            and index.dtype in (torch.int64, torch.int32)
        ):
            # a sampler's indices: index the rows directly (LazyTensorStorage.get slices the stored
            # part first, a quarter of a sample's time); out of range: TorchRL's path and error
            lo, hi = torch.aminmax(index)
            if int(lo) >= 0 and int(hi) < len(self):
                return self._rebuild(self._storage[index])
        rows = super().get(index)
        if rows.ndim == 0:
            return self._rebuild(rows.unsqueeze(0))[0]
        if rows.ndim == 1:
            return self._rebuild(rows)
        shape = rows.shape
        return self._rebuild(rows.reshape(-1)).reshape(shape)

    def _rebuild(self, rows: TensorDictBase) -> TensorDictBase:
        """The rows with their rebuilt keys (``rows``' own nested containers get them: pass a fresh one)."""
        worker, pos, packed = self._unpack(rows)
        out = rows.exclude(*self._hidden_keys())
        b = rows.shape[0]
        h = self.history
        n = packed[:, 0] if self._ages else None
        need = self._need_from(pos, packed)
        if bool((need < h.oldest().index_select(0, worker)).any()):
            h.check(worker, need, "a stored row ")  # raises, naming the missing position
        ages = {s.prefix: (packed[:, 1 + 2 * i], packed[:, 2 + 2 * i]) for i, s in enumerate(self._ages)}
        # every slot is counted from the window's start (position p - back): the ``back + 2``
        # entries from there are adjacent (the ring's repeated slots), so that s_p, s_{p+1} and the
        # lazy streams' (s_{p-o}, s_{p-o+1}) are gathered as pairs of one index_select, and the
        # actions a_{p-back} ... a_p as one row
        start = worker * (h.size + h.margin) + (pos - self.back).remainder(h.size)
        lazy = self._lazy
        pairs = h.rows(h.obs, (start + self._pair_offsets).view(-1), 2).view(1 + len(lazy), b, 2, -1)
        states = pairs[0]
        window = h.rows(h.act, start, self.back + 1)
        if self._ages:  # each stream's two used states, at offsets given by its ages
            base, size = worker * (h.size + h.margin), h.size
            slots = torch.cat(
                [base + (pos + o).remainder(size) for s in self._ages for o in s.state_offsets(*ages[s.prefix])]
            )
            single = h.obs.index_select(0, slots).view(len(self._ages), 2, b, -1)
        values = dict(zip((self.state_key, self._next_state_key), states.unbind(1)))
        values[self.action_key] = window[:, -1]
        for i, s in enumerate(lazy):
            p, pair = s.prefix, pairs[1 + i]
            values[(p, "observation")], values[("next", p, "observation")] = pair.unbind(1)
            if (p, "augmented") in self._wanted or ("next", p, "augmented") in self._wanted:
                values[(p, "augmented")], values[("next", p, "augmented")] = s.lazy_augmented(
                    pair, window, self.back
                ).unbind(1)
        for i, s in enumerate(self._ages):
            p = s.prefix
            age, next_age = ages[p]
            used_now, used_next = single[i, 0], single[i, 1]
            values[(p, "observation")], values[("next", p, "observation")] = used_now, used_next
            values[(p, "augmented")] = lambda s=s, u=used_now, a=age: s.augmented(u, window, self.back, a, n)
            values[("next", p, "augmented")] = lambda s=s, u=used_next, a=next_age: s.augmented(
                u, window, self.back, a, n, nxt=True
            )
            values[(p, "age")], values[("next", p, "age")] = age, next_age
        for s in self.streams:
            values[(s.prefix, "valid")] = values[("next", s.prefix, "valid")] = lambda: torch.ones(b, dtype=torch.bool)
        for key in self.rebuilt_keys:
            value = values[key]
            value = value() if callable(value) else value
            dtype, shape = self._specs[key]
            if value.dtype != dtype:
                value = value.to(dtype)
            if value.shape[1:] != shape:
                value = value.reshape(b, *shape)
            out.set(key, value)
        return out

    # -- bookkeeping --------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes held: the rows (allocated for the whole capacity) and the history rings."""
        total = 0
        if self.initialized:
            total += sum(v.numel() * v.element_size() for v in self._storage.values(True, True))
        if self.history is not None:
            total += sum(x.numel() * x.element_size() for x in (self.history.obs, self.history.act))
        return total

    def _empty(self):
        super()._empty()
        self.history = None
        self._live_from = None
        self._specs = {}

    def _layout(self) -> list:
        return [repr(self.buffer_keys), repr(self.state_key), repr(self.action_key), repr(self.streams)]

    def history_state_dict(self) -> dict:
        """The history the stored rows (and the trajectories still open) need, for a checkpoint.

        Plain tensors, ints, strings and lists (loads with ``torch.load(weights_only=True)``);
        :func:`~lazy_torchrl.trainers.checkpoint.buffer_state_dict` adds it to the stored rows.
        """
        if self.history is None:
            return {"layout": self._layout(), "history": None}
        h = self.history
        keep_from = torch.minimum(self._live_from_rows(h.workers), h.end - 1 - self.back)
        return {
            "layout": self._layout(),
            "history": h.state_dict(keep_from),
            "specs": [[k, str(d).removeprefix("torch."), list(s)] for k, (d, s) in self._specs.items()],
        }

    def load_history_state_dict(self, state: dict) -> None:
        """Restore :meth:`history_state_dict` (after the rows: see ``load_buffer_state_dict``)."""
        if state.get("layout") != self._layout():
            raise ValueError(
                f"state: the saved HistoryStorage layout {state.get('layout')} differs from this one's "
                f"{self._layout()} (same buffer keys, state, action and streams are needed)."
            )
        self._live_from = None
        if state["history"] is None:
            self.history = None
            return
        self._specs = {
            unravel_key(k if isinstance(k, str) else tuple(k)): (getattr(torch, d), tuple(s))
            for k, d, s in state["specs"]
        }
        self.history = FrameHistory(1, self.back)
        self.history.load_state_dict(state["history"])

    def state_dict(self) -> dict:
        """TorchRL's storage state (every row of the capacity) with the history under ``"history"``."""
        return {**super().state_dict(), "history": self.history_state_dict()}

    def load_state_dict(self, state_dict) -> None:
        state_dict = dict(state_dict)
        history = state_dict.pop("history", None)
        if history is None:
            raise ValueError("state_dict: no 'history'; it was not saved from a HistoryStorage.")
        super().load_state_dict(state_dict)
        self.load_history_state_dict(history)

    def dumps(self, path):
        raise NotImplementedError(
            "HistoryStorage: save it with lazy_torchrl.trainers.checkpoint.buffer_state_dict (the stored rows and "
            "the history they need); TorchRL's dumps would lose the history."
        )

    loads = dumps

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_size={self.max_size}, len={len(self)}, state_key={self.state_key!r}, "
            f"action_key={self.action_key!r}, streams={list(self.streams)}, stored_keys={self.stored_keys})"
        )
