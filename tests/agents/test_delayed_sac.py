"""The delayed-SAC agent: the policy's layout per stream, an update step trains SAC and the model,
state_dict round trip through ``torch.load(weights_only=True)``, the acting policy never reads
the undelayed observation, a model trained on true transitions brings the predicted state closer
to the true current state than the delayed state is, a tiny in-process training run, bad inputs."""

from __future__ import annotations

import io

import pytest
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from lazy_torchrl.agents import DelayedSACAgent, make_delayed_sac_agent
from lazy_torchrl.envs import make_env
from lazy_torchrl.modules import ModelRolloutPolicy
from tests._trainer import build_trainer

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _env(retiming="ordered", o_max=2):
    return make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": o_max}, retiming=retiming)


def _agent(env, retiming="ordered", **kwargs):
    return make_delayed_sac_agent(env, retiming=retiming, hidden=(16, 16), model_hidden=(16, 16), **kwargs)


def _batch(env, agent, frames=40):
    torch.manual_seed(0)
    env.set_seed(0)
    td = env.rollout(frames, break_when_any_done=False)
    return td.select(*agent.buffer_keys)[8:40].clone()


@pytest.mark.parametrize("retiming, slots, has_age", [("lazy", 2, False), ("ordered", 2, True), ("unordered", 4, True)])
def test_policy_layout_and_buffer_keys(retiming, slots, has_age):
    agent = _agent(_env(retiming), retiming)
    assert isinstance(agent, DelayedSACAgent) and isinstance(agent.policy, ModelRolloutPolicy)
    assert agent.policy.in_keys == [(retiming, "augmented")] and agent.policy.out_keys == ["action"]
    assert (agent.policy.num_slots, agent.policy.has_age) == (slots, has_age)
    assert agent.policy.actor.in_keys == ["observation"]  # SAC's actor, on true states
    # the buffer holds true transitions only: what SAC and the model train on
    assert set(agent.buffer_keys) >= {
        "observation",
        "action",
        ("next", "observation"),
        ("next", "reward"),
        ("next", "terminated"),
    }
    assert not any(retiming in str(k) for k in agent.buffer_keys)


def test_step_trains_sac_and_the_model():
    env = _env()
    agent = _agent(env)
    batch = _batch(env, agent)
    before = {
        "actor": [p.detach().clone() for p in agent.policy.actor.parameters()],
        "critic": [p.detach().clone() for p in agent.loss.qvalue_network_params.values(True, True)],
        "model": [p.detach().clone() for p in agent.model.parameters()],
    }
    logs = agent.step(batch)
    assert {"loss_actor", "loss_qvalue", "loss_alpha", "loss_model"} <= set(logs.keys())
    assert logs["loss_model"].numel() == 1 and torch.isfinite(logs["loss_model"])
    after = {
        "actor": list(agent.policy.actor.parameters()),
        "critic": list(agent.loss.qvalue_network_params.values(True, True)),
        "model": list(agent.model.parameters()),
    }
    for name in before:
        assert any(not torch.equal(b, a) for b, a in zip(before[name], after[name])), name
    assert int(agent.model.count) == batch.numel()  # the model's statistics saw the batch
    # the acting policy shares the trained actor: it is the SAC actor, not a copy
    assert agent.policy.actor is agent.loss.actor_network or any(
        p is q for p in agent.policy.actor.parameters() for q in agent.loss.actor_network_params.values(True, True)
    )


