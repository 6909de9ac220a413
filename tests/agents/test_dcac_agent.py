"""The DC/AC agent (``lazy_torchrl.agents.dcac_agent``): windows sampled from the trainer's replay buffer
are consecutive steps of one episode (two workers, episodes across collection batches), the
sampler is uniform over windows, the agent's keys and inputs, its checkpoint round trip, a short
run through the shared trainer, and bad inputs."""

from __future__ import annotations

import io
import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, ExplorationType, TransformedEnv, set_exploration_type
from torchrl.modules import RandomPolicy

from lazy_torchrl import NewestRetiming, OrderedRetiming, RandomDelay, TraceDelay, UnorderedRetiming
from lazy_torchrl.agents import DCACAgent, make_dcac_agent
from lazy_torchrl.data import EPISODE_KEY, WindowSampler
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.objectives import DCACLoss
from tests._trainer import build_trainer

TRACE = [2, 1, 2, 3, 1, 0, 3]  # o_max = 3


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def counting_env(batch_size=(), max_steps=9, trace=TRACE, retimer=OrderedRetiming, with_reward=True):
    """The counting env (observation = step index) seen through a re-timer."""
    env = StepCountingEnv(max_steps=max_steps, batch_size=batch_size)
    return TransformedEnv(env, Compose(RandomDelay(TraceDelay(list(trace))), retimer(with_reward=with_reward)))


def make_trainer(tmp_path, agent, train_env, eval_env, buffer_keys=None, **cfg):
    config = {
        "total_frames": 120,
        "frames_per_batch": 20,
        "init_random_frames": 40,
        "batch_size": 4,
        "update_after": 20,
        "eval_every": 60,
        "eval_episodes": 1,
        "eval_max_steps": 12,
        "checkpoint_every": 0,
        **cfg,
    }
    return build_trainer(
        train_env, eval_env, agent, tmp_path, valid_key=("ordered", "valid"), buffer_keys=buffer_keys, **config
    )


def collect(tmp_path, partial):
    """Two workers (a batched env, stored [worker 0 frames, worker 1 frames] per batch), 9-step
    episodes spread over 6-step collection batches, stored by the trainer's replay buffer."""
    train_env = counting_env(batch_size=(2,))
    agent = make_dcac_agent(counting_env(), hidden=(8,))
    agent.sampler.partial = partial
    keys = agent.buffer_keys + ["observation", ("next", "observation"), ("next", "done")]
    trainer = make_trainer(tmp_path, agent, train_env, counting_env(), buffer_keys=keys, batch_size=16)
    collector = Collector(train_env, RandomPolicy(train_env.action_spec), frames_per_batch=12, total_frames=120)
    for batch in collector:
        trainer.buffer.extend(batch)
    collector.shutdown()
    stored = trainer.buffer.storage[: len(trainer.buffer)]
    positions = [torch.nonzero(stored[EPISODE_KEY] == e).squeeze(-1) for e in stored[EPISODE_KEY].unique()]
    assert any(p[-1] - p[0] + 1 > len(p) for p in positions)  # episodes whose frames are not adjacent in storage
    return trainer, agent.slice_len, stored


def run_length(stored, i):
    """How many frames from storage position ``i`` on are consecutive steps of its episode."""
    ids, steps, n = stored[EPISODE_KEY], stored["observation"][:, 0].long(), 1
    while i + n < len(ids) and ids[i + n] == ids[i] and steps[i + n] == steps[i] + n:
        n += 1
    return n


def test_full_windows_are_consecutive_steps_of_one_episode_and_uniform(tmp_path):
    trainer, k, stored = collect(tmp_path, partial=False)
    every = {i for i in range(len(stored)) if run_length(stored, i) >= k}  # brute force
    assert every == set(trainer.buffer.sampler.starts(trainer.buffer.storage).tolist())
    torch.manual_seed(0)
    drawn = set()
    for _ in range(40):
        sample = trainer.buffer.sample().reshape(-1, k)
        assert sample.shape == (16, k) and sample["collector", "mask"].all()
        ep, obs, nxt = sample[EPISODE_KEY], sample["observation"][..., 0], sample["next", "observation"][..., 0]
        assert (ep == ep[:, :1]).all()
        assert (obs[:, 1:] - obs[:, :-1] == 1).all()
        assert torch.equal(nxt[:, :-1], obs[:, 1:])  # frame i's next state is frame i+1's state
        drawn |= set(sample["index"][:, 0].tolist())
    assert drawn == every  # 640 draws over the stored windows: all of them show up


