"""``RandomActionDelay``: every sent action arrives after its delay; the newest arrived one is applied.

* exact sequences on ``StepCountingEnv(echo_action=True)`` (whose ``"last_action"`` reveals the
  applied action): zeros until the first arrival, an older action arriving after a newer one
  discarded, the held action kept while nothing newer arrives, a reset dropping the actions in
  flight; the plain-Python reference over random traces and episode lengths (hypothesis);
* ``ConstantDelay(0)`` is the undelayed env, ``ConstantDelay(k)`` shifts the actions by ``k``;
* batched rows, a partial reset, ``SerialEnv`` / ``ParallelEnv`` with the transform inside and
  outside, ``check_env_specs``;
* state: ``clone``, ``state_dict`` into a fresh instance and pickling continue exactly; bounded
  memory; randomness from the global RNG, a generator or a forked one;
* what a re-timer records: the applied action in the same ``Compose``, the sent one in an outer
  ``TransformedEnv(..., auto_unwrap=False)``;
* errors: bad arguments, stepping before a reset, calls outside an env.
"""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from lazy_torchrl import (
    ConstantDelay,
    LazyRetiming,
    MarkovModulatedDelay,
    NewestRetiming,
    OrderedRetiming,
    RandomActionDelay,
    RandomDelay,
    TraceDelay,
    UniformDelay,
    UnorderedRetiming,
)
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import actuated_counting_env

from ._actuation import actuated_env, episode_delays, expected_applied, newest_schedule
from ._reference import StepPolicy

STATEFUL = MarkovModulatedDelay(probs=[[0.6, 0.4, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]], transition=[[0.9, 0.1], [0.3, 0.7]])


def applied(td):
    """The applied actions of a rollout: what the env echoes after each step."""
    return td["next", "last_action"]


def test_exact_sequence_newest_arrival_held_and_late_arrivals_discarded():
    # a_0 due at 2, a_1 at 1, a_2 at 5, a_3 at 3, a_4 at 4; the trace cycles: a_5 at 7, a_6 at 6, a_8 at 8
    env = actuated_env(RandomActionDelay(TraceDelay([2, 0, 3, 0, 0])))
    policy = StepPolicy(1)
    td = env.rollout(9, policy)
    a = [row[0] for row in policy.actions]
    want = [0.0, a[1], a[1], a[3], a[4], a[4], a[6], a[6], a[8]]
    # t=0: nothing arrived; t=2: a_0 arrives after a_1 (discarded, a_1 held); t=5: a_2 is older than a_4
    # (discarded); t=7: a_5 arrives after a_6 (discarded)
    assert applied(td).squeeze(-1).tolist() == torch.tensor(want).tolist()
    assert td["action"].squeeze(-1).tolist() == torch.tensor(a).tolist()  # the rollout keeps the sent actions


@settings(max_examples=40, deadline=None, database=None)
@given(data=st.data())
def test_random_traces_match_the_reference(data):
    a_max = data.draw(st.integers(0, 5), label="a_max")
    trace = data.draw(st.lists(st.integers(0, a_max), min_size=1, max_size=12), label="trace")
    max_steps = data.draw(st.integers(1, 12), label="max_steps")
    dim = data.draw(st.integers(1, 2), label="action_dim")
    env = actuated_env(RandomActionDelay(TraceDelay(trace, o_max=a_max)), max_steps, action_dim=dim)
    policy = StepPolicy(dim)
    frames = 3 * max_steps + 1  # several episodes: a reset drops the actions in flight
    td = env.rollout(frames, policy, break_when_any_done=False)
    want = expected_applied(
        lambda n: newest_schedule(episode_delays(trace, n), a_max), max_steps, frames, policy.actions
    )
    assert torch.equal(applied(td), want)


def test_zero_delay_is_the_undelayed_env_and_a_constant_delay_shifts():
    td = actuated_env(RandomActionDelay(ConstantDelay(0)), action_dim=2).rollout(6, StepPolicy(2))
    assert torch.equal(applied(td), td["action"])
    td = actuated_env(RandomActionDelay(ConstantDelay(3)), action_dim=2).rollout(8, StepPolicy(2))
    assert not applied(td)[:3].any()
    assert torch.equal(applied(td)[3:], td["action"][:-3])


