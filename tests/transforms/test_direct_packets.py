"""``RandomDelay(inbox=False)``: the re-timers read its packets directly, without the inbox keys.

The inbox path is checked against hand-made references everywhere else; here the direct path
must give the same tensordicts, element for element, with the same specs and no inbox keys:

* every re-timer, and several re-timers on one ``RandomDelay`` (the first keeps the inbox for
  the next with ``del_keys=False``), unbatched and batched, with episode ends at different steps
  in different rows and a direct partial reset;
* inside ``ParallelEnv`` workers (the training factories' layout), after pickling and after
  ``clone()`` of the transforms (each copy reads its own ``RandomDelay``, also when stepped on without a reset);
* lost packets with ``on_missing="hold"`` and an estimated bound;
* a re-timer that cannot reach the packets (outside the workers that hold ``RandomDelay``)
  raises, naming the cause; ``inbox`` must be a bool.
"""

from __future__ import annotations

import contextlib
import functools
import pickle
import re

import pytest
import torch
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import LazyRetiming, LossyDelay, RandomDelay, TraceDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import RETIMERS, TRACE, delayed_counting_env, make_transforms, step_manually

KINDS = tuple(RETIMERS)
LENGTHS = (5, 8)


def policy(td):
    return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))


def assert_same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a.get(key), b.get(key)), key


def both(build):
    """Rollouts of ``build(inbox)`` for inbox True and False, from the same seed."""
    out = []
    for inbox in (True, False):
        env = build(inbox)
        torch.manual_seed(0)
        out.append((env, env.rollout(40, policy, break_when_any_done=False)))
    return out


@pytest.mark.parametrize("kinds", [(k,) for k in KINDS] + [KINDS])
def test_unbatched_streams_are_the_inbox_streams(kinds):
    (_, a), (env, b) = both(lambda inbox: delayed_counting_env(7, kinds, TRACE, inbox=inbox))
    assert_same(a, b)
    assert not any("delay" in str(k) for k in b.keys(True, True))
    assert "delay" not in env.observation_spec.keys()
    check_env_specs(env)


@pytest.mark.parametrize("kind", KINDS)
def test_batched_rows_with_their_own_episode_ends_and_a_partial_reset(kind):
    def build(inbox):
        return TransformedEnv(
            SerialEnv(2, [functools.partial(StepCountingEnv, max_steps=n) for n in LENGTHS]),
            make_transforms((kind,), trace=TRACE, inbox=inbox),
        )

    (ea, a), (eb, b) = both(build)
    assert_same(a, b)
    outs = []
    for env in (ea, eb):  # a direct partial reset of row 0 after 3 steps: row 1 runs on
        torch.manual_seed(1)
        td = env.reset()
        _, td = step_manually(env, td, 3, policy)
        td.set("_reset", torch.tensor([[True], [False]]))
        td = env.reset(td).exclude("_reset")
        outs.append(step_manually(env, td, 12, policy)[0])
    assert_same(*outs)


def test_lost_packets_held_and_an_estimated_bound():
    def build(inbox):
        delay = LossyDelay(TraceDelay([3, 1, 0, 2, 4, 1, 0]), p_loss=0.2)
        lazy = LazyRetiming("auto", o_cap=6, warmup=10, on_missing="hold")
        return TransformedEnv(
            StepCountingEnv(max_steps=9), Compose(RandomDelay(delay, generator="fork", inbox=inbox), lazy)
        )

    (ea, a), (eb, b) = both(build)
    assert_same(a, b)
    assert b["next", "lazy", "missing"].any()  # some states were substituted
    assert ea.transform[1].estimate == eb.transform[1].estimate is not None


@pytest.mark.slow
def test_inside_parallel_env_workers():
    def build(inbox):
        env = ParallelEnv(2, [functools.partial(delayed_counting_env, n, KINDS, TRACE, inbox=inbox) for n in LENGTHS])
        env.set_seed(0)
        return env

    envs = []
    try:
        outs = []
        for inbox in (True, False):
            env = build(inbox)
            envs.append(env)
            outs.append(env.rollout(30, policy, break_when_any_done=False))
        assert_same(*outs)
    finally:
        for env in envs:
            env.close()


