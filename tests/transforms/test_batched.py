"""Batched envs: ``RandomDelay`` + each re-timer on ``SerialEnv`` / ``ParallelEnv`` and batched envs.

What is established here, for each of ``LazyRetiming``, ``OrderedRetiming``,
``UnorderedRetiming`` and ``NewestRetiming`` behind ``RandomDelay``:

* with the transforms *outside* a ``SerialEnv(2)`` or ``ParallelEnv(2)`` whose workers have
  different episode lengths (5 and 8 steps), a long rollout with ``break_when_any_done=False``
  (many partial resets) gives, row by row, exactly what the same transforms give on that row's env
  alone; the delays come from a fixed ``TraceDelay`` that restarts every episode, so they are the
  same in both runs;
* transforms *inside* the ``ParallelEnv`` workers give the same data as transforms outside;
* a 2-D trace outside a batched env equals per-worker 1-D traces inside;
* a direct partial reset (``"_reset" = [[True], [False]]``) restarts row 0 and leaves row 1's
  internal state intact: the following steps continue row 1's sequence exactly;
* ``check_env_specs`` passes for every re-timer and delay bound on unbatched, batched,
  InvertedPendulum-v5 and ``ParallelEnv`` envs.

The env is :class:`~lazy_torchrl.envs.StepCountingEnv` (observation = step index), and the policy
is a deterministic function of the true observation, so that a row and its single-env twin take
the same actions.
"""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl.envs import StepCountingEnv
from tests._factories import (
    RETIMERS,
    TRACE,
    counting_env,
    delayed_counting_env,
    make_transforms,
    pendulum_env,
    step_manually,
)

KINDS = list(RETIMERS)
ALL = tuple(KINDS)
LENGTHS = (5, 8)  # episode lengths of the two workers
STEPS = 41  # several episodes of both rows, with resets at different steps
O = max(TRACE)


def policy(td):
    """A deterministic action in [-1, 1] that depends on the (true) step index of each row."""
    td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))
    return td


def _leaf_keys(td):
    return sorted(td.keys(True, True), key=str)


def assert_same(actual, expected, what=""):
    """Every leaf of ``expected`` is in ``actual`` with identical values."""
    for key in _leaf_keys(expected):
        a, e = actual.get(key), expected.get(key)
        assert a.shape == e.shape, f"{what}{key}: shape {tuple(a.shape)} != {tuple(e.shape)}"
        assert a.dtype == e.dtype, f"{what}{key}: dtype {a.dtype} != {e.dtype}"
        if not torch.equal(a, e):
            bad = (a != e).reshape(a.shape[0], -1).any(-1).nonzero().flatten().tolist()
            raise AssertionError(
                f"{what}{key} differs at time steps {bad[:10]}:\n actual   {a[bad[:4]].tolist()}\n expected {e[bad[:4]].tolist()}"
            )


def single_rollout(kinds, max_steps, steps=STEPS, trace=TRACE, keep_inbox=False):
    env = TransformedEnv(counting_env(max_steps), make_transforms(kinds, trace=trace, keep_inbox=keep_inbox))
    return env.rollout(steps, policy, break_when_any_done=False)


def _factories(kinds=None, trace=TRACE):
    if kinds is None:
        return [functools.partial(counting_env, n) for n in LENGTHS]
    return [functools.partial(delayed_counting_env, n, kinds, trace) for n in LENGTHS]


# -- fixtures ---------------------------------------------------------------------------------
#: the tests of the two ParallelEnvs below (module fixtures): on one xdist worker, so that each starts once
PARALLEL = [pytest.mark.slow, pytest.mark.xdist_group("batched_parallel")]


def _parallel(kinds=None):
    """A ``ParallelEnv(2)`` of the two counting envs, closed when the fixture ends."""
    env = ParallelEnv(2, _factories(kinds))
    try:
        yield env
    finally:
        if not env.is_closed:
            env.close()


@pytest.fixture(scope="module")
def bare_parallel():
    """ParallelEnv(2) of StepCountingEnv(5) and StepCountingEnv(8), no transforms (wrap it outside)."""
    yield from _parallel()


