"""``UnorderedRetiming``: the paper's unordered agent (arrival order) and the ``"latest"`` variant.

The Appendix C.3 ablation (the paper gives no trace of it). On the delays of the ordered and lazy
agents' trace of Appendix E, shifted to 0-based steps (delays of ``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0,
3, then cycling: s_7 = 2, s_8 = 1, s_9 = 2), the arrivals are
s_0, s_1 at 2; s_2 at 4; s_4, s_5 at 5; s_3 at 6; s_6, s_7, s_8 at 9; nothing at 0, 1, 3, 7, 8.
By hand, the state used and its age at steps t = 0 .. 10::

    t                 0  1  2    3    4    5    6    7    8    9    10
    arrival  use      -  -  s_0  s_1  s_2  s_4  s_5  s_3  s_3  s_6  s_7
             age      0  0  2    2    2    1    1    4    5    3    3
    latest   use      -  -  s_1  s_1  s_2  s_5  s_3  s_3  s_3  s_8  s_8
             age      0  0  1    2    2    0    3    4    5    1    2

(arrival: a queue, same-step arrivals oldest first, one state a step; step 8 holds s_3 because
the queue is empty. latest: step 2, s_0 and s_1 tie and the newer s_1 wins; step 6, the older s_3
arrives and replaces s_5.) Also: ``2 * o_max`` action slots, the age bound ``2 * o_max - 1``, the
reward and terminated flag of the used state. The uninformed reading (``informed=False``) uses
the same states and takes the ``k``-th one to be ``s_{k-1}``: it reports the age ``t - (k - 1)``
(here 0 0 2 2 2 2 2 2 3 3 3) and keeps that many actions. The checks every re-timer shares are in
``test_retiming_common.py``.
"""

from __future__ import annotations

import functools
import itertools
import random

import pytest
import torch

from lazy_torchrl import TraceDelay, UniformDelay, UnorderedRetiming

from ._reference import (
    TRACE,
    StepPolicy,
    batched_equals_unbatched,
    delayed_env,
    latest_schedule,
    steps_view,
    unordered_schedule,
)


def a(j):
    """The action StepPolicy(1) applies at step j of the first episode."""
    return (j + 1) / 100


def view(order, frames=10, **kwargs):
    env = delayed_env(UnorderedRetiming(order=order, with_reward=True, **kwargs), TraceDelay(TRACE))
    td = env.rollout(frames, StepPolicy(1))
    return td, {
        k: steps_view(td, ("unordered", k)).squeeze(-1).tolist()
        for k in ("observation", "age", "fresh", "valid", "reward")
    }


def test_arrival_order_is_the_default_and_its_sequence_by_hand():
    assert UnorderedRetiming().order == "arrival"
    td, v = view("arrival")
    #                     t = 0  1  2  3  4  5  6  7  8  9  10
    assert v["observation"] == [0, 0, 0, 1, 2, 4, 5, 3, 3, 6, 7]
    assert v["age"] == [0, 0, 2, 2, 2, 1, 1, 4, 5, 3, 3]
    assert v["fresh"] == [False, False, True, True, True, True, True, True, False, True, True]
    assert v["valid"] == [False, False] + [True] * 9
    assert v["reward"] == v["observation"]  # the packet of s_n carries reward n
    assert td["unordered", "age"].dtype == torch.int64


def test_latest_order_sequence():
    _, v = view("latest")
    #                     t = 0  1  2  3  4  5  6  7  8  9  10
    assert v["observation"] == [0, 0, 1, 1, 2, 5, 3, 3, 3, 8, 8]
    assert v["age"] == [0, 0, 1, 2, 2, 0, 3, 4, 5, 1, 2]
    assert v["fresh"] == [False, False, True, False, True, True, True, False, False, True, False]
    assert v["reward"] == v["observation"]


