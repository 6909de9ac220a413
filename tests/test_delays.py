"""Delay models of :mod:`lazy_torchrl.delays`.

Checks each model's ``o_max``, ``pmf()`` (exact values, sums to 1), the support of ``sample``,
empirical frequencies against the pmf, reproducibility under a seeded ``torch.Generator`` and
under ``torch.manual_seed``, the trace semantics (1-D / 2-D, cycling, ``o_max`` bound), the
Markov-modulated model (stationary law, long-run pmf, bursty regimes), and the errors raised for
bad arguments (each message names the argument).
"""

from __future__ import annotations

import pytest
import torch

from lazy_torchrl import (
    CategoricalDelay,
    ConstantDelay,
    MarkovModulatedDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
)

GOOD_BAD = dict(
    probs=[[0.7, 0.3, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]],
    transition=[[0.95, 0.05], [0.2, 0.8]],
)


def all_models():
    return [
        ConstantDelay(0),
        ConstantDelay(4),
        UniformDelay(5),
        UniformDelay(6, o_min=2),
        CategoricalDelay([0.1, 0.0, 0.6, 0.3]),
        TruncatedGeometricDelay(5, p=0.4),
        TraceDelay([2, 1, 2, 3, 1, 0, 3]),
        TraceDelay([[0, 1], [4, 2]], o_max=6),
        MarkovModulatedDelay(**GOOD_BAD),
    ]


def freq(x: torch.Tensor, o_max: int) -> torch.Tensor:
    return torch.bincount(x.flatten(), minlength=o_max + 1).to(torch.float64) / x.numel()


# -- pmf and support ----------------------------------------------------------------------------
@pytest.mark.parametrize("model", all_models(), ids=repr)
def test_pmf_sums_to_one_and_has_o_max_plus_one_entries(model):
    p = model.pmf()
    assert p.dtype == torch.float64
    assert p.shape == (model.o_max + 1,)
    assert (p >= 0).all()
    torch.testing.assert_close(p.sum(), torch.tensor(1.0, dtype=torch.float64))


@pytest.mark.parametrize("model", all_models(), ids=repr)
def test_sample_support_shape_dtype(model):
    x = model.sample((7, 300), generator=torch.Generator().manual_seed(1))
    assert x.shape == (7, 300)
    assert x.dtype == torch.int64
    assert int(x.min()) >= 0 and int(x.max()) <= model.o_max
    # every sampled value has positive probability
    p = model.pmf()
    assert (p[x.unique()] > 0).all()


@pytest.mark.parametrize("model", all_models(), ids=repr)
def test_draw_support(model):
    """The per-row interface RandomDelay uses stays within 0..o_max too."""
    g = torch.Generator().manual_seed(3)
    rows = 2 if isinstance(model, TraceDelay) else 5
    state = model.init_state(torch.Size([rows]), g)
    for step in range(40):
        d, state = model.draw(torch.full((rows,), step), state, g)
        assert d.shape == (rows,)
        assert int(d.min()) >= 0 and int(d.max()) <= model.o_max


def test_constant_delay():
    d = ConstantDelay(3)
    assert d.o_max == 3
    assert d.pmf().tolist() == [0.0, 0.0, 0.0, 1.0]
    assert d.sample((5,)).tolist() == [3] * 5
    assert ConstantDelay(0).pmf().tolist() == [1.0]
    assert ConstantDelay(0).sample((2, 2)).tolist() == [[0, 0], [0, 0]]


def test_uniform_delay_pmf_and_o_min():
    assert UniformDelay(3).pmf().tolist() == [0.25] * 4
    d = UniformDelay(5, o_min=2)
    assert d.o_max == 5 and d.o_min == 2
    torch.testing.assert_close(d.pmf(), torch.tensor([0, 0, 0.25, 0.25, 0.25, 0.25], dtype=torch.float64))
    x = d.sample((5000,), generator=torch.Generator().manual_seed(0))
    assert set(x.unique().tolist()) == {2, 3, 4, 5}
    assert UniformDelay(4, o_min=4).sample((10,)).tolist() == [4] * 10


