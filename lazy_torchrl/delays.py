"""Observation-delay distributions.

Every model draws, for each generated state ``s_n``, an integer delay ``o_n`` in
``{0, ..., o_max}``: ``s_n`` arrives at step ``n + o_n``.

* :class:`ConstantDelay` -- the same delay for every state (a constant-delay MDP).
* :class:`UniformDelay` -- the paper's discrete uniform delays on ``{o_min, ..., o_max}``.
* :class:`CategoricalDelay` -- any probability mass function over ``{0, ..., len(probs) - 1}``.
* :class:`TruncatedGeometricDelay` -- geometric tail cut at ``o_max`` (most packets fast, a few late).
* :class:`TraceDelay` -- replays recorded delays: the ``n``-th state of each episode gets ``sequence[n]``.
* :class:`MarkovModulatedDelay` -- bursty delays: a hidden network regime (e.g. good / bad)
  follows a Markov chain and each regime has its own delay pmf, so long delays come in bursts.

All models expose ``o_max``, ``pmf()`` and ``sample(shape, generator=None)``. Randomness comes from
torch's global RNG unless a :class:`torch.Generator` is given, as TorchRL's random transforms do.

:class:`~lazy_torchrl.RandomDelay` uses the per-row interface ``init_state`` / ``draw``, which lets
a model depend on the step index within the episode (traces) or on a hidden per-row state
(Markov-modulated delays). Stateless models ignore both.
"""
from __future__ import annotations

import math
import numbers
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "DelayDistribution",
    "ConstantDelay",
    "UniformDelay",
    "CategoricalDelay",
    "TruncatedGeometricDelay",
    "TraceDelay",
    "MarkovModulatedDelay",
]


def _check_int(name: str, value, minimum: int = 0) -> int:
    # any integral number (Python, NumPy or SymInt integers, integral floats), never a bool
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, torch.SymInt)) and not (
        isinstance(value, numbers.Real) and float(value).is_integer()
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

    def sample(self, shape: Sequence[int] = (), generator: torch.Generator | None = None) -> torch.Tensor:
        """Independent delays of the given shape (int64)."""
        probs = self.pmf()
        shape = torch.Size(shape)
        flat = torch.multinomial(probs, max(shape.numel(), 1), replacement=True, generator=generator)
        return flat[: shape.numel()].reshape(shape)

    # -- per-row interface used by RandomDelay ---------------------------------------------
    def init_state(self, batch_shape: torch.Size, generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-row state kept by :class:`~lazy_torchrl.RandomDelay` (an int64 tensor of ``batch_shape``)."""
        return torch.zeros(batch_shape, dtype=torch.int64)

    def draw(
        self, step: torch.Tensor, state: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Delays for the states generated at ``step`` (index within the episode, one per row).

        Returns ``(delays, new_state)``, both shaped like ``step``.
        """
        return self.sample(step.shape, generator=generator), state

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

    def sample(self, shape=(), generator=None) -> torch.Tensor:
        return torch.full(torch.Size(shape), self.o_max, dtype=torch.int64)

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

    def sample(self, shape=(), generator=None) -> torch.Tensor:
        return torch.randint(self.o_min, self.o_max + 1, torch.Size(shape), generator=generator)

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

    Args:
        sequence (sequence of int or tensor): the delays, 1-D ``[T]`` or 2-D ``[rows, T]``.
        o_max (int, optional): the bound; defaults to the largest value in ``sequence``. A larger
            bound is allowed (the re-timers then wait longer); values above it are an error.

    Examples:
        >>> from lazy_torchrl import TraceDelay
        >>> d = TraceDelay([2, 1, 2, 3, 1, 0, 3])
        >>> d.o_max
        3
        >>> d.sample((9,)).tolist()
        [2, 1, 2, 3, 1, 0, 3, 2, 1]
    """

    def __init__(self, sequence, o_max: int | None = None):
        seq = torch.as_tensor(sequence)
        if seq.is_floating_point():
            if not torch.equal(seq, seq.round()):
                raise ValueError(f"sequence must hold integers, got {seq.tolist()}.")
        seq = seq.to(torch.int64)
        if seq.ndim == 1:
            seq = seq.unsqueeze(0)
        if seq.ndim != 2 or seq.shape[-1] == 0:
            raise ValueError(f"sequence must be 1-D [T] or 2-D [rows, T] and non-empty, got shape {tuple(seq.shape)}.")
        if (seq < 0).any():
            raise ValueError(f"sequence values must be >= 0, got min {int(seq.min())} in sequence.")
        if o_max is None:
            o_max = int(seq.max())
        super().__init__(o_max)
        if int(seq.max()) > self.o_max:
            raise ValueError(
                f"sequence values must lie in 0..o_max={self.o_max}, got {int(seq.max())} in sequence."
            )
        self.sequence = seq

    @property
    def rows(self) -> int:
        return self.sequence.shape[0]

    def pmf(self) -> torch.Tensor:
        counts = torch.bincount(self.sequence.flatten(), minlength=self.o_max + 1).to(torch.float64)
        return counts / counts.sum()

    def sample(self, shape=(), generator=None) -> torch.Tensor:
        """The first ``shape[-1]`` trace values (cycled) of row 0, broadcast to ``shape``."""
        shape = torch.Size(shape)
        if len(shape) == 0:
            return self.sequence[0, 0].clone()
        idx = torch.arange(shape[-1]) % self.sequence.shape[-1]
        return self.sequence[0, idx].expand(shape).clone()

    def init_state(self, batch_shape, generator=None) -> torch.Tensor:
        n = torch.Size(batch_shape).numel()
        if self.rows not in (1, n):
            raise ValueError(
                f"sequence has {self.rows} rows but the env batch {tuple(batch_shape)} has {n}: "
                "give one row per batch element or a single row."
            )
        rows = torch.arange(n) if self.rows == n else torch.zeros(n, dtype=torch.int64)
        return rows.reshape(batch_shape)

    def draw(self, step, state, generator=None):
        idx = step % self.sequence.shape[-1]
        return self.sequence[state, idx], state

    def __repr__(self) -> str:
        return f"TraceDelay(rows={self.rows}, length={self.sequence.shape[-1]}, o_max={self.o_max})"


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
            raise ValueError(
                f"transition must be [K, K] with K={p.shape[0]} regimes, got shape {tuple(t.shape)}."
            )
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
        u = torch.rand(state.shape + (1,), generator=generator, dtype=torch.float64)
        return (u > cdf).sum(-1).clamp_max(rows.shape[-1] - 1)

    def init_state(self, batch_shape, generator=None) -> torch.Tensor:
        shape = torch.Size(batch_shape)
        stat = self.stationary().expand(shape + (self.transition.shape[0],))
        return self._pick(stat, torch.zeros(shape, dtype=torch.int64), generator)

    def draw(self, step, state, generator=None):
        state = self._pick(self.transition[state], state, generator)
        return self._pick(self.probs[state], state, generator), state

    def sample(self, shape=(), generator=None) -> torch.Tensor:
        """Chains along the last dimension of ``shape``, independent over the leading ones."""
        shape = torch.Size(shape)
        if len(shape) == 0:
            return self.sample((1,), generator)[0]
        state = self.init_state(shape[:-1], generator)
        out = []
        for _ in range(shape[-1]):
            d, state = self.draw(None, state, generator)
            out.append(d)
        return torch.stack(out, -1)

    def __repr__(self) -> str:
        return f"MarkovModulatedDelay(regimes={self.probs.shape[0]}, o_max={self.o_max})"
