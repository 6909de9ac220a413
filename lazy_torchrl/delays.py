"""Observation-delay distributions.

Every model draws, for each generated state ``s_n``, an integer delay ``o_n`` in
``{0, ..., o_max}``: ``s_n`` arrives at step ``n + o_n``.

* :class:`ConstantDelay` -- the same delay for every state (a constant-delay MDP).
* :class:`UniformDelay` -- the paper's discrete uniform delays on ``{o_min, ..., o_max}``.
* :class:`CategoricalDelay` -- any probability mass function over ``{0, ..., len(probs) - 1}``.
* :class:`TruncatedGeometricDelay` -- geometric tail cut at ``o_max`` (most packets fast, a few late).
* :class:`TraceDelay` -- replays recorded delays: the ``n``-th state of each episode gets ``sequence[n]``.
* :class:`MarkovModulatedDelay` -- bursty delays: a hidden network regime (e.g. good / bad)
  follows a Markov chain and each regime has its own delay pmf, so long delays come in bursts;
  :meth:`MarkovModulatedDelay.fit` estimates one from recorded delays.
* :class:`LossyDelay` -- wraps any model and loses each packet with probability ``p_loss``.

A lost packet (it never arrives) has the delay :data:`LOST` (``-1``), which no arrival step
matches; :meth:`TraceDelay.from_latencies` turns measured latencies (seconds) into step delays.

All models expose ``o_max``, ``pmf()`` and ``sample(shape, generator=None)``; for a lossy model
``pmf()`` gives the probability of arriving with each delay and sums to one minus the loss rate.
Randomness comes from torch's global RNG unless a :class:`torch.Generator` is given, as TorchRL's
random transforms do. Draws take a ``device``: the values are drawn on the generator's device (on
``device`` without one: torch's default generator of that device) and returned on ``device``, so
that a CPU generator gives the same delays whatever the env's device, and a generator on the
env's device draws there without a copy.

:class:`~lazy_torchrl.RandomDelay` uses the per-row interface ``init_state`` / ``draw``, which lets
a model depend on the step index within the episode (traces) or on a hidden per-row state
(Markov-modulated delays). Stateless models ignore both.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
import torch

__all__ = [
    "LOST",
    "CategoricalDelay",
    "ConstantDelay",
    "DelayDistribution",
    "LossyDelay",
    "MarkovModulatedDelay",
    "TraceDelay",
    "TruncatedGeometricDelay",
    "UniformDelay",
]

#: the delay of a lost packet: it never arrives (no step ``n + LOST`` is ever reached after ``n``)
LOST = -1


def _draw_device(generator: torch.Generator | None, device) -> torch.device:
    """Where random values are drawn: on the generator's device, else on ``device`` (the CPU by default)."""
    if generator is not None:
        return generator.device
    return torch.device("cpu") if device is None else torch.device(device)


def _on(t: torch.Tensor, device) -> torch.Tensor:
    """``t`` on ``device`` (``None``: where it is), copied without blocking the host."""
    if device is None or t.device == torch.device(device):
        return t
    return t.to(device, non_blocking=True)


def _check_int(name: str, value, minimum: int = 0) -> int:
    # any integral number (Python, NumPy or SymInt integers, integral floats), never a bool
    if isinstance(value, (bool, np.bool_)) or (
        not isinstance(value, (numbers.Integral, torch.SymInt))
        and not (isinstance(value, numbers.Real) and float(value).is_integer())
    ):
        raise TypeError(f"{name} must be an integer, got {value!r}.")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {name}={value}.")
    return value


def _check_pmf(name: str, probs) -> torch.Tensor:
    probs = torch.as_tensor(probs, dtype=torch.float64)
    if probs.ndim != 1 or probs.numel() == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence, got shape {tuple(probs.shape)}.")
    if not torch.isfinite(probs).all() or (probs < 0).any():
        raise ValueError(f"{name} must be finite and non-negative, got {name}={probs.tolist()}.")
    total = float(probs.sum())
    if not math.isclose(total, 1.0, rel_tol=0.0, abs_tol=1e-6):
        raise ValueError(f"{name} must sum to 1, got sum={total} for {name}={probs.tolist()}.")
    return probs / probs.sum()


