"""``FrameHistory``: every worker's states and actions, each stored once, in a growing ring.

A re-timed vector such as ``x_t = [s_{t-o}, a_{t-o}, ..., a_{t-1}]`` is a constant shift of the
states and actions of the frames before ``t``. :class:`FrameHistory` keeps those states and
actions, one *entry* per frame (its ``state`` and ``action``), per worker in time order, so that
a stored frame only needs its *position* ``p`` (an absolute entry count of its worker): its state
is entry ``p``, its next state entry ``p + 1``, the state ``k`` steps back entry ``p - k``.

Within an episode the next frame's state is the current frame's next state, so entry ``p + 1``
is the next frame. Where it is not (an episode ends, the collector was reset, or the batch ends),
a *break entry* holding the next state (and a zero action) follows the frame, so that ``p + 1``
always holds the next state. A break entry at the end of a batch is the worker's *tail*: if the
next batch continues the trajectory (its first state equals the tail's, bit for bit) that frame
overwrites the tail (same state) instead of starting a new *segment*. Each frame also gets its
index ``n`` within its segment (the episode's step count, as the re-timers count it).

Segments that end inside a batch without any frame to keep are never written (an episode shorter
than the delay holds no usable frame, and nothing can refer to it later).

The ring of a worker holds its last ``size`` entries; :meth:`FrameHistory.reserve` grows it (all
workers together, keeping every entry) before entries still needed would be overwritten, and
:meth:`FrameHistory.check` raises ``RuntimeError`` for a position no longer held. Each ring is
followed by a copy of its first ``back + 1`` slots, so that the ``back + 1`` entries from any
position are adjacent in memory and :meth:`FrameHistory.windows` gathers them as one row each.
"""

from __future__ import annotations

import torch

__all__ = ["FrameHistory", "bit_equal"]

#: "no bound" for a worker that needs nothing kept
NO_BOUND = torch.iinfo(torch.int64).max


