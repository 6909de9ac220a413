"""The delay bound of ``LazyRetiming(o_max="auto")``: a high quantile of the delays seen, plus a margin.

:func:`estimate_bound` turns the delays observed during a warm-up into the bound
``ô = min(q + margin, o_cap)``, where ``q`` is the smallest delay whose estimated CDF reaches
``quantile``. A packet later than ``ô`` is then treated as lost. With ``quantile=0.99`` and
``margin=1`` (the defaults), about 1% of the packets or fewer are later than ``ô``; the margin
absorbs the sampling error of the warm-up's quantile.

Two estimates of the CDF:

* from the arrivals alone (``counts``: how many packets arrived with each delay): the empirical
  CDF. A reset drops the packets in flight, and those are the long delays, so with episodes
  barely longer than the delays this CDF is too steep and the bound too low;
* with the packets *at risk* as well (``at_risk[k]``: packets that had reached age ``k``
  without arriving, whether or not they arrive then), the Kaplan–Meier estimate, which treats a
  packet dropped by a reset (or still in flight when the warm-up ends) as censored at the age it
  reached: the hazard of arriving at age ``k`` is ``counts[k] / at_risk[k]``, and
  ``F(k) = 1 − ∏_{j≤k} (1 − counts[j] / at_risk[j])`` for ``k <= o_cap``. The ages beyond
  ``o_cap`` are one bin: of the packets that reached age ``o_cap + 1`` without arriving, the
  fraction that arrived later, so ``F(∞) = F(o_cap) + (1 − F(o_cap)) · counts[o_cap+1] /
  at_risk[o_cap+1]``. Lost packets never arrive and stay at risk; the CDF used is that of the
  packets that arrive, ``F(k) / F(∞)``, so a loss rate does not raise the bound.
  ``LazyRetiming`` counts both.

:func:`check_bound_args` validates the arguments of the estimate.
"""

from __future__ import annotations

import numbers

import torch

__all__ = ["check_bound_args", "estimate_bound"]


def _int_arg(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {name}={value!r}.")
    return int(value)


def check_bound_args(o_cap, warmup, quantile, margin) -> tuple[int, int, float, int]:
    """Validate ``o_cap`` (required, ``>= 0``), ``warmup`` (``>= 1``), ``quantile`` (in ``(0, 1]``) and ``margin`` (``>= 0``).

    Examples:
        >>> from lazy_torchrl.transforms.bound import check_bound_args
        >>> check_bound_args(30, 1000, 0.99, 1)
        (30, 1000, 0.99, 1)
    """
    if o_cap is None:
        raise ValueError(
            'o_max="auto" needs o_cap, the largest bound the estimate may take: it fixes the size of the '
            "augmented vector (specs are static) and is the bound until the estimate is frozen."
        )
    o_cap = _int_arg("o_cap", o_cap, 0)
    warmup = _int_arg("warmup", warmup, 1)
    margin = _int_arg("margin", margin, 0)
    if isinstance(quantile, bool) or not isinstance(quantile, numbers.Real) or not (0.0 < float(quantile) <= 1.0):
        raise ValueError(f"quantile must be a number in (0, 1], got quantile={quantile!r}.")
    return o_cap, warmup, float(quantile), margin


def estimate_bound(counts, quantile: float, margin: int, o_cap: int, at_risk=None) -> int:
    """``min(q + margin, o_cap)``, ``q`` the ``quantile`` of the delays counted in ``counts``.

    Args:
        counts (sequence of int or tensor): ``[o_cap + 2]``: ``counts[k]`` packets arrived with delay
            ``k`` for ``k <= o_cap``, ``counts[o_cap + 1]`` with a longer one.
        quantile (float): in ``(0, 1]``.
        margin (int): steps added to the quantile.
        o_cap (int): the largest bound.
        at_risk (sequence of int or tensor, optional): ``[o_cap + 2]``: ``at_risk[k]`` packets had
            reached age ``k`` without arriving before it (``k = o_cap + 1``: that age exactly).
            Given, ``q`` is the quantile of the Kaplan–Meier CDF of the delays (see the module
            docstring); without it, of the empirical CDF of ``counts``.

    Examples:
        >>> from lazy_torchrl.transforms.bound import estimate_bound
        >>> estimate_bound([50, 30, 15, 4, 1, 0, 0], quantile=0.99, margin=1, o_cap=5)   # 99% are <= 3
        4
        >>> estimate_bound([0, 0, 0, 0, 0, 0, 9], quantile=0.5, margin=0, o_cap=5)       # all longer than o_cap
        5

        Ten packets; six arrive at once, and a reset drops the four others at age 1 (censored):
        the arrivals alone say every delay is 0, Kaplan–Meier that the four were later than 0.

        >>> estimate_bound([6, 0, 0, 0], quantile=0.99, margin=0, o_cap=2)
        0
        >>> estimate_bound([6, 0, 0, 0], quantile=0.99, margin=0, o_cap=2, at_risk=[10, 4, 0, 0])   # nothing seen later
        0
        >>> estimate_bound([6, 2, 0, 0], quantile=0.99, margin=0, o_cap=2, at_risk=[10, 4, 2, 2])   # 2 of 4 at age 1
        1
    """
    c = torch.as_tensor(counts, dtype=torch.float64)
    if c.shape != (o_cap + 2,):
        raise ValueError(f"counts must have o_cap + 2 = {o_cap + 2} entries, got shape {tuple(c.shape)}.")
    if at_risk is None:
        cdf = c.cumsum(0)
    else:
        r = torch.as_tensor(at_risk, dtype=torch.float64)
        if r.shape != (o_cap + 2,):
            raise ValueError(f"at_risk must have o_cap + 2 = {o_cap + 2} entries, got shape {tuple(r.shape)}.")
        if bool((c[: o_cap + 1] > r[: o_cap + 1]).any()):
            raise ValueError(
                f"counts cannot exceed at_risk (a packet arrives at an age it has reached), got {c.tolist()}, {r.tolist()}"
            )
        hazard = torch.where(r > 0, c / r.clamp(min=1), torch.zeros_like(r)).clamp(max=1)
        survive = torch.cumprod(1 - hazard[: o_cap + 1], 0)  # Kaplan-Meier: P(not arrived by age k)
        cdf = torch.cat([1 - survive, 1 - survive[-1:] * (1 - hazard[-1:])])  # and the bin beyond o_cap
    total = float(cdf[-1])
    if total == 0:
        raise RuntimeError(
            "LazyRetiming(o_max='auto'): no packet arrived during the warm-up, so there is no delay to estimate "
            "the bound from (every packet lost?)."
        )
    # the smallest delay whose CDF reaches the quantile (within float rounding of quantile * total)
    reached = cdf >= quantile * total * (1 - 1e-12)
    q = int(reached.nonzero()[0]) if reached.any() else o_cap + 1
    return min(q + margin, o_cap)
