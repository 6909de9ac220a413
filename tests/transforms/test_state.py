"""State of the delay transforms: pickling, ``clone()``, ``state_dict``, bounded memory, seeding.

* ``pickle`` round trip of a ``TransformedEnv`` mid-episode: the copy continues exactly like the
  original (same next outputs under the same RNG state);
* ``transform.clone()`` after some steps shares no state with the original, and works in a
  fresh env;
* ``state_dict`` / ``load_state_dict`` into a fresh transform reproduces the state: an env whose
  transforms were loaded continues exactly like the original;
* bounded memory: the state after 1000 steps has the size it had after 10;
* stepping before the first reset is a ``RuntimeError``;
* seeding: ``torch.manual_seed`` reproduces ``UniformDelay`` delays, a private
  ``torch.Generator`` makes ``RandomDelay`` independent of the global RNG, and
  ``ParallelEnv.set_seed`` gives workers different, reproducible delay sequences.
"""

from __future__ import annotations

import functools
import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, ParallelEnv, TransformedEnv

from lazy_torchrl import RandomDelay, UniformDelay
from tests._factories import RETIMERS, counting_env, delayed_counting_env, make_transforms, step_manually

KINDS = list(RETIMERS)
ALL = tuple(KINDS)
O = 3


def policy(td):
    """Deterministic action that changes every step (so the recorded actions matter)."""
    td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] - 0.5))
    return td


def zero_policy(td):
    td.set("action", torch.zeros(td.batch_size + (1,)))
    return td


def run(env, td, steps):
    """Step ``steps`` times from ``td`` (not modified); returns (stacked outputs, next input td)."""
    return step_manually(env, td, steps, policy)


def assert_td_equal(a, b, what=""):
    ka, kb = set(a.keys(True, True)), set(b.keys(True, True))
    assert ka == kb, f"{what}: keys differ: {ka ^ kb}"
    for k in kb:
        if not torch.equal(a.get(k), b.get(k)):
            raise AssertionError(f"{what}: {k} differs:\n {a.get(k).tolist()}\n {b.get(k).tolist()}")


def state_of(transform):
    """A transform's state as a dict of cloned tensors (through the public state_dict)."""
    return {k: v.clone() for k, v in transform.state_dict().items()}


def same_state(s1, s2):
    return s1.keys() == s2.keys() and all(s1[k].shape == s2[k].shape and torch.equal(s1[k], s2[k]) for k in s1)


def check_counting_semantics(td, kind, o_max=O):
    """What every re-timer must output on a StepCountingEnv (observation = step index t)."""
    for sub in (td, td["next"]):
        t = sub["observation"].squeeze(-1)
        valid = sub[kind, "valid"].squeeze(-1)
        used = sub[kind, "observation"].squeeze(-1)
        if kind == "lazy":
            assert torch.equal(valid, t >= o_max)
            assert torch.equal(used, torch.where(valid, t - o_max, 0))
        else:
            age = sub[kind, "age"].squeeze(-1)
            assert torch.equal(used, torch.where(valid, t - age, 0).to(used.dtype))
            assert (age <= (o_max if kind == "ordered" else 2 * o_max)).all()
            # s_0 arrives by step o_max at the latest
            assert valid[t >= o_max].all()


def make_env(kinds, max_steps=50, **kw):
    return TransformedEnv(counting_env(max_steps), make_transforms(kinds, o_max=O, **kw))


# -- pickling ---------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_pickle_round_trip_mid_episode(kind):
    torch.manual_seed(0)
    env = make_env(kind)
    _, td = run(env, env.reset(), 7)
    copy = pickle.loads(pickle.dumps(env))
    assert copy is not env
    torch.manual_seed(123)
    a, _ = run(env, td, 12)
    torch.manual_seed(123)
    b, _ = run(copy, td, 12)
    assert_td_equal(b, a, f"{kind}: unpickled env vs original")
    # the copy's state (as state_dict reports it) follows its steps like the original's
    for t, t2 in zip(env.transform, copy.transform):
        assert same_state(state_of(t2), state_of(t)), f"{type(t).__name__}: state after the steps"
    # continuing mid-episode really needed the state: the copy reports the used states of the
    # episode begun before pickling (lazy: s_{t-3} from t = 7 on, never a warm-up)
    assert a[kind, "valid"].all()
    check_counting_semantics(a, kind)