def test_arrival_order_uses_every_arrived_state_once_in_arrival_order():
    rng = random.Random(0)
    for _ in range(20):
        o = rng.randint(1, 4)
        trace = [rng.randint(0, o) for _ in range(rng.randint(1, 9))]
        env = delayed_env(UnorderedRetiming(), TraceDelay(trace, o_max=o))
        td = env.rollout(60, StepPolicy(1))
        obs, fresh = steps_view(td, ("unordered", "observation")), steps_view(td, ("unordered", "fresh"))
        used = obs[fresh.squeeze(-1)].squeeze(-1).long().tolist()
        delays = [trace[n % len(trace)] for n in range(61)]
        arrival = sorted((n + d, n) for n, d in enumerate(delays) if n + d <= 60)  # (step, generation)
        assert used == [n for _, n in arrival][: len(used)]
        assert len(used) >= 60 - 2 * o  # nothing is skipped: all but the last few are used


def test_augmented_layout():
    env = delayed_env(UnorderedRetiming(order="latest"), TraceDelay(TRACE))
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
    env = delayed_env(UnorderedRetiming(), TraceDelay(TRACE))
    aug = steps_view(env.rollout(10, StepPolicy(1)), ("unordered", "augmented"))
    assert aug[7].tolist() == torch.tensor([3, 0, 0, a(3), a(4), a(5), a(6), 4]).tolist()  # s_3, age 4
    for order in ("arrival", "latest"):
        spec = delayed_env(UnorderedRetiming(order=order), TraceDelay(TRACE)).observation_spec
        assert spec["unordered", "augmented"].shape == (8,)
        assert spec["unordered", "age"].space.high == 5  # 2 * o_max - 1


@pytest.mark.parametrize("schedule", [unordered_schedule, latest_schedule])
def test_age_bound_is_tight_over_every_delay_sequence(schedule):
    # every delay sequence of 9 states bounded by 2 (the reference), and the transform on a sample
    o = 2
    worst = max(max(u.age for u in schedule(list(d)) if u.valid) for d in itertools.product(range(o + 1), repeat=9))
    assert worst == 2 * o - 1


@pytest.mark.parametrize("order", ["arrival", "latest"])
def test_age_bound(order):
    torch.manual_seed(2)
    env = delayed_env(UnorderedRetiming(order=order), UniformDelay(3), max_steps=1000, batch_size=[8])
    td = env.rollout(200, StepPolicy(1, batch=8))
    age = td["next", "unordered", "age"]
    assert 4 <= int(age.max()) <= 5  # held states do age beyond o_max, never beyond 2 * o_max - 1


