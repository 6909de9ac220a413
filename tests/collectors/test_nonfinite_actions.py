"""A NaN state never reaches the actuator: the acting policy checks its input.

The env (a counting env behind ``RandomDelay`` and ``LazyRetiming``) returns a NaN observation at
chosen steps; the agent acts on the lazy state, which holds it ``o_max`` steps later. Driving the
recipes' collector (``make_collector`` with the agent's policy) and the trainer's evaluation:

* ``on_nonfinite="skip"``: that frame acts with the no-op (the masking of the invalid frames),
  is flagged (:data:`~lazy_torchrl.objectives.NONFINITE_STATE`) and counted (the replay buffer's
  ``counts.nonfinite_states``, ``summary.json``'s ``nonfinite_states`` and
  ``eval_nonfinite_states``, the logs' ``train/nonfinite_states``); no action sent to the env
  and none in the collected batches is non-finite;
* ``on_nonfinite="error"``: :class:`~lazy_torchrl.objectives.NonFiniteError` is raised before that
  frame's action is sent: every action the env received is finite.
"""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv

from lazy_torchrl import ConstantDelay, LazyRetiming, RandomDelay
from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.modules import WarmupPolicy
from lazy_torchrl.objectives import NonFiniteError
from lazy_torchrl.trainers import evaluate
from tests._trainer import build_trainer

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

O_MAX = 2
EPISODE = 20


class NaNAt(Transform):
    """A NaN next observation at the env's steps in ``at`` (counted over its life), in every batch row."""

    def __init__(self, at):
        super().__init__()
        self.at, self.steps = set(at), 0

    def _step(self, tensordict, next_tensordict):
        if self.steps in self.at:
            next_tensordict.set("observation", torch.full_like(next_tensordict.get("observation"), math.nan))
        self.steps += 1
        return next_tensordict


class SentActions(Transform):
    """Keeps every action handed to the base env (the first transform: its ``inv`` is applied last)."""

    def __init__(self):
        super().__init__()
        self.sent = []

    def _inv_call(self, tensordict):
        self.sent.append(tensordict.get("action").clone())
        return tensordict


def _env(nan_at):
    sent = SentActions()
    transforms = Compose(sent, NaNAt(nan_at), RandomDelay(ConstantDelay(O_MAX)), LazyRetiming())
    return TransformedEnv(StepCountingEnv(EPISODE, obs_dim=2), transforms), sent


def _agent(env):
    torch.manual_seed(0)
    return make_sac_agent(env, hidden=(8,))


def _acted_on(step: int) -> int:
    """The frame whose lazy state is the NaN observation of env step ``step`` (same episode)."""
    return step + 1 + O_MAX


def _collect(mode, nan_at, *, init_random_frames=0, total_frames=60):
    env, sent = _env(nan_at)
    agent = _agent(env)
    rb = make_replay_buffer(agent.buffer_keys, 1000, 8, env=env, on_nonfinite=mode)
    batches, extend = [], rb.extend

    def recording_extend(batch, *args, **kwargs):
        batches.append(batch.clone())
        return extend(batch, *args, **kwargs)

    rb.extend = recording_extend
    collector = make_collector(
        env, agent.policy, rb, frames_per_batch=10, total_frames=total_frames, init_random_frames=init_random_frames
    )
    return collector, rb, batches, sent


def _drain(collector):
    try:
        for _ in collector:
            pass
    finally:
        collector.shutdown()


def test_skip_acts_with_the_noop_on_a_nonfinite_state_flags_and_counts_the_frame():
    # step 7's NaN is acted on during the random warm-up (frames 0-19): a random action, not counted
    collector, rb, batches, sent = _collect("skip", (7, 31, 47), init_random_frames=20)
    _drain(collector)
    assert len(sent.sent) == 60 and all(bool(a.isfinite().all()) for a in sent.sent)
    # the warm-up's batches act without the policy: no flag there
    assert ["nonfinite_state" in b.keys() for b in batches] == [False, False, True, True, True, True]
    for b in batches[:2]:
        b.set("nonfinite_state", torch.zeros(*b.shape, 1, dtype=torch.bool))
    data = torch.cat([b.select("action", "nonfinite_state", ("lazy", "augmented")).to_tensordict() for b in batches])
    assert bool(data["action"].isfinite().all())
    flagged = data["nonfinite_state"].reshape(-1).nonzero().reshape(-1).tolist()
    assert flagged == [_acted_on(31), _acted_on(47)]
    assert data["action"][flagged].abs().sum() == 0  # the no-op
    nonfinite = ~data["lazy", "augmented"].isfinite().all(-1)
    assert nonfinite.nonzero().reshape(-1).tolist() == [_acted_on(7), *flagged]
    assert rb.counts.nonfinite_states == 2 and rb.counts.state()["nonfinite_states"] == 2
    assert rb.counts.nonfinite_frames > 0  # the frames holding the NaN are not stored