@pytest.mark.parametrize("kind", KINDS)
def test_pickle_of_a_transform_keeps_its_state(kind):
    torch.manual_seed(0)
    env = make_env(kind)
    run(env, env.reset(), 5)
    for t in env.transform:
        t2 = pickle.loads(pickle.dumps(t))
        assert same_state(state_of(t2), state_of(t)), type(t).__name__


# -- clone ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_clone_does_not_share_state(kind):
    torch.manual_seed(0)
    env = make_env(kind)
    _, td = run(env, env.reset(), 5)
    originals = list(env.transform)
    clones = [t.clone() for t in originals]
    at_clone = [state_of(t) for t in originals]
    for t, c, s in zip(originals, clones, at_clone):
        assert same_state(state_of(c), s), f"{type(c).__name__}.clone() should copy the state"
        # no tensor of the clone's state is (a view of) the original's
        own = {v.untyped_storage().data_ptr() for v in t.state_dict().values() if v.numel()}
        for k, v in c.state_dict().items():
            assert v.numel() == 0 or v.untyped_storage().data_ptr() not in own, f"{type(c).__name__}.{k} is shared"
    run(env, td, 6)
    for t, c, s in zip(originals, clones, at_clone):
        assert not same_state(state_of(t), s), f"{type(t).__name__}: stepping should change the state"
        assert same_state(state_of(c), s), f"{type(c).__name__}: stepping the original changed the clone"
    # the clones work in a fresh env, and using them leaves the originals alone
    before = [state_of(t) for t in originals]
    fresh = TransformedEnv(counting_env(50), Compose(*clones))
    out = fresh.rollout(12, policy)
    check_counting_semantics(out, kind)
    for t, s in zip(originals, before):
        assert same_state(state_of(t), s), f"{type(t).__name__}: using the clone changed the original"


def test_compose_clone_does_not_share_state():
    torch.manual_seed(0)
    env = make_env(ALL)
    _, td = run(env, env.reset(), 4)
    copy = env.transform.clone()
    s = state_of(copy)
    run(env, td, 4)
    assert same_state(state_of(copy), s)
    assert not same_state(state_of(env.transform), s)


# -- state_dict -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("into", ["fresh_transform", "env", "used_env"])
def test_state_dict_round_trip(kind, into):
    torch.manual_seed(0)
    env = make_env(kind)
    _, td = run(env, env.reset(), 6)
    sd = env.transform.state_dict()
    assert sd, "the transforms' state should be in their state_dict"
    assert {type(v) for v in sd.values()} == {torch.Tensor}
    if into == "fresh_transform":
        fresh = make_transforms(kind, o_max=O)
        fresh.load_state_dict(sd)
        other = TransformedEnv(counting_env(50), fresh)
    else:
        other = make_env(kind)
        if into == "used_env":  # state of the same shapes already there: overwritten
            run(other, other.reset(), 3)
        other.transform.load_state_dict(sd)
    assert same_state(state_of(other.transform), {k: v.clone() for k, v in sd.items()})
    other.base_env.load_state_dict(env.base_env.state_dict())  # the counter's own step
    torch.manual_seed(7)
    a, _ = run(env, td, 10)
    torch.manual_seed(7)
    b, _ = run(other, td, 10)
    assert_td_equal(b, a, f"{kind}: env loaded from a state_dict vs original")
    assert same_state(state_of(other.transform), state_of(env.transform))
    assert a[kind, "valid"].all()
    check_counting_semantics(a, kind)


def test_loaded_state_is_not_shared_with_the_source():
    torch.manual_seed(0)
    env = make_env(ALL)
    _, td = run(env, env.reset(), 5)
    sd = env.transform.state_dict()
    fresh = make_transforms(ALL, o_max=O)
    fresh.load_state_dict(sd)
    s = state_of(fresh)
    run(env, td, 5)  # stepping the source must not move the loaded copy
    assert same_state(state_of(fresh), s)


# -- bounded memory ---------------------------------------------------------------------------
def test_bounded_memory():
    torch.manual_seed(0)
    env = TransformedEnv(counting_env(10**6), make_transforms(ALL, o_max=O))
    env.rollout(10, policy)
    shapes10 = {k: v.shape for k, v in env.transform.state_dict().items()}
    size10 = len(pickle.dumps(env))
    td = env.rollout(1000, policy)
    assert td.shape == (1000,)
    shapes1000 = {k: v.shape for k, v in env.transform.state_dict().items()}
    size1000 = len(pickle.dumps(env))
    assert shapes1000 == shapes10
    # nothing else grows with the number of steps (a Python list of past packets, ...)
    assert size1000 <= size10 + 256, (size10, size1000)