def test_reset_drops_the_actions_in_flight():
    # max_steps 3 with delay 2: a_0 is applied at step 2, a_1 and a_2 are still in flight at the end
    env = actuated_env(RandomActionDelay(ConstantDelay(2)), max_steps=3)
    policy = StepPolicy(1)
    td = env.rollout(6, policy, break_when_any_done=False)
    a = [row[0] for row in policy.actions]
    assert applied(td).squeeze(-1).tolist() == torch.tensor([0.0, 0.0, a[0], 0.0, 0.0, a[3]]).tolist()


def test_lost_actions_are_never_applied():
    class Late(UniformDelay):  # a model that breaks its bound: every action is later than o_max
        def sample(self, shape=(), generator=None):
            return torch.full(torch.Size(shape), self.o_max + 1)

    td = actuated_env(RandomActionDelay(Late(2))).rollout(8, StepPolicy(1))
    assert not applied(td).any()  # the actuator keeps its no-op: no action arrived


def test_batched_rows_equal_their_own_trace():
    seq = [[2, 0, 1, 2], [0, 2, 2, 1]]
    env = actuated_env(RandomActionDelay(TraceDelay(seq)), max_steps=5, batch_size=[2])
    policy = StepPolicy(1, batch=2)
    td = env.rollout(12, policy, break_when_any_done=False)
    for r in range(2):
        sent = [frame[r] for frame in policy.actions]
        want = expected_applied(lambda n: newest_schedule(episode_delays(seq[r], n), 2), 5, 12, sent)  # noqa: B023
        assert torch.equal(applied(td)[r], want), r


def test_partial_reset_restarts_its_row_only():
    env = actuated_env(RandomActionDelay(TraceDelay([[1, 0, 2], [2, 2, 0]])), batch_size=[2])
    policy = StepPolicy(1, batch=2)
    td = env.reset()
    out = []
    for k in range(9):
        if k == 4:  # reset row 0 only
            td.set("_reset", torch.tensor([[True], [False]]))
            td = env.reset(td)
        td = env.step(policy(td))
        out.append(td["next", "last_action"].clone())
        td = step_mdp(td, keep_other=True)
    got = torch.stack(out, 1)
    sent = [[frame[r] for frame in policy.actions] for r in range(2)]
    row1 = expected_applied(lambda n: newest_schedule(episode_delays([2, 2, 0], n), 2), 1000, 9, sent[1])
    assert torch.equal(got[1], row1)  # row 1 continues as if nothing happened
    first, second = newest_schedule(episode_delays([1, 0, 2], 4), 2), newest_schedule(episode_delays([1, 0, 2], 5), 2)
    row0 = [[0.0] if m is None else sent[0][m] for m in first] + [
        [0.0] if m is None else sent[0][4 + m] for m in second
    ]
    assert torch.equal(got[0], torch.tensor(row0))  # row 0 restarts: its actions in flight are dropped


def _counting_workers(lengths, trace, inside: bool):
    fns = [
        functools.partial(actuated_counting_env, "newest", trace, n)
        if inside
        else functools.partial(StepCountingEnv, n, echo_action=True)
        for n in lengths
    ]
    return fns


@pytest.mark.parametrize(
    "batched", [SerialEnv, pytest.param(ParallelEnv, marks=pytest.mark.slow)], ids=["serial", "parallel"]
)
def test_transform_inside_and_outside_a_batched_env(batched):
    lengths, trace = (5, 8), [2, 0, 1, 2, 0]

    def policy(td):  # deterministic in the true step index, so that both layouts act the same
        return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))

    inside = batched(2, _counting_workers(lengths, trace, True))
    outside = TransformedEnv(batched(2, _counting_workers(lengths, trace, False)), RandomActionDelay(TraceDelay(trace)))
    try:
        a = inside.rollout(30, policy, break_when_any_done=False)
        b = outside.rollout(30, policy, break_when_any_done=False)
        check_env_specs(outside)
        assert torch.equal(applied(a), applied(b))
        for r, n in enumerate(lengths):  # and each row is its own env alone
            alone = actuated_env(RandomActionDelay(TraceDelay(trace)), n).rollout(30, policy, break_when_any_done=False)
            assert torch.equal(applied(a)[r], applied(alone)), r
    finally:
        inside.close()
        outside.close()


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_specs(batch_size):
    env = actuated_env(RandomActionDelay(UniformDelay(2)), max_steps=6, action_dim=2, batch_size=batch_size)
    check_env_specs(env)
    assert env.full_action_spec["action"].shape == torch.Size(batch_size) + (2,)
    assert set(env.observation_spec.keys()) == {"observation", "last_action"}  # it writes no key


