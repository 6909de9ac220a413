"""The asynchronous mode (``TrainerConfig(asynchronous=True)``: a collector process collects the
next batch while the learner stores the last and updates): exact counts (every collected frame
counted once, every stored frame once, ``utd_ratio`` updates per stored frame), the policy
weights copied to the collector every ``sync_every`` updates, a non-finite frame stopping the
run, and the env given as a factory."""

from __future__ import annotations

import itertools
import math
from functools import partial

import pytest
import torch
from torchrl.envs import Transform, TransformedEnv

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.data import EPISODE_KEY
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.objectives import NonFiniteError
from tests._trainer import build_trainer

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]

EPISODE = 30


def _agent(env):
    agent = make_sac_agent(env, actor_key="observation", critic_key="observation", hidden=(8,))
    agent.stored_keys = agent.buffer_keys + [EPISODE_KEY]  # (episode, step) names every frame
    return agent


def _trainer(tmp_path, train_env=None, **cfg):
    torch.manual_seed(0)
    train_env = train_env or partial(
        StepCountingEnv, EPISODE, obs_dim=2, batch_size=(2,)
    )  # built in the collector's process
    eval_env = StepCountingEnv(EPISODE, obs_dim=2)
    agent = _agent(eval_env)
    config = dict(
        total_frames=600,
        frames_per_batch=20,
        init_random_frames=40,
        batch_size=8,
        update_after=0,
        eval_every=300,
        eval_episodes=1,
        eval_max_steps=5,
        checkpoint_every=0,
        asynchronous=True,
        sync_every=7,
    )
    return build_trainer(train_env, eval_env, agent, tmp_path, valid_key=None, **{**config, **cfg}), agent


def test_every_frame_is_counted_and_stored_once_with_one_update_per_stored_frame(tmp_path):
    trainer, _ = _trainer(tmp_path, checkpoint_every=200)
    syncs = []
    update = trainer.collector.update_policy_weights_
    trainer.collector.update_policy_weights_ = lambda *a, **k: (
        syncs.append(trainer.progress.updates),
        update(*a, **k),
    )[1]
    summary = trainer.train()
    assert summary["frames"] == 600 and summary["stored_frames"] == 600 == len(trainer.buffer)
    assert summary["updates"] == 600  # utd 1, update_after 0: one update per stored frame
    rows = trainer.buffer.storage[:600]
    pairs = set(zip(rows[EPISODE_KEY].tolist(), rows["observation"][:, 0].tolist()))
    assert len(pairs) == 600  # no frame stored twice
    # the collector's policy copy got the learner's weights at the start and every 7 updates
    assert syncs[0] == 0 and all(b - a == 7 for a, b in itertools.pairwise(syncs[1:]))
    assert len(syncs) == 1 + 600 // 7
    assert [e[0] for e in trainer.progress.evals] == [300, 600]


class NaNAt(Transform):
    def __init__(self, at):
        super().__init__()
        self.at, self.steps = at, 0

    def _step(self, tensordict, next_tensordict):
        if self.steps == self.at:
            next_tensordict.set("reward", torch.full_like(next_tensordict.get("reward"), math.nan))
        self.steps += 1
        return next_tensordict


def nan_env():
    """A module-level factory (the collector's process imports it): NaN rewards at env step 100."""
    return TransformedEnv(StepCountingEnv(EPISODE, obs_dim=2, batch_size=(2,)), NaNAt(100))


def test_a_nonfinite_frame_stops_the_run_before_it_is_stored(tmp_path):
    trainer, _ = _trainer(tmp_path, train_env=nan_env)
    with pytest.raises(NonFiniteError, match=r"non-finite .*reward"):
        trainer.train()
    assert trainer.counts.frames == 200 and not (tmp_path / "summary.json").exists()


def test_an_env_instance_is_a_type_error_naming_the_factory(tmp_path):
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer

    env = StepCountingEnv(EPISODE, obs_dim=2)
    agent = _agent(env)
    rb = make_replay_buffer(agent.buffer_keys, 100, 4, valid_key=None, env=env)
    with pytest.raises(TypeError, match="picklable env factory"):
        make_collector(env, agent.policy, rb, frames_per_batch=10, total_frames=20, valid_key=None, asynchronous=True)
