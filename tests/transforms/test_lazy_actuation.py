"""``LazyActuation``: every action applied exactly ``a_max`` steps after it was sent.

* exact sequences on ``StepCountingEnv(echo_action=True)``: ``u_t = a_{t-a_max}`` (zeros before),
  ``("actuator", "action")`` (the action applied at the frame's step) and ``("actuator", "pending")``
  at the root of every frame, across resets;
* Proposition 5.1's analogue: under any action-delay sequence bounded by ``a_max`` everything the
  env shows equals, element for element, the constant action delay ``a_max``
  (``RandomActionDelay(ConstantDelay(a_max))`` and ``LazyActuation(ConstantDelay(a_max))``);
* the lazy agent on the pending actions (``LazyRetiming(pending_key=...)``) behind random
  observation delays: ``x_t = [s_{t-o}, a_{t-o-a_max}, ..., a_{t-1}]``, and ``x_t`` equals the
  stream of the constant total delay ``LazyRetiming(o + a_max)`` at ``t + a_max``;
* a lost action (later than ``a_max``) is a ``RuntimeError``;
* batched rows, a partial reset, ``ParallelEnv`` inside and outside, ``check_env_specs``, state
  round trips; errors.
"""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs import Compose, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from lazy_torchrl import (
    ConstantDelay,
    LazyActuation,
    LazyRetiming,
    RandomActionDelay,
    RandomDelay,
    TraceDelay,
    UniformDelay,
)
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import actuated_counting_env

from ._actuation import actuated_env, expected_applied, lazy_schedule
from ._reference import StepPolicy

PENDING = ("actuator", "pending")
KEYS = (
    ("next", "last_action"),
    ("actuator", "action"),
    ("actuator", "pending"),
    ("next", "actuator", "action"),
    ("next", "actuator", "pending"),
)


def applied(td):
    return td["next", "last_action"]


@pytest.mark.parametrize("a_max", [1, 3])
def test_exact_sequence(a_max):
    env = actuated_env(LazyActuation(UniformDelay(a_max)), max_steps=7, action_dim=2)
    policy = StepPolicy(2)
    frames = 16
    td = env.rollout(frames, policy, break_when_any_done=False)
    want = expected_applied(lambda n: lazy_schedule(n, a_max), 7, frames, policy.actions)
    assert torch.equal(applied(td), want)
    assert torch.equal(td["actuator", "action"], want)  # known at the root of the step that applies it
    sent = torch.tensor(policy.actions)
    for k in range(frames):  # pending at frame k: a_{t-a_max} .. a_{t-1} of its episode, zeros before it
        t = k % 7
        rows = [sent[k - t + j].tolist() if j >= 0 else [0.0, 0.0] for j in range(t - a_max, t)]
        assert td["actuator", "pending"][k].tolist() == rows, k
    assert td["actuator", "pending"].shape == (frames, a_max, 2)


@settings(max_examples=40, deadline=None, database=None)
@given(data=st.data())
def test_proposition_5_1_analogue_random_action_delays_equal_a_constant_delay(data):
    a_max = data.draw(st.integers(1, 5), label="a_max")
    trace = data.draw(st.lists(st.integers(0, a_max), min_size=1, max_size=15), label="trace")
    max_steps = data.draw(st.integers(1, 12), label="max_steps")
    extra = data.draw(st.integers(0, 2), label="actuator a_max - a_max")

    def run(actuator):
        env = actuated_env(actuator, max_steps, action_dim=2)
        k = [0]

        def policy(td):  # deterministic, reads what the actuator shows
            act = torch.tanh(0.05 * td["actuator", "pending"].sum() + torch.tensor([0.01, -0.03]) * k[0])
            k[0] += 1
            return td.set("action", act)

        return env.rollout(30, policy, break_when_any_done=False)

    rnd = run(LazyActuation(TraceDelay(trace, o_max=a_max), a_max + extra))
    const = run(LazyActuation(ConstantDelay(a_max + extra)))
    assert torch.equal(rnd["action"], const["action"])
    for key in KEYS:
        assert torch.equal(rnd[key], const[key]), key
    # the constant delay itself, as the newest-arrival actuator applies it
    plain = actuated_env(RandomActionDelay(ConstantDelay(a_max + extra)), max_steps, action_dim=2)
    replay = iter(rnd["action"])
    other = plain.rollout(30, lambda td: td.set("action", next(replay)), break_when_any_done=False)
    assert torch.equal(applied(other), applied(rnd))


