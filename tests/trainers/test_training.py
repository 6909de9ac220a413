"""Unit tests of the training package: delay factory, env factory, warm-up policy, trainer config,
agent factory, checkpoint round trip and what the replay buffer stores."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded

from lazy_torchrl import (
    CategoricalDelay,
    ConstantDelay,
    MarkovModulatedDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
)
from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.envs import make_delay, make_env
from lazy_torchrl.modules import WarmupPolicy
from lazy_torchrl.trainers import TrainerConfig
from tests._trainer import build_trainer


@pytest.mark.parametrize(
    "kind, kwargs, cls, o_max",
    [
        ("constant", {}, ConstantDelay, 4),
        ("uniform", {"o_min": 1}, UniformDelay, 4),
        ("categorical", {"probs": [0.5, 0.0, 0.0, 0.0, 0.5]}, CategoricalDelay, 4),
        ("geometric", {"p": 0.3}, TruncatedGeometricDelay, 4),
        ("trace", {"sequence": [1, 4, 0]}, TraceDelay, 4),
        (
            "markov",
            {"probs": [[1, 0, 0, 0, 0], [0, 0, 0, 0, 1]], "transition": [[0.9, 0.1], [0.5, 0.5]]},
            MarkovModulatedDelay,
            4,
        ),
    ],
)
def test_make_delay_kinds(kind, kwargs, cls, o_max):
    model = make_delay(kind, 4, **kwargs)
    assert type(model) is cls and model.o_max == o_max


def test_make_delay_bad_inputs():
    with pytest.raises(ValueError, match=r"delay.kind"):
        make_delay("poisson", 3)
    with pytest.raises(ValueError, match=r"delay.probs"):
        make_delay("categorical", 3)
    with pytest.raises(ValueError, match="o_max=2"):
        make_delay("categorical", 2, probs=[0.5, 0.5])
    with pytest.raises(ValueError, match=r"delay.sequence"):
        make_delay("trace", 3)


def test_make_env_layouts():
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="ordered")
    td = env.rollout(5, break_when_any_done=False)
    assert td["ordered", "augmented"].shape == (5, 4 + 3 * 1 + 1)
    assert td["observation"].dtype == torch.float32  # DoubleToFloat before the delay
    assert ("next", "episode_reward") in td.keys(True) and ("next", "step_count") in td.keys(True)
    free = make_env("InvertedPendulum-v5", delay=None)
    assert "lazy" not in free.observation_spec.keys()
    with pytest.raises(ValueError, match="retiming"):
        make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="eager")


def test_the_agent_can_be_told_a_larger_o_max_than_the_delay_not_a_smaller_one():
    delay = {"kind": "uniform", "o_max": 2, "agent_o_max": 4}
    env = make_env("InvertedPendulum-v5", delay=delay)
    assert env.observation_spec["lazy", "augmented"].shape == (4 + 4 * 1,)  # |S| + 4 |A| slots
    torch.manual_seed(0)
    env.set_seed(0)
    td = env.rollout(12, lambda td: td.set("action", torch.zeros(1)))  # one episode, no-op actions
    assert td.shape[0] > 6
    assert td["lazy", "valid"].squeeze(-1).tolist()[:5] == [False] * 4 + [True]  # waits 4 steps, not 2
    assert torch.equal(td["lazy", "observation"][4:], td["observation"][:-4])
    with pytest.raises(ValueError, match=r"agent_o_max=1 \(the bound the agent is told.*the delay's o_max=2"):
        make_env("InvertedPendulum-v5", delay={**delay, "agent_o_max": 1})
    with pytest.raises(ValueError, match="agent_o_max='4'"):
        make_env("InvertedPendulum-v5", delay={**delay, "agent_o_max": "4"})


def _policy(action_dim=2):
    return TensorDictModule(
        lambda x: torch.full((*x.shape[:-1], action_dim), 0.5), in_keys=[("lazy", "augmented")], out_keys=["action"]
    )


def test_warmup_policy_noops_while_invalid_and_random_in_bounds():
    spec = Bounded(torch.tensor([2.0, -3.0]), torch.tensor([4.0, -1.0]), shape=(2,))
    policy = WarmupPolicy(_policy(), spec)
    valid = torch.tensor([[False], [True], [True], [False]])
    td = TensorDict({("lazy", "augmented"): torch.zeros(4, 3), ("lazy", "valid"): valid}, [4])
    out = policy(td.clone())["action"]
    assert torch.equal(out[~valid.squeeze(-1)], torch.zeros(2, 2))
    assert torch.equal(out[valid.squeeze(-1)], torch.full((2, 2), 0.5))
    policy.random = True
    out = policy(td.clone())["action"]
    assert out.shape == (4, 2)
    assert torch.equal(out[~valid.squeeze(-1)], torch.zeros(2, 2))  # no-ops win over random actions
    act = out[valid.squeeze(-1)]
    assert spec.is_in(act[0]) and spec.is_in(act[1]) and not torch.equal(act[0], act[1])
    free = WarmupPolicy(_policy(), spec, valid_key=None)
    assert torch.equal(free(td.clone())["action"], torch.full((4, 2), 0.5))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"total_frames": 0}, "total_frames"),
        ({"frames_per_batch": -1}, "frames_per_batch"),
        ({"total_frames": 1500}, "total_frames=1500"),
        ({"eval_every": 1500}, "eval_every"),
        ({"checkpoint_every": 1500}, "checkpoint_every"),
        ({"utd_ratio": 0}, "utd_ratio"),
        ({"update_after": -1}, "update_after"),
        ({"keep_policies": "yes"}, "keep_policies='yes'"),
        ({"asynchronous": 1}, "asynchronous=1"),
        ({"threads": 0}, "threads=0"),
        ({"threads": True}, "threads=True"),
    ],
)
def test_trainer_config_validates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainerConfig(**kwargs)


@pytest.mark.parametrize("key", ["collector.async", "checkpoint.keep_policies"])
def test_recipe_flags_must_be_bools_and_the_error_names_the_key(key):
    from omegaconf import OmegaConf

    from recipe_utils import trainer_config

    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "recipes" / "config" / "common.yaml")
    section, name = key.split(".")
    assert (
        getattr(
            trainer_config(OmegaConf.merge(cfg, {section: {name: True}})), {"async": "asynchronous"}.get(name, name)
        )
        is True
    )
    with pytest.raises(ValueError, match=f"{key} must be true or false, got {key}='yes'"):
        trainer_config(OmegaConf.merge(cfg, {section: {name: "yes"}}))


def test_sac_agent_keys_and_inputs():
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
    bpql = make_sac_agent(env, hidden=(16,))
    assert bpql.policy.in_keys == [("lazy", "augmented")]
    keys = set(bpql.buffer_keys)
    assert {("lazy", "augmented"), "observation", ("next", "lazy", "augmented"), ("next", "observation")} <= keys
    assert ("next", "reward") in keys and ("next", "terminated") in keys
    free = make_sac_agent(
        make_env("InvertedPendulum-v5"), actor_key="observation", critic_key="observation", hidden=(16,)
    )
    assert free.policy.in_keys == ["observation"]
    assert not any("lazy" in str(k) for k in free.buffer_keys)
    with pytest.raises(ValueError, match="actor_key"):
        make_sac_agent(make_env("InvertedPendulum-v5"), hidden=(16,))


def _trainer(tmp_path, **cfg):
    delay = {"kind": "uniform", "o_max": 2}
    train_env, eval_env = make_env("InvertedPendulum-v5", delay=delay), make_env("InvertedPendulum-v5", delay=delay)
    agent = make_sac_agent(eval_env, hidden=(16,))
    config = dict(
        total_frames=400,
        frames_per_batch=100,
        init_random_frames=100,
        batch_size=16,
        update_after=50,
        eval_every=200,
        eval_episodes=1,
        eval_max_steps=20,
        checkpoint_every=200,
    )
    return build_trainer(train_env, eval_env, agent, tmp_path, **{**config, **cfg}), agent


@pytest.mark.slow
def test_trainer_stores_only_valid_frames_and_loss_keys(tmp_path):
    trainer, agent = _trainer(tmp_path)
    summary = trainer.train()
    assert summary["frames"] == 400
    stored = trainer.buffer.storage[: len(trainer.buffer)]
    assert set(stored.keys(True, True)) - {"index"} == set(agent.buffer_keys)  # "index": the buffer's own
    assert len(trainer.buffer) == summary["stored_frames"] < 400
    # every stored frame has a usable lazy state: no warm-up zeros as actor inputs
    assert (stored["lazy", "augmented"].abs().sum(-1) > 0).all()
    assert summary["updates"] == pytest.approx(summary["stored_frames"] - 50, abs=100)


@pytest.mark.slow
def test_checkpoint_round_trip_restores_networks_buffer_and_counters(tmp_path):
    trainer, agent = _trainer(tmp_path)
    trainer.train()
    trainer.save_checkpoint()
    other, other_agent = _trainer(tmp_path)
    assert other.load_checkpoint()
    assert other.counts.frames == trainer.counts.frames == 400
    assert len(other.buffer) == len(trainer.buffer)
    assert other.buffer_checksum() == trainer.buffer_checksum()
    for (k, a), b in zip(agent.loss.state_dict().items(), other_agent.loss.state_dict().values()):
        assert torch.equal(a, b), k
    # a kill during the swap leaves only checkpoint.old: it is used
    (tmp_path / "checkpoint").rename(tmp_path / "checkpoint.old")
    third, _ = _trainer(tmp_path)
    assert third.load_checkpoint() and third.counts.frames == 400


@pytest.mark.slow
def test_compiled_agent_computes_the_same_numbers():
    """compile=True compiles the updater's hand-written gradients (the noise is drawn eagerly,
    outside the compiled graph): the losses and the updated parameters match the eager update."""
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
    td = env.rollout(40, break_when_any_done=False)
    batch = td.reshape(-1)[5:37]
    outs, params = [], []
    for compile in (False, True):
        torch.manual_seed(0)
        agent = make_sac_agent(env, hidden=(16,), compile=compile)
        assert agent.updater.uses_fused and agent.updater._fused.compiled is compile
        torch.manual_seed(1)
        outs.append(agent.step(batch.select(*agent.buffer_keys).clone()))
        params.append([p.detach().clone() for p in agent.loss.parameters()])
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        torch.testing.assert_close(outs[0][key], outs[1][key], rtol=1e-4, atol=1e-5)
    for eager, compiled in zip(*params):
        torch.testing.assert_close(eager, compiled, rtol=1e-4, atol=1e-6)


def test_episode_ids_are_unique_per_worker_and_episode_and_survive_checkpoints(tmp_path):
    from tensordict import TensorDict

    from lazy_torchrl.data import EPISODE_KEY

    trainer, _ = _trainer(tmp_path)
    rb = trainer.buffer

    def batch(done_steps):  # [2 workers, 5 steps]; done_steps: (worker, step) pairs
        done = torch.zeros(2, 5, 1, dtype=torch.bool)
        for w, t in done_steps:
            done[w, t] = True
        return TensorDict({("next", "done"): done}, [2, 5])

    first = batch([(0, 1), (1, 4)])
    rb._label_episodes(first)
    # id = episode * workers + worker; worker 0's episode ends at step 1, worker 1's at step 4
    assert first[EPISODE_KEY].tolist() == [[0, 0, 2, 2, 2], [1, 1, 1, 1, 1]]
    second = batch([])
    rb._label_episodes(second)
    assert second[EPISODE_KEY].tolist() == [[2, 2, 2, 2, 2], [3, 3, 3, 3, 3]]
    rb.new_episodes()  # what a checkpoint does
    third = batch([])
    rb._label_episodes(third)
    assert third[EPISODE_KEY].tolist() == [[4, 4, 4, 4, 4], [5, 5, 5, 5, 5]]


@pytest.mark.slow
def test_trainer_keeps_the_learner_threads_when_the_collector_closes_its_parallel_env(tmp_path):
    """TorchRL's ParallelEnv.close() (run when the collector's budget is spent) changes this
    process's thread count; the last batch's updates and the final evaluation must not see it."""
    from lazy_torchrl.envs import make_parallel_env

    delay = {"kind": "uniform", "o_max": 2}
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train_env = make_parallel_env(2, "InvertedPendulum-v5", None, delay, "lazy", num_threads=1)
        eval_env = make_env("InvertedPendulum-v5", delay=delay)
        agent = make_sac_agent(eval_env, hidden=(8,))
        seen = []
        step = agent.step
        agent.step = lambda batch: (seen.append(torch.get_num_threads()), step(batch))[1]
        build_trainer(
            train_env,
            eval_env,
            agent,
            tmp_path,
            total_frames=300,
            frames_per_batch=100,
            batch_size=8,
            update_after=10,
            eval_every=300,
            eval_episodes=1,
            eval_max_steps=10,
            checkpoint_every=0,
        ).train()
        assert seen and set(seen) == {1}
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_device_key_checks_its_value_and_cpu_runs_as_the_default():
    from omegaconf import OmegaConf

    from lazy_torchrl.agents import resolve_device
    from recipe_utils import collector_kwargs, sac_kwargs, setup

    cfg = OmegaConf.load("recipes/config/common.yaml")
    assert cfg.device == "cpu" and sac_kwargs(cfg)["device"] == collector_kwargs(cfg)["device"] == "cpu"
    for bad in ("gpu", "cuda:x", 3.5):
        with pytest.raises(ValueError, match="device must be cpu, cuda or cuda:<index>"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device='cuda', but CUDA is not available"):
            setup(OmegaConf.merge(cfg, {"device": "cuda"}))
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
    agent = make_sac_agent(env, hidden=(8,), device="cpu")
    assert {p.device.type for p in agent.loss.parameters()} == {"cpu"}
