"""``estimate_bound``: ``min(quantile + margin, o_cap)`` of a delay histogram, and its argument checks."""

from __future__ import annotations

import pytest
import torch

from lazy_torchrl.transforms.bound import check_bound_args, estimate_bound


@pytest.mark.parametrize(
    "counts, quantile, margin, o_cap, want",
    [
        ([50, 30, 15, 4, 1, 0, 0], 0.99, 1, 5, 4),  # CDF 0.5, 0.8, 0.95, 0.99: the 0.99-quantile is 3
        ([50, 30, 15, 4, 1, 0, 0], 1.0, 0, 5, 4),  # the largest delay seen
        ([50, 30, 15, 4, 1, 0, 0], 0.5, 0, 5, 0),  # CDF(0) = 0.5 reaches 0.5 exactly
        ([50, 30, 15, 4, 1, 0, 0], 0.99, 3, 5, 5),  # capped
        ([0, 0, 0, 0, 0, 0, 9], 0.5, 0, 5, 5),  # every delay longer than o_cap
        ([90, 0, 0, 0, 0, 0, 10], 0.95, 0, 5, 5),  # the quantile falls in the "longer" bin
        ([7, 0], 0.99, 2, 0, 0),  # o_cap 0
    ],
)
def test_quantile_plus_margin_capped(counts, quantile, margin, o_cap, want):
    assert estimate_bound(counts, quantile, margin, o_cap) == want
    assert estimate_bound(torch.tensor(counts), quantile, margin, o_cap) == want


def test_float_rounding_of_the_quantile_does_not_skip_a_delay():
    # 0.7 * 10 is 7.000000000000001 in floating point: CDF(1) = 7 / 10 must still reach 0.7
    assert estimate_bound([3, 4, 3, 0, 0], 0.7, 0, 3) == 1


def test_no_delay_seen_is_an_error():
    with pytest.raises(RuntimeError, match="no packet arrived"):
        estimate_bound([0, 0, 0], 0.99, 1, 1)


def test_counts_of_the_wrong_size():
    with pytest.raises(ValueError, match="o_cap \\+ 2 = 4"):
        estimate_bound([1, 2, 3], 0.99, 1, 2)


@pytest.mark.parametrize(
    "args, match",
    [
        ((None, 10, 0.9, 1), "needs o_cap"),
        ((3.5, 10, 0.9, 1), "o_cap"),
        ((3, 0, 0.9, 1), "warmup"),
        ((3, 10, 0, 1), "quantile"),
        ((3, 10, "0.9", 1), "quantile"),
        ((3, 10, 0.9, -2), "margin"),
    ],
)
def test_check_bound_args(args, match):
    with pytest.raises(ValueError, match=match):
        check_bound_args(*args)


def test_kaplan_meier_with_nothing_censored_is_the_empirical_quantile():
    # 100 packets, all followed until they arrive: at risk at age k = those with delay >= k
    counts = [50, 30, 15, 4, 1, 0, 0]
    at_risk = [100, 50, 20, 5, 1, 0, 0]
    for quantile, margin in ((0.99, 1), (1.0, 0), (0.5, 0), (0.8, 0)):
        assert estimate_bound(counts, quantile, margin, 5, at_risk=at_risk) == estimate_bound(
            counts, quantile, margin, 5
        )


def test_kaplan_meier_counts_the_censored_packets():
    # 100 packets; 60 arrive at age 0; a reset drops 20 of the 40 others at age 1 before they arrive,
    # 10 arrive at 1, and the last 10 at 2: the arrivals alone say 0.99 -> 2 of 80 seen; KM says
    # P(d=0) = 0.6, P(d=1 | d>=1) = 10/20, then all: F = 0.6, 0.8, 1.0
    counts, at_risk = [60, 10, 10, 0, 0], [100, 20, 10, 0, 0]
    assert estimate_bound(counts, 0.7, 0, 3, at_risk=at_risk) == 1  # KM F(1) = 0.8 >= 0.7
    assert estimate_bound(counts, 0.7, 0, 3) == 0  # 60 of 80 arrivals: 0.75
    # lost packets stay at risk and never arrive: F(2) = 0.8 of all, 1.0 of those that arrive
    assert estimate_bound([60, 10, 10, 0, 0], 0.99, 0, 3, at_risk=[100, 40, 30, 20, 20]) == 2


def test_kaplan_meier_bin_beyond_o_cap():
    # half the packets at 0, the others later than o_cap = 2 (all followed): the median is beyond
    assert estimate_bound([50, 0, 0, 50], 0.6, 0, 2, at_risk=[100, 50, 50, 50]) == 2
    assert estimate_bound([50, 0, 0, 50], 0.5, 0, 2, at_risk=[100, 50, 50, 50]) == 0


def test_at_risk_of_the_wrong_size_or_below_the_arrivals():
    with pytest.raises(ValueError, match="at_risk must have o_cap \\+ 2 = 4"):
        estimate_bound([1, 2, 3, 0], 0.99, 1, 2, at_risk=[6, 5, 3])
    with pytest.raises(ValueError, match="counts cannot exceed at_risk"):
        estimate_bound([5, 2, 0, 0], 0.99, 1, 2, at_risk=[4, 2, 0, 0])
