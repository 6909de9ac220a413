"""Lost packets and measured latencies in :mod:`lazy_torchrl.delays`.

* ``LossyDelay``: loss frequency, the wrapped draws kept (stateful models too), the pmf's mass,
  ``RandomDelay`` never delivering a lost packet, argument errors;
* ``TraceDelay(lost=...)``: ``LOST`` in its draws, pmf, ``o_max`` from the arrived values;
* ``TraceDelay.from_latencies``: the rounding-up convention (exactly ``k * dt`` is ``k`` steps),
  the float tolerance, ``inf`` as lost, a given bound (``beyond="error"`` / ``"lost"``), 2-D
  latencies, and the errors, each naming its argument.
"""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import TransformedEnv

from lazy_torchrl import LOST, ConstantDelay, LossyDelay, MarkovModulatedDelay, RandomDelay, TraceDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv

GOOD_BAD = dict(probs=[[0.7, 0.3, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]], transition=[[0.95, 0.05], [0.2, 0.8]])


# -- LossyDelay -------------------------------------------------------------------------------------
@pytest.mark.parametrize("p", [0.0, 0.1, 0.5, 1.0])
def test_loss_frequency_and_pmf(p):
    d = LossyDelay(UniformDelay(3), p)
    x = d.sample((20_000,), generator=torch.Generator().manual_seed(0))
    assert d.o_max == 3 and d.iid
    assert set(x.unique().tolist()) <= {LOST, 0, 1, 2, 3}
    assert abs(float((x == LOST).double().mean()) - p) < 0.015  # binomial std <= 0.0036
    torch.testing.assert_close(d.pmf(), UniformDelay(3).pmf() * (1 - p))
    arrived = x[x != LOST]
    if arrived.numel():
        freq = torch.bincount(arrived, minlength=4).double() / arrived.numel()
        torch.testing.assert_close(freq, torch.full((4,), 0.25, dtype=torch.float64), atol=0.02, rtol=0)


def test_a_stateful_model_keeps_its_sequence():
    trace = TraceDelay([2, 1, 0, 3, 1])
    d = LossyDelay(trace, 0.4)
    assert not d.iid
    g = torch.Generator().manual_seed(1)
    state = d.init_state(torch.Size([3]), g)
    for step in range(12):
        x, state = d.draw(torch.full((3,), step), state, g)
        want = trace.sequence[0, step % 5]
        assert ((x == want) | (x == LOST)).all()
    m = LossyDelay(MarkovModulatedDelay(**GOOD_BAD), 0.3)
    x = m.sample((4, 500), generator=torch.Generator().manual_seed(2))
    assert 0.25 < float((x == LOST).double().mean()) < 0.35


def test_random_delay_never_delivers_a_lost_packet():
    torch.manual_seed(0)
    env = TransformedEnv(StepCountingEnv(max_steps=1000), RandomDelay(LossyDelay(UniformDelay(2), 0.3)))
    td = env.rollout(300)
    mask, inbox = td["next", "delay", "inbox_mask"], td["next", "delay", "inbox"].squeeze(-1)
    t = td["next", "observation"].squeeze(-1)
    delivered = (t[:, None] - torch.arange(3))[mask]  # the generation index of every packet delivered
    assert torch.equal(inbox[mask], delivered)
    assert delivered.unique().numel() == delivered.numel()  # each at most once
    lost = 1 - delivered.numel() / 301  # s_0 .. s_300, the last two possibly still in flight
    assert 0.22 < lost < 0.38


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), True, "0.5"])
def test_bad_loss_probability(p):
    with pytest.raises(ValueError, match="p_loss"):
        LossyDelay(ConstantDelay(1), p)


def test_lossy_delay_needs_a_delay_model():
    with pytest.raises(TypeError, match="delay must be a DelayDistribution"):
        LossyDelay([1, 2], 0.1)