def test_specs_on_inverted_pendulum():
    pytest.importorskip("mujoco")
    from torchrl.envs import GymEnv

    env = TransformedEnv(GymEnv("InvertedPendulum-v5"), RandomActionDelay(UniformDelay(3)))
    check_env_specs(env)


# -- state ------------------------------------------------------------------------------------
def _stepped(delay, steps=40, generator="fork"):
    env = actuated_env(RandomActionDelay(delay, generator=generator), max_steps=10**6)
    torch.manual_seed(0)
    td = env.reset()
    policy = StepPolicy(1)
    for _ in range(steps):
        td = step_mdp(env.step(policy(td)), keep_other=True)
    return env, td


def _continue(env, td, steps, global_seed):
    torch.manual_seed(global_seed)
    policy = StepPolicy(1)
    out = []
    for _ in range(steps):
        nxt = env.step(policy(td))
        out.append(nxt["next", "last_action"].clone())
        td = step_mdp(nxt, keep_other=True)
    return torch.stack(out)


@pytest.mark.parametrize("delay", [UniformDelay(3), STATEFUL], ids=repr)
@pytest.mark.parametrize("how", ["clone", "state_dict_fresh_instance", "pickle"])
def test_state_survives_clone_state_dict_and_pickle(delay, how):
    """A copy mid-episode applies exactly the original's actions, whatever the global RNG does
    (the actions in flight, the held action and the private generator travel with it)."""
    env, td = _stepped(delay, steps=300)  # past a block of 256 i.i.d. draws
    t = env.transform[0]
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    else:
        if how == "clone":
            fresh = t.clone()
        else:
            fresh = RandomActionDelay(delay, generator="fork")
            fresh.load_state_dict(t.state_dict())
        copy = actuated_env(fresh, max_steps=10**6)
        copy.base_env.load_state_dict(env.base_env.state_dict())
    b = _continue(copy, td, 60, global_seed=99)
    a = _continue(env, td, 60, global_seed=1)
    assert torch.equal(a, b)
    if how == "clone":
        assert all(x is not y for x, y in zip(fresh.buffers(), t.buffers()))


def test_bounded_memory():
    env, td = _stepped(UniformDelay(3), steps=10, generator=None)
    before = {k: v.shape for k, v in env.transform[0].state_dict().items()}
    policy = StepPolicy(1)
    for _ in range(1000):
        td = step_mdp(env.step(policy(td)), keep_other=True)
    assert {k: v.shape for k, v in env.transform[0].state_dict().items()} == before


def _applied_under(seed, generator=None, delay=None):
    env = actuated_env(RandomActionDelay(delay or UniformDelay(3), generator=generator), max_steps=25)
    torch.manual_seed(seed)
    return applied(env.rollout(60, StepPolicy(1), break_when_any_done=False))


def test_randomness_global_rng_generator_and_fork():
    assert torch.equal(_applied_under(3), _applied_under(3))
    assert not torch.equal(_applied_under(3), _applied_under(4))
    gen = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    assert torch.equal(_applied_under(0, gen(1)), _applied_under(99, gen(1)))  # the global RNG does not matter
    assert not torch.equal(_applied_under(0, gen(1)), _applied_under(0, gen(2)))
    assert torch.equal(_applied_under(5, "fork"), _applied_under(5, "fork"))

    def next_global_draw(delay):
        _applied_under(7, "fork", delay)
        return torch.rand(1)

    # with a forked generator the global stream sees one draw per full reset, whatever the model
    assert torch.equal(next_global_draw(UniformDelay(3)), next_global_draw(ConstantDelay(3)))


@pytest.mark.slow
def test_parallel_env_workers_differ_and_reproduce():
    def run(*seeds):  # one ParallelEnv, a rollout after each seed
        env = ParallelEnv(2, functools.partial(actuated_counting_env, "newest", None, 200))
        try:
            out = []
            for seed in seeds:
                env.set_seed(seed)
                out.append(applied(env.rollout(40, StepPolicy(1, batch=2))))
            return out
        finally:
            env.close()

    (a, c), (b,) = run(11, 12), run(11)  # the same seed in a second ParallelEnv
    assert not torch.equal(a[0], a[1]) and torch.equal(a, b) and not torch.equal(a, c)


