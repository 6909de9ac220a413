"""Bad input to the delay transforms: the right exception, naming the argument.

Every bad argument gives a ``ValueError`` (``TypeError`` for a wrong type) whose message names
the argument. Arguments that can only be checked against an env (unknown keys, a re-timer
``o_max`` below the delay model's, a re-timer without ``RandomDelay`` before it) fail when the
specs are built: on ``env.observation_spec`` or on ``env.reset()`` (or already when the
``TransformedEnv`` is built). A transform called outside an env (or on stored data) raises
``NotImplementedError``, as TorchRL's env-only transforms do; a lost packet and a trace with the
wrong number of rows are runtime errors.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import (
    ConstantDelay,
    DelayDistribution,
    LazyRetiming,
    RandomDelay,
    TraceDelay,
    UniformDelay,
)
from lazy_torchrl.envs import RETIMERS as RETIMER_BY_NAME
from lazy_torchrl.envs import StepCountingEnv

RETIMERS = list(RETIMER_BY_NAME.values())
ids = [r.__name__ for r in RETIMERS]


def _both(make_env, exc, match):
    """A spec-level error shows on reading the specs and on resetting (or on building the env)."""
    with pytest.raises(exc, match=match):
        make_env().observation_spec
    with pytest.raises(exc, match=match):
        make_env().reset()


# -- RandomDelay --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad", ["uniform", 3, None, [0.5, 0.5], UniformDelay], ids=["str", "int", "None", "list", "class"]
)
def test_random_delay_needs_a_delay_distribution(bad):
    with pytest.raises((TypeError, ValueError), match="delay"):
        RandomDelay(bad)


def test_random_delay_in_keys_must_be_distinct_keys():
    # several keys are one packet (tests/transforms/test_structured.py); none, or a key twice, is an error
    with pytest.raises(ValueError, match="in_keys must name one or more distinct state keys"):
        RandomDelay(UniformDelay(2), in_keys=["observation", "observation"])
    with pytest.raises(ValueError, match="in_keys must name one or more distinct state keys"):
        RandomDelay(UniformDelay(2), in_keys=[])
    assert RandomDelay(UniformDelay(2), in_keys=["observation", "other"]).in_keys == ["observation", "other"]


@pytest.mark.parametrize("arg", ["in_keys", "reward_key", "terminated_key"])
def test_random_delay_key_of_wrong_type(arg):
    kw = {arg: [3] if arg == "in_keys" else 3}
    with pytest.raises(TypeError, match=arg):
        RandomDelay(UniformDelay(2), **kw)


@pytest.mark.parametrize("arg", ["in_keys", "reward_key", "terminated_key"])
def test_random_delay_unknown_key(arg):
    kw = {arg: ["nope"] if arg == "in_keys" else "nope"}

    def make():
        return TransformedEnv(StepCountingEnv(), RandomDelay(UniformDelay(2), **kw))

    _both(make, ValueError, arg)


def test_random_delay_unknown_nested_key():
    def make():
        return TransformedEnv(StepCountingEnv(), RandomDelay(UniformDelay(2), in_keys=[("obs", "nope")]))

    _both(make, ValueError, "in_keys")


def test_random_delay_bad_out_prefix_and_generator():
    with pytest.raises(ValueError, match="out_prefix"):
        RandomDelay(UniformDelay(2), out_prefix="")
    with pytest.raises((TypeError, ValueError), match="generator"):
        RandomDelay(UniformDelay(2), generator=0)


# -- re-timers ----------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
@pytest.mark.parametrize("bad", [-1, -5])
def test_retimer_negative_o_max(cls, bad):
    with pytest.raises(ValueError, match="o_max"):
        cls(o_max=bad)


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
@pytest.mark.parametrize("bad", [1.5, "3", True, torch.tensor([2, 3])], ids=["float", "str", "bool", "tensor"])
def test_retimer_o_max_of_wrong_type(cls, bad):
    with pytest.raises((TypeError, ValueError), match="o_max"):
        cls(o_max=bad)


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
@pytest.mark.parametrize("o_delay,o_ret", [(2, 1), (3, 0), (5, 4)])
def test_retimer_o_max_below_delay_o_max(cls, o_delay, o_ret):
    def make():
        return TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(o_delay)), cls(o_max=o_ret)))

    _both(make, ValueError, "o_max")


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
@pytest.mark.parametrize("o_ret", [None, 2, 6])
def test_retimer_o_max_at_or_above_delay_o_max_is_fine(cls, o_ret):
    env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(2)), cls(o_max=o_ret)))
    env.rollout(3)


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_without_random_delay(cls):
    def make():
        return TransformedEnv(StepCountingEnv(), cls())

    _both(make, ValueError, "in_prefix")


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_in_prefix_not_matching_random_delay(cls):
    def make():
        return TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(2), out_prefix="d2"), cls()))

    _both(make, ValueError, "in_prefix")
    # with the matching prefix it works
    env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(2), out_prefix="d2"), cls(in_prefix="d2")))
    env.rollout(3)


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_before_random_delay(cls):
    """The inbox must exist when the re-timer's specs are built: order matters in a Compose."""

    def make():
        return TransformedEnv(StepCountingEnv(), Compose(cls(), RandomDelay(UniformDelay(2))))

    _both(make, ValueError, "in_prefix")


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_after_a_retimer_that_consumed_the_inbox(cls):
    """The first re-timer removes the inbox by default: a second one finds no inbox."""

    def make():
        return TransformedEnv(
            StepCountingEnv(), Compose(RandomDelay(UniformDelay(2)), LazyRetiming(out_prefix="first"), cls())
        )

    _both(make, ValueError, "in_prefix")
    # keeping the inbox for the next re-timer works
    TransformedEnv(
        StepCountingEnv(),
        Compose(RandomDelay(UniformDelay(2)), LazyRetiming(out_prefix="first", del_keys=False), cls()),
    ).rollout(3)


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_unknown_action_key(cls):
    def make():
        return TransformedEnv(StepCountingEnv(), Compose(RandomDelay(UniformDelay(2)), cls(action_key="nope")))

    _both(make, ValueError, "action_key")


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_retimer_bad_prefix_and_key_types(cls):
    with pytest.raises(ValueError, match="in_prefix"):
        cls(in_prefix="")
    with pytest.raises(ValueError, match="out_prefix"):
        cls(out_prefix="")
    with pytest.raises((TypeError, ValueError), match="action_key"):
        cls(action_key=5)


