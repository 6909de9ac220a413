"""``RandomDelay``: packets of state, reward and terminated flag arriving in the inbox.

On ``StepCountingEnv`` (state ``s_n`` = ``n``, packet reward of ``s_n`` = ``n``) with the paper's
Appendix E trace (delays of ``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0, 3, cycling) every inbox entry is
known: slot ``k`` at step ``t`` holds ``s_{t-k}`` exactly when ``o_{t-k} = k``. Also: the terminal
flag travels with the terminal state only, a reset drops the packets in flight, every state
arrives exactly once within ``o_max``, the observed delays follow the model, and runs are
reproducible from ``torch.manual_seed`` or a private generator.
"""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import CategoricalDelay, ConstantDelay, RandomDelay, TraceDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv

TRACE = [2, 1, 2, 3, 1, 0, 3]


def make_env(delay, max_steps=1000, obs_dim=1, batch_size=(), truncate=False, **kw):
    base = StepCountingEnv(max_steps=max_steps, obs_dim=obs_dim, batch_size=batch_size, truncate=truncate)
    return TransformedEnv(base, RandomDelay(delay, **kw))


def steps_view(td, key):
    """Values at steps 0..N of an N-frame rollout of one episode: roots then the last "next"."""
    return torch.cat([td[key], td["next", key][-1:]], 0)


def test_inbox_on_appendix_e_trace():
    env = make_env(TraceDelay(TRACE))
    td = env.rollout(10)
    mask = steps_view(td, ("delay", "inbox_mask"))
    inbox = steps_view(td, ("delay", "inbox"))
    reward = steps_view(td, ("delay", "inbox_reward"))
    term = steps_view(td, ("delay", "inbox_terminated"))
    assert mask.shape == (11, 4) and inbox.shape == (11, 4, 1)
    assert reward.shape == (11, 4, 1) and term.shape == (11, 4, 1)
    # arrivals by hand: s_n arrives at n + o_n in slot o_n; delays of s_7, s_8, s_9, s_10 = 2, 1, 2, 3
    # step 2: s_0 (slot 2), s_1 (slot 1); 4: s_2 (slot 2); 5: s_5 (slot 0), s_4 (slot 1);
    # 6: s_3 (slot 3); 9: s_8 (slot 1), s_7 (slot 2), s_6 (slot 3); nothing at 0, 1, 3, 7, 8, 10
    arrivals = {2: [1, 2], 4: [2], 5: [0, 1], 6: [3], 9: [1, 2, 3]}
    expected_mask = torch.zeros(11, 4, dtype=torch.bool)
    expected_inbox = torch.zeros(11, 4, 1)
    for t, slots in arrivals.items():
        for k in slots:
            expected_mask[t, k] = True
            expected_inbox[t, k] = t - k
    assert torch.equal(mask, expected_mask)
    assert torch.equal(inbox, expected_inbox)
    # the reward travelling with s_n is r_{n-1} = n (0 for s_0): equal to the state here
    assert torch.equal(reward, expected_inbox)
    assert not term.any()
    # the undelayed observation is untouched
    assert td["observation"].squeeze(-1).tolist() == list(range(10))


def test_terminated_flag_travels_with_the_terminal_state_only():
    # max_steps 5: s_5 is terminal and its delay is 0, so it arrives at the terminal step 5
    env = make_env(TraceDelay(TRACE), max_steps=5)
    td = env.rollout(5)
    term = steps_view(td, ("delay", "inbox_terminated")).squeeze(-1)
    mask = steps_view(td, ("delay", "inbox_mask"))
    expected = torch.zeros(6, 4, dtype=torch.bool)
    expected[5, 0] = True
    assert torch.equal(term, expected)
    assert mask[5].tolist() == [True, True, False, False]  # s_5 and s_4 arrive at step 5
    assert td["next", "delay", "inbox_reward"][-1].squeeze(-1).tolist() == [5.0, 4.0, 0.0, 0.0]
    assert td["next", "delay", "inbox"][-1].squeeze(-1).tolist() == [5.0, 4.0, 0.0, 0.0]