@settings(max_examples=30, deadline=None, database=None)
@given(data=st.data())
def test_lazy_agent_on_the_pending_actions(data):
    o = data.draw(st.integers(0, 4), label="o_max")
    a_max = data.draw(st.integers(1, 4), label="a_max")
    obs_trace = data.draw(st.lists(st.integers(0, o), min_size=1, max_size=10), label="observation delays")
    act_trace = data.draw(st.lists(st.integers(0, a_max), min_size=1, max_size=10), label="action delays")
    max_steps = data.draw(st.integers(1, 14), label="max_steps")
    env = actuated_env(
        LazyActuation(TraceDelay(act_trace, o_max=a_max)),
        max_steps,
        obs_dim=2,
        action_dim=2,
        after=[
            RandomDelay(TraceDelay(obs_trace, o_max=o)),
            LazyRetiming(pending_key=PENDING, del_keys=False),
            LazyRetiming(o + a_max, out_prefix="total"),
        ],
    )
    policy = StepPolicy(2)
    frames = 2 * max_steps + 3
    td = env.rollout(frames, policy, break_when_any_done=False)
    sent = policy.actions
    assert td["lazy", "augmented"].shape == (frames, 2 + (o + a_max) * 2)
    for k in range(frames):
        t, start = k % max_steps, k - k % max_steps
        valid = t >= o
        assert td["lazy", "valid"][k].item() == valid
        if not valid:
            assert not td["lazy", "augmented"][k].any()
            continue
        acts = [sent[start + j] if j >= 0 else [0.0, 0.0] for j in range(t - o - a_max, t)]
        want = [float(t - o)] * 2 + [x for a in acts for x in a]
        assert td["lazy", "augmented"][k].tolist() == torch.tensor(want).tolist(), k
    # the agent's input at t is the constant-total-delay stream (with the applied actions) at t + a_max
    for k in range(frames - a_max):
        if k % max_steps + a_max < max_steps and td["lazy", "valid"][k]:
            assert torch.equal(td["lazy", "augmented"][k], td["total", "augmented"][k + a_max]), k
            assert td["total", "valid"][k + a_max]


def test_lost_action_is_an_error():
    class Late(UniformDelay):  # a model that breaks its bound once: the 4th action of an episode
        def draw(self, step, state, generator=None):
            return torch.where(step == 3, self.o_max + 1, 0), state

    env = actuated_env(LazyActuation(Late(2)), batch_size=[2])
    td = env.reset()
    policy = StepPolicy(1, batch=2)
    for _ in range(5):  # a_3 is due at step 5
        td = step_mdp(env.step(policy(td)), keep_other=True)
    with pytest.raises(
        RuntimeError, match=r"an action sent 2 steps ago never arrived \(lost packet\) in batch rows \[0, 1\]"
    ):
        env.step(policy(td))


def test_partial_reset_and_batched_rows():
    env = actuated_env(LazyActuation(UniformDelay(2)), batch_size=[2])
    policy = StepPolicy(1, batch=2)
    td = env.reset()
    out = []
    for k in range(8):
        if k == 3:
            td.set("_reset", torch.tensor([[False], [True]]))
            td = env.reset(td)
            assert td["actuator", "pending"][1].abs().sum() == 0 and td["actuator", "pending"][0].abs().sum() > 0
        td = env.step(policy(td))
        out.append(td["next", "last_action"].clone())
        td = step_mdp(td, keep_other=True)
    got = torch.stack(out, 1)
    sent = [[frame[r] for frame in policy.actions] for r in range(2)]
    assert torch.equal(got[0], expected_applied(lambda n: lazy_schedule(n, 2), 1000, 8, sent[0]))
    row1 = [[0.0] if m is None else sent[1][m] for m in lazy_schedule(3, 2)]
    row1 += [[0.0] if m is None else sent[1][3 + m] for m in lazy_schedule(5, 2)]
    assert torch.equal(got[1], torch.tensor(row1))


@pytest.mark.slow
def test_parallel_env_inside_equals_outside():
    lengths, o = (5, 8), 2

    def policy(td):
        return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))

    inside = ParallelEnv(2, [functools.partial(actuated_counting_env, "lazy", [3, 0, 2, 1], n, o) for n in lengths])
    outside = TransformedEnv(
        ParallelEnv(2, [functools.partial(StepCountingEnv, n, echo_action=True) for n in lengths]),
        Compose(
            LazyActuation(TraceDelay([3, 0, 2, 1])), RandomDelay(UniformDelay(o)), LazyRetiming(pending_key=PENDING)
        ),
    )
    try:
        check_env_specs(inside)
        check_env_specs(outside)
        a = inside.rollout(30, policy, break_when_any_done=False)
        b = outside.rollout(30, policy, break_when_any_done=False)
        for key in KEYS + (("lazy", "augmented"), ("next", "lazy", "augmented"), ("lazy", "valid")):
            assert torch.equal(a[key], b[key]), key
    finally:
        inside.close()
        outside.close()


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_specs(batch_size):
    env = actuated_env(
        LazyActuation(UniformDelay(2), 3),
        max_steps=6,
        action_dim=2,
        batch_size=batch_size,
        after=[RandomDelay(UniformDelay(1)), LazyRetiming(pending_key=PENDING)],
    )
    check_env_specs(env)
    b = torch.Size(batch_size)
    spec = env.observation_spec
    assert spec["actuator", "action"].shape == b + (2,) and spec["actuator", "pending"].shape == b + (3, 2)
    assert spec["lazy", "augmented"].shape == b + (1 + (1 + 3) * 2,)


