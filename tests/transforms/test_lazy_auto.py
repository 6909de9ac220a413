"""``LazyRetiming(o_max="auto")``: the bound estimated from the delays of a warm-up, then frozen.

* the estimate equals, for random traces and warm-up lengths, the Kaplan-Meier estimate computed
  by hand from the resets and first ``warmup`` steps (``min(quantile + margin, o_cap)``), and
  short episodes do not bias it low;
* each episode uses the bound in force at its start (``o_cap`` before the freeze, ``ô`` after):
  every frame matches the reference lazy stream of that bound, with ``o_cap`` action slots;
* after the freeze, with every delay within ``ô``, the stream is the constant-delay-``ô`` stream
  (Proposition 5.1 at the estimated bound);
* static specs, ``check_env_specs``, the arguments' errors, "every packet lost", ``"error"`` on a
  packet later than the estimate, ``state_dict`` / ``clone`` / pickling of the count and the
  estimate, a batched env pooling its rows, and ``ParallelEnv`` workers estimating their own bound.
"""

from __future__ import annotations

import functools
import pickle
import random

import pytest
import torch
from torchrl.envs import Compose, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import ConstantDelay, LazyRetiming, LossyDelay, RandomDelay, TraceDelay, TruncatedGeometricDelay
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.transforms.bound import estimate_bound
from tests._factories import step_manually

from ._lazy_reference import KEYS, ShiftModel, reference
from ._reference import StepPolicy, delayed_env


def hand_estimate(trace, max_steps, warmup, quantile, margin, cap):
    """The Kaplan-Meier estimate from the resets and the first ``warmup`` steps of a rollout.

    At each of those steps (episode step ``t``; the trace restarts each episode), the packet sent
    at ``t - k`` with delay ``d`` is at risk at age ``k`` if ``d >= k`` (it has not arrived
    before) and arrives if ``d == k``, for the ages the inbox holds (``0 ... max(trace)``).
    ``F(k) = 1 - prod_{j<=k} (1 - arrived_j / at_risk_j)`` for ``k <= cap``; beyond ``cap``, one
    bin: the packets arriving later than ``cap`` over those at risk at age ``cap + 1``. ``q`` is
    the first ``k`` with ``F(k) >= quantile * F(beyond)`` (``cap + 1`` if only the last bin reaches it)."""
    arrived, at_risk = [0] * (cap + 2), [0] * (cap + 2)

    def absorb(t):
        for k in range(min(t, max(trace)) + 1):
            d = trace[(t - k) % len(trace)]
            if k <= cap + 1:
                at_risk[k] += d >= k
            arrived[min(k, cap + 1)] += d == k

    absorb(0)
    for j in range(1, warmup + 1):
        t = (j - 1) % max_steps + 1
        absorb(t)
        if t == max_steps and j < warmup:  # the auto-reset after step j, before the freeze
            absorb(0)
    survive, cdf = 1.0, []
    for k in range(cap + 2):
        survive *= 1 - (min(1.0, arrived[k] / at_risk[k]) if at_risk[k] else 0.0)
        cdf.append(1 - survive)
    q = next(k for k in range(cap + 2) if cdf[k] >= quantile * cdf[-1] * (1 - 1e-12))
    return min(q + margin, cap)


def auto_env(trace, max_steps, warmup, quantile=0.99, margin=1, cap=6, mode="hold", batch_size=(), lost=None):
    model = ShiftModel() if mode == "predict" else None
    lazy = LazyRetiming(
        "auto", o_cap=cap, warmup=warmup, quantile=quantile, margin=margin, on_missing=mode, forward_model=model
    )
    return delayed_env(lazy, TraceDelay(trace, lost=lost), max_steps, batch_size=batch_size), lazy


