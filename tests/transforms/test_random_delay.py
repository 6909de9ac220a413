"""``RandomDelay``: packets of state, reward and terminated flag arriving in the inbox.

On ``StepCountingEnv`` (state ``s_n`` = ``n``, packet reward of ``s_n`` = ``n``) with the paper's
Appendix E trace (delays of ``s_0 .. s_6`` = 2, 1, 2, 3, 1, 0, 3, cycling) every inbox entry is
known: slot ``k`` at step ``t`` holds ``s_{t-k}`` exactly when ``o_{t-k} = k``. Also: the terminal
flag travels with the terminal state only, a reset drops the packets in flight, every state
arrives exactly once within ``o_max``, the observed delays follow the model, and runs are
reproducible from ``torch.manual_seed`` or a private generator.

``generator="fork"`` (a private generator seeded from the global RNG at every full reset):
``torch.manual_seed`` before a full reset reproduces the delays; the global stream (actions, later
draws) is the same under every delay model, one draw per full reset (under the global RNG it is
not, and a constant-delay run and a uniform-delay run would differ); partial resets and mid-episode steps
continue the private generator; ``clone()``, ``state_dict()`` into a fresh instance and pickling
carry its exact state; ``ParallelEnv.set_seed`` gives workers different, reproducible delays.
"""

from __future__ import annotations

import pickle

import pytest
import torch
from torchrl.data import Categorical, Composite
from torchrl.envs import Compose, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from lazy_torchrl import (
    CategoricalDelay,
    ConstantDelay,
    MarkovModulatedDelay,
    RandomDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
)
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


@pytest.mark.parametrize(
    "delay", [UniformDelay(4), CategoricalDelay([0.1, 0.0, 0.2, 0.7]), UniformDelay(5, o_min=2)], ids=repr
)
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
    env = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(ConstantDelay(1), in_keys=["observation"], out_prefix="net"))
    )
    td = env.rollout(3)
    assert td["next", "net", "inbox"][:, 1, 0].tolist() == [0.0, 1.0, 2.0]
    assert "delay" not in td.keys()


def test_bad_arguments():
    with pytest.raises(TypeError, match="delay"):
        RandomDelay(3)
    with pytest.raises(ValueError, match="in_keys"):
        RandomDelay(UniformDelay(2), in_keys=["a", "a"])  # several distinct keys are one packet (test_structured.py)
    with pytest.raises(ValueError, match="out_prefix"):
        RandomDelay(UniformDelay(2), out_prefix="")
    with pytest.raises(TypeError, match="generator"):
        RandomDelay(UniformDelay(2), generator=0)
    with pytest.raises(ValueError, match="in_keys"):
        TransformedEnv(StepCountingEnv(), RandomDelay(UniformDelay(2), in_keys=["pixels"])).reset()


# -- generator="fork": a private generator seeded from the global RNG at every full reset -------
def _newest_delays(env, steps, td=None):
    """The delay drawn for the newest state after each of ``steps`` zero-action steps (from the state_dict)."""
    rd = env.transform[0] if isinstance(env.transform, Compose) else env.transform
    td = env.reset() if td is None else td
    out = []
    for _ in range(steps):
        td = env.step(td.set("action", torch.zeros(env.batch_size + (1,))))  # no random actions
        out.append(rd.state_dict()["delays"][:, 0].clone())
        td = step_mdp(td)
    return torch.stack(out), td


def _forked(delay, max_steps=1000, **kw):
    return make_env(delay, max_steps=max_steps, generator="fork", **kw)


STATEFUL = MarkovModulatedDelay(probs=[[0.7, 0.3, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]], transition=[[0.9, 0.1], [0.2, 0.8]])
MODELS = [
    ConstantDelay(3),
    UniformDelay(3),
    UniformDelay(3, o_min=2),
    CategoricalDelay([0.1, 0.0, 0.2, 0.7]),
    TruncatedGeometricDelay(3, p=0.4),
    TraceDelay(TRACE),
    STATEFUL,
]


def test_fork_reproducible_from_manual_seed_before_a_full_reset():
    env = _forked(UniformDelay(3), max_steps=25)
    torch.manual_seed(3)
    a = _masks(env)
    torch.manual_seed(3)
    b = _masks(env)
    torch.manual_seed(4)
    c = _masks(env)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    # whatever the transform did before: manual_seed + a full reset give the same delays as a fresh env
    used = _forked(UniformDelay(3), max_steps=25)
    _masks(used, n=37)  # mid-episode, with delays drawn ahead
    torch.manual_seed(3)
    assert torch.equal(_masks(used), a)
    # and they are random delays: every value 0..3 was drawn
    torch.manual_seed(3)
    delays, _ = _newest_delays(_forked(UniformDelay(3)), 100)
    assert set(delays.flatten().tolist()) == {0, 1, 2, 3}