def test_state_dict_round_trip_with_weights_only_load():
    env = _env()
    agent = _agent(env)
    batch = _batch(env, agent)
    for _ in range(3):
        agent.step(batch.clone())
    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    assert {"loss", "updater", "model", "model_optimizer"} <= set(state)
    torch.manual_seed(123)
    other = _agent(env)
    other.load_state_dict(state)
    for (k, a), b in zip(agent.model.state_dict().items(), other.model.state_dict().values()):
        assert torch.equal(a, b), k
    for (k, a), b in zip(agent.loss.state_dict().items(), other.loss.state_dict().values()):
        assert torch.equal(a, b), k
    assert other.model_optimizer.state_dict()["state"][0]["step"] == 3
    # identical next steps and actions
    torch.manual_seed(1)
    la = agent.step(batch.clone())
    torch.manual_seed(1)
    lb = other.step(batch.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_model"):
        assert torch.equal(la[key], lb[key]), key
    td = env.rollout(10, break_when_any_done=False)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        assert torch.equal(agent.policy(td.clone())["action"], other.policy(td.clone())["action"])


@pytest.mark.parametrize("retiming", ["lazy", "ordered", "unordered"])
def test_actions_do_not_depend_on_the_undelayed_observation(retiming):
    env = _env(retiming, o_max=3)
    agent = _agent(env, retiming)
    torch.manual_seed(0)
    td = env.rollout(30, break_when_any_done=False)
    scrambled = td.clone()
    scrambled.set("observation", 100 * torch.randn_like(td["observation"]) + 7)
    assert "observation" not in agent.policy.in_keys
    with torch.no_grad():
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a, b = agent.policy(td.clone())["action"], agent.policy(scrambled.clone())["action"]
        assert torch.equal(a, b)
        with set_exploration_type(ExplorationType.RANDOM):
            torch.manual_seed(5)
            a = agent.policy(td.clone())["action"]
            torch.manual_seed(5)
            b = agent.policy(scrambled.clone())["action"]
        assert torch.equal(a, b)
        # but the re-timed state does matter
        shifted = td.clone()
        shifted[retiming, "augmented"][..., :4] += 0.5
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            assert not torch.equal(agent.policy(shifted)["action"], agent.policy(td.clone())["action"])


@pytest.mark.slow
def test_trained_model_predicts_the_current_state_better_than_the_delayed_state():
    env = _env("ordered", o_max=3)
    agent = make_delayed_sac_agent(env, retiming="ordered", hidden=(16,), model_hidden=(64, 64), model_lr=1e-3)
    torch.manual_seed(0)
    env.set_seed(0)
    data = env.rollout(1500, break_when_any_done=False)  # uniform random actions
    frames = data.reshape(-1)
    gen = torch.Generator().manual_seed(0)
    opt = agent.model_optimizer
    for _ in range(300):  # model updates only (the SAC part does not matter here)
        b = torch.randint(0, frames.numel(), (64,), generator=gen)
        loss = agent.model.loss(frames["observation"][b], frames["action"][b], frames["next", "observation"][b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    torch.manual_seed(1)
    env.set_seed(1)
    test = env.rollout(400, break_when_any_done=False)
    valid = test["ordered", "valid"].squeeze(-1)
    age = test["ordered", "age"].squeeze(-1)
    assert (age[valid] > 0).float().mean() > 0.5
    with torch.no_grad():
        pred = agent.policy.predict(test["ordered", "augmented"][valid])
    truth = test["observation"][valid]
    err_model = (pred - truth).pow(2).sum(-1).mean()
    err_delayed = (test["ordered", "observation"][valid] - truth).pow(2).sum(-1).mean()
    assert err_model < 0.1 * err_delayed, (float(err_model), float(err_delayed))


@pytest.mark.slow
def test_tiny_training_run(tmp_path):
    train_env, eval_env = _env(), _env()
    agent = _agent(eval_env)
    trainer = build_trainer(
        train_env,
        eval_env,
        agent,
        tmp_path,
        valid_key=("ordered", "valid"),
        total_frames=200,
        frames_per_batch=100,
        init_random_frames=100,
        batch_size=16,
        update_after=50,
        eval_every=200,
        eval_episodes=1,
        eval_max_steps=20,
        checkpoint_every=100,
    )
    summary = trainer.train()
    assert summary["updates"] > 0 and int(agent.model.count) == 16 * summary["updates"]
    assert set(trainer.buffer.storage[: len(trainer.buffer)].keys(True, True)) - {"index"} == set(agent.buffer_keys)
    state = torch.load(tmp_path / "checkpoint" / "state.pt", weights_only=True)
    assert "model" in state["updater"] and "model_optimizer" in state["updater"]


def test_bad_inputs_raise_value_errors_naming_the_argument():
    env = _env("ordered")
    with pytest.raises(ValueError, match="retiming"):
        make_delayed_sac_agent(env, retiming="eager")
    with pytest.raises(ValueError, match="retiming"):
        make_delayed_sac_agent(env, retiming="lazy")  # the env has no lazy stream
    with pytest.raises(ValueError, match="model_lr"):
        make_delayed_sac_agent(env, model_lr=0.0)
    with pytest.raises(ValueError, match="hidden"):
        make_delayed_sac_agent(env, model_hidden=[])