@pytest.fixture(scope="module")
def inside_parallel():
    """ParallelEnv(2) whose workers hold RandomDelay(TraceDelay) + all three re-timers."""
    yield from _parallel(ALL)


@pytest.fixture(scope="module")
def single_rollouts():
    """Each row's env alone with all three re-timers (a re-timer reads only the inbox)."""
    return {n: single_rollout(ALL, n) for n in LENGTHS}


def _batched(kind_of_env, request):
    if kind_of_env == "serial":
        return SerialEnv(2, _factories())
    return request.getfixturevalue("bare_parallel")  # started only by the (slow) parallel cases


# -- sanity of the reference ------------------------------------------------------------------
def test_reference_has_partial_resets(single_rollouts):
    """The single-env reference really crosses several episodes at different steps."""
    done5 = single_rollouts[5]["next", "done"].squeeze(-1)
    done8 = single_rollouts[8]["next", "done"].squeeze(-1)
    assert done5.sum() >= 5 and done8.sum() >= 4
    assert not torch.equal(done5, done8)
    # the trace restarts at every episode: each episode's inbox masks are the same
    m = single_rollout(ALL, 5, keep_inbox=True)["delay", "inbox_mask"]
    assert torch.equal(m[0:5], m[5:10]), "the 5-step env's episodes should see the same delays"


def test_lazy_closed_form_on_single_env(single_rollouts):
    """Independent check of the reference: lazy uses s_{t-o_max} within each episode."""
    for td in single_rollouts.values():
        t = td["observation"].squeeze(-1)  # step index within the episode
        valid = t >= O
        assert torch.equal(td["lazy", "valid"].squeeze(-1), valid)
        expect = torch.where(valid, t - O, 0)
        assert torch.equal(td["lazy", "observation"].squeeze(-1), expect)
        nt = td["next", "observation"].squeeze(-1)
        assert torch.equal(td["next", "lazy", "observation"].squeeze(-1), torch.where(nt >= O, nt - O, 0))
        # augmented = [s_{t-3}, a_{t-3}, a_{t-2}, a_{t-1}], the actions of this episode, oldest first
        act = lambda k: torch.tanh(0.37 * k + 0.1)  # noqa: E731  (the policy's action at step k)
        expect_aug = torch.stack([t - O, act(t - 3), act(t - 2), act(t - 1)], -1) * valid.unsqueeze(-1)
        torch.testing.assert_close(td["lazy", "augmented"], expect_aug)


def test_ordered_unordered_closed_form_on_single_env(single_rollouts):
    """Independent check of the reference, worked by hand from TRACE = (2, 1, 2, 3, 1, 0, 3).

    Arrivals: s_0 and s_1 at 2, s_2 at 4, s_4 and s_5 at 5, s_3 at 6. Ordered: s_0 used at 2,
    s_1 at 3, s_2 at 4 (held at 5), s_3 at 6, s_4 at 7. Unordered (arrival order): s_0 at 2, s_1
    at 3, s_2 at 4, s_4 at 5, s_5 at 6, s_3 at 7. Newest: s_1 at 2, s_2 at 4, s_5 from 5 on.
    """
    td = single_rollouts[8]
    episodes = td["observation"].squeeze(-1) == 0
    starts = episodes.nonzero().flatten().tolist()
    assert len(starts) >= 5
    for s in starts[:-1]:  # complete episodes of 8 steps
        ep = td[s : s + 8]
        assert ep["ordered", "observation"].squeeze(-1).tolist() == [0, 0, 0, 1, 2, 2, 3, 4]
        assert ep["ordered", "age"].squeeze(-1).tolist() == [0, 0, 2, 2, 2, 3, 3, 3]
        assert ep["ordered", "fresh"].squeeze(-1).tolist() == [False, False, True, True, True, False, True, True]
        assert ep["unordered", "observation"].squeeze(-1).tolist() == [0, 0, 0, 1, 2, 4, 5, 3]
        assert ep["unordered", "age"].squeeze(-1).tolist() == [0, 0, 2, 2, 2, 1, 1, 4]
        assert ep["newest", "observation"].squeeze(-1).tolist() == [0, 0, 1, 1, 2, 5, 5, 5]
        assert ep["newest", "age"].squeeze(-1).tolist() == [0, 0, 1, 2, 2, 0, 1, 2]
        for kind in ("ordered", "unordered", "newest"):
            assert ep[kind, "valid"].squeeze(-1).tolist() == [False, False] + [True] * 6