# -- what a re-timer records ------------------------------------------------------------------
def test_a_retimer_records_the_applied_action_in_the_same_compose_and_the_sent_one_outside():
    policy = StepPolicy(1)
    same = actuated_env(RandomActionDelay(ConstantDelay(1)), after=[RandomDelay(ConstantDelay(0)), LazyRetiming(1)])
    td = same.rollout(5, policy)
    assert torch.equal(td["next", "lazy", "augmented"][:, 1:], applied(td))  # [s_t, the action recorded at step t]
    inner = actuated_env(RandomActionDelay(ConstantDelay(1)))
    outer = TransformedEnv(inner, Compose(RandomDelay(ConstantDelay(0)), LazyRetiming(1)), auto_unwrap=False)
    td = outer.rollout(5, StepPolicy(1))
    assert torch.equal(td["next", "lazy", "augmented"][:, 1:], td["action"])
    assert torch.equal(applied(td)[1:], td["action"][:-1])


# -- errors -----------------------------------------------------------------------------------
def test_bad_arguments():
    with pytest.raises(TypeError, match=r"delay must be a DelayDistribution.*3"):
        RandomActionDelay(3)
    with pytest.raises(TypeError, match="action_key"):
        RandomActionDelay(UniformDelay(2), action_key=5)
    with pytest.raises(ValueError, match=r"generator.*'forked'"):
        RandomActionDelay(UniformDelay(2), generator="forked")
    with pytest.raises(TypeError, match="generator"):
        RandomActionDelay(UniformDelay(2), generator=7)
    with pytest.raises(
        ValueError, match=r"action_key: 'act' is not an action key of the env \(actions: \['action'\]\)"
    ):
        actuated_env(RandomActionDelay(UniformDelay(2), action_key="act")).reset()
    assert repr(RandomActionDelay(UniformDelay(2), generator="fork")) == (
        "RandomActionDelay(delay=UniformDelay(o_max=2, o_min=0), a_max=2, action_key='action', generator='fork')"
    )


def test_stepping_before_a_reset_and_calls_outside_an_env():
    env = actuated_env(RandomActionDelay(UniformDelay(2)))
    td = TensorDict(observation=torch.zeros(1), last_action=torch.zeros(1), action=torch.zeros(1))
    with pytest.raises(RuntimeError, match="before it was reset"):
        env.step(td)
    t = RandomActionDelay(UniformDelay(2))
    for call in (t.inv, t._inv_call, t, t._call):
        with pytest.raises(NotImplementedError, match="only works inside an environment"):
            call(td.clone())
    env.reset()
    with pytest.raises(KeyError, match="no 'action'"):
        env.transform[0]._inv_call(TensorDict(observation=torch.zeros(1)))


def test_numpy_delay_bound_and_dtype_of_the_applied_action():
    t = RandomActionDelay(ConstantDelay(np.int64(2)))
    assert t.a_max == 2 and type(t.a_max) is int
    td = actuated_env(t).rollout(4, StepPolicy(1))
    assert applied(td).dtype == td["action"].dtype


# -- the action age (age_key) -------------------------------------------------------------------
AGE = ("actuator", "age")


def ages_of(schedule, a_max: int) -> list[int]:
    """The reference action age of every step of a ``newest_schedule``: ``t - m`` for the applied ``a_m``,
    ``t + 1`` for the episode's no-op (sent at step -1), at most ``a_max + 1``."""
    return [min(t + 1 if m is None else t - m, a_max + 1) for t, m in enumerate(schedule)]


def test_action_age_exact_sequence_and_the_applied_action_it_names():
    env = actuated_env(RandomActionDelay(TraceDelay([2, 0, 3, 0, 0]), age_key=AGE))
    policy = StepPolicy(1)
    td = env.rollout(9, policy)
    # t=0: the no-op (sent at -1); t=1: a_1; t=2: a_1 again (a_0 arrives late); t=5: a_4 (a_2 late); t=7: a_6
    assert td[("next", *AGE)].squeeze(-1).tolist() == [1, 0, 1, 0, 0, 1, 0, 1, 0]
    assert td[AGE].squeeze(-1).tolist() == [1, 1, 0, 1, 0, 0, 1, 0, 1]  # the first state carries 1 (rlrd's beta)
    sent = [0.0] + [row[0] for row in policy.actions]  # index k + 1: a_k; index 0: the no-op a_{-1}
    named = [sent[t - b + 1] for t, b in enumerate(td[("next", *AGE)].squeeze(-1).tolist())]
    assert applied(td).squeeze(-1).tolist() == torch.tensor(named).tolist()  # u_t = a_{t - β_t}
    assert td[("next", *AGE)].dtype == torch.int64