def test_partial_windows_start_at_every_frame_and_are_cut_at_their_episode_end(tmp_path):
    trainer, k, stored = collect(tmp_path, partial=True)
    torch.manual_seed(0)
    drawn, cut = set(), 0
    for _ in range(40):
        sample = trainer.buffer.sample().reshape(-1, k)
        for window in sample.unbind(0):
            start = int(window["index"][0])
            kept = int(window["collector", "mask"].long().cumprod(0).sum())
            assert kept == min(k, run_length(stored, start))  # the frames of the window's own run
            assert not window["collector", "mask"][kept:].any()
            cut += kept < k
            ends_episode = window["next", "done"][kept - 1].item()
            assert (
                kept == k
                or ends_episode
                or start + kept == len(stored)
                or stored[EPISODE_KEY][start + kept] != window[EPISODE_KEY][0]
            )
            drawn.add(start)
    assert drawn == set(range(len(stored))) and cut > 0  # every stored frame starts a window


def test_window_sampler_is_uniform_over_windows_or_frames_not_runs():
    ids = torch.tensor([0] * 3 + [1] * 101)  # a short run and a long one
    for partial, share in ((False, 2 / 102), (True, 3 / 104)):  # SliceSampler would give about 1/2
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(200), sampler=WindowSampler(2, partial=partial), batch_size=2 * 4000
        )
        rb.extend(TensorDict({EPISODE_KEY: ids}, [len(ids)]))
        torch.manual_seed(0)
        starts = rb.sample()["index"].view(-1, 2)[:, 0]
        assert (starts < 3).float().mean().item() == pytest.approx(share, abs=0.01)
    rb.extend(TensorDict({EPISODE_KEY: torch.full((5,), 7)}, [5]))  # the cache follows extends
    assert rb.sampler.starts(rb.storage).numel() == 104 + 5
    assert rb.sampler.run_ends(rb.storage)[[0, 3, 104]].tolist() == [2, 103, 108]


def test_agent_keys_inputs_and_undelayed_observation_not_read():
    env = counting_env()
    agent = make_dcac_agent(env, hidden=(8,))
    assert isinstance(agent, DCACAgent) and isinstance(agent.loss, DCACLoss)
    assert agent.slice_len == 3 and isinstance(agent.sampler, WindowSampler) and agent.sampler.window == 3
    assert EPISODE_KEY in agent.buffer_keys
    assert not any("observation" in (k if isinstance(k, tuple) else (k,)) for k in agent.buffer_keys)
    assert agent.policy.in_keys == [("ordered", "augmented")]
    td = env.rollout(8)
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with set_exploration_type(mode):
            torch.manual_seed(0)
            a = agent.policy(td.clone())["action"]
            perturbed = td.clone()
            perturbed["observation"] = torch.randn_like(perturbed["observation"]) * 100
            torch.manual_seed(0)
            assert torch.equal(a, agent.policy(perturbed)["action"])


def test_unordered_agent_and_tuned_temperature():
    env = counting_env(retimer=UnorderedRetiming, max_steps=100)
    agent = make_dcac_agent(env, retiming="unordered", hidden=(8,), fixed_alpha=False, alpha_init=1.0)
    assert agent.slice_len == 6 and ("next", "unordered", "age") in agent.buffer_keys
    td = env.rollout(20)
    window = td[2:14].reshape(2, 6).select(*agent.loss.in_keys)
    logs = agent.step(window.reshape(-1))
    assert "loss_alpha" in logs.keys() and torch.isfinite(logs["loss_value"])