@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_estimate_and_per_episode_bounds_match_the_reference_on_random_traces(mode):
    rng = random.Random(0 if mode == "hold" else 1)
    for _ in range(30):
        trace = [rng.choice([0, 1])] + [rng.choice([0, 0, 1, 1, 2, 3, 5]) for _ in range(rng.randint(0, 9))]
        max_steps, warmup = rng.randint(2, 9), rng.randint(1, 30)  # s_0 (delay <= 1) arrives by step 1
        quantile, margin, cap = rng.choice([0.5, 0.9, 0.99, 1.0]), rng.randint(0, 2), rng.randint(2, 6)
        env, lazy = auto_env(trace, max_steps, warmup, quantile, margin, cap, mode=mode)
        policy = StepPolicy(1)
        frames = warmup + 3 * max_steps
        td = env.rollout(frames, policy, break_when_any_done=False)
        est = hand_estimate(trace, max_steps, warmup, quantile, margin, cap)
        assert lazy.estimate == est, (trace, max_steps, warmup, quantile, margin, cap)
        assert env.observation_spec["lazy", "augmented"].shape == (1 + cap,)
        lost = [False] * len(trace)
        for o in {cap, est}:  # each episode: the reference stream of the bound in force at its start
            exp = reference(trace, lost, o, max_steps, frames, policy.actions, mode, slots=cap)
            for k in range(frames):
                if (cap if (k // max_steps) * max_steps < warmup else est) != o:
                    continue
                for part, root in (("root", ()), ("next", ("next",))):
                    for key in KEYS:
                        got = td[k][root + ("lazy", key)]
                        assert torch.equal(got, torch.tensor(exp[part][key][k], dtype=got.dtype)), (k, part, key, o)


def test_after_the_freeze_the_stream_is_the_constant_delay_stream():
    trace = [2, 0, 1, 2, 1, 0, 2, 1]  # max 2: quantile 1.0, margin 0 gives 2 = every delay
    env, lazy = auto_env(trace, 10, warmup=20, quantile=1.0, margin=0, cap=5, mode="error")
    k = [0]

    def policy(td):  # reads only the lazy key
        k[0] += 1
        return td.set("action", torch.tanh(0.1 * td.get(("lazy", "augmented")).sum(-1, keepdim=True) + 0.01 * k[0]))

    td = env.rollout(60, policy, break_when_any_done=False)
    assert lazy.estimate == 2 and lazy.bounds.tolist() == 2
    k[0] = 20
    const = TransformedEnv(
        StepCountingEnv(max_steps=10),
        Compose(RandomDelay(ConstantDelay(2)), LazyRetiming("auto", o_cap=5, warmup=3, quantile=1.0, margin=0)),
    )
    const.rollout(10, policy, break_when_any_done=False)  # its own warm-up episode (freezes 2)
    k[0] = 20
    tc = const.rollout(40, policy, break_when_any_done=False)
    for key in ("observation", "augmented", "valid"):  # episodes 2..5 (frames 20..59) after the freeze
        assert torch.equal(td[20:]["lazy", key], tc["lazy", key]), key
        assert torch.equal(td[20:]["next", "lazy", key], tc["next", "lazy", key]), key
    assert torch.equal(td[20:]["action"], tc["action"])


def test_a_given_estimate_is_frozen_from_the_start():
    # estimate=2 from the start equals the warmed-up transform after its freeze (test above)
    trace = [2, 0, 1, 2, 1, 0, 2, 1]
    given = LazyRetiming("auto", o_cap=5, estimate=2)
    env = TransformedEnv(StepCountingEnv(max_steps=10), Compose(RandomDelay(TraceDelay(trace)), given))
    assert given.estimate == 2 and "estimate=2" in repr(given)
    td = env.rollout(30, StepPolicy(1), break_when_any_done=False)
    assert given.bounds.tolist() == 2 and int(given.delay_counts.sum()) == 0 and int(given.warmup_steps) == 0
    const = TransformedEnv(StepCountingEnv(max_steps=10), Compose(RandomDelay(ConstantDelay(2)), LazyRetiming(2)))
    tc = const.rollout(30, StepPolicy(1), break_when_any_done=False)
    assert torch.equal(td["next", "lazy", "valid"], tc["next", "lazy", "valid"])
    assert torch.equal(td["next", "lazy", "observation"], tc["next", "lazy", "observation"])
    # the augmented vector keeps o_cap action slots, the first o_cap - 2 zero
    assert torch.equal(td["next", "lazy", "augmented"][..., -2:], tc["next", "lazy", "augmented"][..., -2:])
    assert not td["next", "lazy", "augmented"][..., 1:4].any()


@pytest.mark.parametrize("estimate", [-1, 6, 2.0, True])
def test_a_given_estimate_must_be_within_o_cap(estimate):
    with pytest.raises(ValueError, match=rf"estimate must be an int in \[0, o_cap=5\], got estimate={estimate!r}"):
        LazyRetiming("auto", o_cap=5, estimate=estimate)


def test_estimate_needs_auto():
    with pytest.raises(ValueError, match='o_cap and estimate are for o_max="auto" only'):
        LazyRetiming(3, estimate=2)


def test_heavy_tail_estimate_and_missing_rate():
    torch.manual_seed(0)
    delay = TruncatedGeometricDelay(30, p=0.35)  # P(d <= 10) = 0.99: the quantile is 10
    assert 0.985 < float(delay.pmf()[:11].sum()) < 0.995
    lazy = LazyRetiming("auto", o_cap=30, warmup=2000, on_missing="hold")
    env = delayed_env(lazy, delay, 1000)
    check_env_specs(env)
    env.rollout(2000, StepPolicy(1), break_when_any_done=False)
    assert lazy.estimate in (10, 11, 12)  # quantile 10 (or 9, 11 by sampling) plus margin 1
    td = env.rollout(1000, StepPolicy(1), break_when_any_done=False)  # a new episode, at the estimate
    assert lazy.bounds.tolist() == lazy.estimate
    missing = td["next", "lazy", "missing"][td["next", "lazy", "valid"]].double().mean()
    assert missing < 0.02  # about P(d > estimate)
    used = td["next", "lazy", "observation"][td["next", "lazy", "valid"] & ~td["next", "lazy", "missing"]]
    true = td["next", "observation"][td["next", "lazy", "valid"] & ~td["next", "lazy", "missing"]]
    assert torch.equal(used, true - lazy.estimate)


def test_short_episodes_do_not_bias_the_estimate_low():
    # 12-step episodes under the heavy tail (0.99-quantile 10, plus margin 1): each reset drops the
    # packets in flight, the long delays; Kaplan-Meier counts them as censored, the arrivals alone
    # would give 8 or 9
    for seed in range(4):
        torch.manual_seed(seed)
        lazy = LazyRetiming("auto", o_cap=30, warmup=2000, on_missing="hold")
        env = delayed_env(lazy, TruncatedGeometricDelay(30, p=0.3418), 12)
        env.rollout(2000, StepPolicy(1), break_when_any_done=False)
        assert 10 <= lazy.estimate <= 13, (seed, lazy.estimate)
        assert estimate_bound(lazy.delay_counts, 0.99, 1, 30) <= 9  # the arrivals-only estimate of the same counts


def test_batched_env_pools_its_rows():
    traces = [[0, 1, 2], [3, 3, 3]]
    env, lazy = auto_env(traces, 20, warmup=10, quantile=1.0, margin=0, cap=5, batch_size=[2])
    env.rollout(10, StepPolicy(1, batch=2))
    assert lazy.estimate == 3  # the largest delay of either row
    assert lazy.bounds.tolist() == [5, 5]  # the episodes under way keep o_cap


def test_error_policy_raises_on_a_packet_later_than_the_estimate():
    # warm-up of 5 steps sees only delays 0 and 1 -> estimate 1 (margin 0); s_7 (delay 3) is then late
    trace = [0, 1, 0, 1, 0, 1, 0, 3, 0, 0]
    env, lazy = auto_env(trace, 6, warmup=6, quantile=1.0, margin=0, cap=4, mode="error")
    env.rollout(6, StepPolicy(1), break_when_any_done=False)
    assert lazy.estimate == 1
    env.rollout(6, StepPolicy(1), break_when_any_done=False)  # an episode of 6 steps: s_0 .. s_5 are in time
    env, lazy = auto_env(trace, 12, warmup=1, quantile=1.0, margin=0, cap=4, mode="error")
    with pytest.raises(RuntimeError, match="lost packet, or later than the bound"):
        env.rollout(30, StepPolicy(1), break_when_any_done=False)


def test_every_packet_lost_during_the_warm_up():
    lazy = LazyRetiming("auto", o_cap=3, warmup=4, on_missing="hold")
    env = delayed_env(lazy, LossyDelay(ConstantDelay(1), 1.0), 100)
    with pytest.raises(RuntimeError, match="no packet arrived during the warm-up"):
        env.rollout(6, StepPolicy(1))


def test_o_cap_below_the_delay_bound_counts_the_longer_delays():
    env, lazy = auto_env([0, 7, 7, 7], 50, warmup=20, quantile=0.5, margin=0, cap=4)
    env.rollout(20, StepPolicy(1))
    # delay 0: s_0, s_4, ..., s_20; delay 7 (later than o_cap) arrived by step 20: s_1 .. s_13 but s_4, s_8, s_12
    assert lazy.delay_counts.tolist() == [6, 0, 0, 0, 0, 10]
    assert lazy.estimate == 4


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(), "needs o_cap"),
        (dict(o_cap=-1), "o_cap"),
        (dict(o_cap=3, warmup=0), "warmup"),
        (dict(o_cap=3, quantile=0.0), "quantile"),
        (dict(o_cap=3, quantile=1.5), "quantile"),
        (dict(o_cap=3, margin=-1), "margin"),
        (dict(o_cap=3, warmup=True), "warmup"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LazyRetiming("auto", **kwargs)


def test_o_cap_needs_auto():
    with pytest.raises(ValueError, match='o_cap and estimate are for o_max="auto" only'):
        LazyRetiming(3, o_cap=5)


@pytest.mark.parametrize("how", ["pickle", "clone", "state_dict"])
def test_count_and_estimate_survive_pickle_clone_and_state_dict(how):
    trace = [0, 1, 2, 1, 0]
    env, lazy = auto_env(trace, 50, warmup=8, quantile=1.0, margin=0, cap=4)
    _, td = step_manually(env, env.reset(), 4, StepPolicy(1))  # mid warm-up
    if how == "pickle":
        other = pickle.loads(pickle.dumps(env))
    elif how == "clone":
        other = TransformedEnv(StepCountingEnv(max_steps=50), env.transform.clone())
    else:
        other, _ = auto_env(trace, 50, warmup=8, quantile=1.0, margin=0, cap=4)
        other.reset()
        other.transform.load_state_dict(env.transform.state_dict())
    other.base_env.count = env.base_env.count.clone()
    copy = other.transform[1]
    assert torch.equal(copy.delay_counts, lazy.delay_counts) and copy.delay_counts is not lazy.delay_counts
    assert torch.equal(copy.risk_counts, lazy.risk_counts) and copy.risk_counts is not lazy.risk_counts
    assert int(copy.warmup_steps) == 4 and copy.estimate is None
    a, _ = step_manually(env, td, 60, StepPolicy(1))  # both finish the warm-up, then start new episodes
    b, _ = step_manually(other, td, 60, StepPolicy(1))
    assert copy.estimate == lazy.estimate == 2 and torch.equal(copy.delay_counts, lazy.delay_counts)
    assert torch.equal(copy.risk_counts, lazy.risk_counts) and int(lazy.risk_counts.sum()) > 0
    for key in KEYS:
        assert torch.equal(a["next", "lazy", key], b["next", "lazy", key]), key
    lazy.delay_counts[0] += 100
    assert not torch.equal(copy.delay_counts, lazy.delay_counts)  # nothing shared


# -- ParallelEnv ------------------------------------------------------------------------------------
def _worker(trace):
    lazy = LazyRetiming("auto", o_cap=5, warmup=10, quantile=1.0, margin=0, on_missing="hold")
    return TransformedEnv(StepCountingEnv(max_steps=8), Compose(RandomDelay(TraceDelay(trace)), lazy))


@pytest.mark.slow
def test_parallel_env_workers_estimate_their_own_bound():
    traces = [[0, 1, 0], [2, 3, 1]]

    def policy(td):
        return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1]))

    env = ParallelEnv(2, [functools.partial(_worker, t) for t in traces], mp_start_method="spawn")
    try:
        tdp = env.rollout(40, policy, break_when_any_done=False)
        check_env_specs(env)  # after: its rollout advances the warm-up too
    finally:
        env.close()
    for r, trace in enumerate(traces):
        single = _worker(trace)
        tdu = single.rollout(40, policy, break_when_any_done=False)
        assert single.transform[1].estimate == max(trace)
        for key in KEYS:
            assert torch.equal(tdp[r]["next", "lazy", key], tdu["next", "lazy", key]), (r, key)
    # the two workers' bounds differ: their augmented vectors' zero slots differ after the freeze
    assert not torch.equal(tdp[0][-8:]["lazy", "valid"], tdp[1][-8:]["lazy", "valid"])
