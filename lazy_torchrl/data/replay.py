"""``DelayReplayBuffer``: a TorchRL replay buffer that stores what a delayed agent learns from.

A collection batch of the delayed env holds frames the agent cannot learn from: those before the
first usable re-timed state (``valid`` False; they act with no-ops), and keys the loss never
reads. :class:`DelayReplayBuffer` is a ``TensorDictReplayBuffer`` whose :meth:`~DelayReplayBuffer.extend`
takes the *whole* collected batch, as TorchRL's collectors hand it over
(``Collector(replay_buffer=...)`` calls ``extend`` itself; the trainer calls it with an
asynchronous collector's batches), and stores only the valid frames' loss keys. On the way it
derives the agent's extra keys (``prepare``), writes each frame's episode id (:data:`EPISODE_KEY`, for window samplers), and
checks that every stored value is finite. It counts what it saw (:attr:`~DelayReplayBuffer.counts`:
collected frames, stored frames, dropped non-finite frames, frames the acting policy flagged for a
non-finite state), which is what the trainer's update
schedule, warm-up and checkpoints read; :attr:`~DelayReplayBuffer.write_count` is the number of
*collected* frames, so a collector's ``init_random_frames`` counts env frames, as without a buffer.

With a :class:`~lazy_torchrl.data.HistoryStorage` (``make_replay_buffer(..., env=...)``, the
recipes' default ``optim.buffer_storage=history``) each state and action is stored once and the
re-timed vectors (``("lazy", "augmented")`` and its ``next`` copy, the other streams') are
rebuilt when a batch is sampled, bit for bit; the buffer hands it the whole batch and the mask of
frames to keep and extends itself with the rows it returns (:meth:`HistoryStorage.frame_rows`).

Why a subclass and not a replay-buffer transform: the filtering changes the number of rows (a
transform's ``inv`` must keep the batch shape), and the episode ids and counters are state that
a checkpoint must save and restore with the rows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.envs import EnvBase

from ..objectives.nonfinite import NONFINITE_STATE, NonFiniteError, check_on_nonfinite

__all__ = ["EPISODE_KEY", "DelayReplayBuffer", "StoreCounts", "make_replay_buffer"]

#: a per-frame episode id the buffer writes when its keys list it: unique over workers, episodes
#: and checkpoint segments, and the same in a resumed run, so that a window sampler over it
#: samples sub-trajectories that never cross episodes
EPISODE_KEY = ("collector", "episode")


@dataclass
class StoreCounts:
    """What a :class:`DelayReplayBuffer` has seen: saved in checkpoints with its rows.

    Args:
        frames (int): collected frames handed to ``extend`` (valid or not).
        stored (int): frames stored (valid, finite).
        nonfinite_frames (int): valid frames dropped for a NaN or inf (``on_nonfinite="skip"``).
        episodes (list of int): per worker, the episodes begun (for :data:`EPISODE_KEY`).
        nonfinite_states (int): collected frames whose acting policy got a non-finite state and
            acted with the no-op (flagged :data:`~lazy_torchrl.objectives.NONFINITE_STATE`).
        held_steps (int): collected frames whose re-timer held (or predicted) a state that had not
            arrived: ``(prefix, "missing")`` and ``(prefix, "valid")`` both set
            (``LazyRetiming(on_missing="hold"|"predict")``, the default under ``o_max="auto"``).

    Examples:
        >>> from lazy_torchrl.data import StoreCounts
        >>> StoreCounts(frames=10, stored=7).state()["stored"]
        7
    """

    frames: int = 0
    stored: int = 0
    nonfinite_frames: int = 0
    episodes: list = field(default_factory=list)
    nonfinite_states: int = 0
    held_steps: int = 0

    def state(self) -> dict:
        return {
            "frames": self.frames,
            "stored": self.stored,
            "nonfinite_frames": self.nonfinite_frames,
            "episodes": list(self.episodes),
            "nonfinite_states": self.nonfinite_states,
            "held_steps": self.held_steps,
        }


class DelayReplayBuffer(TensorDictReplayBuffer):
    """Stores the valid frames of collected batches, only the loss's keys, checked finite.

    Args:
        keys (sequence of nested keys): what to store of each frame (the loss's ``in_keys``);
            with :data:`EPISODE_KEY` among them the buffer writes each frame's episode id.
        storage (Storage): the rows' storage, e.g. ``LazyTensorStorage(capacity)``.

    Keyword Args:
        valid_key (nested key or None): the re-timer's ``valid`` flag; frames where it is False
            are not stored. ``None`` for an undelayed env (every frame is stored).
        prepare (callable, optional): applied to every collected batch before it is stored, to
            derive keys the loss reads (the normal SAC agent's reward). Defaults to none.
        on_nonfinite (str): a frame to store holding a NaN or inf (any stored floating entry):
            ``"error"`` (default) raises :class:`~lazy_torchrl.objectives.NonFiniteError` naming
            the frame and key before anything of the batch is stored; ``"skip"`` drops those
            frames and counts them (``counts.nonfinite_frames``); ``"ignore"`` does not check.
            A frame the acting policy flagged (:data:`~lazy_torchrl.objectives.NONFINITE_STATE`:
            it got a non-finite state and acted with the no-op) is counted
            (``counts.nonfinite_states``), and with ``"error"`` it is an error too.
        sampler (Sampler, optional): Defaults to uniform sampling of stored frames.
        batch_size (int, optional): rows per :meth:`sample`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from lazy_torchrl.data import DelayReplayBuffer
        >>> rb = DelayReplayBuffer(["x"], LazyTensorStorage(100), valid_key="valid", batch_size=2)
        >>> batch = TensorDict({"x": torch.arange(4.0), "valid": torch.tensor([False, True, True, True]),
        ...                     "junk": torch.zeros(4)}, [4])
        >>> _ = rb.extend(batch)
        >>> len(rb), rb.counts.frames, rb.write_count, sorted(rb.sample().keys())
        (3, 4, 4, ['index', 'x'])
    """

    def __init__(
        self,
        keys: Sequence,
        storage,
        *,
        valid_key=("lazy", "valid"),
        prepare: Callable | None = None,
        on_nonfinite: str = "error",
        sampler: Sampler | None = None,
        batch_size: int | None = None,
    ):
        super().__init__(storage=storage, sampler=sampler, batch_size=batch_size)
        self.keys = list(keys)
        self.valid_key = valid_key
        self.prepare = prepare
        self.on_nonfinite = check_on_nonfinite(on_nonfinite)
        self.counts = StoreCounts()
        self._episode_ids = EPISODE_KEY in [unravel_key(k) for k in self.keys]
        self._frames_storage = callable(getattr(storage, "frame_rows", None))  # HistoryStorage: whole batches

    @property
    def write_count(self) -> int:
        """Collected frames handed to :meth:`extend` (a collector's ``init_random_frames`` counts these)."""
        return self.counts.frames

    def extend(self, batch: TensorDictBase, *args, **kwargs) -> torch.Tensor:
        """Store the valid, finite frames of a collected batch (``[workers, steps]`` or ``[steps]``).

        Returns the storage indices written (empty if none).
        """
        if not batch.is_contiguous():  # a collector with a replay buffer hands over a lazy stack
            batch = batch.contiguous()
        if self.prepare is not None:
            batch = self.prepare(batch)
        if self._episode_ids:
            self._label_episodes(batch)
        shape, start = batch.shape, self.counts.frames
        flat = batch.reshape(-1)
        keep = torch.ones(flat.numel(), dtype=torch.bool)
        if self.valid_key is not None:
            keep = flat.get(self.valid_key).reshape(-1).clone()
        index = keep.nonzero().squeeze(-1)  # each kept frame's place in the collected batch, to name it
        check = self.on_nonfinite != "ignore" and index.numel() > 0
        # the kept frames' stored keys: checked, then stored (a history storage builds its own rows)
        rows = flat.select(*self.keys)[index] if check or not self._frames_storage else None
        if check:
            bad = self._nonfinite(rows, index, shape, start)
            if bad is not None:
                keep[index[bad]] = False
                rows = rows[~bad]
        flagged = batch.get(NONFINITE_STATE, None)  # frames the acting policy acted on with the no-op
        if flagged is not None and self.on_nonfinite == "error":
            self._flagged_error(flagged, shape, start)
        if self._frames_storage:  # every frame goes to the history; the kept ones become its rows
            rows = self.storage.frame_rows(batch, keep.reshape(shape))
        written = torch.zeros(0, dtype=torch.long)
        stored = int(keep.sum())
        if stored:
            written = super().extend(rows)
        self.counts.frames += shape.numel()
        self.counts.stored += stored
        if flagged is not None:
            self.counts.nonfinite_states += int(flagged.sum())
        self.counts.held_steps += self._held(batch)
        return written

    def _held(self, batch: TensorDictBase) -> int:
        """The frames of ``batch`` whose re-timer held or predicted a missing state (its ``missing`` and
        ``valid`` flags, beside :attr:`valid_key`); 0 without such a flag."""
        if not isinstance(self.valid_key, tuple) or len(self.valid_key) < 2:
            return 0
        missing = batch.get(self.valid_key[:-1] + ("missing",), None)
        if missing is None:
            return 0
        return int((missing & batch.get(self.valid_key)).sum())

    def _flagged_error(self, flagged: torch.Tensor, shape: torch.Size, start: int) -> None:
        """``on_nonfinite="error"``: a :class:`NonFiniteError` naming the first frame whose acting policy got a
        non-finite state (an asynchronous collector's process flags it and acts with the no-op)."""
        frames = flagged.reshape(-1).nonzero()
        if not frames.numel():
            return
        place = int(frames[0])
        where = f"worker {place // shape[-1]}, step {place % shape[-1]}" if len(shape) > 1 else f"step {place}"
        raise NonFiniteError(
            f"the acting policy got a non-finite state in frame {start + place} ({where} of the collection batch "
            f"that starts at frame {start}) and acted with the no-op there; {frames.numel()} of the batch's frames "
            "are flagged. Nothing of this batch was stored and no checkpoint was written: the last one is kept. "
            "The env produced it; optim.on_nonfinite=skip (on_nonfinite='skip') acts with the no-op on such "
            "frames and counts them."
        )

    def _label_episodes(self, batch: TensorDictBase) -> None:
        """Write :data:`EPISODE_KEY`: ``episode * workers + worker``, counted per worker."""
        done = batch.get(("next", "done")).reshape(*batch.shape, -1).any(-1)
        if done.ndim == 1:  # a single env: one worker
            done = done.unsqueeze(0)
        workers = done.shape[0]
        c = self.counts
        if not c.episodes:
            c.episodes = [0] * workers
        begun = torch.tensor(c.episodes, dtype=torch.int64).unsqueeze(-1)
        # an episode ends at a done frame: the next frame belongs to the next episode
        count = begun + torch.cumsum(done.long(), -1) - done.long()
        ids = count * workers + torch.arange(workers).unsqueeze(-1)
        batch.set(EPISODE_KEY, ids.reshape(batch.shape))
        c.episodes = (begun.squeeze(-1) + done.long().sum(-1)).tolist()

    def new_episodes(self) -> None:
        """Every worker starts a new episode (the envs are reset, e.g. after a checkpoint)."""
        self.counts.episodes = [e + 1 for e in self.counts.episodes]

    def _nonfinite(
        self, batch: TensorDictBase, index: torch.Tensor, shape: torch.Size, start: int
    ) -> torch.Tensor | None:
        """The rows of ``batch`` (the frames to store) holding a NaN or inf in a floating entry, or
        None; with ``on_nonfinite="error"`` a :class:`NonFiniteError` naming the first of them
        instead. ``index``: each row's place in the collected batch of ``shape``, whose first frame
        is the run's ``start``-th."""
        bad, first = None, {}  # first: key -> its first non-finite frame
        for key, value in batch.items(True, True):
            if value.is_floating_point():
                rows = ~value.reshape(batch.shape[0], -1).isfinite().all(-1)
                if rows.any():
                    first[key] = int(rows.nonzero()[0])
                    bad = rows if bad is None else bad | rows
        if bad is None:
            return None
        if self.on_nonfinite == "skip":
            self.counts.nonfinite_frames += int(bad.sum())
            return bad
        row = min(first.values())
        key = next(k for k, r in first.items() if r == row)
        entry = batch.get(key)[row].reshape(-1)
        place = int(index[row])
        where = f"worker {place // shape[-1]}, step {place % shape[-1]}" if len(shape) > 1 else f"step {place}"
        raise NonFiniteError(
            f"non-finite {key!r} = {float(entry[~entry.isfinite()][0])} in frame {start + place} ({where} of the "
            f"collection batch that starts at frame {start}); {int(bad.sum())} of the batch's {batch.shape[0]} frames "
            f"to store hold NaN or inf, in {sorted(map(str, first))}. Nothing of this batch was stored and no "
            "checkpoint was written: the last one is kept. The env produced it; optim.on_nonfinite=skip "
            "(on_nonfinite='skip') drops such frames."
        )

    def checksum(self, chunk: int = 65536) -> float:
        """Sum of every stored float entry (rebuilt ones included): equal for equal buffers (resume
        checks). Read ``chunk`` rows at a time, so that a rebuilding storage never materialises the
        whole buffer."""
        total = torch.zeros((), dtype=torch.float64)
        for i in range(0, len(self), chunk):
            data = self.storage[i : min(i + chunk, len(self))]
            for v in data.values(True, True):
                if v.is_floating_point():
                    total += v.double().sum()
        return float(total)


def make_replay_buffer(
    keys: Sequence,
    capacity: int,
    batch_size: int,
    *,
    valid_key=("lazy", "valid"),
    sampler: Sampler | None = None,
    slice_len: int = 1,
    prepare: Callable | None = None,
    on_nonfinite: str = "error",
    env: EnvBase | None = None,
    storage: str = "history",
) -> DelayReplayBuffer:
    """The replay buffer of a recipe: a :class:`DelayReplayBuffer` over one state-once storage.

    Args:
        keys (sequence of nested keys): the loss's keys (``agent.buffer_keys``).
        capacity (int): stored frames kept (FIFO; paper: 1e6).
        batch_size (int): samples per update; with ``slice_len > 1`` the sample holds
            ``batch_size`` sub-trajectories of ``slice_len`` frames.

    Keyword Args:
        valid_key, prepare, on_nonfinite: see :class:`DelayReplayBuffer`.
        sampler (Sampler, optional): e.g. DC/AC's window sampler. Defaults to uniform frames.
        slice_len (int): frames per sampled sub-trajectory. Defaults to 1.
        env (EnvBase, optional): the delayed env (the eval env will do), whose transforms say what a
            ``"history"`` storage rebuilds; required for it.
        storage (str): ``"history"`` (default): a :class:`~lazy_torchrl.data.HistoryStorage`,
            each state and action stored once, the re-timed vectors rebuilt at sampling (bit for
            bit; HalfCheetah at ``o_max`` 20: 128 instead of 1,270 bytes per frame, see
            ``benchmarks/replay_memory.py``); ``"tensor"``: a ``LazyTensorStorage`` of the rows as
            they are.

    Examples:
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
        >>> rb = make_replay_buffer(["observation", "action", ("lazy", "augmented")], 1000, 256, env=env)
        >>> type(rb.storage).__name__, rb.batch_size, len(rb)
        ('HistoryStorage', 256, 0)
        >>> type(make_replay_buffer(["observation"], 1000, 256, storage="tensor").storage).__name__
        'LazyTensorStorage'
    """
    for name, value in (("capacity", capacity), ("batch_size", batch_size), ("slice_len", slice_len)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {name}={value!r}")
    if storage == "history":
        if env is None:
            raise ValueError("storage='history' rebuilds the re-timed vectors from the env's transforms: pass env=")
        from .storage import HistoryStorage

        store = HistoryStorage.from_env(env, list(keys), capacity)
    elif storage == "tensor":
        store = LazyTensorStorage(capacity)
    else:
        raise ValueError(f"storage must be 'history' or 'tensor', got storage={storage!r}")
    return DelayReplayBuffer(
        keys,
        store,
        valid_key=valid_key,
        prepare=prepare,
        on_nonfinite=on_nonfinite,
        sampler=sampler,
        batch_size=batch_size * slice_len,
    )