# -- transforms outside the batched env -------------------------------------------------------
@pytest.mark.parametrize("batched_kind", ["serial", pytest.param("parallel", marks=PARALLEL)])
@pytest.mark.parametrize("kind", KINDS)
def test_outside_batched_rows_equal_single_env(kind, batched_kind, request):
    base = _batched(batched_kind, request)
    try:
        env = TransformedEnv(base, make_transforms(kind, trace=TRACE))
        td = env.rollout(STEPS, policy, break_when_any_done=False)
        assert td.batch_size == (2, STEPS)
        # several partial resets happened, at different steps for the two rows
        done = td["next", "done"].squeeze(-1)
        assert done[0].sum() >= 5 and done[1].sum() >= 4 and not torch.equal(done[0], done[1])
        for row, n in enumerate(LENGTHS):
            ref = single_rollout(kind, n)
            assert_same(td[row], ref, what=f"{kind}/{batched_kind} row {row} (max_steps={n}): ")
    finally:
        if batched_kind == "serial" and not base.is_closed:
            base.close()


@pytest.mark.parametrize("kind", KINDS)
def test_partial_reset_of_one_row_leaves_other_row_running(kind):
    """Across each reset of row 0 (every 5 steps), row 1 keeps its own sequence unchanged."""
    base = SerialEnv(2, [functools.partial(counting_env, 5), functools.partial(counting_env, 1000)])
    try:
        env = TransformedEnv(base, make_transforms(kind, trace=TRACE))
        td = env.rollout(30, policy, break_when_any_done=False)
    finally:
        if not base.is_closed:
            base.close()
    ref_long = single_rollout(kind, 1000, steps=30)
    ref_short = single_rollout(kind, 5, steps=30)
    assert td["next", "done"][0].sum() == 6 and not td["next", "done"][1].any()
    assert_same(td[1], ref_long, what=f"{kind}: never-reset row: ")
    assert_same(td[0], ref_short, what=f"{kind}: reset row: ")


# -- transforms inside the workers vs outside -------------------------------------------------
@pytest.fixture(scope="module")
def inside_vs_outside(bare_parallel, inside_parallel):
    outside = TransformedEnv(bare_parallel, make_transforms(ALL, trace=TRACE))
    return (
        inside_parallel.rollout(STEPS, policy, break_when_any_done=False),
        outside.rollout(STEPS, policy, break_when_any_done=False),
    )


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.slow
@pytest.mark.xdist_group("batched_parallel")
def test_inside_parallel_equals_outside(kind, inside_vs_outside, single_rollouts):
    inside, outside = inside_vs_outside
    assert inside.batch_size == outside.batch_size == (2, STEPS)
    assert set(inside.keys(True, True)) == set(outside.keys(True, True))
    keys = [k for k in _leaf_keys(outside) if isinstance(k, tuple) and kind in k]
    assert len(keys) >= 6, keys  # root and next outputs of this re-timer
    assert_same(inside.select(*keys), outside.select(*keys), what=f"{kind} inside vs outside: ")
    assert_same(inside, outside, what="inside vs outside, all keys: ")
    for row, n in enumerate(LENGTHS):
        ref = single_rollouts[n]
        assert_same(inside[row].select(*keys), ref.select(*keys), what=f"{kind} inside row {row}: ")