# -- runtime errors -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "make",
    [lambda: RandomDelay(UniformDelay(2))] + [lambda c=c: c() for c in RETIMERS],
    ids=["RandomDelay"] + ids,
)
def test_transform_called_outside_an_env(make):
    t = make()
    td = TensorDict(
        observation=torch.zeros(1),
        action=torch.zeros(1),
        reward=torch.zeros(1),
        terminated=torch.zeros(1, dtype=torch.bool),
        batch_size=[],
    )
    with pytest.raises(NotImplementedError, match="only works inside an environment"):  # TorchRL's convention
        t(td)


@pytest.mark.parametrize(
    "make",
    [lambda: RandomDelay(UniformDelay(2))] + [lambda c=c: c() for c in RETIMERS],
    ids=["RandomDelay"] + ids,
)
def test_transform_called_through_call_gives_the_clear_error(make):
    # TorchRL applies a transform to data outside an env through ``_call`` (a Compose called
    # directly, a replay buffer transform): the clear message, not "_apply_transform is not coded"
    td = TensorDict(observation=torch.zeros(1), batch_size=[])
    with pytest.raises(NotImplementedError, match="only works inside an environment"):
        make()._call(td)
    with pytest.raises(NotImplementedError, match="only works inside an environment"):
        Compose(make())(td)


@pytest.mark.parametrize("cls", [ConstantDelay, UniformDelay], ids=["ConstantDelay", "UniformDelay"])
def test_numpy_integers_are_integers(cls):
    import numpy as np

    assert cls(np.int64(2)).o_max == 2 and cls(np.int32(3)).o_max == 3
    for c in RETIMERS:
        assert c(o_max=np.int64(4)).o_max == 4 and type(c(o_max=np.int64(4)).o_max) is int
    with pytest.raises(TypeError, match=r"must be an integer, got np.True_"):
        cls(np.bool_(True))
    with pytest.raises(TypeError, match=r"must be an integer, got np.float64"):
        cls(np.float64(2.5))


def test_transforms_called_on_stored_data_of_an_env():
    """Even inside an env, calling the transform on stored data (not a step) is refused."""
    env = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(UniformDelay(2)), *[c(del_keys=False) for c in RETIMERS])
    )
    data = env.rollout(4)
    for t in env.transform:
        with pytest.raises(NotImplementedError, match="only works inside an environment"):
            t(data[-1].clone())


class _LyingDelay(DelayDistribution):
    """Claims o_max=2 but delays the state generated at step 2 by 5 steps: a lost packet."""

    def __init__(self):
        super().__init__(2)

    def pmf(self):
        return torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)

    def draw(self, step, state, generator=None):
        return torch.where(step == 2, 5, 0), state


@pytest.mark.parametrize("cls", RETIMERS, ids=ids)
def test_lost_packet_is_a_runtime_error(cls):
    env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(_LyingDelay()), cls()))
    with pytest.raises(RuntimeError, match=r"arrive|lost"):
        env.rollout(8)
    # the same env with honest delays runs
    TransformedEnv(StepCountingEnv(), Compose(RandomDelay(ConstantDelay(2)), cls())).rollout(8)


def test_trace_rows_must_match_the_batch():
    env = TransformedEnv(
        StepCountingEnv(batch_size=[2]), Compose(RandomDelay(TraceDelay([[1, 0], [0, 1], [1, 1]])), LazyRetiming())
    )
    with pytest.raises(ValueError, match="rows"):
        env.reset()
    # one row per batch element, or a single row, is fine
    for trace in ([[1, 0], [0, 1]], [[1, 0]]):
        TransformedEnv(
            StepCountingEnv(batch_size=[2]), Compose(RandomDelay(TraceDelay(trace)), LazyRetiming())
        ).rollout(3)


def test_constant_delay_env_runs_for_reference():
    """The same constructions with good arguments run: the failures above are the arguments'."""
    env = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(ConstantDelay(2)), *[c(del_keys=c is RETIMERS[-1]) for c in RETIMERS])
    )
    td = env.rollout(5)
    assert td["lazy", "valid"].squeeze(-1).tolist() == [False, False, True, True, True]
