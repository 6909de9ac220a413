"""``UnorderedRetiming``: the most recently arrived state (ties: the newest generation), held.

The Appendix C.3 ablation. On the paper's Appendix E trace shifted to 0-based steps (delays of
``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0, 3, then cycling: s_7 = 2, s_8 = 1, s_9 = 2) the arrivals are
s_0, s_1 at 2; s_2 at 4; s_4, s_5 at 5; s_3 at 6; s_6, s_7, s_8 at 9; nothing at 0, 1, 3, 7, 8, 10.
By hand, the state used and its age at steps t = 0 .. 10::

    t    0  1  2    3    4    5    6    7    8    9    10
    use  -  -  s_1  s_1  s_2  s_5  s_3  s_3  s_3  s_8  s_8
    age  0  0  1    2    2    0    3    4    5    1    2

(step 2: s_0 and s_1 tie, the newer s_1 wins; step 5: s_5 beats s_4; step 6: the older s_3 arrives
and replaces s_5; step 9: s_8 is the newest of three.) Also: ``2 * o_max`` action slots, the
reward and terminated flag of the used state, the age bound. The checks every re-timer shares
are in ``test_retiming_common.py``.
"""
from __future__ import annotations

import pytest
import torch

from lazy_torchrl import TraceDelay, UniformDelay, UnorderedRetiming

from ._reference import (
    TRACE,
    steps_view,
    StepPolicy,
    delayed_env,
)

def a(j):
    """The action StepPolicy(1) applies at step j of the first episode."""
    return (j + 1) / 100


def test_appendix_e_sequence():
    env = delayed_env(UnorderedRetiming(with_reward=True), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    view = {k: steps_view(td, ("unordered", k)).squeeze(-1).tolist() for k in ("observation", "age", "fresh", "valid", "reward")}
    #                        t = 0  1  2  3  4  5  6  7  8  9  10
    assert view["observation"] == [0, 0, 1, 1, 2, 5, 3, 3, 3, 8, 8]
    assert view["age"] == [0, 0, 1, 2, 2, 0, 3, 4, 5, 1, 2]
    assert view["fresh"] == [False, False, True, False, True, True, True, False, False, True, False]
    assert view["valid"] == [False, False] + [True] * 9
    assert view["reward"] == view["observation"]
    assert not td["unordered", "terminated"].any()
    assert td["unordered", "age"].dtype == torch.int64


def test_appendix_e_augmented_layout():
    env = delayed_env(UnorderedRetiming(), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    aug = steps_view(td, ("unordered", "augmented"))
    assert aug.dtype == torch.float32 and aug.shape == (11, 1 + 6 + 1)
    want = [
        [0] * 8,  # t = 0: warm-up
        [0] * 8,
        [1, 0, 0, 0, 0, 0, a(1), 1],  # t = 2: s_1, age 1: the one action since it
        [1, 0, 0, 0, 0, a(1), a(2), 2],
        [2, 0, 0, 0, 0, a(2), a(3), 2],
        [5, 0, 0, 0, 0, 0, 0, 0],  # t = 5: s_5 with delay 0
        [3, 0, 0, 0, a(3), a(4), a(5), 3],
        [3, 0, 0, a(3), a(4), a(5), a(6), 4],
        [3, 0, a(3), a(4), a(5), a(6), a(7), 5],
        [8, 0, 0, 0, 0, 0, a(8), 1],
        [8, 0, 0, 0, 0, a(8), a(9), 2],
    ]
    assert torch.equal(aug, torch.tensor(want, dtype=torch.float32))
    spec = env.observation_spec
    assert spec["unordered", "augmented"].shape == (8,)
    assert spec["unordered", "age"].space.high == 6


def test_age_bound():
    # ages stay within the contract's 2 * o_max (in fact 2 * o_max - 1: the state generated when
    # the held one arrived is due within o_max more steps and would replace it)
    torch.manual_seed(2)
    env = delayed_env(UnorderedRetiming(), UniformDelay(3), max_steps=1000, batch_size=[8])
    td = env.rollout(100, StepPolicy(1, batch=8))
    age = td["next", "unordered", "age"]
    assert int(age.max()) <= 6
    assert int(age.max()) >= 4  # held states do age beyond o_max
    assert int(td["unordered", "age"].max()) <= 6


def test_retimer_o_max_above_the_delays():
    env = delayed_env(UnorderedRetiming(4), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    assert steps_view(td, ("unordered", "observation")).squeeze(-1).tolist() == [0, 0, 1, 1, 2, 5, 3, 3, 3, 8, 8]
    aug = steps_view(td, ("unordered", "augmented"))
    assert aug.shape == (11, 1 + 8 + 1)
    assert aug[8].tolist() == torch.tensor([3, 0, 0, 0, a(3), a(4), a(5), a(6), a(7), 5]).tolist()


def test_retimer_o_max_below_the_delays_is_an_error():
    with pytest.raises(ValueError, match="o_max"):
        delayed_env(UnorderedRetiming(0), TraceDelay(TRACE)).reset()


def test_terminal_state_reward_and_flag():
    # max_steps 5: at the terminal step 5, s_4 and s_5 (terminal, delay 0) arrive; s_5 is used
    env = delayed_env(UnorderedRetiming(with_reward=True), TraceDelay(TRACE), max_steps=5)
    td = env.rollout(10, StepPolicy(1), break_when_any_done=False)
    assert td["next", "unordered", "terminated"].squeeze(-1).tolist() == [False] * 4 + [True] + [False] * 4 + [True]
    assert td["next", "unordered", "reward"].squeeze(-1).tolist() == [0, 1, 1, 2, 5] * 2
    assert td["next", "unordered", "observation"].squeeze(-1).tolist() == [0, 1, 1, 2, 5] * 2
    # a reset forgets the held state: warm-up again
    assert td["unordered", "valid"].squeeze(-1).tolist() == [False, False, True, True, True] * 2