@pytest.mark.parametrize("generator", ["fork", None])
def test_fork_global_draws_do_not_depend_on_the_delay_model(generator):
    """With "fork" every model leaves the global stream (random actions, the next draw) as one seed per
    full reset does; with the global RNG (None) they differ, and so would a constant- and a uniform-delay run."""

    def run(delay):
        env = make_env(delay, max_steps=9, generator=generator)
        torch.manual_seed(0)
        td = env.rollout(40, break_when_any_done=False)  # random actions from the global RNG, 5 full resets
        return td["action"], torch.rand(3)

    runs = [run(d) for d in MODELS]
    if generator is None:
        assert not torch.equal(runs[0][1], runs[1][1]), "global draws: constant vs uniform should differ"
        return
    for d, (actions, nxt) in zip(MODELS[1:], runs[1:]):
        assert torch.equal(actions, runs[0][0]), d
        assert torch.equal(nxt, runs[0][1]), d
    # a full reset draws exactly one integer from the global RNG, for every model
    torch.manual_seed(0)
    torch.randint(0, 2**62, ())
    one_draw = torch.get_rng_state()
    for d in MODELS:
        env = make_env(d, max_steps=9, generator=generator)
        for _ in range(2):  # the first reset (allocates the state) and a later one
            torch.manual_seed(0)
            env.reset()
            assert torch.equal(torch.get_rng_state(), one_draw), d


def test_fork_mid_episode_draws_continue_the_private_stream_only():
    env = _forked(UniformDelay(3), max_steps=10**6)
    torch.manual_seed(8)
    seed = int(torch.randint(0, 2**62, ()))  # what the full reset will draw
    torch.manual_seed(8)
    td = env.reset()
    first = env.transform.state_dict()["delays"][:, 0].clone()
    state = torch.get_rng_state()
    delays, _ = _newest_delays(env, 600, td)  # over two more blocks of 256 delays drawn ahead
    assert torch.equal(torch.get_rng_state(), state), "steps must not draw from the global RNG"
    # the reset's and the steps' delays are one stream of the generator seeded at the reset
    g = torch.Generator().manual_seed(seed)
    stream = torch.cat([UniformDelay(3).sample((256, 1), generator=g) for _ in range(3)])
    assert torch.equal(torch.cat([first[None], delays]), stream[:601])
    assert not torch.equal(stream[:256], stream[256:512])  # the generator advanced between blocks


def test_fork_partial_resets_continue_the_private_generator():
    env = _forked(UniformDelay(3), batch_size=[2])
    torch.manual_seed(5)
    seed = int(torch.randint(0, 2**62, ()))  # what the full reset will draw
    torch.manual_seed(5)
    before, td = _newest_delays(env, 10)
    state = torch.get_rng_state()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td).exclude("_reset")
    rd = env.transform
    after_reset = rd.state_dict()["delays"][:, 0].clone()
    after, _ = _newest_delays(env, 10, td)
    assert torch.equal(torch.get_rng_state(), state), "a partial reset must not draw from the global RNG"
    # the stream of draws (reset, 10 steps, partial reset, 10 steps) continues the generator seeded at the full reset
    stream = UniformDelay(3).sample((256, 2), generator=torch.Generator().manual_seed(seed))
    assert torch.equal(before, stream[1:11])
    assert after_reset[0] == stream[11, 0]  # the reset row's new s_0
    assert torch.equal(after, stream[12:22])


def _continue(env, td, steps, global_seed):
    """``steps`` zero-action steps from ``td`` under the global seed ``global_seed``."""
    torch.manual_seed(global_seed)
    td = td.clone().set("action", torch.zeros(env.batch_size + (1,)))
    out = []
    for _ in range(steps):
        nxt = env.step(td)
        out.append(nxt["next", "delay", "inbox_mask"].clone())
        td = step_mdp(nxt, keep_other=True)
    return torch.stack(out)


