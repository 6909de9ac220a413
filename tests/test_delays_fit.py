"""``MarkovModulatedDelay.fit`` on the shipped Wi-Fi trace and on a known model.

* fitted to the trace's step delays (``TraceDelay.from_latencies(wifi_latencies(), dt=0.04)``,
  InvertedPendulum-v5's period), the model's long-run delay pmf is within total-variation distance
  0.01 of the trace's histogram, and its bursts (runs of delays >= 2, 3 and 5 steps) have a mean
  length within 10% of the trace's and a rate per step within 25% of it (the trace has about 50
  bursts: its own rate is uncertain by about 1 / sqrt(50) = 14%);
* from 40,000 steps of a known 2-regime model it recovers the transitions to 0.015 and the regime
  pmfs to 0.02, regimes ordered by mean delay whatever the true model's order;
* the fit is deterministic; lost packets, non-integers and a bound below the data are refused.
"""

from __future__ import annotations

import pytest
import torch

from lazy_torchrl import LOST, MarkovModulatedDelay, TraceDelay
from lazy_torchrl.traces import wifi_latencies


def bursts(x: torch.Tensor, threshold: int) -> tuple[int, int]:
    """``(steps at or above threshold, runs of them)`` along the last dim of ``x`` (rows apart)."""
    above = (x >= threshold).to(torch.int8).reshape(-1, x.shape[-1])
    starts = (above[:, 1:] > above[:, :-1]).sum() + above[:, 0].sum()
    return int(above.sum()), int(starts)


@pytest.fixture(scope="module")
def trace_and_fit():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trace = TraceDelay.from_latencies(wifi_latencies(), dt=0.04)
        return trace, MarkovModulatedDelay.fit(trace.sequence)
    finally:
        torch.set_num_threads(threads)


def test_fitted_histogram_matches_the_trace(trace_and_fit):
    trace, model = trace_and_fit
    assert model.fit_info.converged and model.o_max == trace.o_max == 18
    tv = 0.5 * (model.pmf() - trace.pmf()).abs().sum()
    assert tv < 0.01, tv
    x = model.sample((20, 10_000), generator=torch.Generator().manual_seed(0))
    freq = torch.bincount(x.flatten(), minlength=model.o_max + 1).double() / x.numel()
    assert 0.5 * (freq - trace.pmf()).abs().sum() < 0.015  # and so do its samples


@pytest.mark.parametrize("threshold", [2, 3, 5])
def test_fitted_burst_lengths_match_the_trace(trace_and_fit, threshold):
    trace, model = trace_and_fit
    steps, runs = bursts(trace.sequence, threshold)
    assert runs >= 10  # enough bursts to compare
    x = model.sample((20, 10_000), generator=torch.Generator().manual_seed(0))
    m_steps, m_runs = bursts(x, threshold)
    assert m_steps / m_runs == pytest.approx(steps / runs, rel=0.10)
    assert m_runs / x.numel() == pytest.approx(runs / trace.sequence.numel(), rel=0.25)


def test_recovers_a_known_model_in_mean_delay_order(one_thread):
    bad_first = MarkovModulatedDelay(
        probs=[[0.0, 0.05, 0.15, 0.3, 0.3, 0.2], [0.6, 0.3, 0.1, 0.0, 0.0, 0.0]], transition=[[0.9, 0.1], [0.03, 0.97]]
    )
    x = bad_first.sample((4, 10_000), generator=torch.Generator().manual_seed(1))
    fit = MarkovModulatedDelay.fit(x)
    order = [1, 0]  # the fit puts the fast regime first
    torch.testing.assert_close(fit.transition, bad_first.transition[order][:, order], atol=0.015, rtol=0)
    torch.testing.assert_close(fit.probs, bad_first.probs[order], atol=0.02, rtol=0)
    again = MarkovModulatedDelay.fit(x)
    assert torch.equal(again.transition, fit.transition) and torch.equal(again.probs, fit.probs)


def test_a_larger_bound_and_one_regime():
    fit = MarkovModulatedDelay.fit([0, 1, 1, 2], n_regimes=1, o_max=4)
    assert fit.o_max == 4 and fit.probs.tolist() == [[0.25, 0.5, 0.25, 0.0, 0.0]]


@pytest.mark.parametrize(
    "delays, kwargs, match",
    [
        ([0, LOST, 2], {}, "lost packets"),
        ([0.5, 1.0], {}, "integers"),
        ([0, 3], dict(o_max=2), "0..o_max=2"),
        ([], {}, "non-empty"),
        ([0, 1], dict(n_regimes=0), "n_regimes"),
    ],
)
def test_bad_inputs(delays, kwargs, match):
    with pytest.raises(ValueError, match=match):
        MarkovModulatedDelay.fit(torch.tensor(delays) if delays else torch.tensor([], dtype=torch.int64), **kwargs)
