"""``HistoryStorage`` returns, for every index, what a ``LazyTensorStorage`` of the kept frames returns.

Frames come from real envs through a ``Collector`` with random actions (signed, so that the signed
zeros of masked action slots are exercised), over several batches, with episodes ending inside
batches and ``collector.reset()`` between some of them, for every re-timer. Each test fills a plain
buffer (``TensorDictReplayBuffer(storage=LazyTensorStorage(capacity))`` extended with
``batch.reshape(-1)[keep].select(*keys)``) and one over a :class:`HistoryStorage`, and compares
samples drawn under the same seed, bit for bit, on every key.
"""

from __future__ import annotations

import functools
import io

import pytest
import torch
from tensordict import TensorDict
from torch.testing import assert_close
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv, StepCounter, TransformedEnv

from lazy_torchrl import LazyRetiming, NewestRetiming, OrderedRetiming, RandomDelay, UniformDelay, UnorderedRetiming
from lazy_torchrl.data import HistoryStorage, Stream, WindowSampler
from lazy_torchrl.envs import StepCountingEnv, make_env, make_parallel_env
from lazy_torchrl.trainers.checkpoint import buffer_state_dict, load_buffer_state_dict

RETIMERS = {
    "lazy": LazyRetiming,
    "ordered": OrderedRetiming,
    "unordered": UnorderedRetiming,
    "unordered_latest": functools.partial(UnorderedRetiming, order="latest", out_prefix="unordered"),
    "newest": functools.partial(NewestRetiming, with_reward=True),
}


def counting_env(retimer="lazy", o_max=3, max_steps=9, batch_size=()):
    """StepCountingEnv (2-dim state and action) with RandomDelay, a re-timer and a StepCounter."""
    env = StepCountingEnv(max_steps=max_steps, obs_dim=2, action_dim=2, batch_size=batch_size)
    return TransformedEnv(env, Compose(RandomDelay(UniformDelay(o_max)), RETIMERS[retimer](), StepCounter()))


def prefix(retimer):
    return "unordered" if retimer.startswith("unordered") else retimer


def collect(env, batches, frames_per_batch, reset_after=(1,)):
    """``batches`` collected batches with random actions; the collector is reset after the listed ones."""
    collector = Collector(env, None, frames_per_batch=frames_per_batch, total_frames=batches * frames_per_batch)
    out = []
    try:
        for i, batch in enumerate(collector):
            out.append(batch.clone())
            if i in reset_after:
                collector.reset()
    finally:
        collector.shutdown()
    return out


def keep_of(batch, valid_key):
    return batch.get(valid_key).reshape(batch.shape)


def all_keys(batch):
    """Every key of a collected batch (the most demanding choice: everything stored or rebuilt)."""
    return list(batch.keys(True, True))


def buffers(env, keys, capacity, sampler=None, batch_size=16, **kwargs):
    plain = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity), sampler=sampler() if sampler else None, batch_size=batch_size
    )
    ours = TensorDictReplayBuffer(
        storage=HistoryStorage.from_env(env, keys, capacity, **kwargs),
        sampler=sampler() if sampler else None,
        batch_size=batch_size,
    )
    return plain, ours


def extend_both(plain, ours, batch, keep, keys):
    stored = batch.reshape(-1)[keep.reshape(-1)].select(*keys)
    if stored.numel():
        plain.extend(stored)
    assert ours.storage.extend_frames(batch, keep) == stored.numel()


def assert_same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert_close(x, y, rtol=0, atol=0, equal_nan=True, msg=lambda m, key=key: f"{key}: {m}")
        if x.is_floating_point():  # signed zeros too
            assert torch.equal(x.contiguous().view(torch.uint8), y.contiguous().view(torch.uint8)), key


def assert_samples_equal(plain, ours, seeds=(0, 1, 2)):
    assert len(plain) == len(ours)
    assert_same(plain.storage[: len(plain)], ours.storage[: len(ours)])  # every stored row
    for seed in seeds:
        torch.manual_seed(seed)
        a = plain.sample()
        torch.manual_seed(seed)
        b = ours.sample()
        assert_same(a, b)