@settings(max_examples=40, deadline=None, database=None)
@given(data=st.data())
def test_action_age_on_random_traces_matches_the_reference(data):
    a_max = data.draw(st.integers(0, 5), label="a_max")
    trace = data.draw(st.lists(st.integers(0, a_max), min_size=1, max_size=12), label="trace")
    max_steps = data.draw(st.integers(1, 12), label="max_steps")
    env = actuated_env(RandomActionDelay(TraceDelay(trace, o_max=a_max), age_key=AGE), max_steps)
    frames = 3 * max_steps + 1
    td = env.rollout(frames, StepPolicy(1), break_when_any_done=False)
    episode = ages_of(newest_schedule(episode_delays(trace, max_steps), a_max), a_max)
    want = [episode[k % max_steps] for k in range(frames)]
    assert td[("next", *AGE)].squeeze(-1).tolist() == want
    first = [k for k in range(frames) if k % max_steps == 0]  # every episode's first state carries 1
    assert td[AGE].squeeze(-1)[first].tolist() == [1] * len(first)
    assert int(td[("next", *AGE)].max()) <= max(a_max, 1)


def test_action_age_saturates_at_a_max_plus_one_when_actions_are_lost():
    class Late(UniformDelay):  # every action is later than o_max: never applied
        def sample(self, shape=(), generator=None):
            return torch.full(torch.Size(shape), self.o_max + 1)

    td = actuated_env(RandomActionDelay(Late(2), age_key=AGE)).rollout(6, StepPolicy(1))
    assert td[("next", *AGE)].squeeze(-1).tolist() == [1, 2, 3, 3, 3, 3]  # a_max + 1: older than any kept


def test_action_age_partial_reset_restarts_its_row_only():
    env = actuated_env(RandomActionDelay(TraceDelay([[1, 0, 2], [2, 2, 0]]), age_key=AGE), batch_size=[2])
    policy = StepPolicy(1, batch=2)
    td = env.reset()
    assert td[AGE].squeeze(-1).tolist() == [1, 1]
    out, at_reset = [], None
    for k in range(9):
        if k == 4:  # reset row 0 only
            td.set("_reset", torch.tensor([[True], [False]]))
            td = env.reset(td)
            at_reset = td[AGE].squeeze(-1).tolist()
        td = env.step(policy(td))
        out.append(td[("next", *AGE)].squeeze(-1).clone())
        td = step_mdp(td, keep_other=True)
    got = torch.stack(out, 1)
    row1 = ages_of(newest_schedule(episode_delays([2, 2, 0], 9), 2), 2)
    row0 = ages_of(newest_schedule(episode_delays([1, 0, 2], 4), 2), 2)
    row0 += ages_of(newest_schedule(episode_delays([1, 0, 2], 5), 2), 2)
    assert got[1].tolist() == row1  # row 1 continues as if nothing happened
    assert got[0].tolist() == row0  # row 0 restarts: the no-op again, sent at -1
    assert at_reset == [1, row1[3]]  # the reset row's first state carries 1, the other row its last age


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_action_age_specs(batch_size):
    env = actuated_env(
        RandomActionDelay(UniformDelay(2), age_key=AGE), max_steps=6, action_dim=2, batch_size=batch_size
    )
    check_env_specs(env)
    spec = env.observation_spec[AGE]
    assert spec.shape == torch.Size(batch_size) + (1,) and spec.dtype == torch.int64
    assert (spec.space.low.max().item(), spec.space.high.min().item()) == (0, 3)  # 0 .. a_max + 1
    td = env.rollout(20, StepPolicy(2, batch=batch_size[0] if batch_size else None), break_when_any_done=False)
    assert spec.is_in(td[..., -1][("next", *AGE)])


def test_action_age_batched_rows_equal_their_own_trace():
    seq = [[2, 0, 1, 2], [0, 2, 2, 1]]
    env = actuated_env(RandomActionDelay(TraceDelay(seq), age_key=AGE), max_steps=5, batch_size=[2])
    td = env.rollout(12, StepPolicy(1, batch=2), break_when_any_done=False)
    for r in range(2):
        episode = ages_of(newest_schedule(episode_delays(seq[r], 5), 2), 2)
        assert td[("next", *AGE)][r].squeeze(-1).tolist() == [episode[k % 5] for k in range(12)], r