@pytest.mark.parametrize("how", ["clone", "state_dict_fresh_instance", "pickle"])
def test_state_survives_clone_state_dict_and_pickle(how):
    env = actuated_env(LazyActuation(UniformDelay(3), generator="fork"), max_steps=10**6)
    torch.manual_seed(0)
    td = env.reset()
    policy = StepPolicy(1)
    for _ in range(20):
        td = step_mdp(env.step(policy(td)), keep_other=True)
    t = env.transform[0]
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    else:
        fresh = t.clone() if how == "clone" else LazyActuation(UniformDelay(3), generator="fork")
        if how != "clone":
            fresh.load_state_dict(t.state_dict())
        copy = actuated_env(fresh, max_steps=10**6)
        copy.base_env.load_state_dict(env.base_env.state_dict())

    def cont(e):
        p, x, out = StepPolicy(1), td, []
        for _ in range(10):
            nxt = e.step(p(x))
            out.append(nxt["next"].select("last_action", ("actuator", "pending")).clone())
            x = step_mdp(nxt, keep_other=True)
        return torch.stack(out)

    a, b = cont(copy), cont(env)
    assert torch.equal(a["last_action"], b["last_action"]) and torch.equal(
        a["actuator", "pending"], b["actuator", "pending"]
    )


# -- errors -----------------------------------------------------------------------------------
def test_bad_arguments():
    with pytest.raises(ValueError, match="a_max=1 is below the delay's o_max=2"):
        LazyActuation(UniformDelay(2), 1)
    with pytest.raises(ValueError, match="a_max must be >= 1, got a_max=0"):
        LazyActuation(ConstantDelay(0))
    with pytest.raises(TypeError, match=r"a_max must be an int or None, got a_max=2.5"):
        LazyActuation(UniformDelay(2), 2.5)
    with pytest.raises(TypeError, match="a_max must be an int or None, got a_max=True"):
        LazyActuation(UniformDelay(1), True)
    with pytest.raises(ValueError, match="out_prefix"):
        LazyActuation(UniformDelay(2), out_prefix="")
    assert LazyActuation(UniformDelay(2), np.int64(4)).a_max == 4
    assert repr(LazyActuation(UniformDelay(2), 3)) == (
        "LazyActuation(delay=UniformDelay(o_max=2, o_min=0), a_max=3, action_key='action', out_prefix='actuator')"
    )


def test_pending_key_errors():
    with pytest.raises(ValueError, match=r"pending_key: \('actuator', 'pending'\) is not an observation"):
        actuated_env(
            RandomActionDelay(UniformDelay(2)), after=[RandomDelay(UniformDelay(1)), LazyRetiming(pending_key=PENDING)]
        ).reset()
    with pytest.raises(ValueError, match=r"pending_key: 'observation' must hold actions \[\*B, P, \*A\] with \|A\|=2"):
        actuated_env(
            LazyActuation(UniformDelay(2)),
            action_dim=2,
            obs_dim=3,
            after=[RandomDelay(UniformDelay(1)), LazyRetiming(pending_key="observation")],
        ).reset()
    with pytest.raises(TypeError, match="pending_key"):
        LazyRetiming(pending_key=3)
    # the total delay must be constant: no estimated bound, no held or predicted states
    with pytest.raises(ValueError, match=r"pending_key .* got o_max='auto', on_missing='error'"):
        LazyRetiming("auto", o_cap=5, on_missing="error", pending_key=PENDING)
    with pytest.raises(ValueError, match=r"pending_key .* got o_max=None, on_missing='hold'"):
        LazyRetiming(on_missing="hold", pending_key=PENDING)
    # an outer env (auto_unwrap=False) records the sent actions, which pending_key cannot use
    inner = actuated_env(LazyActuation(UniformDelay(2)))
    outer = TransformedEnv(
        inner, Compose(RandomDelay(UniformDelay(1)), LazyRetiming(pending_key=PENDING)), auto_unwrap=False
    )
    # (the inner env's observations, its actuator's keys among them, are the outer RandomDelay's base env's)
    with (
        pytest.raises(RuntimeError, match="must record the applied actions"),
        pytest.warns(UserWarning, match=r"observations .*\('actuator', 'pending'\)\] of the env are not delayed"),
    ):
        outer.rollout(5, StepPolicy(1))