@pytest.mark.parametrize("retimer", list(RETIMERS))
def test_every_retimer_batched_env_with_resets_and_episode_ends(retimer, one_thread):
    torch.manual_seed(0)
    env = counting_env(retimer, o_max=3, max_steps=9, batch_size=(2,))
    valid = (prefix(retimer), "valid")
    batches = collect(env, 5, 2 * 13, reset_after=(1, 3))
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=1000)
    assert set(ours.storage.rebuilt_keys) >= {
        (prefix(retimer), "augmented"),
        ("next", prefix(retimer), "augmented"),
        "observation",
    }
    for batch in batches:
        assert batch.shape == (2, 13)
        assert batch["next", "done"].any()  # episodes end inside the batches
        extend_both(plain, ours, batch, keep_of(batch, valid), keys)
        assert_samples_equal(plain, ours)


@pytest.mark.parametrize("retimer", ["lazy", "ordered", "unordered"])
def test_serial_env_from_env_and_eviction(retimer, one_thread):
    torch.manual_seed(1)
    env = SerialEnv(2, functools.partial(counting_env, retimer, 2, 7))
    batches = collect(env, 8, 2 * 10, reset_after=(2,))
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=23)  # far smaller than the frames stored: FIFO overwrite
    assert ours.storage.streams[0].prefix == prefix(retimer)
    for batch in batches:
        extend_both(plain, ours, batch, keep_of(batch, (prefix(retimer), "valid")), keys)
        assert_samples_equal(plain, ours, seeds=(3,))
    assert ours.storage.history.size < 100  # the history stays bounded under eviction
    env.close(raise_if_closed=False)


def test_lazy_o_max_zero_and_kept_subsets(one_thread):
    """o_max = 0 (x = s); keep leaving out valid frames (as a non-finite filter would)."""
    torch.manual_seed(2)
    env = counting_env("lazy", o_max=0, max_steps=6)
    batches = collect(env, 3, 17)
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=100)
    for i, batch in enumerate(batches):
        keep = keep_of(batch, ("lazy", "valid")) & (torch.arange(17) % 3 != i)
        extend_both(plain, ours, batch, keep, keys)
        assert_samples_equal(plain, ours)


def test_pendulum_parallel_env_bpql_keys_window_sampler(one_thread):
    """Two ParallelEnv workers on InvertedPendulum-v5 (the recipes' env); BPQL's keys; DC/AC's sampler."""
    from lazy_torchrl.agents import make_sac_agent

    delay = {"kind": "uniform", "o_max": 3}
    eval_env = make_env("InvertedPendulum-v5", delay=delay)
    keys = make_sac_agent(eval_env, hidden=(8,)).buffer_keys + [("collector", "traj_ids")]
    env = make_parallel_env(2, "InvertedPendulum-v5", delay=delay)
    try:
        env.set_seed(0)
        torch.manual_seed(0)
        batches = collect(env, 4, 2 * 40, reset_after=(1,))
    finally:
        env.close(raise_if_closed=False)
    window = functools.partial(WindowSampler, 3, traj_key=("collector", "traj_ids"))
    for sampler in (None, window):
        plain, ours = buffers(eval_env, keys, capacity=500, sampler=sampler, batch_size=24)
        for batch in batches:
            assert batch.shape == (2, 40)
            extend_both(plain, ours, batch, keep_of(batch, ("lazy", "valid")), keys)
            assert_samples_equal(plain, ours)
        assert ours.storage.stored_keys == [k for k in keys if k not in ours.storage.rebuilt_keys]
        assert ("lazy", "augmented") in ours.storage.rebuilt_keys and (
            "next",
            "observation",
        ) in ours.storage.rebuilt_keys


def test_two_streams_one_history(one_thread):
    """A lazy and an ordered re-timer reading one inbox: both rebuilt from the same history."""
    torch.manual_seed(3)
    base = StepCountingEnv(max_steps=8, obs_dim=2, action_dim=2)
    env = TransformedEnv(base, Compose(RandomDelay(UniformDelay(2)), LazyRetiming(del_keys=False), OrderedRetiming()))
    batches = collect(env, 3, 11)
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=100)
    assert [s.prefix for s in ours.storage.streams] == ["lazy", "ordered"]
    for batch in batches:
        keep = keep_of(batch, ("lazy", "valid")) & keep_of(batch, ("ordered", "valid"))
        extend_both(plain, ours, batch, keep, keys)
        assert_samples_equal(plain, ours)


