"""``LazyRetiming``: the lazy agent uses ``s_{t-o_max}`` at every step ``t >= o_max``.

* exact streams on ``StepCountingEnv`` with the paper's Appendix E trace (delays of
  ``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0, 3, ``o_max`` = 3): ``s_0 .. s_6`` are used at steps 3 .. 9;
  the augmented layout ``[s_{t-o}, a_{t-o}, ..., a_{t-1}]`` with the actions actually applied;
  the reward and terminated flag carried by the used state; a re-timer ``o_max`` above the delay's;
* Proposition 5.1: under any delay sequence bounded by ``o_max`` the lazy stream equals, element
  for element, the stream under a constant delay ``o_max`` (hypothesis, and on MuJoCo's
  InvertedPendulum-v5 with a policy that reads only the lazy key);
The checks every re-timer shares (reference traces, privileged observation, lost packets,
batches, ``del_keys``) are in ``test_retiming_common.py``.
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from lazy_torchrl import ConstantDelay, LazyRetiming, TraceDelay, UniformDelay

from ._reference import (
    TRACE,
    StepPolicy,
    delayed_env,
    steps_view,
)


def a(j):
    """The action StepPolicy(2) applies at step j of the first episode."""
    return [(j + 1) / 100, -(j + 1) / 100]


def test_appendix_e_observation_and_valid():
    env = delayed_env(LazyRetiming(), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    obs = steps_view(td, ("lazy", "observation")).squeeze(-1)
    valid = steps_view(td, ("lazy", "valid")).squeeze(-1)
    # s_0 .. s_7 used at steps 3 .. 10, whatever their delays; zeros during warm-up
    assert obs.tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7]
    assert valid.tolist() == [False] * 3 + [True] * 8
    aug = steps_view(td, ("lazy", "augmented"))
    assert not aug[:3].any()
    assert td["lazy", "valid"].dtype == torch.bool and td["lazy", "valid"].shape == (10, 1)


def test_appendix_e_augmented_layout_records_applied_actions():
    env = delayed_env(LazyRetiming(), TraceDelay(TRACE), obs_dim=2, action_dim=2)
    td = env.rollout(10, StepPolicy(2))
    assert td["action"][:, 0].tolist() == pytest.approx([(j + 1) / 100 for j in range(10)])
    aug = steps_view(td, ("lazy", "augmented"))
    assert aug.dtype == torch.float32 and aug.shape == (11, 2 + 3 * 2)
    for t in range(11):
        if t < 3:
            want = [0.0] * 8
        else:
            want = [t - 3.0, t - 3.0] + a(t - 3) + a(t - 2) + a(t - 1)
        assert aug[t].tolist() == torch.tensor(want).tolist(), t
    assert env.observation_spec["lazy", "augmented"].shape == (8,)


def test_appendix_e_reward_and_terminated_travel_with_the_state():
    env = delayed_env(LazyRetiming(with_reward=True), TraceDelay(TRACE))
    td = env.rollout(10, StepPolicy(1))
    reward = steps_view(td, ("lazy", "reward")).squeeze(-1)
    # the packet of s_n carries r_{n-1} = n (0 for s_0): the used state s_{t-3} carries t - 3
    assert reward.tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7]
    assert not td["lazy", "terminated"].any() and not td["next", "lazy", "terminated"].any()


def test_terminated_flag_of_the_terminal_state():
    # with o_max = 0 the terminal state s_3 is used at the terminal step
    env = delayed_env(LazyRetiming(with_reward=True), ConstantDelay(0), max_steps=3)
    td = env.rollout(6, StepPolicy(1), break_when_any_done=False)
    assert td["next", "lazy", "terminated"].squeeze(-1).tolist() == [False, False, True] * 2
    assert td["next", "lazy", "reward"].squeeze(-1).tolist() == [1, 2, 3] * 2
    assert td["lazy", "observation"].squeeze(-1).tolist() == [0, 1, 2] * 2
    assert td["lazy", "valid"].all()


def test_retimer_o_max_above_the_delays():
    env = delayed_env(LazyRetiming(5, with_reward=True), TraceDelay(TRACE))
    td = env.rollout(12, StepPolicy(1))
    obs = steps_view(td, ("lazy", "observation")).squeeze(-1)
    assert obs.tolist() == [0] * 6 + [1, 2, 3, 4, 5, 6, 7]
    assert steps_view(td, ("lazy", "valid")).squeeze(-1).tolist() == [False] * 5 + [True] * 8
    aug = steps_view(td, ("lazy", "augmented"))
    assert aug.shape == (13, 1 + 5)
    for t in range(5, 13):
        assert aug[t].tolist() == torch.tensor([t - 5.0] + [(j + 1) / 100 for j in range(t - 5, t)]).tolist()
    assert steps_view(td, ("lazy", "reward")).squeeze(-1).tolist() == obs.tolist()


def test_retimer_o_max_below_the_delays_is_an_error():
    with pytest.raises(ValueError, match="o_max"):
        delayed_env(LazyRetiming(2), TraceDelay(TRACE)).reset()


def test_zero_delay_is_the_undelayed_env():
    env = delayed_env(LazyRetiming(), ConstantDelay(0), max_steps=4, obs_dim=3)
    td = env.rollout(10, StepPolicy(1), break_when_any_done=False)
    assert torch.equal(td["lazy", "observation"], td["observation"])
    assert torch.equal(td["next", "lazy", "observation"], td["next", "observation"])
    assert torch.equal(td["lazy", "augmented"], td["observation"])
    assert td["lazy", "valid"].all()


# -- Proposition 5.1 --------------------------------------------------------------------------
LAZY_KEYS = ("observation", "augmented", "valid", "reward", "terminated")


@settings(max_examples=40, deadline=None, database=None)
@given(data=st.data())
def test_proposition_5_1_random_delays_equal_constant_delay(data):
    o_max = data.draw(st.integers(0, 6), label="o_max")
    seq = data.draw(st.lists(st.integers(0, o_max), min_size=1, max_size=20), label="delays")
    max_steps = data.draw(st.integers(1, 15), label="max_steps")
    extra = data.draw(st.integers(0, 2), label="retimer o_max - o_max")

    def run(delay):
        env = delayed_env(LazyRetiming(o_max + extra, with_reward=True), delay, max_steps, obs_dim=2, action_dim=2)
        k = [0]

        def policy(td):  # deterministic, reads only the lazy key
            aug = td.get(("lazy", "augmented"))
            act = torch.tanh(0.05 * aug.sum() + torch.tensor([0.01, -0.03]) * k[0])
            k[0] += 1
            return td.set("action", act)

        return env.rollout(25, policy, break_when_any_done=False)

    rnd = run(TraceDelay(seq, o_max=o_max))
    const = run(ConstantDelay(o_max))
    assert torch.equal(rnd["action"], const["action"])
    for key in LAZY_KEYS:
        assert torch.equal(rnd["lazy", key], const["lazy", key]), key
        assert torch.equal(rnd["next", "lazy", key], const["next", "lazy", key]), key


@pytest.fixture(scope="module")
def pendulum():
    pytest.importorskip("mujoco")
    from torchrl.envs import GymEnv

    return GymEnv


@pytest.mark.parametrize("o", [2, 4])
def test_proposition_5_1_on_inverted_pendulum(pendulum, o):
    from torchrl.envs import TransformedEnv

    from lazy_torchrl import RandomDelay

    w = torch.randn(4 + o, 1, generator=torch.Generator().manual_seed(0))

    def policy(td):  # a fixed linear policy of the lazy augmented state only
        return td.set("action", 3 * torch.tanh(td.get(("lazy", "augmented")) @ w))

    def run(delay):
        env = TransformedEnv(
            pendulum("InvertedPendulum-v5"), RandomDelay(delay, generator=torch.Generator().manual_seed(1))
        )
        env.append_transform(LazyRetiming(del_keys=False))
        env.set_seed(0)
        return env.rollout(80, policy, break_when_any_done=False)

    rnd, const = run(UniformDelay(o)), run(ConstantDelay(o))
    # the delays really differ, and episodes end and restart within the rollout
    assert not torch.equal(rnd["next", "delay", "inbox_mask"], const["next", "delay", "inbox_mask"])
    assert rnd["next", "done"].any()
    assert rnd["lazy", "valid"].sum() > 20
    for key in ("observation", "augmented", "valid"):
        assert torch.equal(rnd["lazy", key], const["lazy", key]), key
        assert torch.equal(rnd["next", "lazy", key], const["next", "lazy", key]), key
    for key in ("action", "observation", ("next", "observation"), ("next", "reward"), ("next", "done")):
        assert torch.equal(rnd[key], const[key]), key
    # and the lazy state is the true state o steps back, within the first episode
    end = int(rnd["next", "done"].squeeze(-1).nonzero()[0])
    if end > o:
        torch.testing.assert_close(rnd["lazy", "observation"][o : end + 1], rnd["observation"][: end + 1 - o])