@pytest.mark.parametrize("how", ["pickle", "clone"])
def test_copies_read_their_own_random_delay(how):
    env = delayed_counting_env(7, ("lazy", "ordered"), TRACE, inbox=False)
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    else:
        copy = TransformedEnv(StepCountingEnv(max_steps=7), env.transform.clone())
    torch.manual_seed(0)
    a = env.rollout(30, policy, break_when_any_done=False)
    torch.manual_seed(0)
    b = copy.rollout(30, policy, break_when_any_done=False)
    assert_same(a, b)
    src = copy.transform[0]
    assert all(t.__dict__["_source"] is src for t in copy.transform.transforms[1:])  # (Compose[1:] would clone them)


@pytest.mark.slow
def test_no_retimer_after_it_in_its_env_is_an_error(capfd):
    # a re-timer outside the ParallelEnv workers that hold RandomDelay(inbox=False) would read the
    # zeros ParallelEnv allocates for the declared inbox: refused at the workers' first reset
    def inner():
        return TransformedEnv(StepCountingEnv(max_steps=7), RandomDelay(UniformDelay(2), inbox=False))

    match = r"RandomDelay\(inbox=False, out_prefix='delay'\) writes no inbox, and no re-timer after it"
    with pytest.raises(ValueError, match=match):
        inner().reset()
    with pytest.raises(ValueError, match=match):  # the re-timer keeps the inbox: nobody drops its specs
        TransformedEnv(
            StepCountingEnv(), Compose(RandomDelay(UniformDelay(2), inbox=False), LazyRetiming(del_keys=False))
        ).reset()
    # spawned workers: they write to this test's captured stderr (a fork server's children write to the server's)
    base = ParallelEnv(2, inner, mp_start_method="spawn")
    try:  # the workers fail at their first reset, with the message in their log
        with pytest.raises(RuntimeError, match=r"worker \d dead"):
            TransformedEnv(base, LazyRetiming()).reset()
    finally:
        with contextlib.suppress(RuntimeError):  # closing reports the dead workers again
            base.close()
    assert re.search(match, capfd.readouterr().err)


def test_inbox_must_be_a_bool():
    with pytest.raises(TypeError, match="inbox must be a bool, got inbox=0"):
        RandomDelay(UniformDelay(2), inbox=0)
    assert "inbox=False" in repr(RandomDelay(UniformDelay(2), inbox=False))


def test_pickled_and_cloned_transforms_carry_no_packets_of_a_step():
    """``packets()`` are views of this step's buffers: a pickled or cloned ``RandomDelay`` drops them
    (its own next reset or step rebuilds them from its own buffers), as it drops its other views."""
    delay = RandomDelay(UniformDelay(3), inbox=False)
    env = TransformedEnv(StepCountingEnv(), Compose(delay, LazyRetiming()))
    env.rollout(5, policy)
    assert "_packets" in delay.__dict__ and "_views" in delay.__dict__
    for copy in (pickle.loads(pickle.dumps(delay)), delay.clone()):
        assert "_packets" not in copy.__dict__ and "_views" not in copy.__dict__
        assert torch.equal(copy.obs_hist, delay.obs_hist) and copy.obs_hist is not delay.obs_hist


def test_copies_of_a_stepped_env_go_on_without_a_reset_reading_their_own_random_delay():
    """The link to ``RandomDelay(inbox=False)`` is derived: a cloned or pickled re-timer drops it and
    links again at its first read, so a copy stepped without a reset reads its own packets, not the
    original's packets of the original's last step."""
    env = delayed_counting_env(7, ("lazy", "ordered"), TRACE, inbox=False)
    torch.manual_seed(0)
    td = env.rollout(4, policy, break_when_any_done=False)[-1]["next"].clone()
    for t in env.transform.transforms[1:]:  # (Compose[1:] would clone them)
        assert "_source" in t.__dict__
        assert "_source" not in t.clone().__dict__ and "_source" not in pickle.loads(pickle.dumps(t)).__dict__
    pickled = pickle.loads(pickle.dumps(env))
    cloned = TransformedEnv(pickle.loads(pickle.dumps(env.base_env)), env.transform.clone())
    runs = []
    for e in (cloned, pickled, env):  # the copies step first: the original's packets are still its 4th step's
        torch.manual_seed(1)
        runs.append(e.rollout(20, policy, break_when_any_done=False, auto_reset=False, tensordict=td.clone()))
        src = e.transform[0]
        assert all(t.__dict__["_source"] is src for t in e.transform.transforms[1:])
    assert_same(runs[0], runs[2])
    assert_same(runs[1], runs[2])