class DelayDistribution:
    """Base class of the delay models.

    Subclasses implement :meth:`pmf` and :meth:`sample`; stateful ones also override
    :meth:`init_state` and :meth:`draw`, which :class:`~lazy_torchrl.RandomDelay` calls once per
    generated state and batch row.

    Args:
        o_max (int): the largest delay the model can produce.

    Examples:
        >>> from lazy_torchrl.delays import UniformDelay
        >>> d = UniformDelay(3)
        >>> d.o_max, d.pmf().tolist()
        (3, [0.25, 0.25, 0.25, 0.25])
    """

    def __init__(self, o_max: int):
        self.o_max = _check_int("o_max", o_max)

    @property
    def iid(self) -> bool:
        """Whether delays are i.i.d. over states and rows: :meth:`draw` is not overridden.

        :class:`~lazy_torchrl.RandomDelay` then draws them ahead in blocks with :meth:`sample`
        (one torch call per block instead of one per step).
        """
        return type(self).draw is DelayDistribution.draw

    def pmf(self) -> torch.Tensor:
        """Probability of each delay ``0..o_max`` (float64, sums to 1)."""
        raise NotImplementedError

    def sample(self, shape: Sequence[int] = (), generator: torch.Generator | None = None, device=None) -> torch.Tensor:
        """Independent delays of the given shape (int64), on ``device`` (drawn on the generator's device)."""
        probs = _on(self.pmf(), _draw_device(generator, device))
        shape = torch.Size(shape)
        flat = torch.multinomial(probs, max(shape.numel(), 1), replacement=True, generator=generator)
        return _on(flat[: shape.numel()].reshape(shape), device)

    # -- per-row interface used by RandomDelay ---------------------------------------------
    def init_state(
        self, batch_shape: torch.Size, generator: torch.Generator | None = None, device=None
    ) -> torch.Tensor:
        """Per-row state kept by :class:`~lazy_torchrl.RandomDelay` (an int64 tensor of ``batch_shape`` on ``device``)."""
        return torch.zeros(batch_shape, dtype=torch.int64, device=device)

    def draw(
        self, step: torch.Tensor, state: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Delays for the states generated at ``step`` (index within the episode, one per row).

        Returns ``(delays, new_state)``, both shaped like ``step`` and on its device. Torch ops
        only, with no value read back to the host (the transforms call it at every step).
        """
        return self.sample(step.shape, generator=generator, device=step.device), state

    def __repr__(self) -> str:
        return f"{type(self).__name__}(o_max={self.o_max})"


class ConstantDelay(DelayDistribution):
    """Every state is delayed by exactly ``o`` steps.

    Args:
        o (int): the delay, ``>= 0``.

    Examples:
        >>> from lazy_torchrl import ConstantDelay
        >>> ConstantDelay(2).sample((4,)).tolist()
        [2, 2, 2, 2]
    """

    def __init__(self, o: int):
        super().__init__(_check_int("o", o))

    def pmf(self) -> torch.Tensor:
        p = torch.zeros(self.o_max + 1, dtype=torch.float64)
        p[-1] = 1.0
        return p

    def sample(self, shape=(), generator=None, device=None) -> torch.Tensor:
        return torch.full(torch.Size(shape), self.o_max, dtype=torch.int64, device=device)

    def __repr__(self) -> str:
        return f"ConstantDelay(o={self.o_max})"


class UniformDelay(DelayDistribution):
    """Discrete uniform delays on ``{o_min, ..., o_max}`` (the paper's setting with ``o_min=0``).

    Args:
        o_max (int): largest delay, ``>= 0``.
        o_min (int, optional): smallest delay, ``0 <= o_min <= o_max``. Defaults to 0.

    Examples:
        >>> import torch
        >>> from lazy_torchrl import UniformDelay
        >>> d = UniformDelay(5)
        >>> x = d.sample((1000,), generator=torch.Generator().manual_seed(0))
        >>> int(x.min()), int(x.max())
        (0, 5)
    """

    def __init__(self, o_max: int, o_min: int = 0):
        super().__init__(o_max)
        self.o_min = _check_int("o_min", o_min)
        if self.o_min > self.o_max:
            raise ValueError(f"o_min must be <= o_max, got o_min={self.o_min}, o_max={self.o_max}.")

    def pmf(self) -> torch.Tensor:
        p = torch.zeros(self.o_max + 1, dtype=torch.float64)
        p[self.o_min :] = 1.0 / (self.o_max - self.o_min + 1)
        return p

    def sample(self, shape=(), generator=None, device=None) -> torch.Tensor:
        d = torch.randint(
            self.o_min, self.o_max + 1, torch.Size(shape), generator=generator, device=_draw_device(generator, device)
        )
        return _on(d, device)

    def __repr__(self) -> str:
        return f"UniformDelay(o_max={self.o_max}, o_min={self.o_min})"


class CategoricalDelay(DelayDistribution):
    """Delays drawn from an arbitrary pmf over ``{0, ..., len(probs) - 1}``.

    Args:
        probs (sequence of float): non-negative probabilities summing to 1; ``o_max`` is
            ``len(probs) - 1``.

    Examples:
        >>> from lazy_torchrl import CategoricalDelay
        >>> d = CategoricalDelay([0.5, 0.0, 0.5])
        >>> d.o_max, sorted(set(d.sample((100,)).tolist())) in ([0, 2], [0], [2])
        (2, True)
    """

    def __init__(self, probs):
        probs = _check_pmf("probs", probs)
        super().__init__(probs.numel() - 1)
        self._probs = probs

    def pmf(self) -> torch.Tensor:
        return self._probs.clone()

    def __repr__(self) -> str:
        return f"CategoricalDelay(probs={[round(p, 4) for p in self._probs.tolist()]})"


class TruncatedGeometricDelay(CategoricalDelay):
    """Geometric delays ``P(o) ∝ (1 - p)^o`` on ``{0, ..., o_max}``: most states fast, a long tail.

    Args:
        o_max (int): largest delay, ``>= 0``.
        p (float): success probability in ``(0, 1]``; larger means shorter delays.

    Examples:
        >>> from lazy_torchrl import TruncatedGeometricDelay
        >>> d = TruncatedGeometricDelay(3, p=0.5)
        >>> [round(x, 4) for x in d.pmf().tolist()]
        [0.5333, 0.2667, 0.1333, 0.0667]
    """

    def __init__(self, o_max: int, p: float):
        o_max = _check_int("o_max", o_max)
        if not (0.0 < float(p) <= 1.0):
            raise ValueError(f"p must be in (0, 1], got p={p}.")
        self.p = float(p)
        w = (1.0 - self.p) ** torch.arange(o_max + 1, dtype=torch.float64)
        super().__init__(w / w.sum())

    def __repr__(self) -> str:
        return f"TruncatedGeometricDelay(o_max={self.o_max}, p={self.p})"


class TraceDelay(DelayDistribution):
    """Replays recorded delays: the ``n``-th state of every episode gets ``sequence[n]``.

    The trace cycles past its end. A 2-D ``[rows, T]`` sequence gives each batch row of the env its
    own trace (the env's flattened batch must then have ``rows`` rows, or ``rows`` must be 1).
    :meth:`from_latencies` builds one from measured latencies in seconds.

    Args:
        sequence (sequence of int or tensor): the delays, 1-D ``[T]`` or 2-D ``[rows, T]``.
        o_max (int, optional): the bound; defaults to the largest value in ``sequence`` (of the
            packets not lost). A larger bound is allowed (the re-timers then wait longer); values
            above it are an error.

    Keyword Args:
        lost (bool sequence or tensor, optional): the shape of ``sequence``; ``True`` marks a packet
            that never arrived (its delay is :data:`LOST`, its ``sequence`` value is ignored).
            Defaults to no loss.

    Examples:
        >>> from lazy_torchrl import TraceDelay
        >>> d = TraceDelay([2, 1, 2, 3, 1, 0, 3])
        >>> d.o_max
        3
        >>> d.sample((9,)).tolist()
        [2, 1, 2, 3, 1, 0, 3, 2, 1]
        >>> TraceDelay([2, 0, 1], lost=[False, True, False]).sample((3,)).tolist()   # -1: LOST
        [2, -1, 1]
    """

    def __init__(self, sequence, o_max: int | None = None, *, lost=None):
        seq = torch.as_tensor(sequence)
        if seq.is_floating_point() and not torch.equal(seq, seq.round()):
            raise ValueError(f"sequence must hold integers, got {seq.tolist()}.")
        seq = seq.to(torch.int64)
        if seq.ndim == 1:
            seq = seq.unsqueeze(0)
        if seq.ndim != 2 or seq.shape[-1] == 0:
            raise ValueError(f"sequence must be 1-D [T] or 2-D [rows, T] and non-empty, got shape {tuple(seq.shape)}.")
        if lost is None:
            lost = torch.zeros(seq.shape, dtype=torch.bool)
        else:
            lost = torch.as_tensor(lost)
            if lost.dtype != torch.bool:
                raise TypeError(f"lost must hold bools (True: the packet never arrived), got dtype {lost.dtype}.")
            lost = lost.unsqueeze(0) if lost.ndim == 1 else lost
            if lost.shape != seq.shape:
                raise ValueError(
                    f"lost must have the shape of sequence {tuple(seq.shape)}, got shape {tuple(lost.shape)}."
                )
            seq = seq.masked_fill(lost, 0)
        if (seq < 0).any():
            raise ValueError(f"sequence values must be >= 0, got min {int(seq.min())} in sequence.")
        if o_max is None:
            o_max = int(seq.max())
        super().__init__(o_max)
        if int(seq.max()) > self.o_max:
            raise ValueError(f"sequence values must lie in 0..o_max={self.o_max}, got {int(seq.max())} in sequence.")
        self.sequence = seq.masked_fill(lost, LOST)

    @classmethod
    def from_latencies(cls, latencies_s, dt: float, o_max: int | None = None, *, beyond: str = "error") -> TraceDelay:
        """A trace of step delays from measured latencies in seconds.

        A state generated at time ``n * dt`` with latency ``l`` can inform the action of step
        ``t`` once it has arrived, ``n * dt + l <= t * dt``: its delay is ``ceil(l / dt)`` steps
        (rounding up; a latency of exactly ``k * dt`` gives ``k``, zero gives 0). Ratios within a
        relative ``1e-9`` of a whole number count as that number (``0.07 / 0.01`` is
        ``7.000000000000001`` in floating point).

        Args:
            latencies_s (sequence of float or tensor): ``[T]`` or ``[rows, T]`` latencies in seconds;
                ``inf`` marks a packet that never arrived (lost). NaN and negative values are errors.
            dt (float): the env's control period in seconds (e.g. ``env.dt`` of a MuJoCo task).
            o_max (int, optional): the bound in steps; defaults to the largest delay in the data.

        Keyword Args:
            beyond (str, optional): what a latency longer than ``o_max`` steps is: ``"error"``
                (default, a ``ValueError`` naming it) or ``"lost"`` (the packet counts as lost, as
                a receiver with that deadline would drop it).

        Examples:
            >>> from lazy_torchrl import TraceDelay
            >>> d = TraceDelay.from_latencies([0.0, 0.019, 0.02, 0.021, 0.07], dt=0.01)
            >>> d.sequence.tolist(), d.o_max
            ([[0, 2, 2, 3, 7]], 7)
            >>> TraceDelay.from_latencies([0.004, float("inf"), 0.3], dt=0.01, o_max=10, beyond="lost").sample((3,)).tolist()
            [1, -1, -1]
        """
        if beyond not in ("error", "lost"):
            raise ValueError(f'beyond must be "error" or "lost", got beyond={beyond!r}.')
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a finite number of seconds > 0, got dt={dt!r}.")
        lat = torch.as_tensor(latencies_s, dtype=torch.float64)
        if lat.ndim not in (1, 2) or lat.numel() == 0:
            raise ValueError(
                f"latencies_s must be 1-D [T] or 2-D [rows, T] and non-empty, got shape {tuple(lat.shape)}."
            )
        if torch.isnan(lat).any():
            raise ValueError(
                f"latencies_s must not hold NaN (mark a lost packet with inf), got NaN at {_first(torch.isnan(lat))}."
            )
        if (lat < 0).any():
            bad = _first(lat < 0)
            raise ValueError(f"latencies_s must be >= 0, got {lat[bad].item()} at index {bad}.")
        lost = torch.isinf(lat)
        ratio = torch.where(lost, 0.0, lat) / float(dt)
        steps = torch.ceil(ratio * (1 - 1e-9)).to(torch.int64)
        if o_max is not None:
            o_max = _check_int("o_max", o_max)
            late = (steps > o_max) & ~lost
            if late.any() and beyond == "error":
                bad = _first(late)
                raise ValueError(
                    f"latencies_s[{bad}]={lat[bad].item()} s is {int(steps[bad])} steps of dt={dt}, above o_max={o_max}; "
                    'pass beyond="lost" to count such packets as lost.'
                )
            lost = lost | late
        if bool(lost.all()):
            raise ValueError("latencies_s: every packet is lost (inf or beyond o_max); nothing arrives.")
        return cls(steps, o_max, lost=lost if lost.any() else None)

    @property
    def rows(self) -> int:
        return self.sequence.shape[0]

    def pmf(self) -> torch.Tensor:
        arrived = self.sequence[self.sequence != LOST]
        counts = torch.bincount(arrived, minlength=self.o_max + 1).to(torch.float64)
        return counts / self.sequence.numel()

    def sample(self, shape=(), generator=None, device=None) -> torch.Tensor:
        """The first ``shape[-1]`` trace values (cycled) of row 0, broadcast to ``shape``."""
        shape = torch.Size(shape)
        seq = self._sequence_on(device)
        if len(shape) == 0:
            return seq[0, 0].clone()
        idx = torch.arange(shape[-1], device=seq.device) % seq.shape[-1]
        return seq[0, idx].expand(shape).clone()

    def _sequence_on(self, device) -> torch.Tensor:
        """The trace on ``device`` (copied once per device, then cached)."""
        if device is None or torch.device(device) == self.sequence.device:
            return self.sequence
        cache = self.__dict__.setdefault("_on_device", {})
        key = str(torch.device(device))
        if key not in cache:
            cache[key] = self.sequence.to(device, non_blocking=True)  # from a tensor that lives on
        return cache[key]

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_on_device", None)  # device copies: rebuilt where used
        return state

    def init_state(self, batch_shape, generator=None, device=None) -> torch.Tensor:
        n = torch.Size(batch_shape).numel()
        if self.rows not in (1, n):
            raise ValueError(
                f"sequence has {self.rows} rows but the env batch {tuple(batch_shape)} has {n}: "
                "give one row per batch element or a single row."
            )
        rows = torch.arange(n, device=device) if self.rows == n else torch.zeros(n, dtype=torch.int64, device=device)
        return rows.reshape(batch_shape)

    def draw(self, step, state, generator=None):
        seq = self._sequence_on(step.device)
        idx = step % seq.shape[-1]
        return seq[state, idx], state

    def __repr__(self) -> str:
        lost = int((self.sequence == LOST).sum())
        return f"TraceDelay(rows={self.rows}, length={self.sequence.shape[-1]}, o_max={self.o_max}{f', lost={lost}' if lost else ''})"


def _first(mask: torch.Tensor):
    """The index of the first True entry of ``mask`` (an int for 1-D, a tuple otherwise)."""
    idx = tuple(int(i) for i in mask.nonzero()[0])
    return idx[0] if len(idx) == 1 else idx


class MarkovModulatedDelay(DelayDistribution):
    """Bursty delays: a hidden regime follows a Markov chain, each regime has its own delay pmf.

    With two regimes this is the Gilbert-Elliott channel of networking: a "good" regime with short
    delays and a "bad" one with long delays, with sticky transitions so that late packets come in
    bursts. The regime of a batch row advances once per generated state and persists across
    episode resets (the network does not reset with the robot); it starts from the chain's
    stationary distribution.

    Args:
        probs (sequence of sequences of float): ``[K, o_max + 1]``: row ``k`` is the delay pmf in
            regime ``k``.
        transition (sequence of sequences of float): ``[K, K]`` row-stochastic matrix,
            ``transition[i][j] = P(next regime j | regime i)``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl import MarkovModulatedDelay
        >>> d = MarkovModulatedDelay(
        ...     probs=[[0.7, 0.3, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]],   # good, bad
        ...     transition=[[0.95, 0.05], [0.2, 0.8]],
        ... )
        >>> d.o_max
        3
        >>> [round(p, 3) for p in d.stationary().tolist()]
        [0.8, 0.2]
        >>> d.sample((2, 50), generator=torch.Generator().manual_seed(0)).shape
        torch.Size([2, 50])
    """

    def __init__(self, probs, transition):
        p = torch.as_tensor(probs, dtype=torch.float64)
        if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] == 0:
            raise ValueError(f"probs must be 2-D [K, o_max + 1], got shape {tuple(p.shape)}.")
        p = torch.stack([_check_pmf(f"probs[{k}]", row) for k, row in enumerate(p)])
        t = torch.as_tensor(transition, dtype=torch.float64)
        if t.shape != (p.shape[0], p.shape[0]):
            raise ValueError(f"transition must be [K, K] with K={p.shape[0]} regimes, got shape {tuple(t.shape)}.")
        t = torch.stack([_check_pmf(f"transition[{k}]", row) for k, row in enumerate(t)])
        super().__init__(p.shape[1] - 1)
        self.probs = p
        self.transition = t

    def stationary(self) -> torch.Tensor:
        """Stationary distribution of the regime chain."""
        k = self.transition.shape[0]
        a = torch.cat([self.transition.T - torch.eye(k, dtype=torch.float64), torch.ones(1, k, dtype=torch.float64)])
        b = torch.zeros(k + 1, dtype=torch.float64)
        b[-1] = 1.0
        return torch.linalg.lstsq(a, b.unsqueeze(-1)).solution.squeeze(-1).clamp_min(0)

    def pmf(self) -> torch.Tensor:
        """Long-run (stationary) delay pmf."""
        return self.stationary() @ self.probs

    def _pick(self, rows: torch.Tensor, state: torch.Tensor, generator) -> torch.Tensor:
        # inverse-CDF sampling of one category per element from the rows' pmfs, vectorised
        cdf = rows.cumsum(-1)
        u = torch.rand(
            state.shape + (1,), generator=generator, dtype=torch.float64, device=_draw_device(generator, state.device)
        )
        return (_on(u, state.device) > cdf).sum(-1).clamp_max(rows.shape[-1] - 1)

    def _on_device(self, device) -> tuple[torch.Tensor, torch.Tensor]:
        """``probs`` and ``transition`` on ``device`` (copied once per device, then cached)."""
        device = torch.device(device)
        if device == self.probs.device:
            return self.probs, self.transition
        cache = self.__dict__.setdefault("_device_copies", {})
        if str(device) not in cache:
            cache[str(device)] = (
                self.probs.to(device, non_blocking=True),
                self.transition.to(device, non_blocking=True),
            )
        return cache[str(device)]

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_device_copies", None)  # device copies: rebuilt where used
        return state

    def init_state(self, batch_shape, generator=None, device=None) -> torch.Tensor:
        shape = torch.Size(batch_shape)
        device = torch.device("cpu") if device is None else torch.device(device)
        stat = _on(self.stationary(), device).expand(shape + (self.transition.shape[0],))
        return self._pick(stat, torch.zeros(shape, dtype=torch.int64, device=device), generator)

    def draw(self, step, state, generator=None):
        probs, transition = self._on_device(state.device)
        state = self._pick(transition[state], state, generator)
        return self._pick(probs[state], state, generator), state

    def sample(self, shape=(), generator=None, device=None) -> torch.Tensor:
        """Chains along the last dimension of ``shape``, independent over the leading ones."""
        shape = torch.Size(shape)
        if len(shape) == 0:
            return self.sample((1,), generator, device)[0]
        state = self.init_state(shape[:-1], generator, device)
        out = []
        for _ in range(shape[-1]):
            d, state = self.draw(None, state, generator)
            out.append(d)
        return torch.stack(out, -1)

    @classmethod
    def fit(
        cls, delays, n_regimes: int = 2, *, o_max: int | None = None, max_iter: int = 500, tol: float = 1e-7
    ) -> MarkovModulatedDelay:
        """The maximum-likelihood model of recorded delays (EM / Baum-Welch, :func:`~lazy_torchrl.hmm.fit_categorical_hmm`).

        The regimes are the HMM's hidden states and each regime's delay pmf its categorical
        emissions over ``0 ... o_max``; the initialisation is deterministic, so the fit is too.
        The returned regimes are ordered by their mean delay (regime 0 the fastest); the chain
        starts from its stationary law (the fitted initial law is not kept). The fit's record
        (log-likelihood, iterations, convergence) is the model's ``fit_info``. The method and a
        worked example are in ``docs/latency_traces.md``. Runs in a few seconds for ``10^5``
        delays on one thread (``torch.set_num_threads(1)`` where threads compete for cores).

        Args:
            delays (sequence of int or tensor): ``[T]`` or ``[rows, T]`` (independent recordings) delays
                in steps, e.g. ``TraceDelay.from_latencies(...).sequence``; lost packets
                (:data:`LOST`) are refused: fit the arrived ones and wrap the model in
                :class:`LossyDelay`.
            n_regimes (int, optional): ``K``. Defaults to 2 (good / bad).

        Keyword Args:
            o_max (int, optional): the bound; defaults to the largest delay.
            max_iter (int, optional): the most EM iterations. Defaults to 500.
            tol (float, optional): stop when the log-likelihood gains less than this per delay.
                Defaults to ``1e-7``.

        Examples:
            >>> import torch
            >>> from lazy_torchrl import MarkovModulatedDelay
            >>> true = MarkovModulatedDelay(probs=[[0.7, 0.3, 0, 0], [0, 0, 0.5, 0.5]], transition=[[0.95, 0.05], [0.2, 0.8]])
            >>> x = true.sample((4, 2000), generator=torch.Generator().manual_seed(0))
            >>> fitted = MarkovModulatedDelay.fit(x)
            >>> fitted.transition.diagonal().round(decimals=2).tolist(), fitted.fit_info.converged
            ([0.95, 0.8], True)
        """
        from .hmm import fit_categorical_hmm

        x = torch.as_tensor(delays)
        if x.is_floating_point() and not torch.equal(x, x.round()):
            raise ValueError(
                f"delays must be integers, got non-integral values in delays (first: {x[x != x.round()][0].item()})."
            )
        x = x.to(torch.int64)
        if (x == LOST).any():
            raise ValueError(
                f"delays holds {int((x == LOST).sum())} lost packets (LOST = -1): fit the arrived delays and wrap the "
                "fitted model in LossyDelay(model, p_loss) for the loss rate."
            )
        if x.numel() == 0 or (x < 0).any():
            raise ValueError(
                f"delays must be non-empty integers >= 0, got shape {tuple(x.shape)} and min {int(x.min()) if x.numel() else None}."
            )
        if o_max is None:
            o_max = int(x.max())
        o_max = _check_int("o_max", o_max)
        if int(x.max()) > o_max:
            raise ValueError(f"delays must lie in 0..o_max={o_max}, got {int(x.max())}.")
        n_regimes = _check_int("n_regimes", n_regimes, minimum=1)
        fit = fit_categorical_hmm(x, n_regimes, o_max + 1, max_iter=max_iter, tol=tol)
        order = (fit.emission @ torch.arange(o_max + 1, dtype=torch.float64)).argsort(stable=True)
        model = cls(fit.emission[order], fit.transition[order][:, order])
        model.fit_info = fit
        return model

    def __repr__(self) -> str:
        return f"MarkovModulatedDelay(regimes={self.probs.shape[0]}, o_max={self.o_max})"


class LossyDelay(DelayDistribution):
    """Wraps a delay model and loses each packet, independently, with probability ``p_loss``.

    A lost packet never arrives: its delay is :data:`LOST`. The draws of ``delay`` are unchanged
    (the loss is drawn after them, from the same generator), so a stateful model (a trace, a
    Markov-modulated model) keeps its sequence. Re-timers meet lost packets as states that did
    not arrive in time: an error by default, or their ``on_missing`` policy
    (:class:`~lazy_torchrl.LazyRetiming`).

    Args:
        delay (DelayDistribution): the model of the delays of the packets that arrive.
        p_loss (float): the loss probability, in ``[0, 1]``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl import ConstantDelay, LossyDelay
        >>> d = LossyDelay(ConstantDelay(2), p_loss=0.25)
        >>> d.o_max, d.pmf().tolist()   # sums to 1 - p_loss
        (2, [0.0, 0.0, 0.75])
        >>> x = d.sample((10_000,), generator=torch.Generator().manual_seed(0))
        >>> sorted(set(x.tolist())), round(float((x == -1).double().mean()), 2)
        ([-1, 2], 0.25)
    """

    def __init__(self, delay: DelayDistribution, p_loss: float):
        if not isinstance(delay, DelayDistribution):
            raise TypeError(f"delay must be a DelayDistribution (e.g. UniformDelay(5)), got delay={delay!r}.")
        if isinstance(p_loss, bool) or not isinstance(p_loss, numbers.Real) or not 0.0 <= float(p_loss) <= 1.0:
            raise ValueError(f"p_loss must be a probability in [0, 1], got p_loss={p_loss!r}.")
        super().__init__(delay.o_max)
        self.delay = delay
        self.p_loss = float(p_loss)

    @property
    def iid(self) -> bool:
        return self.delay.iid

    def pmf(self) -> torch.Tensor:
        """``P(arrives with delay k)``: the wrapped model's pmf times ``1 - p_loss``."""
        return self.delay.pmf() * (1.0 - self.p_loss)

    def _lose(self, d: torch.Tensor, generator) -> torch.Tensor:
        u = torch.rand(d.shape, generator=generator, dtype=torch.float64, device=_draw_device(generator, d.device))
        return d.masked_fill(_on(u, d.device) < self.p_loss, LOST)

    def sample(self, shape=(), generator=None, device=None) -> torch.Tensor:
        return self._lose(self.delay.sample(shape, generator=generator, device=device), generator)

    def init_state(self, batch_shape, generator=None, device=None) -> torch.Tensor:
        return self.delay.init_state(batch_shape, generator, device)

    def draw(self, step, state, generator=None):
        d, state = self.delay.draw(step, state, generator)
        return self._lose(d, generator), state

    def __repr__(self) -> str:
        return f"LossyDelay({self.delay!r}, p_loss={self.p_loss})"