def test_error_raises_before_the_action_on_a_nonfinite_state_is_sent():
    # step 13's NaN is acted on at frame 16, in the batch of frames 10-19: before the batch is stored
    collector, rb, _, sent = _collect("error", (13,))
    with pytest.raises(NonFiniteError, match=r"non-finite \('lazy', 'augmented'\) in the acting policy's input"):
        _drain(collector)
    assert len(sent.sent) == _acted_on(13)  # every step before it, not that one
    assert all(bool(a.isfinite().all()) for a in sent.sent)
    assert rb.counts.frames == 10  # the batch of the NaN state was not stored


def test_ignore_does_not_check():
    env, _ = _env(())
    policy = WarmupPolicy(_agent(env).policy, env.action_spec, on_nonfinite="ignore")
    assert "nonfinite_state" not in policy.out_keys
    assert "nonfinite_state" not in env.rollout(5, policy).keys()


@pytest.mark.parametrize("mode", ["skip", "error"])
def test_evaluation_never_sends_a_nonfinite_action(mode):
    env, sent = _env((7,))
    policy = WarmupPolicy(_agent(env).policy, env.action_spec, on_nonfinite=mode)
    if mode == "error":
        with pytest.raises(NonFiniteError):
            evaluate(env, policy, episodes=2, max_steps=EPISODE)
        assert len(sent.sent) == _acted_on(7)
    else:
        evaluate(env, policy, episodes=2, max_steps=EPISODE)
        assert len(sent.sent) == 2 * EPISODE and policy.nonfinite_states == 1
    assert all(bool(a.isfinite().all()) for a in sent.sent)


class RecordingLogger:
    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, value, step))


def test_the_trainer_counts_the_frames_in_its_logs_and_summary(tmp_path):
    (train_env, train_sent), (eval_env, eval_sent) = _env((7, 31)), _env((7,))
    agent, logger = _agent(eval_env), RecordingLogger()
    trainer = build_trainer(
        train_env,
        eval_env,
        agent,
        tmp_path,
        logger=logger,
        on_nonfinite="skip",
        total_frames=100,
        frames_per_batch=20,
        batch_size=8,
        update_after=20,
        eval_every=100,
        eval_episodes=1,
        eval_max_steps=EPISODE,
        checkpoint_every=0,
    )
    summary = trainer.train()
    assert summary["nonfinite_states"] == 2 and summary["eval_nonfinite_states"] == 1
    logged = {name: v for name, v, _ in logger.scalars}
    assert logged["train/nonfinite_states"] == 2 and logged["eval/nonfinite_states"] == 1
    assert all(bool(a.isfinite().all()) for a in train_sent.sent + eval_sent.sent)


def nan_state_env():
    """A module-level factory (an asynchronous collector's process imports it): NaN observations at env steps 13 and 51."""
    return TransformedEnv(
        StepCountingEnv(EPISODE, obs_dim=2),
        Compose(NaNAt((13, 51)), RandomDelay(ConstantDelay(O_MAX)), LazyRetiming()),
    )


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["skip", "error"])
def test_the_asynchronous_collector_checks_its_policy_s_input_too(tmp_path, mode):
    eval_env, _ = _env(())
    trainer = build_trainer(
        nan_state_env,
        eval_env,
        _agent(eval_env),
        tmp_path,
        on_nonfinite=mode,
        total_frames=100,
        frames_per_batch=20,
        batch_size=8,
        update_after=20,
        eval_every=100,
        eval_episodes=1,
        eval_max_steps=5,
        checkpoint_every=0,
        asynchronous=True,
    )
    if mode == "error":  # the collector's process acts with the no-op, the learner stops at the batch
        with pytest.raises(NonFiniteError, match=r"non-finite .* in frame 13 \(step 13 of the collection batch"):
            trainer.train()
        assert trainer.counts.frames == 0  # nothing of that batch was stored
    else:
        summary = trainer.train()
        assert summary["nonfinite_states"] == 2 and summary["frames"] == 100
        assert bool(trainer.buffer.storage[: len(trainer.buffer)]["action"].isfinite().all())


@pytest.mark.parametrize("mode", ["skip", "error"])
def test_the_replay_buffer_counts_the_flagged_frames_and_refuses_them_under_error(mode):
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage

    from lazy_torchrl.data import DelayReplayBuffer

    rb = DelayReplayBuffer(["x"], LazyTensorStorage(100), valid_key=None, on_nonfinite=mode)
    flag = torch.tensor([[False], [False], [True], [False]])
    batch = TensorDict({"x": torch.arange(4.0), "nonfinite_state": flag}, [4])
    if mode == "error":
        with pytest.raises(NonFiniteError, match=r"non-finite state in frame 2 \(step 2 of the collection batch"):
            rb.extend(batch)
        assert len(rb) == 0 and rb.counts.frames == 0
    else:
        rb.extend(batch)
        assert len(rb) == 4 and rb.counts.nonfinite_states == 1