def test_two_lazy_streams_of_different_delays(one_thread):
    """Lazy streams with o_max 2 and 4 over one inbox: each reads its own states from one history."""
    torch.manual_seed(4)
    base = StepCountingEnv(max_steps=9, obs_dim=2, action_dim=2)
    env = TransformedEnv(
        base, Compose(RandomDelay(UniformDelay(2)), LazyRetiming(del_keys=False), LazyRetiming(4, out_prefix="lazy4"))
    )
    batches = collect(env, 3, 13)
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=100)
    assert [(s.prefix, s.o) for s in ours.storage.streams] == [("lazy", 2), ("lazy4", 4)]
    for batch in batches:
        keep = keep_of(batch, ("lazy4", "valid"))
        extend_both(plain, ours, batch, keep, keys)
        assert_samples_equal(plain, ours)


def test_index_semantics_of_get(one_thread):
    """Tensor indices read the stored rows as LazyTensorStorage does: negative from the end, past it an error."""
    torch.manual_seed(5)
    env = counting_env("lazy")
    batches = collect(env, 2, 10)
    keys = all_keys(batches[0])
    plain, ours = buffers(env, keys, capacity=100)
    for batch in batches:
        extend_both(plain, ours, batch, keep_of(batch, ("lazy", "valid")), keys)
    n = len(ours)
    for index in (torch.tensor([0, n - 1]), torch.tensor([-1, -n]), torch.tensor([n - 1, 0, 0]), slice(1, 3), 2):
        assert_same(plain.storage.get(index), ours.storage.get(index))
    with pytest.raises(IndexError):
        ours.storage.get(torch.tensor([0, n]))


@pytest.mark.parametrize("retimer", ["lazy", "newest"])
def test_checkpoint_round_trip(retimer, one_thread):
    torch.manual_seed(4)
    env = counting_env(retimer, o_max=3, max_steps=9, batch_size=(2,))
    batches = collect(env, 6, 2 * 12, reset_after=())
    keys = all_keys(batches[0])
    valid = (prefix(retimer), "valid")
    plain, ours = buffers(env, keys, capacity=20)
    for batch in batches[:3]:
        extend_both(plain, ours, batch, keep_of(batch, valid), keys)
    f = io.BytesIO()
    torch.save(buffer_state_dict(ours), f)
    f.seek(0)
    state = torch.load(f, weights_only=True)
    # only the history the stored rows (and the open trajectories) need: not all that was written
    assert state["len"] == len(ours) == 20
    assert state["history"]["history"]["obs"].shape[0] < 0.7 * int(ours.storage.history.end.sum())
    restored = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, keys, 20), batch_size=16)
    load_buffer_state_dict(restored, state)
    assert_samples_equal(ours, restored)
    # both go on identically, the trajectories continuing across the checkpoint
    for batch in batches[3:]:
        extend_both(plain, ours, batch, keep_of(batch, valid), keys)
        assert restored.storage.extend_frames(batch, keep_of(batch, valid)) == int(keep_of(batch, valid).sum())
        assert_samples_equal(ours, restored)
        assert_samples_equal(plain, restored)


def test_torchrl_state_dict_round_trip(one_thread):
    """``rb.state_dict()`` / ``load_state_dict`` (TorchRL's own) carry the history too; ``dumps`` refuses."""
    torch.manual_seed(7)
    env = counting_env("ordered", o_max=2, max_steps=8)
    batches = collect(env, 2, 15)
    keys = all_keys(batches[0])
    _, ours = buffers(env, keys, capacity=50)
    for batch in batches:
        ours.storage.extend_frames(batch, keep_of(batch, ("ordered", "valid")))
    restored = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, keys, 50), batch_size=16)
    restored.load_state_dict(ours.state_dict())
    assert_samples_equal(ours, restored)
    with pytest.raises(NotImplementedError, match="buffer_state_dict"):
        ours.dumps("/tmp/never-written")


