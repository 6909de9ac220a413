"""``fit_categorical_hmm`` (Baum-Welch) of :mod:`lazy_torchrl.hmm`.

* the scan-based E-step equals brute-force enumeration of every hidden path (posteriors and
  likelihood) on small random models;
* EM never lowers the likelihood, is deterministic, recovers a known 2-regime model from a long
  synthetic sequence (several rows too), and handles one regime, length-1 sequences and unseen symbols;
* no convergence within ``max_iter`` warns; bad arguments are ``ValueError``s naming them.
"""

from __future__ import annotations

import itertools
import warnings

import pytest
import torch

from lazy_torchrl import MarkovModulatedDelay
from lazy_torchrl.hmm import _posteriors, fit_categorical_hmm

F64 = torch.float64


def brute_force(x, initial, transition, emission):
    """Posteriors and likelihood by enumerating every hidden path of every row."""
    rows, length = x.shape
    k = initial.numel()
    gamma = torch.zeros(rows, length, k, dtype=F64)
    xi = torch.zeros(k, k, dtype=F64)
    loglik = 0.0
    for r in range(rows):
        total, g, c = 0.0, torch.zeros(length, k, dtype=F64), torch.zeros(k, k, dtype=F64)
        for z in itertools.product(range(k), repeat=length):
            p = initial[z[0]] * emission[z[0], x[r, 0]]
            for t in range(1, length):
                p = p * transition[z[t - 1], z[t]] * emission[z[t], x[r, t]]
            total += p
            for t in range(length):
                g[t, z[t]] += p
            for t in range(1, length):
                c[z[t - 1], z[t]] += p
        gamma[r] = g / total
        xi += c / total
        loglik += float(torch.log(torch.as_tensor(total)))
    return gamma, xi, loglik


@pytest.mark.parametrize(
    "seed, k, v, rows, length", [(0, 2, 3, 1, 7), (1, 3, 4, 2, 5), (2, 2, 2, 3, 1), (3, 1, 3, 1, 6)]
)
def test_e_step_equals_enumeration(seed, k, v, rows, length):
    g = torch.Generator().manual_seed(seed)
    initial = torch.rand(k, generator=g, dtype=F64) + 0.1
    transition = torch.rand(k, k, generator=g, dtype=F64) + 0.1
    emission = torch.rand(k, v, generator=g, dtype=F64) + 0.1
    initial, transition, emission = (
        initial / initial.sum(),
        transition / transition.sum(-1, keepdim=True),
        emission / emission.sum(-1, keepdim=True),
    )
    x = torch.randint(0, v, (rows, length), generator=g)
    gamma, xi, loglik = _posteriors(x, initial, transition, emission)
    bg, bxi, bll = brute_force(x, initial, transition, emission)
    torch.testing.assert_close(gamma, bg, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(xi, bxi, rtol=1e-10, atol=1e-12)
    assert loglik == pytest.approx(bll, rel=1e-10)


def test_long_sequences_do_not_underflow():
    x = torch.randint(0, 5, (1, 20_000), generator=torch.Generator().manual_seed(0))
    k = 2
    gamma, xi, loglik = _posteriors(
        x,
        torch.full((k,), 0.5, dtype=F64),
        torch.tensor([[0.9, 0.1], [0.2, 0.8]], dtype=F64),
        torch.tensor([[0.4, 0.3, 0.1, 0.1, 0.1], [0.1, 0.1, 0.2, 0.3, 0.3]], dtype=F64),
    )
    assert torch.isfinite(gamma).all() and torch.isfinite(xi).all()
    assert (
        xi.sum() == pytest.approx(19_999) and -20_000 * 1.7 < loglik < -20_000 * 1.3
    )  # between log(1/5) and log(0.3) per step


def _em_logliks(x, k, iterations):
    """The log-likelihood after 1 .. iterations EM iterations (each fit restarts from the same init)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return [fit_categorical_hmm(x, k, max_iter=i, tol=1e-300).log_likelihood for i in range(2, iterations + 1)]


def test_em_never_lowers_the_likelihood_and_is_deterministic(one_thread):
    true = MarkovModulatedDelay(probs=[[0.5, 0.4, 0.1, 0.0], [0.0, 0.2, 0.3, 0.5]], transition=[[0.9, 0.1], [0.3, 0.7]])
    x = true.sample((2, 300), generator=torch.Generator().manual_seed(0))
    lls = _em_logliks(x, 2, 15)
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(lls)), lls
    f1, f2 = fit_categorical_hmm(x, 2), fit_categorical_hmm(x, 2)
    assert torch.equal(f1.transition, f2.transition) and torch.equal(f1.emission, f2.emission)


def test_recovers_a_known_two_regime_model(one_thread):
    true = MarkovModulatedDelay(
        probs=[[0.6, 0.3, 0.1, 0.0, 0.0, 0.0], [0.0, 0.05, 0.15, 0.3, 0.3, 0.2]], transition=[[0.97, 0.03], [0.1, 0.9]]
    )
    x = true.sample((4, 10_000), generator=torch.Generator().manual_seed(0))
    fit = fit_categorical_hmm(x, 2)
    assert fit.converged and fit.iterations < 200
    # 40k steps: the estimates' standard errors are below 0.005 (transitions) and 0.01 (pmfs)
    torch.testing.assert_close(fit.transition, true.transition, atol=0.015, rtol=0)
    torch.testing.assert_close(fit.emission, true.probs, atol=0.02, rtol=0)
    # the fitted model is at least as likely as the true one
    _, _, true_ll = _posteriors(x, true.stationary(), true.transition, true.probs)
    assert fit.log_likelihood >= true_ll - 1e-6


def test_one_regime_is_the_histogram():
    x = torch.tensor([0, 1, 1, 3, 1, 0, 3, 3])
    fit = fit_categorical_hmm(x, 1, n_symbols=5)
    torch.testing.assert_close(fit.emission, torch.tensor([[2, 3, 0, 3, 0]], dtype=F64) / 8)
    assert fit.transition.tolist() == [[1.0]] and fit.converged


def test_single_observations_and_unseen_symbols():
    fit = fit_categorical_hmm(torch.tensor([[0], [2], [2]]), 2, n_symbols=4)
    assert torch.isfinite(fit.emission).all() and (fit.emission[:, [1, 3]] == 0).all()
    torch.testing.assert_close(fit.emission.sum(-1), torch.ones(2, dtype=F64))


def test_no_convergence_warns():
    x = torch.randint(0, 4, (500,), generator=torch.Generator().manual_seed(0))
    with pytest.warns(RuntimeWarning, match="no convergence in max_iter=2"):
        fit = fit_categorical_hmm(x, 2, max_iter=2, tol=1e-12)
    assert not fit.converged and fit.iterations == 2


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (([0.5, 1.0], 2), {}, "integers"),
        (([[[0]]], 2), {}, "1-D"),
        (([0, 1], 0), {}, "n_states"),
        (([0, 3], 2), dict(n_symbols=3), r"0 \.\.\. 2"),
        (([0, -1], 2), {}, "observations must lie"),
        (([0, 1], 2), dict(max_iter=0), "max_iter"),
        (([0, 1], 2), dict(tol=0.0), "tol"),
    ],
)
def test_bad_arguments(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_categorical_hmm(*args, **kwargs)