def test_two_dim_trace_outside_equals_per_worker_traces():
    """A [2, T] TraceDelay on the batched env gives row i the trace that worker i has inside."""
    traces = [[2, 1, 2, 3, 1, 0, 3], [0, 3, 3, 1, 2, 0, 1]]
    outside_base = SerialEnv(2, _factories())
    inside = SerialEnv(
        2,
        [functools.partial(delayed_counting_env, n, ALL, traces[i], keep_inbox=True) for i, n in enumerate(LENGTHS)],
    )
    try:
        outside = TransformedEnv(outside_base, make_transforms(ALL, trace=torch.tensor(traces), keep_inbox=True))
        a = outside.rollout(STEPS, policy, break_when_any_done=False)
        b = inside.rollout(STEPS, policy, break_when_any_done=False)
    finally:
        for e in (outside_base, inside):
            if not e.is_closed:
                e.close()
    assert_same(a, b, what="2-D trace outside vs 1-D traces inside: ")
    # and the rows really got different delays
    assert not torch.equal(a["delay", "inbox_mask"][0, :5], a["delay", "inbox_mask"][1, :5])


# -- a direct partial reset -------------------------------------------------------------------
def _run(env, td, steps):
    """Step manually; returns the step outputs stacked on the last dim and the next input."""
    return step_manually(env, td, steps, policy, stack_dim=-1)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("k", [2, 6])
def test_direct_partial_reset(kind, k):
    """env.reset(td with "_reset"=[[True],[False]]) after k steps: row 1 continues exactly."""
    more = 12

    def make():
        return TransformedEnv(StepCountingEnv(max_steps=100, batch_size=[2]), make_transforms(kind, trace=TRACE))

    # reference: the same env, never partially reset
    ref_env = make()
    ref0 = ref_env.reset()
    ref, _ = _run(ref_env, ref0, k + more)

    env = make()
    td0 = env.reset()
    before, td = _run(env, td0, k)
    td = td.clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    td_r = env.reset(td)
    # the reset output: row 0 is a fresh episode, row 1 keeps what it had
    prefix_keys = [key for key in _leaf_keys(ref0) if isinstance(key, tuple)]
    assert prefix_keys
    assert_same(td_r[0].select(*prefix_keys), ref0[0].select(*prefix_keys), what="reset row 0: ")
    assert_same(td_r[1].select(*prefix_keys), before[1, k - 1]["next"].select(*prefix_keys), what="kept row 1: ")
    assert td_r["observation"].squeeze(-1).tolist() == [0.0, float(k)]
    # the next steps: row 0 replays a fresh episode, row 1 continues its own
    after, _ = _run(env, td_r.exclude("_reset"), more)
    assert_same(after[1], ref[1, k:], what=f"{kind} row 1 after the reset of row 0: ")
    assert_same(after[0], ref[0, :more], what=f"{kind} row 0 after its reset: ")


def test_direct_partial_reset_keeps_unreset_row_packets_in_flight():
    """Row 1's packets still in flight at the partial reset arrive later as they should.

    With a constant delay of 3 the state generated just before the reset of row 0 arrives three
    steps later; if the reset dropped row 1's in-flight packets the re-timers would see a hole.
    """
    env = TransformedEnv(
        StepCountingEnv(max_steps=100, batch_size=[2]), make_transforms(ALL, trace=[3], keep_inbox=True)
    )
    td = env.reset()
    _, td = _run(env, td, 5)
    td = td.clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td).exclude("_reset")
    after, _ = _run(env, td, 4)
    # row 1 is at steps 6..9: its inbox slot 3 holds s_3..s_6 (the states in flight at the reset)
    assert after["next", "delay", "inbox_mask"][1].tolist() == [[False, False, False, True]] * 4
    assert after["next", "delay", "inbox"][1, :, 3].squeeze(-1).tolist() == [3.0, 4.0, 5.0, 6.0]
    assert after["next", "lazy", "observation"][1].squeeze(-1).tolist() == [3.0, 4.0, 5.0, 6.0]
    assert after["next", "ordered", "observation"][1].squeeze(-1).tolist() == [3.0, 4.0, 5.0, 6.0]
    assert after["next", "unordered", "observation"][1].squeeze(-1).tolist() == [3.0, 4.0, 5.0, 6.0]
    # row 0 restarted: nothing of its old episode arrives (s_2..s_5 were in flight), s_0 at step 3
    no, s0 = [False] * 4, [False, False, False, True]
    assert after["next", "delay", "inbox_mask"][0].tolist() == [no, no, s0, s0]
    assert after["next", "delay", "inbox"][0, :, 3].squeeze(-1).tolist() == [0.0, 0.0, 0.0, 1.0]
    assert after["next", "lazy", "valid"][0].squeeze(-1).tolist() == [False, False, True, True]