@pytest.mark.parametrize(
    "model",
    [
        UniformDelay(4),
        UniformDelay(6, o_min=3),
        CategoricalDelay([0.1, 0.0, 0.6, 0.3]),
        TruncatedGeometricDelay(4, p=0.5),
    ],
    ids=repr,
)
def test_empirical_frequencies_match_pmf(model):
    x = model.sample((20_000,), generator=torch.Generator().manual_seed(123))
    # binomial std of a frequency over 20k draws is <= 0.0036: 0.015 is > 4 sigma
    torch.testing.assert_close(freq(x, model.o_max), model.pmf(), atol=0.015, rtol=0)


def test_empirical_frequencies_global_rng():
    torch.manual_seed(7)
    model = CategoricalDelay([0.5, 0.1, 0.0, 0.4])
    x = model.sample((20_000,))
    torch.testing.assert_close(freq(x, 3), model.pmf(), atol=0.015, rtol=0)
    assert int((x == 2).sum()) == 0


def test_categorical_delay():
    d = CategoricalDelay([0.2, 0.0, 0.8])
    assert d.o_max == 2
    torch.testing.assert_close(d.pmf(), torch.tensor([0.2, 0.0, 0.8], dtype=torch.float64))
    # pmf() hands out a copy
    d.pmf()[0] = 5.0
    assert d.pmf()[0] == pytest.approx(0.2)
    assert CategoricalDelay([0, 0, 1]).sample((6,)).tolist() == [2] * 6


def test_truncated_geometric_pmf():
    d = TruncatedGeometricDelay(3, p=0.5)
    w = torch.tensor([1, 0.5, 0.25, 0.125], dtype=torch.float64)
    torch.testing.assert_close(d.pmf(), w / w.sum())
    assert TruncatedGeometricDelay(3, p=1.0).pmf().tolist() == [1.0, 0.0, 0.0, 0.0]


# -- reproducibility ------------------------------------------------------------------------------
RANDOM_MODELS = [
    UniformDelay(5),
    CategoricalDelay([0.3, 0.3, 0.4]),
    TruncatedGeometricDelay(6, p=0.3),
    MarkovModulatedDelay(**GOOD_BAD),
]


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=repr)
def test_generator_reproducibility(model):
    a = model.sample((4, 200), generator=torch.Generator().manual_seed(11))
    b = model.sample((4, 200), generator=torch.Generator().manual_seed(11))
    c = model.sample((4, 200), generator=torch.Generator().manual_seed(12))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=repr)
def test_generator_does_not_touch_global_rng(model):
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    model.sample((50,), generator=torch.Generator().manual_seed(0))
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=repr)
def test_global_rng_reproducibility(model):
    torch.manual_seed(21)
    a = model.sample((3, 100))
    torch.manual_seed(21)
    b = model.sample((3, 100))
    torch.manual_seed(22)
    c = model.sample((3, 100))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("model", RANDOM_MODELS, ids=repr)
def test_draw_reproducible_with_generator(model):
    def run(seed):
        g = torch.Generator().manual_seed(seed)
        state = model.init_state(torch.Size([6]), g)
        out = []
        for step in range(30):
            d, state = model.draw(torch.full((6,), step), state, g)
            out.append(d)
        return torch.stack(out)

    assert torch.equal(run(0), run(0))
    assert not torch.equal(run(0), run(1))


# -- traces -------------------------------------------------------------------------------------
def test_trace_1d_o_max_default_pmf_and_cycling():
    d = TraceDelay([2, 1, 2, 3, 1, 0, 3])
    assert d.o_max == 3
    torch.testing.assert_close(d.pmf(), torch.tensor([1, 2, 2, 2], dtype=torch.float64) / 7)
    assert d.sample((9,)).tolist() == [2, 1, 2, 3, 1, 0, 3, 2, 1]
    assert d.sample((2, 3)).tolist() == [[2, 1, 2], [2, 1, 2]]
    assert int(d.sample(())) == 2
    # draw: the n-th state of an episode gets sequence[n % T], for every row
    state = d.init_state(torch.Size([2]))
    for step, want in enumerate([2, 1, 2, 3, 1, 0, 3, 2, 1, 2, 3]):
        got, state = d.draw(torch.full((2,), step), state)
        assert got.tolist() == [want, want]
    # rows may be at different steps
    got, _ = d.draw(torch.tensor([0, 5, 13]), d.init_state(torch.Size([3])))
    assert got.tolist() == [2, 0, 3]


