"""The SAC baselines: what each variant reads, when the normal agent acts, what it stores and
which reward it learns from (exact, on a counting env with a delay trace)."""

from __future__ import annotations

import copy

import pytest
import torch
from torchrl.envs import Compose, ExplorationType, TransformedEnv, set_exploration_type

from lazy_torchrl import OrderedRetiming, RandomDelay, TraceDelay
from lazy_torchrl.agents import SAC_VARIANTS, make_sac_variant_agent, sac_variant
from lazy_torchrl.agents.sac import fresh_reward
from lazy_torchrl.envs import StepCountingEnv, make_env
from lazy_torchrl.modules import WarmupPolicy
from lazy_torchrl.objectives import BPQLLoss
from tests._trainer import build_trainer

TRACE = [2, 1, 2, 3, 1, 0, 3]
DELAY = {"kind": "trace", "o_max": 3, "sequence": TRACE}


def _env(name: str):
    v = sac_variant(name)
    return make_env(
        "InvertedPendulum-v5",
        delay=None if v.retiming is None else DELAY,
        retiming=v.retiming,
        with_reward=v.with_reward,
    )


def test_fresh_reward_is_the_reward_of_the_newly_used_packet():
    env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(TraceDelay(TRACE)), OrderedRetiming(with_reward=True)))
    td = fresh_reward(env.rollout(10))
    # s_n carries reward n (the reward of the step into s_n); the next step's state is new at
    # steps 0..9 except 3 -> 4 (s_2 held), so the naive agent gets 0 there
    assert td["next", "ordered", "observation"].squeeze(-1).tolist() == [0, 0, 1, 2, 2, 3, 4, 5, 6, 7]
    assert td["next", "ordered", "fresh_reward"].squeeze(-1).tolist() == [0, 0, 1, 2, 0, 3, 4, 5, 6, 7]


@pytest.mark.parametrize("name", sorted(SAC_VARIANTS))
def test_actor_and_critics_read_the_variant_state_only(name):
    v = sac_variant(name)
    agent = make_sac_variant_agent(name, _env(name), hidden=(16,))
    assert agent.loss.actor_network.in_keys == [v.state_key]
    assert v.state_key in agent.loss.qvalue_network.in_keys
    if v.retiming is not None:  # a delayed agent never reads the undelayed state
        assert "observation" not in agent.buffer_keys and ("next", "observation") not in agent.buffer_keys


@pytest.mark.parametrize("name", ["normal", "lazy_augmented"])
def test_delayed_variants_ignore_the_undelayed_observation(name):
    torch.manual_seed(0)
    env = _env(name)
    agent = make_sac_variant_agent(name, env, hidden=(16,))
    td = env.rollout(12)
    perturbed = td.clone()
    perturbed["observation"] = torch.randn_like(perturbed["observation"]) * 100
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = agent.policy(td.clone())["action"]
        b = agent.policy(perturbed)["action"]
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.slow
def test_normal_agent_acts_and_stores_only_on_fresh_states(tmp_path):
    torch.manual_seed(0)
    v = sac_variant("normal")
    env, eval_env = _env("normal"), _env("normal")
    agent = make_sac_variant_agent(v, eval_env, hidden=(16,))
    # also store the flags and the packet reward, to inspect them
    agent.stored_keys = agent.buffer_keys + [
        ("ordered", "fresh"),
        ("next", "ordered", "fresh"),
        ("next", "ordered", "reward"),
    ]
    trainer = build_trainer(
        env,
        eval_env,
        agent,
        tmp_path,
        valid_key=v.valid_key,
        total_frames=200,
        frames_per_batch=100,
        batch_size=16,
        update_after=50,
        eval_every=200,
        eval_episodes=1,
        eval_max_steps=20,
        checkpoint_every=0,
    )
    summary = trainer.train()
    data = trainer.buffer.storage[: len(trainer.buffer)]
    # the trace makes 2 of every 7 steps non-fresh (s_2 held at step 5; s_0 not arrived before step 2): not stored
    assert 0 < summary["stored_frames"] < summary["frames"]
    assert data["ordered", "fresh"].all()
    next_fresh = data["next", "ordered", "fresh"]
    torch.testing.assert_close(data["next", "ordered", "fresh_reward"], data["next", "ordered", "reward"] * next_fresh)
    assert (~next_fresh).any() and (data["next", "ordered", "fresh_reward"][~next_fresh] == 0).all()
    assert summary["updates"] > 0
    # acting: the policy's action where fresh, a no-op (zeros) where not
    policy = WarmupPolicy(agent.policy, eval_env.action_spec, valid_key=v.valid_key)
    td = env.rollout(14, policy)
    fresh = td["ordered", "fresh"].squeeze(-1)
    assert (~fresh).any() and fresh.any()
    assert (td["action"][~fresh] == 0).all() and (td["action"][fresh] != 0).all()


def _flagged(batch, env_flag: bool, stream_flag: bool):
    batch = batch.clone()
    batch["next", "terminated"].fill_(env_flag)
    batch["next", "ordered", "terminated"].fill_(stream_flag)
    return batch


@pytest.mark.filterwarnings("ignore:No target network updater")  # the generic copy below has no SoftUpdate
def test_normal_agent_bootstraps_on_the_stream_terminated_flag():
    torch.manual_seed(0)
    env = _env("normal")
    agent = make_sac_variant_agent("normal", env, hidden=(16,))
    assert agent.loss.tensor_keys.terminated == ("ordered", "terminated")
    assert ("next", "ordered", "terminated") in agent.buffer_keys and ("next", "terminated") not in agent.buffer_keys
    assert agent.updater.uses_fused
    batch = agent.prepare(env.rollout(16, break_when_any_done=False)).select(*agent.buffer_keys, ("next", "terminated"))
    batch["next", "ordered", "fresh_reward"] = torch.randn_like(batch["next", "ordered", "fresh_reward"])
    # the same losses from a new loss (the readable path) on the same networks, with the variant's keys
    generic = BPQLLoss(agent.loss.actor_network, agent.loss.qvalue_network)
    generic.set_keys(reward=agent.loss.tensor_keys.reward, terminated=agent.loss.tensor_keys.terminated)
    generic.make_value_estimator(gamma=0.99)

    def fast(b):  # the agent's own loss module
        return agent.loss(b)

    def fused(b):  # one updater step on a copy: its losses come from the parameters before the step
        return copy.deepcopy(agent).updater.step(b)

    for compute in (fast, fused, generic):

        def loss_qvalue(env_flag, stream_flag):
            torch.manual_seed(1)
            return compute(_flagged(batch, env_flag, stream_flag))["loss_qvalue"].item()  # noqa: B023 (called in this iteration)

        bootstrapped, stopped = loss_qvalue(False, False), loss_qvalue(True, True)
        assert bootstrapped != stopped
        assert loss_qvalue(True, False) == bootstrapped  # the env's s_{t+1} is terminal, the used packet is not
        assert loss_qvalue(False, True) == stopped  # the used packet is terminal


def test_bad_variant_names_the_argument():
    with pytest.raises(ValueError, match="variant"):
        sac_variant("optimistic")
    with pytest.raises(ValueError, match="variant"):
        make_sac_variant_agent("optimistic", _env("delay_free"))