# -- step before reset ------------------------------------------------------------------------
def _step_input(batch=()):
    return TensorDict(
        observation=torch.zeros(batch + (1,)),
        action=torch.zeros(batch + (1,)),
        done=torch.zeros(batch + (1,), dtype=torch.bool),
        batch_size=batch,
    )


@pytest.mark.parametrize("kind", KINDS)
def test_step_before_reset_raises(kind):
    env = make_env(kind)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(_step_input())


def test_random_delay_step_before_reset_raises():
    env = TransformedEnv(counting_env(), RandomDelay(UniformDelay(2)))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(_step_input())


@pytest.mark.parametrize("kind", KINDS)
def test_retimer_step_before_its_reset_raises(kind):
    """RandomDelay was reset (inner env) but the re-timer never was."""
    inner = TransformedEnv(counting_env(), RandomDelay(UniformDelay(2)))
    outer = TransformedEnv(inner, RETIMERS[kind](), auto_unwrap=False)
    td = inner.reset()
    td.set("action", torch.zeros(1))
    with pytest.raises(RuntimeError, match="reset"):
        outer.step(td)


# -- seeding ----------------------------------------------------------------------------------
def _delay_record(td):
    return torch.cat([td["delay", "inbox_mask"], td["next", "delay", "inbox_mask"]], -1)


def _seeded_masks(seed, kinds=("ordered",), steps=60, max_steps=200, **kw):
    torch.manual_seed(seed)
    env = TransformedEnv(counting_env(max_steps), make_transforms(kinds, o_max=O, keep_inbox=True, **kw))
    env.set_seed(seed)
    return env.rollout(steps, zero_policy)


def test_global_seed_reproduces_uniform_delays():
    a, b, c = _seeded_masks(0), _seeded_masks(0), _seeded_masks(1)
    assert torch.equal(_delay_record(a), _delay_record(b))
    assert_td_equal(a, b, "same seed")
    assert not torch.equal(_delay_record(a), _delay_record(c)), "another seed should give other delays"
    # and the delays are really random: all of 0..3 occur
    delays = a["next", "delay", "inbox_mask"].float().argmax(-1)[a["next", "delay", "inbox_mask"].any(-1)]
    assert set(delays.tolist()) == {0, 1, 2, 3}


def test_generator_reproducible_independent_of_global_rng():
    a = _seeded_masks(0, generator_seed=5)
    b = _seeded_masks(123, generator_seed=5)
    c = _seeded_masks(0, generator_seed=6)
    assert torch.equal(_delay_record(a), _delay_record(b)), "the global seed should not matter"
    assert not torch.equal(_delay_record(a), _delay_record(c)), "another generator seed, other delays"


def test_generator_leaves_global_rng_untouched():
    env = TransformedEnv(counting_env(200), make_transforms(ALL, o_max=O, generator_seed=5))
    torch.manual_seed(0)
    state = torch.get_rng_state()
    env.rollout(50, zero_policy)
    assert torch.equal(torch.get_rng_state(), state)
    # ... whereas without a generator the delays come from the global RNG
    env = TransformedEnv(counting_env(200), make_transforms(ALL, o_max=O))
    env.rollout(50, zero_policy)
    assert not torch.equal(torch.get_rng_state(), state)


def _parallel(seed):
    env = ParallelEnv(2, functools.partial(delayed_counting_env, 200, ALL, None, O, keep_inbox=True))
    try:
        env.set_seed(seed)
        out = [env.rollout(40, zero_policy)]
        env.set_seed(seed + 1)
        out.append(env.rollout(40, zero_policy))
        return out
    finally:
        if not env.is_closed:
            env.close()


def test_parallel_env_set_seed_per_worker():
    (a, a_other), (b, _) = _parallel(11), _parallel(11)
    assert a.batch_size == (2, 40)
    rec_a, rec_b = _delay_record(a), _delay_record(b)
    assert not torch.equal(rec_a[0], rec_a[1]), "the two workers should draw different delays"
    assert torch.equal(rec_a, rec_b), "a second ParallelEnv with the same seed should reproduce them"
    for kind in KINDS:
        assert torch.equal(a[kind, "augmented"], b[kind, "augmented"])
    assert not torch.equal(rec_a, _delay_record(a_other)), "another seed, other delays"