@pytest.mark.parametrize("how", ["clone", "state_dict_fresh_instance", "pickle"])
def test_action_age_survives_clone_state_dict_and_pickle(how):
    env = actuated_env(RandomActionDelay(UniformDelay(3), generator="fork", age_key=AGE), max_steps=10**6)
    torch.manual_seed(0)
    td = env.reset()
    policy = StepPolicy(1)
    for _ in range(30):
        td = step_mdp(env.step(policy(td)), keep_other=True)
    t = env.transform[0]
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    else:
        fresh = t.clone() if how == "clone" else RandomActionDelay(UniformDelay(3), generator="fork", age_key=AGE)
        if how != "clone":
            fresh.load_state_dict(t.state_dict())
        copy = actuated_env(fresh, max_steps=10**6)
        copy.base_env.load_state_dict(env.base_env.state_dict())

    def ages(e, seed):
        torch.manual_seed(seed)
        x, out = td.clone(), []
        for _ in range(40):
            nxt = e.step(StepPolicy(1)(x))
            out.append(nxt[("next", *AGE)].clone())
            x = step_mdp(nxt, keep_other=True)
        return torch.cat(out)

    assert torch.equal(ages(copy, 99), ages(env, 1))


def test_action_age_arguments_and_repr():
    with pytest.raises(TypeError, match="age_key"):
        RandomActionDelay(UniformDelay(2), age_key=3)
    with pytest.raises(ValueError, match=r"age_key: 'last_action' is already an observation"):
        actuated_env(RandomActionDelay(UniformDelay(2), age_key="last_action")).reset()
    assert repr(RandomActionDelay(UniformDelay(2), age_key=AGE)) == (
        "RandomActionDelay(delay=UniformDelay(o_max=2, o_min=0), a_max=2, action_key='action', "
        "age_key=('actuator', 'age'))"
    )
    # without age_key the transform writes nothing (its outputs are unchanged)
    assert set(actuated_env(RandomActionDelay(UniformDelay(2))).observation_spec.keys()) == {
        "observation",
        "last_action",
    }


# -- the action age travels with its state to a re-timer -----------------------------------------
def rlrd_counting_env(obs_trace, act_trace, retimer=NewestRetiming, **kwargs):
    """``StepCountingEnv`` → ``RandomActionDelay(age_key=AGE)`` in an inner env; outside it, ``RandomDelay``
    of the state with its action age and a re-timer on ``o_max + a_max`` slots that records the sent actions."""
    inner = TransformedEnv(StepCountingEnv(), RandomActionDelay(TraceDelay(act_trace), age_key=AGE))
    o, a = max(obs_trace), max(act_trace)
    outer = Compose(
        RandomDelay(TraceDelay(obs_trace), in_keys=["observation", AGE]),
        retimer(o + a, with_reward=True, action_age_key=AGE, **kwargs),
    )
    return TransformedEnv(inner, outer, auto_unwrap=False)


def send_step_index(td):
    """``a_t = t + 1``: every recorded action names its step."""
    return td.set("action", td["observation"][..., :1] + 1)


def test_the_used_state_carries_its_action_age_exact_sequence():
    env = rlrd_counting_env([2, 1, 2, 3, 1, 0, 3], [2, 0, 3, 0, 0])
    check_env_specs(env)
    td = env.rollout(10, send_step_index)
    used = td["newest", "observation"].squeeze(-1).long().tolist()
    age = td["newest", "age"].squeeze(-1).tolist()
    beta = td[("newest", *AGE)].squeeze(-1).tolist()
    assert used == [0, 0, 1, 1, 2, 5, 5, 5, 5, 8] and age == [0, 0, 1, 2, 2, 0, 1, 2, 3, 1]  # none valid at 0, 1
    # the action age of s_m is the one written at the step that produced it (s_0: 1; s_1: the no-op at age 1;
    # s_2: a_1 applied at once; s_5: a_4 at once; s_8: a_6 held one step)
    assert beta == [0, 0, 1, 1, 0, 0, 0, 0, 0, 1]
    root = [1] + td[("next", *AGE)].squeeze(-1).tolist()  # the actuator's age of s_0, s_1, ...
    assert all(b == root[m] for b, m, v in zip(beta, used, td["newest", "valid"].squeeze(-1).tolist()) if v)
    total = [x + b for x, b in zip(age, beta)]
    assert total == [0, 0, 2, 3, 2, 0, 1, 2, 3, 2]
    aug = td["newest", "augmented"]  # [s_m, 6 slots (a_{t-6} ... a_{t-1}), age, β]
    assert aug.shape[-1] == 1 + 6 + 2
    assert aug[:, -2:].long().tolist() == [[x, b] for x, b in zip(age, beta)]
    for t in range(10):  # the last age + β slots are the actions sent since the one that produced s_m
        want = [
            float(k + 1) if k >= 0 and 6 - s >= 6 - total[t] else 0.0 for s, k in zip(range(6, 0, -1), range(t - 6, t))
        ]
        assert aug[t, 1:7].tolist() == want, t


