"""What every re-timer must do (the shared machinery of ``lazy_torchrl/transforms/_retiming.py``).

Each test runs for the five re-timers (lazy, ordered, unordered in arrival and latest order, newest): agreement with the plain-Python
references of ``_reference.py`` over many random traces, never reading the undelayed
observation, lost packets raising a ``RuntimeError`` exactly when a state is overdue, batched
equal to unbatched, and the ``del_keys`` behaviour.
"""

from __future__ import annotations

from functools import partial

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lazy_torchrl import (
    ConstantDelay,
    LazyRetiming,
    NewestRetiming,
    OrderedRetiming,
    TraceDelay,
    UniformDelay,
    UnorderedRetiming,
)

from ._reference import (
    TRACE,
    DropPackets,
    StepPolicy,
    assert_matches_reference,
    batched_equals_unbatched,
    del_keys_behaviour,
    delayed_env,
    random_reference_check,
    scrambled_equals_plain,
    step_of_runtime_error,
)

RETIMERS = pytest.mark.parametrize(
    "cls, prefix, seed",
    [
        (LazyRetiming, "lazy", 0),
        (OrderedRetiming, "ordered", 1),
        (UnorderedRetiming, "unordered", 2),
        (partial(UnorderedRetiming, order="latest"), "unordered_latest", 3),
        (NewestRetiming, "newest", 4),
    ],
    ids=["lazy", "ordered", "unordered", "unordered_latest", "newest"],
)


@RETIMERS
def test_matches_reference_on_many_random_traces(cls, prefix, seed):
    assert random_reference_check(prefix, cls, seed=seed) == 200


@RETIMERS
@settings(max_examples=30, deadline=None, database=None)
@given(data=st.data())
def test_matches_reference_unbatched(cls, prefix, seed, data):
    o_max = data.draw(st.integers(0, 5), label="o_max")
    o = o_max + data.draw(st.integers(0, 2), label="extra")
    trace = data.draw(st.lists(st.integers(0, o_max), min_size=1, max_size=15), label="trace")
    max_steps = data.draw(st.integers(1, 12), label="max_steps")
    env = delayed_env(cls(o, with_reward=True), TraceDelay(trace, o_max=o_max), max_steps, action_dim=2)
    policy = StepPolicy(2)
    td = env.rollout(20, policy, break_when_any_done=False)
    assert_matches_reference(td, prefix, trace, max_steps, o, policy.actions, with_reward=True)


@RETIMERS
def test_does_not_read_the_undelayed_observation(cls, prefix, seed):
    scrambled_equals_plain(cls, prefix, lambda: UniformDelay(3))


@RETIMERS
@pytest.mark.parametrize(
    "delay, generation, step",
    [
        (TraceDelay(TRACE), None, 3),  # all packets lost: s_0 is overdue at 0 + 3
        (ConstantDelay(0), None, 0),  # o_max 0: s_0 is due at the reset itself
        (TraceDelay([1, 2, 0, 3, 1]), 2, 5),  # s_2 would arrive at 2, overdue at 5 (not at 2, 3, 4)
        (ConstantDelay(3), 4, 7),
        (TraceDelay([1, 2, 0, 3, 1]), 40, None),  # no packet lost: no error
    ],
)
def test_lost_packet_raises_when_overdue(cls, prefix, seed, delay, generation, step):
    env = delayed_env(cls(), delay, between=[DropPackets(generation)])
    assert step_of_runtime_error(env) == step


@RETIMERS
def test_batched_equals_unbatched(cls, prefix, seed):
    batched_equals_unbatched(cls, prefix)


@RETIMERS
def test_del_keys(cls, prefix, seed):
    del_keys_behaviour(cls, prefix)