# -- specs ------------------------------------------------------------------------------------
# (delay model o_max, re-timer o_max): the delay's own bound 0, 1 and 4, and a re-timer more
# conservative than its delay model
O_CASES = [(0, None), (1, None), (4, None), (1, 4)]


def _spec_env(env_kind, kind, o_delay, o_ret, parallel=None):
    t = make_transforms(kind, o_max=o_delay, retimer_o_max=o_ret)
    if env_kind == "unbatched":
        base = StepCountingEnv(max_steps=6)
    elif env_kind == "batched":
        base = StepCountingEnv(max_steps=6, batch_size=[3])
    elif env_kind == "pendulum":
        base = pendulum_env()
    else:
        base = parallel
    return TransformedEnv(base, t)


@pytest.mark.parametrize("o_delay,o_ret", O_CASES, ids=[f"delay{a}-retimer{b}" for a, b in O_CASES])
@pytest.mark.parametrize("env_kind", ["unbatched", "batched", "pendulum", pytest.param("parallel", marks=PARALLEL)])
@pytest.mark.parametrize("kind", KINDS)
def test_check_env_specs(kind, env_kind, o_delay, o_ret, request):
    parallel = request.getfixturevalue("bare_parallel") if env_kind == "parallel" else None
    env = _spec_env(env_kind, kind, o_delay, o_ret, parallel)
    torch.manual_seed(0)
    check_env_specs(env, seed=0)
    # the layout is the documented one
    o = o_delay if o_ret is None else o_ret
    obs_dim = 4 if env_kind == "pendulum" else 1
    slots = 2 * o if kind == "unordered" else o
    aug = obs_dim + slots * 1 + (0 if kind == "lazy" else 1)
    spec = env.observation_spec
    assert spec[kind, "augmented"].shape[-1] == aug
    assert spec[kind, "augmented"].dtype == torch.float32
    assert spec[kind, "valid"].dtype == torch.bool and spec[kind, "valid"].shape[-1] == 1
    # a single re-timer consumes the inbox by default (del_keys=True)
    assert not any(isinstance(k, tuple) and k[0] == "delay" for k in spec.keys(True, True))
    td = env.rollout(2 * o + 3, break_when_any_done=False)
    assert td[kind, "augmented"].shape[-1] == aug
    assert td[kind, "valid"].any(), "the rollout should get past the warm-up"


@pytest.mark.slow
@pytest.mark.xdist_group("batched_parallel")
def test_check_env_specs_inside_parallel(inside_parallel):
    check_env_specs(inside_parallel, seed=0)


@pytest.mark.parametrize("o_delay", [0, 1, 4])
@pytest.mark.parametrize("keep_inbox", [False, True])
@pytest.mark.parametrize("batch_size", [(), (3,)], ids=["unbatched", "batched"])
def test_check_env_specs_all_retimers_on_one_inbox(o_delay, keep_inbox, batch_size):
    """The three re-timers reading one inbox, with the inbox kept in the output or consumed."""
    env = TransformedEnv(
        StepCountingEnv(max_steps=6, batch_size=batch_size), make_transforms(ALL, o_max=o_delay, keep_inbox=keep_inbox)
    )
    check_env_specs(env, seed=0)
    keys = env.observation_spec.keys(True, True)
    assert (("delay", "inbox_mask") in keys) == keep_inbox
    if keep_inbox:
        spec = env.observation_spec
        assert spec["delay", "inbox_mask"].shape == batch_size + (o_delay + 1,)
        assert spec["delay", "inbox"].shape == batch_size + (o_delay + 1, 1)
        assert spec["delay", "inbox_reward"].shape == batch_size + (o_delay + 1, 1)
        assert spec["delay", "inbox_terminated"].shape == batch_size + (o_delay + 1, 1)
