"""Parallel collection on 2 CPU workers, as the recipes run it.

``RandomDelay(UniformDelay(3)) + LazyRetiming`` (and a ``StepCounter``) are built inside the
workers by a module-level factory (``tests._factories``), on InvertedPendulum-v5, whose random-
policy episodes last a few steps only, so every batch crosses many episode boundaries:

* ``torchrl.collectors.Collector`` over a ``ParallelEnv(2)``;
* ``torchrl.collectors.MultiSyncCollector`` with 2 workers, each running one env.

Each batch (``frames_per_batch=64``, ``total_frames=256``) has the lazy keys with the documented
shapes and dtypes; ``("lazy", "valid")`` is False exactly for the first ``o_max`` steps of every
episode; the used state is the true observation of ``o_max`` steps earlier in the same episode and
the augmented vector holds it with the ``o_max`` actions taken since, oldest first. Both collectors
give batches of the same structure.
"""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import RandomPolicy

from tests._factories import delayed_pendulum_env

#: every test here runs ParallelEnv workers and collectors; one xdist worker runs them all, so that the
#: two collectors' batches (module fixtures) are collected once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("collector")]

O = 3
FRAMES_PER_BATCH = 64
TOTAL_FRAMES = 256
OBS_DIM, ACT_DIM = 4, 1  # InvertedPendulum-v5

factory = functools.partial(delayed_pendulum_env, ("lazy",), O)


def _collect(collector):
    try:
        return [batch.clone() for batch in collector]
    finally:
        collector.shutdown()


@pytest.fixture(scope="module")
def collector_batches():
    torch.manual_seed(0)
    env = ParallelEnv(2, factory)
    try:
        collector = Collector(
            env, RandomPolicy(env.action_spec), frames_per_batch=FRAMES_PER_BATCH, total_frames=TOTAL_FRAMES
        )
        return _collect(collector)
    finally:
        if not env.is_closed:
            env.close()


@pytest.fixture(scope="module")
def multisync_batches():
    torch.manual_seed(0)
    action_spec = factory().action_spec
    collector = MultiSyncCollector(
        [factory, factory], RandomPolicy(action_spec), frames_per_batch=FRAMES_PER_BATCH, total_frames=TOTAL_FRAMES
    )
    return _collect(collector)


@pytest.fixture(params=["Collector", "MultiSyncCollector"])
def batches(request):
    return request.getfixturevalue(
        {"Collector": "collector_batches", "MultiSyncCollector": "multisync_batches"}[request.param]
    )


def _rows(batch):
    """The batch as [rows, time] (both collectors give [2, 32] here; be tolerant of a flat one)."""
    return batch if batch.ndim == 2 else batch.unsqueeze(0)


def test_frame_counts(batches):
    assert len(batches) == TOTAL_FRAMES // FRAMES_PER_BATCH
    for b in batches:
        assert b.numel() == FRAMES_PER_BATCH


def test_batches_have_the_lazy_keys(batches):
    for b in batches:
        for sub in (b, b["next"]):
            assert sub["lazy", "observation"].shape == b.shape + (OBS_DIM,)
            assert sub["lazy", "augmented"].shape == b.shape + (OBS_DIM + O * ACT_DIM,)
            assert sub["lazy", "augmented"].dtype == torch.float32
            assert sub["lazy", "valid"].shape == b.shape + (1,) and sub["lazy", "valid"].dtype == torch.bool
        assert ("next", "step_count") in b.keys(True, True)


def test_valid_is_false_exactly_for_the_first_o_max_steps(batches):
    starts = 0
    for b in batches:
        for sub in (b, b["next"]):
            step = sub["step_count"].squeeze(-1)
            valid = sub["lazy", "valid"].squeeze(-1)
            assert torch.equal(valid, step >= O), f"valid {valid.tolist()}\nsteps {step.tolist()}"
            # warm-up outputs are zeros
            assert (sub["lazy", "augmented"][~valid] == 0).all()
            assert (sub["lazy", "observation"][~valid] == 0).all()
        starts += int((b["step_count"] == 0).sum())
    assert starts >= 4, "the batches should cross several episode starts"
    assert any(b["lazy", "valid"].any() for b in batches)


def test_used_state_is_the_observation_o_max_steps_earlier(batches):
    checked = 0
    for b in batches:
        b = _rows(b)
        traj = b["collector", "traj_ids"]
        obs, act = b["observation"], b["action"]
        lazy_obs, aug, valid = b["lazy", "observation"], b["lazy", "augmented"], b["lazy", "valid"].squeeze(-1)
        for r in range(b.shape[0]):
            for t in range(O, b.shape[1]):
                if not valid[r, t] or traj[r, t] != traj[r, t - O]:
                    continue
                assert torch.equal(lazy_obs[r, t], obs[r, t - O])
                expect = torch.cat([obs[r, t - O].float(), act[r, t - O : t].reshape(-1).float()])
                torch.testing.assert_close(aug[r, t], expect)
                checked += 1
        # the next lazy state of frame t is the lazy state of frame t + 1 within an episode
        same = (traj[:, 1:] == traj[:, :-1]) & ~b["next", "done"][:, :-1].squeeze(-1)
        assert torch.equal(b["next", "lazy", "augmented"][:, :-1][same], b["lazy", "augmented"][:, 1:][same])
    assert checked >= 20


def test_observation_stays_undelayed(batches):
    """The true observation is still there and differs from the used (delayed) one."""
    for b in batches:
        valid = b["lazy", "valid"].squeeze(-1)
        if valid.any():
            assert not torch.equal(b["observation"][valid], b["lazy", "observation"][valid])


def test_both_collectors_give_the_same_structure(collector_batches, multisync_batches):
    a, m = collector_batches[0], multisync_batches[0]
    assert set(a.keys(True, True)) == set(m.keys(True, True))
    for key in a.keys(True, True):
        assert a.get(key).shape == m.get(key).shape, key
        assert a.get(key).dtype == m.get(key).dtype, key