def test_trace_larger_o_max_allowed():
    d = TraceDelay([0, 1, 1], o_max=4)
    assert d.o_max == 4
    torch.testing.assert_close(d.pmf(), torch.tensor([1 / 3, 2 / 3, 0, 0, 0], dtype=torch.float64))
    x = d.sample((30,))
    assert int(x.max()) <= 1


def test_trace_2d_rows():
    seq = [[0, 1, 2], [3, 3, 0]]
    d = TraceDelay(seq)
    assert d.o_max == 3 and d.rows == 2
    torch.testing.assert_close(d.pmf(), torch.tensor([2, 1, 1, 2], dtype=torch.float64) / 6)
    state = d.init_state(torch.Size([2]))
    for step in range(8):
        got, state = d.draw(torch.full((2,), step), state)
        assert got.tolist() == [seq[0][step % 3], seq[1][step % 3]]
    # a single-row trace serves any batch; a multi-row one only a matching batch
    TraceDelay([[1, 2]]).init_state(torch.Size([5]))
    with pytest.raises(ValueError, match="rows"):
        d.init_state(torch.Size([3]))
    # 2-D batch: rows are the flattened batch
    d4 = TraceDelay([[0], [1], [2], [3]])
    got, _ = d4.draw(torch.zeros(2, 2, dtype=torch.int64), d4.init_state(torch.Size([2, 2])))
    assert got.tolist() == [[0, 1], [2, 3]]


def test_trace_accepts_tensor_and_integer_floats():
    assert TraceDelay(torch.tensor([1, 0, 2])).sample((3,)).tolist() == [1, 0, 2]
    assert TraceDelay([1.0, 0.0, 2.0]).sample((3,)).tolist() == [1, 0, 2]


# -- Markov-modulated ------------------------------------------------------------------------
def test_markov_stationary_and_pmf():
    d = MarkovModulatedDelay(**GOOD_BAD)
    assert d.o_max == 3
    pi = d.stationary()
    torch.testing.assert_close(pi, torch.tensor([0.8, 0.2], dtype=torch.float64))
    # pi is invariant: pi P = pi
    torch.testing.assert_close(pi @ d.transition, pi)
    torch.testing.assert_close(d.pmf(), pi @ torch.tensor(GOOD_BAD["probs"], dtype=torch.float64))
    torch.testing.assert_close(d.pmf(), torch.tensor([0.56, 0.24, 0.10, 0.10], dtype=torch.float64))


def test_markov_three_regimes_stationary():
    t = [[0.5, 0.5, 0.0], [0.25, 0.5, 0.25], [0.0, 0.5, 0.5]]
    d = MarkovModulatedDelay(probs=[[1, 0], [0.5, 0.5], [0, 1]], transition=t)
    torch.testing.assert_close(d.stationary(), torch.tensor([0.25, 0.5, 0.25], dtype=torch.float64))
    torch.testing.assert_close(d.pmf(), torch.tensor([0.5, 0.5], dtype=torch.float64))