@pytest.mark.parametrize("max_steps", [3, 4, 6])
def test_terminal_flag_not_shown_before_the_terminal_state_arrives(max_steps):
    # the terminal states s_3, s_4, s_6 have delays 3, 1, 3: still in flight when the episode ends
    env = make_env(TraceDelay(TRACE), max_steps=max_steps)
    td = env.rollout(3 * max_steps, break_when_any_done=False)
    assert td["next", "terminated"].any()
    for part in ((), ("next",)):
        assert not td[part + ("delay", "inbox_terminated")].any()
        empty = ~td[part + ("delay", "inbox_mask")]
        assert not td[part + ("delay", "inbox_reward")][empty].any()
        assert not td[part + ("delay", "inbox")][empty].any()


def test_truncation_is_not_termination():
    env = make_env(TraceDelay(TRACE), max_steps=5, truncate=True)
    td = env.rollout(5)
    assert td["next", "delay", "inbox_mask"][-1, 0]
    assert not td["next", "delay", "inbox_terminated"].any()


def test_constant_zero_delay_is_the_undelayed_state():
    env = make_env(ConstantDelay(0), max_steps=4, obs_dim=3)
    td = env.rollout(9, break_when_any_done=False)
    assert td["delay", "inbox"].shape == (9, 1, 3)
    assert td["delay", "inbox_mask"].all() and td["next", "delay", "inbox_mask"].all()
    assert torch.equal(td["next", "delay", "inbox"][:, 0], td["next", "observation"])
    assert torch.equal(td["delay", "inbox"][:, 0], td["observation"])
    assert torch.equal(td["next", "delay", "inbox_reward"][:, 0], td["next", "reward"])
    assert torch.equal(td["next", "delay", "inbox_terminated"][:, 0], td["next", "terminated"])
    assert (td["delay", "inbox_reward"][td["observation"][:, 0] == 0] == 0).all()  # s_0 carries 0


def test_constant_delay_shifts_by_o():
    env = make_env(ConstantDelay(3), obs_dim=2)
    td = env.rollout(12)
    mask = steps_view(td, ("delay", "inbox_mask"))
    inbox = steps_view(td, ("delay", "inbox"))
    assert not mask[:3].any()
    assert mask[3:].tolist() == [[False, False, False, True]] * 10
    for t in range(3, 13):
        assert inbox[t, 3].tolist() == [t - 3.0, t - 3.0]
        assert not inbox[t, :3].any()


def test_reset_drops_packets_in_flight():
    # episodes of 5 steps: at the terminal step s_3 (delay 3, due at 6) is still in flight; after
    # the reset it must not show up, so every episode sees exactly the same inbox stream
    env = make_env(TraceDelay(TRACE), max_steps=5)
    td = env.rollout(15, break_when_any_done=False)
    for key in ("inbox", "inbox_mask", "inbox_reward", "inbox_terminated"):
        for part in ((), ("next",)):
            v = td[part + ("delay", key)]
            assert torch.equal(v[0:5], v[5:10]) and torch.equal(v[0:5], v[10:15]), (part, key)
    # and the first inbox of every episode is empty (s_0's delay is 2)
    assert not td["delay", "inbox_mask"][[0, 5, 10]].any()
    assert td["delay", "inbox_mask"][[2, 7, 12]].tolist() == [[False, True, True, False]] * 3


@pytest.mark.parametrize("delay", [UniformDelay(4), CategoricalDelay([0.1, 0.0, 0.2, 0.7]), UniformDelay(5, o_min=2)], ids=repr)
def test_every_state_arrives_exactly_once_within_o_max(delay):
    torch.manual_seed(0)
    n_steps = 300
    td = make_env(delay).rollout(n_steps)
    mask = steps_view(td, ("delay", "inbox_mask"))
    inbox = steps_view(td, ("delay", "inbox"))[..., 0]
    arrivals = {}
    for t, k in mask.nonzero().tolist():
        n = t - k
        assert n >= 0 and n not in arrivals, (t, k)
        assert inbox[t, k] == n
        arrivals[n] = k
    # every state generated at least o_max steps before the end has arrived
    assert set(range(n_steps + 1 - delay.o_max)) <= set(arrivals)
    assert not inbox[~mask].any()
    # observed delays follow the pmf (300 draws: 4 binomial sigma ~ 0.12)
    counts = torch.bincount(torch.tensor(list(arrivals.values())), minlength=delay.o_max + 1).double()
    torch.testing.assert_close(counts / counts.sum(), delay.pmf(), atol=0.12, rtol=0)
    assert (counts[delay.pmf() == 0] == 0).all()