@pytest.mark.parametrize("retimer", [NewestRetiming, OrderedRetiming, UnorderedRetiming])
def test_every_retimer_with_an_age_carries_the_action_age(retimer):
    env = rlrd_counting_env([2, 1, 2, 3, 1, 0, 3], [1, 2, 1, 1], retimer)
    check_env_specs(env)
    td = env.rollout(25, send_step_index)
    prefix = retimer.kind
    valid = td[prefix, "valid"].squeeze(-1)
    used = td[prefix, "observation"].squeeze(-1).long()
    root = torch.cat([td[AGE][:1], td[("next", *AGE)]]).squeeze(-1)  # the action age of s_0, s_1, ...
    assert torch.equal(td[(prefix, *AGE)].squeeze(-1)[valid], root[used[valid]])
    assert torch.equal(td[prefix, "augmented"][:, -1].long(), td[(prefix, *AGE)].squeeze(-1))


def test_action_age_key_errors():
    with pytest.raises(ValueError, match="needs a re-timer with an age"):
        NewestRetiming(action_age_key=AGE, augmented=False)
    with pytest.raises(TypeError, match="action_age_key"):
        LazyRetiming(action_age_key=AGE)
    with pytest.raises(TypeError, match="action_age_key"):
        NewestRetiming(action_age_key=7)
    inner = TransformedEnv(StepCountingEnv(), RandomActionDelay(UniformDelay(1), age_key=AGE))
    lone = Compose(RandomDelay(UniformDelay(1)), NewestRetiming(action_age_key=AGE))  # β not in the packet
    with pytest.raises(ValueError, match="is not a key of the packets"), pytest.warns(UserWarning, match="not delayed"):
        TransformedEnv(inner, lone, auto_unwrap=False).reset()
    float_key = Compose(
        RandomDelay(UniformDelay(1), in_keys=["observation", "pixels"]), NewestRetiming(action_age_key="pixels")
    )
    with pytest.raises(ValueError, match="must be one integer per row"):
        TransformedEnv(StepCountingEnv(pixels=(2, 2)), float_key).reset()


@pytest.mark.slow  # compiling takes tens of seconds on a shared CPU
def test_the_action_age_retimer_kernel_compiles_and_equals_eager():
    from lazy_torchrl.envs import BatchedCountingEnv

    from .test_compile import _compile, _steps

    def env():
        lengths = [7 + (i % 5) for i in range(8)]  # rows end, and are reset, at different steps
        inner = TransformedEnv(
            BatchedCountingEnv(max_steps=lengths, obs_dim=3, action_dim=2),
            RandomActionDelay(UniformDelay(2), generator=torch.Generator().manual_seed(2), age_key=AGE),
        )
        outer = Compose(
            RandomDelay(UniformDelay(3), ["observation", AGE], generator=torch.Generator().manual_seed(1), inbox=False),
            NewestRetiming(5, with_reward=True, action_age_key=AGE, strict=False),
        )
        return TransformedEnv(inner, outer, auto_unwrap=False)

    torch._dynamo.reset()
    eager, compiled = env(), env()
    _compile(compiled)
    with torch._dynamo.config.patch(error_on_recompile=True):
        a, b = _steps(eager, 300), _steps(compiled, 300)
    for t, (x, y) in enumerate(zip(a, b)):
        for key in x.keys(True, True):
            assert torch.equal(x[key], y[key]), (t, key)
    assert any(y[("newest", *AGE)].any() for y in b)