def test_newest_stream_agent():
    # rlrd's observation model: o_max action slots and windows, the summed rewards of skipped states
    env = counting_env(retimer=NewestRetiming, max_steps=100)
    agent = make_dcac_agent(env, retiming="newest", hidden=(8,))
    assert agent.slice_len == 3 and agent.policy.in_keys == [("newest", "augmented")]
    assert ("next", "newest", "reward") in agent.buffer_keys
    td = env.rollout(20)
    assert td["next", "newest", "reward"].sum() > 0
    logs = agent.step(td[2:20].reshape(-1).select(*agent.loss.in_keys))
    assert torch.isfinite(logs["loss_value"]) and float(logs["multistep_len"]) > 0


def windows_batch(agent, env, n=6, seed=0):
    torch.manual_seed(seed)
    td = env.rollout(n * agent.slice_len + 2)[2:]
    return td[: n * agent.slice_len].select(*agent.loss.in_keys)


def test_state_dict_round_trip_with_weights_only_load():
    env = counting_env(max_steps=100)
    torch.manual_seed(0)
    agent = make_dcac_agent(env, hidden=(8,), fixed_alpha=False, alpha_init=0.5)
    batch = windows_batch(agent, env)
    for _ in range(3):
        agent.step(batch)
    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    torch.manual_seed(1)
    other = make_dcac_agent(env, hidden=(8,), fixed_alpha=False, alpha_init=0.5)
    other.load_state_dict(state)
    for (key, a), b in zip(agent.loss.state_dict().items(), other.loss.state_dict().values()):
        assert torch.equal(a, b), key
    outs = []
    for a in (agent, other):  # the optimizers' moments came along: the next steps agree too
        torch.manual_seed(2)
        outs.append((a.step(batch), a.loss.state_dict()))
    for key in outs[0][0].keys():
        torch.testing.assert_close(outs[0][0][key], outs[1][0][key])
    for (key, a), b in zip(outs[0][1].items(), outs[1][1].values()):
        torch.testing.assert_close(a, b, msg=key)


@pytest.mark.slow
def test_short_run_through_the_shared_trainer(tmp_path):
    train_env = counting_env(batch_size=(2,), max_steps=30)
    agent = make_dcac_agent(counting_env(max_steps=30), hidden=(8,))
    trainer = make_trainer(tmp_path, agent, train_env, counting_env(max_steps=30))
    summary = trainer.train()
    assert summary["frames"] == 120 and 0 < summary["stored_frames"] < 120 and summary["updates"] > 0
    stored = trainer.buffer.storage[: len(trainer.buffer)]
    assert set(stored.keys(True, True)) - {"index"} == set(agent.buffer_keys)


def test_bad_inputs():
    env = counting_env()
    with pytest.raises(ValueError, match="retiming"):
        make_dcac_agent(env, retiming="lazy")
    with pytest.raises(ValueError, match="with_reward=True"):
        make_dcac_agent(counting_env(with_reward=False))
    with pytest.raises(ValueError, match="o_max >= 1"):
        make_dcac_agent(counting_env(trace=[0]))
    with pytest.raises(TypeError, match="env"):
        make_dcac_agent(object())
    with pytest.raises(ValueError, match="window"):
        WindowSampler(0)
    with pytest.raises(TypeError, match="partial"):
        WindowSampler(2, partial=1)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=WindowSampler(3), batch_size=4)
    rb.extend(TensorDict({EPISODE_KEY: torch.arange(5)}, [5]))
    with pytest.raises(ValueError, match="multiple of window"):
        rb.sample()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=WindowSampler(3, partial=False), batch_size=6)
    rb.extend(TensorDict({EPISODE_KEY: torch.arange(5)}, [5]))  # every frame its own episode
    with pytest.raises(RuntimeError, match="no stored window"):
        rb.sample()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=WindowSampler(2), batch_size=2)
    rb.extend(TensorDict({"x": torch.arange(5)}, [5]))
    with pytest.raises(KeyError, match="EPISODE_KEY"):
        rb.sample()