def _regimes(d: MarkovModulatedDelay, rows: int, steps: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    state = d.init_state(torch.Size([rows]), g)
    regimes, delays = [], []
    for step in range(steps):
        delay, state = d.draw(torch.full((rows,), step), state, g)
        regimes.append(state)
        delays.append(delay)
    return torch.stack(regimes, -1), torch.stack(delays, -1)


def _lag1_autocorr(x: torch.Tensor) -> float:
    x = x.to(torch.float64)
    a, b = x[..., :-1].flatten(), x[..., 1:].flatten()
    return float(torch.corrcoef(torch.stack([a, b]))[0, 1])


def test_markov_bursty_regime_autocorrelation():
    d = MarkovModulatedDelay(**GOOD_BAD)
    regimes, delays = _regimes(d, rows=20, steps=1000, seed=0)
    # regime frequencies follow the stationary law
    rf = torch.bincount(regimes.flatten(), minlength=2).to(torch.float64) / regimes.numel()
    torch.testing.assert_close(rf, d.stationary(), atol=0.03, rtol=0)
    # a two-state chain's lag-1 autocorrelation is 1 - p01 - p10 = 0.75: bursts
    rho = _lag1_autocorr(regimes)
    assert rho == pytest.approx(0.75, abs=0.05)
    # the delays inherit the burstiness, unlike i.i.d. delays with the same pmf
    assert _lag1_autocorr(delays) > 0.3
    iid = CategoricalDelay(d.pmf()).sample((20, 1000), generator=torch.Generator().manual_seed(0))
    assert abs(_lag1_autocorr(iid)) < 0.05
    # the delay drawn matches the regime: regime 0 gives 0/1, regime 1 gives 2/3
    assert ((delays >= 2) == (regimes == 1)).all()


def test_markov_empirical_frequencies_match_pmf():
    d = MarkovModulatedDelay(**GOOD_BAD)
    x = d.sample((20, 2000), generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(freq(x, 3), d.pmf(), atol=0.03, rtol=0)
    assert _lag1_autocorr(x) > 0.3


# -- bad inputs ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: ConstantDelay(-1), r"\bo\b"),
        (lambda: UniformDelay(-1), "o_max"),
        (lambda: UniformDelay(3, o_min=-1), "o_min"),
        (lambda: UniformDelay(2, o_min=3), "o_min"),
        (lambda: TruncatedGeometricDelay(-2, p=0.5), "o_max"),
        (lambda: TruncatedGeometricDelay(3, p=0.0), r"\bp\b"),
        (lambda: TruncatedGeometricDelay(3, p=1.5), r"\bp\b"),
        (lambda: CategoricalDelay([-0.5, 1.5]), "probs"),
        (lambda: CategoricalDelay([0.5, 0.4]), "probs"),
        (lambda: CategoricalDelay([0.6, 0.6]), "probs"),
        (lambda: CategoricalDelay([]), "probs"),
        (lambda: CategoricalDelay([[0.5, 0.5]]), "probs"),
        (lambda: CategoricalDelay([float("nan"), 1.0]), "probs"),
        (lambda: TraceDelay([0, 4], o_max=3), "sequence"),
        (lambda: TraceDelay([1, -1, 2]), "sequence"),
        (lambda: TraceDelay([0.5, 1]), "sequence"),
        (lambda: TraceDelay([]), "sequence"),
        (lambda: TraceDelay([1, 2], o_max=-1), "o_max"),
        (lambda: MarkovModulatedDelay(probs=[[0.5, 0.6]], transition=[[1.0]]), "probs"),
        (lambda: MarkovModulatedDelay(probs=[0.5, 0.5], transition=[[1.0]]), "probs"),
        (lambda: MarkovModulatedDelay(probs=[[1, 0], [0, 1]], transition=[[0.9, 0.2], [0.5, 0.5]]), "transition"),
        (lambda: MarkovModulatedDelay(probs=[[1, 0], [0, 1]], transition=[[1.2, -0.2], [0.5, 0.5]]), "transition"),
        (lambda: MarkovModulatedDelay(probs=[[1, 0], [0, 1]], transition=[[1.0]]), "transition"),
    ],
)
def test_bad_values_raise_value_error_naming_argument(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: UniformDelay(2.5), "o_max"),
        (lambda: UniformDelay("3"), "o_max"),
        (lambda: UniformDelay(True), "o_max"),
        (lambda: UniformDelay(3, o_min=0.5), "o_min"),
        (lambda: ConstantDelay(None), r"\bo\b"),
        (lambda: TruncatedGeometricDelay(2.5, p=0.5), "o_max"),
    ],
)
def test_bad_types_raise_type_error_naming_argument(make, match):
    with pytest.raises(TypeError, match=match):
        make()


def test_integer_valued_floats_are_accepted():
    assert UniformDelay(3.0).o_max == 3
    assert ConstantDelay(2.0).sample((2,)).tolist() == [2, 2]