def _masks(env, n=60):
    return env.rollout(n, break_when_any_done=False)["next", "delay", "inbox_mask"]


def test_global_rng_reproducibility():
    env = make_env(UniformDelay(3), max_steps=25)
    torch.manual_seed(3)
    env.set_seed(3)
    a = _masks(env)
    torch.manual_seed(3)
    env.set_seed(3)
    b = _masks(env)
    torch.manual_seed(4)
    env.set_seed(4)
    c = _masks(env)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_private_generator_reproducibility_and_isolation():
    def run(seed, global_seed):
        torch.manual_seed(global_seed)
        env = make_env(UniformDelay(3), max_steps=25, generator=torch.Generator().manual_seed(seed))
        return _masks(env)

    assert torch.equal(run(1, 0), run(1, 99))  # the global RNG does not matter
    assert not torch.equal(run(1, 0), run(2, 0))


def test_batched_rows_get_independent_delays_and_2d_trace_rows():
    torch.manual_seed(0)
    td = make_env(UniformDelay(3), batch_size=[4]).rollout(40)
    m = td["next", "delay", "inbox_mask"]
    assert m.shape == (4, 40, 4)
    assert not all(torch.equal(m[0], m[r]) for r in range(1, 4))
    seq = [[0, 1, 2], [2, 2, 0]]
    td = make_env(TraceDelay(seq), batch_size=[2]).rollout(8)
    for r in range(2):
        ref = make_env(TraceDelay(seq[r], o_max=2)).rollout(8)
        for key in ("inbox", "inbox_mask", "inbox_reward"):
            assert torch.equal(td["next", "delay", key][r], ref["next", "delay", key]), (r, key)


@pytest.mark.parametrize("batch_size", [(), (3,)])
def test_specs(batch_size):
    env = make_env(UniformDelay(2), max_steps=6, obs_dim=2, batch_size=batch_size)
    check_env_specs(env)
    spec = env.observation_spec
    b = torch.Size(batch_size)
    assert spec["delay", "inbox"].shape == b + (3, 2)
    assert spec["delay", "inbox_mask"].shape == b + (3,)
    assert spec["delay", "inbox_mask"].dtype == torch.bool
    assert spec["delay", "inbox_reward"].shape == b + (3, 1)
    assert spec["delay", "inbox_terminated"].shape == b + (3, 1)
    assert spec["delay", "inbox_terminated"].dtype == torch.bool


def test_custom_out_prefix_and_in_key():
    env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(ConstantDelay(1), in_keys=["observation"], out_prefix="net")))
    td = env.rollout(3)
    assert td["next", "net", "inbox"][:, 1, 0].tolist() == [0.0, 1.0, 2.0]
    assert "delay" not in td.keys()


def test_bad_arguments():
    with pytest.raises(TypeError, match="delay"):
        RandomDelay(3)
    with pytest.raises(ValueError, match="in_keys"):
        RandomDelay(UniformDelay(2), in_keys=["a", "b"])
    with pytest.raises(ValueError, match="out_prefix"):
        RandomDelay(UniformDelay(2), out_prefix="")
    with pytest.raises(TypeError, match="generator"):
        RandomDelay(UniformDelay(2), generator=0)
    with pytest.raises(ValueError, match="in_keys"):
        TransformedEnv(StepCountingEnv(), RandomDelay(UniformDelay(2), in_keys=["pixels"])).reset()
