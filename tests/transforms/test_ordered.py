"""``OrderedRetiming``: arrived states are used in generation order, one new state per step.

``tau(s_n) = max(n + o_n, tau(s_{n-1}) + 1)`` (section 3.2, eq. 4-5). On the paper's Appendix E
trace shifted to 0-based steps (delays of ``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0, 3, ``o_max`` = 3):
arrivals are s_0, s_1 at 2; s_2 at 4; s_4, s_5 at 5; s_3 at 6; s_6 at 9, so
``tau = 2, 3, 4, 6, 7, 8, 9`` (and s_7, whose delay is ``trace[0]`` = 2, at 10): s_0 at 2, s_1 at 3,
s_2 at 4 and 5, s_3 at 6, s_4 at 7, s_5 at 8, s_6 at 9. Also: the augmented layout
``[s_m, o_max action slots right-aligned, age]`` (at age ``o_max`` the lazy vector plus the age),
rewards travelling with the state, the tau formula. The checks every re-timer shares are in
``test_retiming_common.py``.
"""

from __future__ import annotations

import random

import pytest
import torch

from lazy_torchrl import LazyRetiming, OrderedRetiming, TraceDelay, UniformDelay

from ._reference import (
    TRACE,
    StepPolicy,
    delayed_env,
    ordered_schedule,
    ordered_tau,
    steps_view,
)


def a(j):
    """The action StepPolicy(1) applies at step j of the first episode."""
    return (j + 1) / 100


def test_appendix_e_sequence():
    env = delayed_env(OrderedRetiming(with_reward=True), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    view = {
        k: steps_view(td, ("ordered", k)).squeeze(-1).tolist()
        for k in ("observation", "age", "fresh", "valid", "reward")
    }
    #                        t = 0  1  2  3  4  5  6  7  8  9  10
    assert view["observation"] == [0, 0, 0, 1, 2, 2, 3, 4, 5, 6, 7]
    assert view["age"] == [0, 0, 2, 2, 2, 3, 3, 3, 3, 3, 3]
    assert view["fresh"] == [False, False, True, True, True, False, True, True, True, True, True]
    assert view["valid"] == [False, False] + [True] * 9
    assert view["reward"] == view["observation"]  # the packet of s_n carries reward n
    assert not td["ordered", "terminated"].any()
    assert td["ordered", "age"].dtype == torch.int64 and td["ordered", "age"].shape == (10, 1)
    assert td["ordered", "fresh"].dtype == torch.bool and td["ordered", "fresh"].shape == (10, 1)


def test_appendix_e_augmented_layout():
    env = delayed_env(OrderedRetiming(), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    aug = steps_view(td, ("ordered", "augmented"))
    assert aug.dtype == torch.float32 and aug.shape == (11, 1 + 3 + 1)
    want = [
        [0, 0, 0, 0, 0],  # t = 0: warm-up
        [0, 0, 0, 0, 0],  # t = 1
        [0, 0, a(0), a(1), 2],  # t = 2: s_0, actions since 0 right-aligned, zero before
        [1, 0, a(1), a(2), 2],
        [2, 0, a(2), a(3), 2],
        [2, a(2), a(3), a(4), 3],  # t = 5: s_2 held, age 3
        [3, a(3), a(4), a(5), 3],
        [4, a(4), a(5), a(6), 3],
        [5, a(5), a(6), a(7), 3],
        [6, a(6), a(7), a(8), 3],
        [7, a(7), a(8), a(9), 3],
    ]
    assert torch.equal(aug, torch.tensor(want, dtype=torch.float32))
    assert env.observation_spec["ordered", "augmented"].shape == (5,)


def test_at_age_o_max_equals_lazy_plus_age():
    torch.manual_seed(0)
    env = delayed_env(
        [LazyRetiming(del_keys=False), OrderedRetiming()], UniformDelay(4), max_steps=17, obs_dim=2, action_dim=2
    )
    td = env.rollout(80, StepPolicy(2), break_when_any_done=False)
    for root in ((), ("next",)):
        age = td[root + ("ordered", "age")].squeeze(-1)
        full = age == 4
        assert full.sum() > 10 and (~full & td[root + ("ordered", "valid")].squeeze(-1)).sum() > 5
        o_aug = td[root + ("ordered", "augmented")][full]
        l_aug = td[root + ("lazy", "augmented")][full]
        assert torch.equal(o_aug[:, :-1], l_aug)
        assert (o_aug[:, -1] == 4).all()


def test_retimer_o_max_above_the_delays():
    env = delayed_env(OrderedRetiming(5), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    # the schedule does not depend on the number of slots, the layout does
    assert steps_view(td, ("ordered", "observation")).squeeze(-1).tolist() == [0, 0, 0, 1, 2, 2, 3, 4, 5, 6, 7]
    aug = steps_view(td, ("ordered", "augmented"))
    assert aug.shape == (11, 1 + 5 + 1)
    assert aug[2].tolist() == torch.tensor([0, 0, 0, 0, a(0), a(1), 2]).tolist()
    assert aug[5].tolist() == torch.tensor([2, 0, 0, a(2), a(3), a(4), 3]).tolist()
    assert env.observation_spec["ordered", "age"].space.high == 5


def test_retimer_o_max_below_the_delays_is_an_error():
    with pytest.raises(ValueError, match="o_max"):
        delayed_env(OrderedRetiming(1), TraceDelay(TRACE)).reset()


def test_terminal_state_used_when_no_delay():
    # a zero-delay trace under a bound of 2: the terminal state s_3 is used at the terminal step
    env = delayed_env(OrderedRetiming(with_reward=True), TraceDelay([0], o_max=2), max_steps=3)
    td = env.rollout(6, StepPolicy(1), break_when_any_done=False)
    assert td["next", "ordered", "terminated"].squeeze(-1).tolist() == [False, False, True] * 2
    assert td["next", "ordered", "reward"].squeeze(-1).tolist() == [1, 2, 3] * 2
    assert td["ordered", "age"].squeeze(-1).tolist() == [0] * 6
    assert td["ordered", "fresh"].all()
    aug = td["next", "ordered", "augmented"]
    assert aug[2].tolist() == [3.0, 0.0, 0.0, 0.0]  # age 0: no action slot used


def test_reference_tau_formula_equals_simulation():
    rng = random.Random(0)
    for _ in range(300):
        o_max = rng.randint(0, 6)
        delays = [rng.randint(0, o_max) for _ in range(rng.randint(1, 25))]
        sched = ordered_schedule(delays)
        taus = ordered_tau(delays)
        assert [t for t, u in enumerate(sched) if u.fresh] == [tau for tau in taus if tau < len(delays)]
        assert all(u.age <= o_max for u in sched)


def test_fresh_ages_never_decrease_within_an_episode():
    # tau(s_n) - n = max(o_n, tau(s_{n-1}) - (n - 1)): the lag of the ordered agent only grows
    torch.manual_seed(1)
    env = delayed_env(OrderedRetiming(), UniformDelay(5), max_steps=1000, batch_size=[4])
    td = env.rollout(60, StepPolicy(1, batch=4))
    age, fresh = td["next", "ordered", "age"].squeeze(-1), td["next", "ordered", "fresh"].squeeze(-1)
    assert (age <= 5).all()
    for r in range(4):
        ages = age[r][fresh[r]].tolist()
        assert ages == sorted(ages) and len(ages) > 40