def test_retimer_o_max_above_the_delays():
    env = delayed_env(UnorderedRetiming(4), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    assert steps_view(td, ("unordered", "observation")).squeeze(-1).tolist() == [0, 0, 0, 1, 2, 4, 5, 3, 3, 6, 7]
    aug = steps_view(td, ("unordered", "augmented"))
    assert aug.shape == (11, 1 + 8 + 1)
    assert aug[8].tolist() == torch.tensor([3, 0, 0, 0, a(3), a(4), a(5), a(6), a(7), 5]).tolist()


def test_bad_arguments():
    with pytest.raises(ValueError, match="o_max"):
        delayed_env(UnorderedRetiming(0), TraceDelay(TRACE)).reset()
    with pytest.raises(ValueError, match=r"order must be one of .*'newest'"):
        UnorderedRetiming(order="newest")


def test_terminal_state_reward_and_flag():
    # max_steps 5: at the terminal step 5, s_4 and s_5 (terminal, delay 0) arrive. "latest" uses
    # s_5 (terminated); "arrival" takes s_4 first and the episode ends before s_5's turn.
    for order, used in (("latest", [0, 1, 1, 2, 5]), ("arrival", [0, 0, 1, 2, 4])):
        env = delayed_env(UnorderedRetiming(order=order, with_reward=True), TraceDelay(TRACE), max_steps=5)
        td = env.rollout(10, StepPolicy(1), break_when_any_done=False)
        terminal = [False] * 4 + [order == "latest"]
        assert td["next", "unordered", "terminated"].squeeze(-1).tolist() == terminal * 2, order
        assert td["next", "unordered", "reward"].squeeze(-1).tolist() == used * 2, order
        assert td["next", "unordered", "observation"].squeeze(-1).tolist() == used * 2, order
        # a reset forgets the held state: warm-up again
        assert td["unordered", "valid"].squeeze(-1).tolist() == [False, False, True, True, True] * 2


def uninformed_ages(delays: list[int]) -> list[int]:
    """The age the uninformed agent reports at each step: ``t - (k - 1)`` once it has used ``k`` states."""
    ages, k = [], 0
    for t, u in enumerate(unordered_schedule(delays)):
        k += u.fresh
        ages.append(t - (k - 1) if u.valid else 0)
    return ages


def test_uninformed_reading_sequence_and_action_window():
    assert UnorderedRetiming().informed is True
    env = delayed_env(UnorderedRetiming(informed=False, with_reward=True), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    informed = delayed_env(UnorderedRetiming(with_reward=True), TraceDelay(TRACE)).rollout(10, StepPolicy(1))
    for key in ("observation", "valid", "fresh", "reward", "terminated"):  # the same states, in the same order
        assert torch.equal(steps_view(td, ("unordered", key)), steps_view(informed, ("unordered", key))), key
    #                                                      t = 0  1  2  3  4  5  6  7  8  9  10
    assert steps_view(td, ("unordered", "age")).squeeze(-1).tolist() == [0, 0, 2, 2, 2, 2, 2, 2, 3, 3, 3]
    aug = steps_view(td, ("unordered", "augmented"))
    # t = 5: s_4 (true age 1) taken for s_3, age 2: a_3, a_4; t = 7: s_3 (true age 4) taken for s_5: a_5, a_6;
    # t = 8: held, age 3: a_5 .. a_7
    assert aug[5].tolist() == torch.tensor([4, 0, 0, 0, 0, a(3), a(4), 2]).tolist()
    assert aug[7].tolist() == torch.tensor([3, 0, 0, 0, 0, a(5), a(6), 2]).tolist()
    assert aug[8].tolist() == torch.tensor([3, 0, 0, 0, a(5), a(6), a(7), 3]).tolist()
    assert "informed=False" in repr(UnorderedRetiming(informed=False))


def test_uninformed_equals_informed_when_the_states_arrive_in_order():
    rng = random.Random(3)
    for trace in ([0], [2], [3, 2, 1, 0], *([rng.randint(0, 3)] * 4 for _ in range(3))):
        env = [delayed_env(UnorderedRetiming(3, informed=i), TraceDelay(trace, o_max=3)) for i in (True, False)]
        tds = [e.rollout(40, StepPolicy(1)) for e in env]
        for key in ("observation", "augmented", "age", "valid", "fresh"):
            assert torch.equal(tds[0]["next", "unordered", key], tds[1]["next", "unordered", key]), (trace, key)


def test_uninformed_ages_on_random_scrambled_delays_and_its_bound():
    rng = random.Random(1)
    scrambled = 0
    for _ in range(30):
        o = rng.randint(1, 4)
        trace = [rng.randint(0, o) for _ in range(rng.randint(2, 9))]
        env = delayed_env(UnorderedRetiming(informed=False), TraceDelay(trace, o_max=o), max_steps=1000)
        td = env.rollout(60, StepPolicy(1))
        delays = [trace[n % len(trace)] for n in range(61)]
        got = steps_view(td, ("unordered", "age")).squeeze(-1).tolist()
        assert got == uninformed_ages(delays), trace
        assert max(got) <= o  # k >= t - o + 1: every state up to s_{t-o} has arrived and been queued
        true = [u.age if u.valid else 0 for u in unordered_schedule(delays)]
        scrambled += got != true
    assert scrambled > 0  # the traces did scramble the arrivals


def test_uninformed_batched_rows_reset_their_count():
    batched_equals_unbatched(functools.partial(UnorderedRetiming, informed=False), "unordered")


def test_uninformed_bad_arguments():
    with pytest.raises(TypeError, match="informed must be a bool, got informed=1"):
        UnorderedRetiming(informed=1)
    with pytest.raises(ValueError, match=r"informed=False .* needs order='arrival', got order='latest'"):
        UnorderedRetiming(order="latest", informed=False)