def test_checkpoint_of_plain_buffer_unchanged():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(4))
    rb.extend(TensorDict({"x": torch.arange(6.0)}, [6]))
    state = buffer_state_dict(rb)
    assert "history" not in state
    other = TensorDictReplayBuffer(storage=LazyTensorStorage(4))
    load_buffer_state_dict(other, state)
    assert other.storage[:4]["x"].tolist() == [4.0, 5.0, 2.0, 3.0]
    env = counting_env("lazy")
    tensor_buffer = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, ["x"], 4))
    with pytest.raises(ValueError, match="history"):
        load_buffer_state_dict(tensor_buffer, state)


def test_bytes_per_frame_smaller(one_thread):
    torch.manual_seed(5)
    env = counting_env("lazy", o_max=10, max_steps=200)
    batches = collect(env, 2, 200)
    keys = [
        "observation",
        ("next", "observation"),
        "action",
        ("lazy", "augmented"),
        ("next", "lazy", "augmented"),
        ("next", "reward"),
        ("next", "terminated"),
    ]
    stored = sum(int(keep_of(b, ("lazy", "valid")).sum()) for b in batches)
    plain, ours = buffers(env, keys, capacity=stored)
    for batch in batches:
        extend_both(plain, ours, batch, keep_of(batch, ("lazy", "valid")), keys)
    plain_bytes = plain.storage[: len(plain.storage)].bytes()
    assert ours.storage.nbytes < 0.45 * plain_bytes
    assert ours.storage.stored_keys == [("next", "reward"), ("next", "terminated")]


# -- errors -----------------------------------------------------------------------------------
def test_bad_arguments():
    env = counting_env("lazy")
    with pytest.raises(ValueError, match="max_size"):
        HistoryStorage(0, ["observation"])
    with pytest.raises(ValueError, match="buffer_keys"):
        HistoryStorage(10, "observation")
    with pytest.raises(ValueError, match="streams"):
        HistoryStorage(10, ["observation"], streams=["lazy"])
    with pytest.raises(ValueError, match="prefix"):
        Stream("", 3, 3, False)
    with pytest.raises(ValueError, match="env"):
        HistoryStorage.from_env("InvertedPendulum-v5", ["observation"], 10)
    rb = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, ["observation", ("lazy", "augmented")], 10))
    batch = env.rollout(6)
    with pytest.raises(ValueError, match=r"keep must be a bool tensor .*got keep=a torch.int64"):
        rb.storage.extend_frames(batch, torch.ones(6, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"keep must be a bool tensor of batch's shape \(6,\)"):
        rb.storage.extend_frames(batch, torch.ones(5, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"batch must be \[workers, steps\]"):
        rb.storage.extend_frames(batch.reshape(1, 2, 3), torch.ones(1, 2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="batch must be a TensorDict"):
        rb.storage.extend_frames({"observation": 1}, torch.ones(6, dtype=torch.bool))
    # frames kept before their re-timed state is valid: x_0 would need s_{-3}
    with pytest.raises(ValueError, match="keep: the kept frame at worker 0, step 0"):
        rb.storage.extend_frames(batch, torch.ones(6, dtype=torch.bool))


def test_invalid_kept_frame_detected_and_missing_state_is_an_error():
    torch.manual_seed(6)
    env = counting_env("lazy", o_max=3, max_steps=5)
    rb = TensorDictReplayBuffer(
        storage=HistoryStorage.from_env(env, ["observation", ("lazy", "augmented")], 10), batch_size=4
    )
    first = env.rollout(5)
    rb.storage.extend_frames(first, keep_of(first, ("lazy", "valid")))
    second = env.rollout(5)  # a new episode: its frame 1 is not valid (its augmented vector is zeros)
    keep = keep_of(second, ("lazy", "valid"))
    keep[1] = True
    with pytest.raises(RuntimeError, match=r"rebuilt \('lazy', 'augmented'\) of the kept frame at worker 0, step 1"):
        rb.storage.extend_frames(second, keep)
    rb.storage.history.floor += 100  # as if the history had lost the states the rows refer to
    with pytest.raises(RuntimeError, match="no longer holds"):
        rb.sample()


def test_not_attached():
    env = counting_env("lazy")
    storage = HistoryStorage.from_env(env, ["observation"], 10)
    batch = env.rollout(4)
    with pytest.raises(RuntimeError, match="attached to 0"):
        storage.extend_frames(batch, torch.ones(4, dtype=torch.bool))
