"""Maximum-likelihood fit of a discrete hidden Markov model with categorical emissions (Baum-Welch).

:func:`fit_categorical_hmm` is the estimator behind :meth:`~lazy_torchrl.MarkovModulatedDelay.fit`:
a hidden regime ``z_t`` in ``{0, ..., K-1}`` follows a Markov chain (initial law ``initial``,
transition matrix ``transition``) and emits a symbol ``x_t`` in ``{0, ..., V-1}`` with probability
``emission[z_t, x_t]``. Expectation-maximisation (Baum and Welch; Rabiner 1989, "A tutorial on
hidden Markov models", Proc. IEEE 77(2)) raises the likelihood at every iteration until its
gain per observation falls below ``tol``.

The forward and backward passes are written as products of the ``K x K`` matrices
``M_t = transition * emission[:, x_t]``: their prefix and suffix products come from a parallel
scan (``log2 T`` batched matrix products, each renormalised, with the log-scales kept for the
likelihood) instead of a Python loop over ``T`` steps. Written by hand (about 100 lines of torch)
so that the package needs no HMM library; ``hmmlearn``'s ``CategoricalHMM`` fits the same model.
The derivation and the initialisation are in ``docs/latency_traces.md``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

__all__ = ["CategoricalHMMFit", "fit_categorical_hmm"]


@dataclass(frozen=True)
class CategoricalHMMFit:
    """The result of :func:`fit_categorical_hmm` (float64 tensors).

    Args:
        initial (Tensor): ``[K]``, the law of the first regime of a sequence.
        transition (Tensor): ``[K, K]`` row-stochastic, ``P(z_{t+1} = j | z_t = i)``.
        emission (Tensor): ``[K, V]`` row-stochastic, ``P(x_t = v | z_t = k)``.
        log_likelihood (float): ``log P(x)`` at the last E-step (the returned parameters are that
            iteration's M-step, which EM guarantees is at least as likely).
        iterations (int): EM iterations run.
        converged (bool): whether the gain per observation fell below ``tol``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.hmm import fit_categorical_hmm
        >>> fit = fit_categorical_hmm(torch.tensor([0, 0, 1, 1, 0, 0, 1, 1]), n_states=1, n_symbols=2)
        >>> fit.emission.tolist(), fit.converged
        ([[0.5, 0.5]], True)
    """

    initial: torch.Tensor
    transition: torch.Tensor
    emission: torch.Tensor
    log_likelihood: float
    iterations: int
    converged: bool


def _scan(m: torch.Tensor, reverse: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Inclusive products of ``m`` ``[R, L, K, K]`` along ``L``, each renormalised to sum 1.

    Forward: ``out[l] ∝ m[0] @ ... @ m[l]``; reverse: ``out[l] ∝ m[l] @ ... @ m[L-1]``. Returns
    the products and the log of the factor each was divided by (Hillis-Steele doubling scan).
    """
    out = m.clone()
    logs = torch.zeros(m.shape[:2], dtype=m.dtype)
    length, step = m.shape[1], 1
    while step < length:
        if reverse:  # out[l] covers l .. l+2*step-1
            prod = out[:, :-step] @ out[:, step:]
            lp = logs[:, :-step] + logs[:, step:]
            norm = prod.sum((-1, -2))
            out = torch.cat([prod / norm[..., None, None], out[:, -step:]], 1)
            logs = torch.cat([lp + norm.log(), logs[:, -step:]], 1)
        else:  # out[l] covers l-2*step+1 .. l
            prod = out[:, :-step] @ out[:, step:]
            lp = logs[:, :-step] + logs[:, step:]
            norm = prod.sum((-1, -2))
            out = torch.cat([out[:, :step], prod / norm[..., None, None]], 1)
            logs = torch.cat([logs[:, :step], lp + norm.log()], 1)
        step *= 2
    return out, logs


def _posteriors(x, initial, transition, emission):
    """E-step: ``gamma`` ``[R, T, K]``, the summed ``xi`` ``[K, K]`` and ``log P(x)``."""
    b = emission[:, x].permute(1, 2, 0)  # [R, T, K]: P(x_t | z_t = k)
    alpha0 = initial * b[:, 0]  # [R, K]
    c0 = alpha0.sum(-1)
    alpha0 = alpha0 / c0[:, None]
    rows, length, k = b.shape
    if length == 1:
        return alpha0[:, None], torch.zeros(k, k, dtype=b.dtype), float(c0.log().sum())
    m = transition * b[:, 1:, None, :]  # [R, T-1, K, K]: M_t[i, j] = A[i, j] B[j, x_t]
    pre, pre_logs = _scan(m, reverse=False)  # M_1 ... M_t
    suf, _ = _scan(m, reverse=True)  # M_t ... M_{T-1}
    alpha = torch.cat([alpha0[:, None], (alpha0[:, None, None, :] @ pre).squeeze(-2)], 1)  # ∝ alpha_t
    beta = torch.cat([suf.sum(-1), torch.ones(rows, 1, k, dtype=b.dtype)], 1)  # ∝ M_{t+1} ... M_{T-1} 1
    gamma = alpha * beta
    gamma = gamma / gamma.sum(-1, keepdim=True)
    xi = alpha[:, :-1, :, None] * m * beta[:, 1:, None, :]
    xi = xi / xi.sum((-1, -2), keepdim=True)
    loglik = c0.log() + (alpha0[:, None, :] @ pre[:, -1]).sum((-1, -2)).log() + pre_logs[:, -1]
    return gamma, xi.sum((0, 1)), float(loglik.sum())


def fit_categorical_hmm(
    observations,
    n_states: int,
    n_symbols: int | None = None,
    *,
    max_iter: int = 500,
    tol: float = 1e-7,
) -> CategoricalHMMFit:
    """Fit a ``n_states``-regime HMM with categorical emissions to integer sequences (Baum-Welch).

    Initialisation (deterministic): the pooled observations are sorted and cut into ``K``
    equal-count blocks; regime ``k`` starts from the average of block ``k``'s histogram and the
    overall histogram (every observed symbol has a positive probability in every regime, so EM
    can move it), a transition matrix that stays with probability 0.9, and a uniform initial law.
    Regimes are then ordered as the blocks are: regime 0 starts with the smallest symbols.

    Args:
        observations (sequence of int or tensor): ``[T]`` or ``[rows, T]`` (independent sequences of
            one model, each starting from ``initial``), symbols in ``0 ... n_symbols - 1``.
        n_states (int): the number of hidden regimes ``K >= 1``.
        n_symbols (int, optional): ``V``; defaults to the largest symbol plus one.

    Keyword Args:
        max_iter (int, optional): the most EM iterations. Defaults to 500.
        tol (float, optional): stop when the log-likelihood gains less than ``tol`` per observation
            in an iteration. Defaults to ``1e-7``. Reaching ``max_iter`` first gives a ``RuntimeWarning``.

    Returns:
        CategoricalHMMFit: the fitted parameters, log-likelihood and iteration count.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.hmm import fit_categorical_hmm
        >>> x = torch.tensor([0, 0, 0, 1, 0, 0, 2, 2, 3, 2, 2, 3, 0, 0, 1, 0] * 20)
        >>> fit = fit_categorical_hmm(x, n_states=2)
        >>> fit.converged, fit.emission.shape, fit.emission[0, :2].sum() > 0.9   # regime 0: the short delays
        (True, torch.Size([2, 4]), tensor(True))
    """
    x = torch.as_tensor(observations)
    if x.is_floating_point() or x.dtype == torch.bool:
        raise ValueError(f"observations must be integers, got dtype {x.dtype}.")
    x = x.to(torch.int64)
    x = x.unsqueeze(0) if x.ndim == 1 else x
    if x.ndim != 2 or x.numel() == 0:
        raise ValueError(f"observations must be 1-D [T] or 2-D [rows, T] and non-empty, got shape {tuple(x.shape)}.")
    if isinstance(n_states, bool) or not isinstance(n_states, int) or n_states < 1:
        raise ValueError(f"n_states must be an int >= 1, got n_states={n_states!r}.")
    if n_symbols is None:
        n_symbols = int(x.max()) + 1
    if isinstance(n_symbols, bool) or not isinstance(n_symbols, int) or n_symbols < 1:
        raise ValueError(f"n_symbols must be an int >= 1, got n_symbols={n_symbols!r}.")
    if int(x.min()) < 0 or int(x.max()) >= n_symbols:
        raise ValueError(f"observations must lie in 0 ... {n_symbols - 1}, got {int(x.min())} ... {int(x.max())}.")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter must be an int >= 1, got max_iter={max_iter!r}.")
    if not (isinstance(tol, (int, float)) and not isinstance(tol, bool) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite number > 0, got tol={tol!r}.")
    k, v, f64 = n_states, n_symbols, torch.float64

    # deterministic initialisation from equal-count blocks of the sorted observations
    pooled = x.flatten().sort().values
    overall = torch.bincount(pooled, minlength=v).to(f64) / pooled.numel()
    blocks = [torch.bincount(b, minlength=v).to(f64) for b in pooled.tensor_split(k)]
    emission = torch.stack([0.5 * b / b.sum().clamp_min(1) + 0.5 * overall for b in blocks])
    emission = emission / emission.sum(-1, keepdim=True)
    transition = torch.full((k, k), 0.1 / max(k - 1, 1), dtype=f64).fill_diagonal_(0.9 if k > 1 else 1.0)
    initial = torch.full((k,), 1.0 / k, dtype=f64)

    flat = x.flatten()
    prev, gain, converged, it = -math.inf, math.inf, False, 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the last count is returned)
        gamma, xi, loglik = _posteriors(x, initial, transition, emission)
        # M-step (a regime or row that receives no mass keeps its previous parameters)
        initial = gamma[:, 0].mean(0)
        rows = xi.sum(-1, keepdim=True)
        transition = torch.where(rows > 0, xi / rows.clamp_min(1e-300), transition)
        counts = torch.zeros(v, k, dtype=f64).index_add_(0, flat, gamma.reshape(-1, k)).T  # [K, V]
        mass = counts.sum(-1, keepdim=True)
        emission = torch.where(mass > 0, counts / mass.clamp_min(1e-300), emission)
        gain, prev = (loglik - prev) / x.numel(), loglik
        if gain < tol:
            converged = True
            break
    if not converged:
        warnings.warn(
            f"fit_categorical_hmm: no convergence in max_iter={max_iter} iterations (the last gain per "
            f"observation was {gain:.3g} >= tol={tol}); raise max_iter or tol.",
            RuntimeWarning,
            stacklevel=2,
        )
    return CategoricalHMMFit(initial, transition, emission, prev, it, converged)
