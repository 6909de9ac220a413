"""``NewestRetiming``: rlrd's observation model (the newest-generated state that has arrived).

On the paper's Appendix E trace shifted to 0-based steps (delays of ``s_0 .. s_6`` = 2, 1, 2, 3,
1, 0, 3, then cycling: s_7 = 2, s_8 = 1) the arrivals are s_0, s_1 at 2; s_2 at 4; s_4, s_5 at 5;
s_3 at 6; s_6, s_7, s_8 at 9. By hand, the state used, its age and the summed reward (the packet
of ``s_n`` carries reward ``n``) at steps t = 0 .. 10::

    t       0  1  2    3    4    5     6    7    8    9     10
    use     -  -  s_1  s_1  s_2  s_5   s_5  s_5  s_5  s_8   s_8
    age     0  0  1    2    2    0     1    2    3    1     2
    reward  0  0  0+1  0    2    3+4+5 0    0    0    6+7+8 0

(step 6: s_3 arrives but is older than s_5: ignored; the age drops at 5 and 9.) The checks every
re-timer shares are in ``test_retiming_common.py``.
"""

from __future__ import annotations

import random

import pytest
import torch

from lazy_torchrl import NewestRetiming, TraceDelay, UniformDelay

from ._reference import TRACE, StepPolicy, delayed_env, steps_view


def a(j):
    """The action StepPolicy(1) applies at step j of the first episode."""
    return (j + 1) / 100


def test_appendix_e_sequence():
    env = delayed_env(NewestRetiming(with_reward=True), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    view = {
        k: steps_view(td, ("newest", k)).squeeze(-1).tolist()
        for k in ("observation", "age", "fresh", "valid", "reward")
    }
    #                        t = 0  1  2  3  4  5  6  7  8  9  10
    assert view["observation"] == [0, 0, 1, 1, 2, 5, 5, 5, 5, 8, 8]
    assert view["age"] == [0, 0, 1, 2, 2, 0, 1, 2, 3, 1, 2]
    assert view["fresh"] == [False, False, True, False, True, True, False, False, False, True, False]
    assert view["valid"] == [False, False] + [True] * 9
    assert view["reward"] == [0, 0, 1, 0, 2, 12, 0, 0, 0, 21, 0]
    assert td["newest", "reward"].dtype == torch.float32 and td["newest", "age"].dtype == torch.int64


def test_augmented_layout_is_the_ordered_one():
    env = delayed_env(NewestRetiming(), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    aug = steps_view(td, ("newest", "augmented"))
    assert aug.shape == (11, 1 + 3 + 1) and env.observation_spec["newest", "age"].space.high == 3
    assert aug[8].tolist() == torch.tensor([5, a(5), a(6), a(7), 3]).tolist()  # s_5, age 3: a_5, a_6, a_7
    assert aug[9].tolist() == torch.tensor([8, 0, 0, a(8), 1]).tolist()


def test_never_goes_back_and_rewards_add_up_to_the_covered_return():
    rng = random.Random(1)
    for _ in range(10):
        o = rng.randint(0, 5)
        trace = [rng.randint(0, o) for _ in range(rng.randint(1, 12))]
        env = delayed_env(NewestRetiming(with_reward=True), TraceDelay(trace, o_max=o), max_steps=1000)
        td = env.rollout(80, StepPolicy(1))
        used = steps_view(td, ("newest", "observation")).squeeze(-1)
        valid = steps_view(td, ("newest", "valid")).squeeze(-1)
        age = steps_view(td, ("newest", "age")).squeeze(-1)
        assert (used[valid].diff() >= 0).all() and int(age.max()) <= o
        # every packet reward 0 .. m (s_n carries n) is counted exactly once up to the state in use
        m = int(used[-1])
        assert float(steps_view(td, ("newest", "reward")).sum()) == m * (m + 1) / 2


def test_newest_is_never_older_than_the_ordered_or_lazy_state():
    from lazy_torchrl import LazyRetiming, OrderedRetiming

    torch.manual_seed(0)
    env = delayed_env(
        [NewestRetiming(del_keys=False), OrderedRetiming(del_keys=False), LazyRetiming()],
        UniformDelay(4),
        max_steps=1000,
    )
    td = env.rollout(300, StepPolicy(1))
    valid = td["lazy", "valid"].squeeze(-1)
    newest, ordered = td["newest", "observation"][valid], td["ordered", "observation"][valid]
    assert (newest >= ordered).all() and (ordered >= td["lazy", "observation"][valid]).all()
    assert (newest > ordered).any()  # not vacuous: it does skip ahead
    assert td["newest", "age"].float().mean() < td["ordered", "age"].float().mean()


def test_terminated_flag_and_reset():
    # max_steps 5: at the terminal step 5, s_4 and s_5 (terminal, delay 0) arrive and s_5 is used
    env = delayed_env(NewestRetiming(with_reward=True), TraceDelay(TRACE), max_steps=5)
    td = env.rollout(10, StepPolicy(1), break_when_any_done=False)
    assert td["next", "newest", "terminated"].squeeze(-1).tolist() == [False] * 4 + [True] + [False] * 4 + [True]
    assert td["next", "newest", "reward"].squeeze(-1).tolist() == [0, 1, 0, 2, 12] * 2  # the return restarts
    assert td["newest", "valid"].squeeze(-1).tolist() == [False, False, True, True, True] * 2


def test_bad_arguments():
    with pytest.raises(TypeError, match="reward_key"):
        NewestRetiming(reward_key=3)
    with pytest.raises(ValueError, match="reward_key: 'bonus'"):
        delayed_env(NewestRetiming(with_reward=True, reward_key="bonus"), TraceDelay(TRACE)).reset()
    delayed_env(NewestRetiming(reward_key="bonus"), TraceDelay(TRACE)).rollout(3)  # unused without with_reward
    with pytest.raises(ValueError, match="o_max"):
        delayed_env(NewestRetiming(1), TraceDelay(TRACE)).reset()