# -- TraceDelay with lost packets ----------------------------------------------------------------------
def test_trace_with_lost_packets():
    d = TraceDelay([[2, 5, 1], [0, 0, 3]], lost=[[False, True, False], [False, False, False]])
    assert d.o_max == 3  # the lost 5 does not count
    assert d.sequence.tolist() == [[2, LOST, 1], [0, 0, 3]]
    torch.testing.assert_close(d.pmf(), torch.tensor([2, 1, 1, 1], dtype=torch.float64) / 6)
    state = d.init_state(torch.Size([2]))
    assert d.draw(torch.tensor([1, 1]), state)[0].tolist() == [LOST, 0]
    assert "lost=1" in repr(d)


@pytest.mark.parametrize(
    "lost, error, match",
    [([True], ValueError, "shape"), ([[False, True]], ValueError, "shape"), ([0, 1, 0], TypeError, "bools")],
)
def test_trace_lost_mask_errors(lost, error, match):
    with pytest.raises(error, match=match):
        TraceDelay([1, 2, 0], lost=lost)


# -- from_latencies --------------------------------------------------------------------------------
def test_latencies_round_up_to_steps():
    dt = 0.04
    lat = [0.0, 1e-6, 0.04, 0.0400001, 0.079, 0.08, 0.12, 0.3]
    d = TraceDelay.from_latencies(lat, dt)
    # a state is usable at the first decision at or after its arrival: ceil(l / dt)
    assert d.sequence.tolist() == [[0, 1, 1, 2, 2, 2, 3, 8]]
    assert d.o_max == 8


def test_exact_multiples_survive_float_rounding():
    dt = 0.01
    lat = [k * dt for k in range(40)]  # 0.07 / 0.01 = 7.000000000000001, 0.29 / 0.01 = 28.999999999999996
    assert TraceDelay.from_latencies(lat, dt).sequence.tolist() == [list(range(40))]
    assert TraceDelay.from_latencies([0.07 * (1 + 1e-7)], dt).sequence.tolist() == [[8]]  # a real excess counts


def test_inf_is_a_lost_packet_and_a_given_bound():
    d = TraceDelay.from_latencies([0.01, math.inf, 0.05], dt=0.02)
    assert d.sequence.tolist() == [[1, LOST, 3]] and d.o_max == 3
    d = TraceDelay.from_latencies([0.01, 0.05], dt=0.02, o_max=6)
    assert d.o_max == 6
    with pytest.raises(ValueError, match=r"latencies_s\[1\]=0.5 s is 25 steps of dt=0.02, above o_max=6"):
        TraceDelay.from_latencies([0.01, 0.5, 0.02], dt=0.02, o_max=6)
    d = TraceDelay.from_latencies([0.01, 0.5, 0.02], dt=0.02, o_max=6, beyond="lost")
    assert d.sequence.tolist() == [[1, LOST, 1]]


def test_two_dimensional_latencies():
    d = TraceDelay.from_latencies([[0.0, 0.03], [0.05, math.inf]], dt=0.025)
    assert d.sequence.tolist() == [[0, 2], [2, LOST]] and d.rows == 2


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (([0.1, -0.01], 0.02), {}, r"latencies_s must be >= 0, got -0.01 at index 1"),
        (([0.1, float("nan")], 0.02), {}, "NaN"),
        (([], 0.02), {}, "non-empty"),
        (([[[0.1]]], 0.02), {}, "1-D"),
        (([0.1], 0.0), {}, "dt"),
        (([0.1], -1), {}, "dt"),
        (([0.1], float("inf")), {}, "dt"),
        (([0.1], 0.02), dict(beyond="drop"), "beyond"),
        (([math.inf, math.inf], 0.02), {}, "every packet is lost"),
        (([0.1], 0.02, -1), {}, "o_max"),
    ],
)
def test_from_latencies_errors(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TraceDelay.from_latencies(*args, **kwargs)