@pytest.mark.parametrize("delay", [UniformDelay(3), STATEFUL], ids=repr)
@pytest.mark.parametrize("how", ["clone", "state_dict_fresh_instance", "pickle"])
def test_fork_state_survives_clone_state_dict_and_pickle(delay, how):
    """A copy mid-episode continues with exactly the original's delays, whatever the global RNG does:
    the private generator's state travels with the transform (past a new block of 256 draws)."""
    env = _forked(delay, max_steps=10**6)
    torch.manual_seed(0)
    td = env.reset().set("action", torch.zeros(1))
    for _ in range(200):
        td = step_mdp(env.step(td), keep_other=True)
    rd = env.transform
    assert rd.state_dict()["gen_state"].dtype == torch.uint8 and rd.state_dict()["gen_state"].numel() > 0
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    else:
        if how == "clone":
            t = rd.clone()
        else:
            t = RandomDelay(delay, generator="fork")
            t.load_state_dict(rd.state_dict())
        copy = TransformedEnv(StepCountingEnv(max_steps=10**6), t)
        copy.base_env.load_state_dict(env.base_env.state_dict())
    b = _continue(copy, td, 120, global_seed=99)  # another global stream: it must not matter mid-episode
    a = _continue(env, td, 120, global_seed=1)
    assert torch.equal(a, b)
    assert torch.equal(copy.transform.state_dict()["gen_state"], env.transform.state_dict()["gen_state"])


def _forked_counting_env():
    """Module level, for ParallelEnv's spawned workers: the transform is built in the worker."""
    return TransformedEnv(StepCountingEnv(max_steps=200), RandomDelay(UniformDelay(3), generator="fork"))


def test_fork_parallel_env_workers_differ_and_reproduce():
    def run(*seeds):  # one ParallelEnv, a rollout after each seed
        env = ParallelEnv(2, _forked_counting_env)
        try:
            out = []
            for seed in seeds:
                env.set_seed(seed)  # seeds every worker's torch RNG (seed, then TorchRL's next seed)
                out.append(env.rollout(40)["next", "delay", "inbox_mask"])
            return out
        finally:
            env.close()

    (a, c), (b,) = run(11, 12), run(11)  # the same seed in a second ParallelEnv
    assert a.shape == (2, 40, 4)
    assert not torch.equal(a[0], a[1]), "the two workers should draw different delays"
    assert torch.equal(a, b), "the same seed should reproduce them"
    assert not torch.equal(a, c), "another seed, other delays"


def test_fork_bad_values_and_repr():
    with pytest.raises(ValueError, match=r"generator.*'forked'"):
        RandomDelay(UniformDelay(2), generator="forked")
    with pytest.raises(TypeError, match=r"generator.*1234"):
        RandomDelay(UniformDelay(2), generator=1234)
    with pytest.raises(TypeError, match="generator"):
        RandomDelay(UniformDelay(2), generator=True)
    assert "generator='fork'" in repr(RandomDelay(UniformDelay(2), generator="fork"))
    # a fork transform given a state saved without a private generator refuses to draw
    plain = make_env(STATEFUL)
    td = plain.reset()
    forked = RandomDelay(STATEFUL, generator="fork")
    forked.load_state_dict(plain.transform.state_dict())
    env = TransformedEnv(StepCountingEnv(), forked)
    with pytest.raises(RuntimeError, match="gen_state"):
        env.rand_step(td)


class _BoolObservationEnv(StepCountingEnv):
    """The counting env with a bool observation (the parity of the step)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.observation_spec = Composite(
            observation=Categorical(2, shape=self.batch_size + (1,), dtype=torch.bool), shape=self.batch_size
        )

    def _obs(self):
        return (self.count % 2 == 1).expand(self.batch_size + (1,)).clone()


@pytest.mark.parametrize("retimer", ["lazy", "ordered", "unordered", "newest"])
def test_bool_observation_keeps_its_dtype(retimer):
    from lazy_torchrl.envs import RETIMERS

    env = TransformedEnv(
        _BoolObservationEnv(max_steps=20),
        Compose(RandomDelay(TraceDelay([2, 1, 2, 3, 1, 0, 3])), RETIMERS[retimer](del_keys=False)),
    )
    check_env_specs(env)
    td = env.rollout(12)
    assert td["delay", "inbox"].dtype == torch.bool
    assert td[retimer, "observation"].dtype == torch.bool
    valid = td[retimer, "valid"].squeeze(-1)
    used = td[retimer, "observation"][valid]
    assert used.any() and not used.all()  # the parities of the used states, not zeros