def bit_equal(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise bit-for-bit equality of two ``[..., d]`` tensors of one dtype (NaN equals itself, -0.0 is not 0.0).

    Examples:
        >>> import torch
        >>> from lazy_torchrl.data.history import bit_equal
        >>> nan = float("nan")
        >>> bit_equal(torch.tensor([[nan, 1.0], [0.0, 1.0]]), torch.tensor([[nan, 1.0], [-0.0, 1.0]]))
        tensor([ True, False])
    """
    a, b = a.contiguous(), b.contiguous()
    if a.dtype.is_floating_point or a.dtype.is_complex:
        a, b = a.view(torch.uint8), b.view(torch.uint8)
    return (a == b).all(-1)


class FrameHistory:
    """Per-worker rings of states and actions, written a collected batch at a time.

    Allocated by :meth:`allocate`. Positions are absolute (``int64``, counted from 0 per worker);
    entry ``p`` of worker ``w`` lives at slot ``w * (size + margin) + p % size``, and slots
    ``size ... size + margin - 1`` of each worker repeat its first ``margin = back + 2`` slots.

    Args:
        size (int): the initial ring length per worker (it grows when needed).
        back (int): how many entries before a kept frame its rebuilt vectors may read (the number
            of action slots of the widest re-timed stream).

    Examples:
        >>> import torch
        >>> from lazy_torchrl.data.history import FrameHistory
        >>> h = FrameHistory(size=8, back=1)
        >>> h.allocate(1, 1, torch.float32, 1, torch.float32)       # 1 worker, states and actions of 1 value
        >>> obs = torch.tensor([[[0.0], [1.0], [0.0]]])            # 1 worker, 3 frames: s_0, s_1, s_0 (a reset)
        >>> nxt = torch.tensor([[[1.0], [2.0], [1.0]]])
        >>> done = torch.tensor([[False, True, False]])
        >>> plan = h.plan(obs, nxt, done, keep=torch.tensor([[False, True, True]]))
        >>> plan["pos"].tolist(), plan["n"].tolist()                # s_2 (break entry) at 2, new segment at 3
        ([[0, 1, 3]], [[0, 1, 0]])
        >>> h.write(plan, obs, nxt, torch.zeros(1, 3, 1))
        >>> h.states(torch.tensor([0]), torch.tensor([2])).tolist()  # the terminal state s_2
        [[2.0]]
    """

    def __init__(self, size: int, back: int):
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"size must be a positive int, got size={size!r}.")
        if isinstance(back, bool) or not isinstance(back, int) or back < 0:
            raise ValueError(f"back must be a non-negative int, got back={back!r}.")
        self.back = back
        self.margin = back + 2  # the repeated slots after each ring
        self.size = max(size, self.margin)
        self.obs = None  # [W * (size + margin), d]
        self.act = None  # [W * (size + margin), a]
        self.end = None  # [W]: the next position to write (entries 0 .. end - 1 were written)
        self.has_tail = None  # [W]: the last entry is a tail a continuing frame may overwrite
        self.tail_n = None  # [W]: the segment index of the tail's state
        self.floor = None  # [W]: no position below it was ever written (or restored)

    @property
    def workers(self) -> int:
        return 0 if self.end is None else self.end.shape[0]

    @property
    def initialized(self) -> bool:
        return self.obs is not None

    def allocate(self, workers: int, state_dim: int, state_dtype, action_dim: int, action_dtype) -> None:
        rows = workers * (self.size + self.margin)
        self.obs = torch.zeros(rows, state_dim, dtype=state_dtype)
        self.act = torch.zeros(rows, action_dim, dtype=action_dtype)
        self.end = torch.zeros(workers, dtype=torch.int64)
        self.has_tail = torch.zeros(workers, dtype=torch.bool)
        self.tail_n = torch.zeros(workers, dtype=torch.int64)
        self.floor = torch.zeros(workers, dtype=torch.int64)

    def oldest(self) -> torch.Tensor:
        """``[W]``: the oldest position still held by each worker's ring."""
        return torch.maximum(self.end - self.size, self.floor)

    def slot(self, worker: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        return worker * (self.size + self.margin) + pos.remainder(self.size)

    def states(self, worker: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """The states at positions ``pos`` (any shape) of ``worker`` (broadcast), ``[*pos.shape, d]``."""
        return self.obs[self.slot(worker, pos)]

    def actions(self, worker: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        return self.act[self.slot(worker, pos)]

    @staticmethod
    def rows(ring: torch.Tensor, slot: torch.Tensor, length: int) -> torch.Tensor:
        """``[B, length, .]``: the ``length`` adjacent slots of ``ring`` from each of ``slot`` (``[B]``), one row each."""
        width = ring.shape[1]
        view = ring.as_strided((ring.shape[0] - length + 1, length * width), (width, 1))
        return view.index_select(0, slot).view(slot.shape[0], length, width)

    def windows(self, worker: torch.Tensor, start: torch.Tensor, length: int, actions: bool = True) -> torch.Tensor:
        """``[B, length, .]``: the actions (or states) at positions ``start ... start + length - 1``.

        ``worker`` and ``start`` are ``[B]``; ``length`` is at most ``back + 2``.
        """
        if length > self.margin:
            raise ValueError(f"length must be at most back + 2 = {self.margin}, got length={length}.")
        return self.rows(self.act if actions else self.obs, self.slot(worker, start), length)

    def _put(self, ring: torch.Tensor, worker: torch.Tensor, pos: torch.Tensor, values) -> None:
        """Write entries (and their repeats after the ring)."""
        slot = self.slot(worker, pos)
        ring[slot] = values
        low = pos.remainder(self.size) < self.margin
        if bool(low.any()):
            ring[slot[low] + self.size] = (
                values if not isinstance(values, torch.Tensor) or values.ndim == 0 else values[low]
            )

    def _repeat(self) -> None:
        """Refresh the repeated slots after every ring from its first slots."""
        for ring in (self.obs, self.act):
            view = ring.view(-1, self.size + self.margin, ring.shape[1])
            m = min(self.margin, self.size)
            view[:, self.size : self.size + m] = view[:, :m]

    # -- writing a batch ----------------------------------------------------------------------
    def plan(self, obs: torch.Tensor, nxt: torch.Tensor, done: torch.Tensor | None, keep: torch.Tensor) -> dict:
        """Positions of a batch's frames (``[W, T]`` each; states ``[W, T, d]``), before writing them.

        Returns a dict: ``pos`` and ``n`` (position and segment index of every frame), ``alive``
        (frames written), ``brk`` (frames followed by a break entry), ``start`` and ``end``
        (``[W]``: the first position written, the next position after the batch), ``tail_n``.
        """
        w, t = obs.shape[:2]
        if not self.initialized:
            raise RuntimeError("FrameHistory.plan before allocate")
        if w != self.workers:
            raise ValueError(f"batch: {w} workers, the history holds {self.workers}")
        # a frame is followed by a break unless the next frame continues it (bitwise)
        brk = torch.ones(w, t, dtype=torch.bool)
        if t > 1:
            brk[:, :-1] = ~bit_equal(obs[:, 1:], nxt[:, :-1])
            if done is not None:
                brk[:, :-1] |= done[:, :-1]
        last = self.end - 1
        tail = self.states(torch.arange(w), last.clamp_min(0))
        cont = self.has_tail & bit_equal(obs[:, 0], tail)  # the batch continues the tail's segment
        # segments: frame k starts one if k == 0 or frame k - 1 is followed by a break
        starts = torch.ones(w, t, dtype=torch.bool)
        starts[:, 1:] = brk[:, :-1]
        seg = starts.long().cumsum(1) - 1
        steps = torch.arange(t).expand(w, t)
        first = torch.where(starts, steps, torch.zeros((), dtype=torch.int64)).cummax(1).values
        n = steps - first + torch.where(cont, self.tail_n, 0)[:, None] * (seg == 0)
        # a segment is written unless it ends inside the batch (closed) with nothing to keep
        nseg = int(seg.max()) + 1 if t else 0
        kept = torch.zeros(w, nseg, dtype=torch.bool).scatter_reduce(1, seg, keep, "amax")
        closed = torch.ones(w, nseg, dtype=torch.bool)  # every segment but a worker's last ends in the batch
        closed_last = torch.zeros(w, dtype=torch.bool) if done is None else done[:, -1]
        last_seg = seg[:, -1]
        closed.scatter_(1, last_seg[:, None], closed_last[:, None])
        protected = torch.zeros(w, nseg, dtype=torch.bool)
        protected[:, 0] = cont
        alive_seg = kept | ~closed | protected
        alive = alive_seg.gather(1, seg)
        inc = alive.long() * (1 + brk.long())  # entries a frame writes: itself and its break entry
        start = self.end - cont.long()
        pos = start[:, None] + inc.cumsum(1) - inc
        return dict(
            pos=pos,
            n=n,
            alive=alive,
            brk=brk & alive,
            start=start,
            end=start + inc.sum(1),
            tail_n=n[:, -1] + 1,
            has_tail=~closed_last & alive[:, -1],
        )

    def reserve(self, need_from: torch.Tensor, end: torch.Tensor) -> bool:
        """Grow the rings so that positions ``need_from[w] .. end[w] - 1`` all fit; True if grown.

        ``need_from`` holds :data:`NO_BOUND` for workers that need nothing kept. Growth keeps every
        entry held now, and leaves an eighth more room than needed.
        """
        span = torch.where(need_from == NO_BOUND, torch.zeros((), dtype=torch.int64), end - need_from)
        need = int(span.max()) if span.numel() else 0
        if need <= self.size:
            return False
        self._resize(need + need // 8 + 1)
        return True

    def _resize(self, size: int) -> None:
        w = self.workers
        old = self.size
        held = torch.arange(old)  # the last `old` positions of each worker (some never written)
        pos = torch.maximum(self.end[:, None] - old + held, self.floor[:, None])  # [W, old]
        worker = torch.arange(w)[:, None]
        src = self.slot(worker, pos)
        dst = worker * (size + self.margin) + pos.remainder(size)
        obs = torch.zeros(w * (size + self.margin), self.obs.shape[1], dtype=self.obs.dtype)
        act = torch.zeros(w * (size + self.margin), self.act.shape[1], dtype=self.act.dtype)
        obs[dst.reshape(-1)] = self.obs[src.reshape(-1)]
        act[dst.reshape(-1)] = self.act[src.reshape(-1)]
        self.obs, self.act, self.size = obs, act, size
        self._repeat()

    def write(self, plan: dict, obs: torch.Tensor, nxt: torch.Tensor, act: torch.Tensor) -> None:
        """Write a planned batch (the rings must already be large enough: :meth:`reserve`)."""
        w = obs.shape[0]
        worker = torch.arange(w)[:, None].expand(plan["pos"].shape)
        end = plan["end"][:, None]
        # only the last `size` entries of the batch: earlier ones would collide in the ring
        frames = plan["alive"] & (plan["pos"] >= end - self.size)
        breaks = plan["brk"] & (plan["pos"] + 1 >= end - self.size)
        wf, pf = worker[frames], plan["pos"][frames]
        self._put(self.obs, wf, pf, obs[frames].to(self.obs.dtype))
        self._put(self.act, wf, pf, act[frames].to(self.act.dtype))
        wb, pb = worker[breaks], plan["pos"][breaks] + 1
        self._put(self.obs, wb, pb, nxt[breaks].to(self.obs.dtype))
        self._put(self.act, wb, pb, 0)
        self.end = plan["end"].clone()
        self.tail_n = plan["tail_n"].clone()
        self.has_tail = plan["has_tail"].clone()

    def check(self, worker: torch.Tensor, lo: torch.Tensor, what: str = "") -> None:
        """Raise ``RuntimeError`` unless every position ``lo`` (of ``worker``) is still held."""
        if lo.numel() and bool((lo < self.oldest()[worker]).any()):
            bad = int((lo < self.oldest()[worker]).nonzero()[0])
            raise RuntimeError(
                f"FrameHistory: {what}needs the state at position {int(lo[bad])} of worker {int(worker[bad])}, "
                f"which the history no longer holds (it holds positions {int(self.oldest()[worker[bad]])} to "
                f"{int(self.end[worker[bad]]) - 1}); a stored row refers to states that were never given to "
                "extend_frames (frames kept before their re-timed state was valid, or a batch left out)."
            )

    # -- checkpoints --------------------------------------------------------------------------
    def state_dict(self, keep_from: torch.Tensor) -> dict:
        """The entries from ``keep_from[w]`` on (clamped to those held), and the cursors."""
        lo = torch.maximum(torch.minimum(keep_from, self.end), self.oldest())
        lengths = self.end - lo
        worker = torch.repeat_interleave(torch.arange(self.workers), lengths)
        pos = torch.cat([torch.arange(int(a), int(b)) for a, b in zip(lo, self.end)]) if self.workers else lo
        slot = self.slot(worker, pos)
        return {
            "size": self.size,
            "back": self.back,
            "from": lo.clone(),
            "end": self.end.clone(),
            "has_tail": self.has_tail.clone(),
            "tail_n": self.tail_n.clone(),
            "obs": self.obs[slot].clone(),
            "act": self.act[slot].clone(),
        }

    def load_state_dict(self, state: dict) -> None:
        lo, end = state["from"], state["end"]
        w = end.shape[0]
        need = int((end - lo).max()) if w else 0
        self.size = max(int(state["size"]), need, self.margin)
        self.allocate(w, state["obs"].shape[1], state["obs"].dtype, state["act"].shape[1], state["act"].dtype)
        self.end = end.clone()
        self.has_tail = state["has_tail"].clone()
        self.tail_n = state["tail_n"].clone()
        self.floor = lo.clone()
        worker = torch.repeat_interleave(torch.arange(w), end - lo)
        pos = torch.cat([torch.arange(int(a), int(b)) for a, b in zip(lo, end)]) if w else lo
        slot = self.slot(worker, pos)
        self.obs[slot] = state["obs"]
        self.act[slot] = state["act"]
        self._repeat()
