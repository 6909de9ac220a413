"""Lazy-BPQL under random observation and action delays (``docs/action_delays.md``).

* ``make_env(..., action_delay=...)``: ``LazyActuation`` → ``RandomDelay`` → the agent's
  ``LazyRetiming`` on the pending actions → the total-delay stream ``("total", ...)``; the agent's
  input at ``t`` is the total-delay stream at ``t + a_max``;
* the stored tuple, element for element: lazy-BPQL's replay rows under (uniform observation
  delays ``o`` + ``LazyRetiming``, uniform action delays ``a`` + ``LazyActuation``) equal the rows
  under a constant observation delay ``o + a`` and no action delay when that env is sent, at every
  step ``t``, the action the first env applied at ``t`` (``a_{t-a}``, zeros before); in both
  replay storages (``history``, ``tensor``), unbatched and with two workers; on
  InvertedPendulum-v5, whose states depend on the applied actions, so that every state is checked
  to be the one its stored action is applied at. One update from equal networks on equal rows
  gives equal networks;
* config handling: ``action_delay.kind=none``, ``learning_keys``, recipes without action delays
  refusing them, run names, the trainer's evaluation mask, the playback env.
"""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from lazy_torchrl import LazyActuation, LazyRetiming, RandomDelay
from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.data import HistoryStorage, make_replay_buffer
from lazy_torchrl.envs import (
    APPLIED_ACTION_KEY,
    PENDING_KEY,
    TOTAL_PREFIX,
    action_delay_of,
    make_action_delay,
    make_env,
    make_serial_env,
)
from lazy_torchrl.trainers import run_name
from lazy_torchrl.trainers.playback import TrainedPolicy, make_eval_env
from recipe_utils import learning_keys, make_envs

pytest.importorskip("mujoco")

O, A = 2, 3  # observation and action delay bounds
TASK = "InvertedPendulum-v5"
ACTION_DELAY = {"kind": "uniform", "a_max": A}


def _env(workers: int, delayed_actions: bool):
    """The actuated env (uniform delays) or the constant-total-delay one, one env or a SerialEnv of two."""
    if delayed_actions:
        delay, kwargs = {"kind": "uniform", "o_max": O}, {"action_delay": ACTION_DELAY}
    else:
        delay, kwargs = {"kind": "constant", "o_max": O + A}, {}
    if workers == 1:
        return make_env(TASK, delay=delay, **kwargs)
    return make_serial_env(workers, TASK, delay=delay, **kwargs)


class Replay:
    """A policy sending ``actions[..., k, :]`` at frame ``k``."""

    def __init__(self, actions):
        self.actions, self.k = actions, 0

    def __call__(self, td):
        td.set("action", self.actions[..., self.k, :].clone())
        self.k += 1
        return td


def _shifted(sent, done, a):
    """The action applied at every frame under a constant action delay ``a``: ``a_{t-a}`` of the frame's
    episode (zeros for ``t < a``), episodes ending where ``done``."""
    out = torch.zeros_like(sent)
    rows_sent, rows_done, rows_out = (
        sent.reshape(-1, *sent.shape[-2:]),
        done.reshape(-1, done.shape[-1]),
        out.reshape(-1, *sent.shape[-2:]),
    )
    for r in range(rows_sent.shape[0]):
        start = 0
        for k in range(rows_sent.shape[1]):
            if k - start >= a:
                rows_out[r, k] = rows_sent[r, k - a]
            if rows_done[r, k]:
                start = k + 1
    return out


def _rollouts(workers: int, frames: int = 240, seed: int = 0):
    """The actuated env's rollout under random sent actions, and the constant-total-delay env's under
    the actions the first one applied."""
    first, second = _env(workers, True), _env(workers, False)
    shape = (() if workers == 1 else (workers,)) + (frames, 1)
    sent = torch.rand(shape, generator=torch.Generator().manual_seed(seed)) * 2 - 1
    torch.manual_seed(seed)
    first.set_seed(seed)
    td1 = first.rollout(frames, Replay(sent), break_when_any_done=False)
    applied = _shifted(sent, td1["next", "done"].squeeze(-1), A)
    torch.manual_seed(seed)
    second.set_seed(seed)
    td2 = second.rollout(frames, Replay(applied), break_when_any_done=False)
    return first, second, td1, td2, sent, applied


def test_make_env_layout_and_the_agent_input_is_the_total_delay_stream_a_max_steps_later():
    env = make_env(TASK, delay={"kind": "uniform", "o_max": O}, action_delay=ACTION_DELAY)
    kinds = [type(t) for t in env.transform]
    assert kinds[1:5] == [LazyActuation, RandomDelay, LazyRetiming, LazyRetiming]
    lazy, total = env.transform[3], env.transform[4]
    assert lazy.pending_key == PENDING_KEY and (total.out_prefix, total.o_max) == (TOTAL_PREFIX, O + A)
    _, _, td, _, sent, applied = _rollouts(1)
    assert td["lazy", "augmented"].shape[-1] == td["total", "augmented"].shape[-1] == 4 + (O + A)
    assert torch.equal(td[APPLIED_ACTION_KEY], applied)  # the applied action, at the root of its frame
    assert torch.equal(td["action"], sent)  # the rollout keeps the sent ones
    done = td["next", "done"].squeeze(-1)
    assert done.sum() >= 3, "the rollout should cross several episodes"
    checked = 0
    for k in range(td.shape[0] - A):
        if not done[k : k + A].any() and td["lazy", "valid"][k]:  # frame k + A is in frame k's episode
            assert torch.equal(td["lazy", "augmented"][k], td["total", "augmented"][k + A]), k
            assert td["total", "valid"][k + A]
            checked += 1
    assert checked > 50


@pytest.mark.parametrize("storage", ["history", "tensor"])
@pytest.mark.parametrize("workers", [1, 2])
def test_stored_tuples_equal_those_of_the_constant_total_delay(storage, workers):
    first, second, td1, td2, _, _ = _rollouts(workers)
    # the same base trajectory: the states the first env went through are those its applied actions produce
    assert torch.equal(td1["observation"], td2["observation"]) and torch.equal(
        td1["next", "reward"], td2["next", "reward"]
    )
    keys = learning_keys(OmegaConf.create({"action_delay": ACTION_DELAY}))
    # the agents are built on one (unbatched) env, as the recipes build them on their evaluation env
    agent1 = make_sac_agent(
        _env(1, True), loss_actor_key=keys["augmented"], stored_action_key=keys["action"], hidden=(16,)
    )
    agent2 = make_sac_agent(_env(1, False), hidden=(16,))
    rb1 = make_replay_buffer(
        agent1.buffer_keys, 10_000, 32, valid_key=keys["valid"], prepare=agent1.prepare, env=first, storage=storage
    )
    rb2 = make_replay_buffer(agent2.buffer_keys, 10_000, 32, env=second, storage=storage)
    if storage == "history":
        assert [s.prefix for s in rb1.storage.streams] == [TOTAL_PREFIX]  # the agent's own stream is not rebuilt
    for rb, td in ((rb1, td1), (rb2, td2)):
        rb.extend(td[..., :120])
        rb.extend(td[..., 120:])  # the history continues across batches
    n = len(rb2)
    assert n == len(rb1) and n > 100
    rows1, rows2 = rb1.storage.get(torch.arange(n)), rb2.storage.get(torch.arange(n))
    rename = {
        k: ("lazy",) + k[1:]
        if k[0] == TOTAL_PREFIX
        else ("next", "lazy") + k[2:]
        if k[:2] == ("next", TOTAL_PREFIX)
        else k
        for k in rows1.keys(True, True)
    }
    assert sorted(map(str, rename.values())) == sorted(map(str, rows2.keys(True, True)))
    for k1, k2 in rename.items():
        assert torch.equal(rows1[k1], rows2[k2]), (k1, k2)
    # one update from equal networks on equal rows: equal networks
    agent1.loss.load_state_dict(agent2.loss.state_dict())
    batch1, batch2 = rows1[:32], rows2[:32]
    torch.manual_seed(5)
    agent1.step(batch1)
    torch.manual_seed(5)
    agent2.step(batch2)
    for (name, p1), p2 in zip(agent1.loss.named_parameters(), agent2.loss.parameters()):
        assert torch.equal(p1, p2), name


def test_history_storage_without_the_applied_action_refuses_the_frames():
    first, _, td1, _, _, _ = _rollouts(1, frames=60)
    keys = ["observation", "action", ("total", "augmented"), ("next", "reward")]
    storage = HistoryStorage.from_env(first, keys, 1000)
    rb = make_replay_buffer(keys, 1000, 8, valid_key=("total", "valid"), env=first)  # no prepare: the sent actions
    with pytest.raises(RuntimeError, match=r"rebuilt .*'total', 'augmented'.* differs"):
        rb.extend(td1)
    assert storage.streams and storage.streams[0].prefix == TOTAL_PREFIX


# -- config -----------------------------------------------------------------------------------
def _cfg(**action_delay):
    cfg = OmegaConf.load("recipes/config/common.yaml")
    cfg = OmegaConf.merge(
        cfg,
        {
            "env": {"name": TASK, "kwargs": {}},
            "collector": {"num_workers": 1},
            "logger": {"dir": "."},
            "algorithm": "lazy_bpql",
        },
    )
    return OmegaConf.merge(cfg, {"action_delay": action_delay}) if action_delay else cfg


def test_config_defaults_and_learning_keys():
    cfg = _cfg()
    assert cfg.action_delay.kind == "none" and action_delay_of(OmegaConf.to_container(cfg)) is None
    assert learning_keys(cfg) == {"augmented": ("lazy", "augmented"), "valid": ("lazy", "valid"), "action": "action"}
    cfg = _cfg(kind="uniform", a_max=2)
    assert learning_keys(cfg) == {
        "augmented": ("total", "augmented"),
        "valid": ("total", "valid"),
        "action": APPLIED_ACTION_KEY,
    }
    _train_env, eval_env = make_envs(cfg, "lazy", action_delays=True)
    assert eval_env.observation_spec["lazy", "augmented"].shape == (4 + cfg.delay.o_max + 2,)
    with pytest.raises(
        ValueError, match=r"action_delay.kind='uniform': action delays are supported by recipes/lazy_bpql.py only"
    ):
        make_envs(cfg, "ordered")


def test_make_env_and_make_action_delay_errors():
    with pytest.raises(ValueError, match="action_delay needs an observation delay and the lazy re-timer"):
        make_env(TASK, delay={"kind": "uniform", "o_max": 2}, retiming="ordered", action_delay=ACTION_DELAY)
    with pytest.raises(ValueError, match="action_delay needs an observation delay"):
        make_env(TASK, delay=None, action_delay=ACTION_DELAY)
    with pytest.raises(ValueError, match=r"needs the known bound o_max and no on_missing policy .*'o_max': 'auto'"):
        make_env(
            TASK,
            delay={"kind": "uniform", "o_max": 2},
            action_delay=ACTION_DELAY,
            retiming_kwargs={"o_max": "auto", "o_cap": 4},
        )
    with pytest.raises(ValueError, match=r"action_delay.kind must be none or one of"):
        make_action_delay("none", 3)
    with pytest.raises(ValueError, match="a_max must be >= 1"):
        make_env(TASK, delay={"kind": "uniform", "o_max": 2}, action_delay={"kind": "constant", "a_max": 0})
    with pytest.raises(ValueError, match="stored_action_key"):
        make_sac_agent(make_env(TASK, delay={"kind": "uniform", "o_max": 2}), stored_action_key=("actuator", "action"))
    with pytest.raises(
        ValueError, match=r"loss_actor_key: .observation. has 4 values, actor_key \(.lazy., .augmented.\) 6"
    ):
        make_sac_agent(make_env(TASK, delay={"kind": "uniform", "o_max": 2}), loss_actor_key="observation")


def test_run_name_trainer_mask_and_playback_env(tmp_path):
    assert run_name("lazy_bpql", TASK, {"kind": "uniform", "o_max": 5}, 1, action_delay=ACTION_DELAY) == (
        "lazy_bpql_InvertedPendulum-v5_uniform5_actuniform3_s1"
    )
    config = {
        "algorithm": "lazy_bpql",
        "env": {"name": TASK, "kwargs": {}},
        "delay": {"kind": "uniform", "o_max": O},
        "action_delay": ACTION_DELAY,
        "network": {"hidden": [8]},
    }
    env = make_eval_env(config)
    assert env.observation_spec["total", "augmented"].shape == (4 + O + A,)
    trained = TrainedPolicy(
        torch.nn.Identity(), config, "lazy_bpql", ("lazy", "valid"), tmp_path / "policy.pt", {"frames": 10}
    )
    assert trained.describe() == (
        "lazy_bpql on InvertedPendulum-v5, uniform delays, o_max=2, uniform action delays, a_max=3 (10 frames)"
    )


def test_trainer_evaluates_on_the_agents_valid_flag(tmp_path):
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig

    env = make_env(TASK, delay={"kind": "uniform", "o_max": O}, action_delay=ACTION_DELAY)
    agent = make_sac_agent(
        env, loss_actor_key=("total", "augmented"), stored_action_key=APPLIED_ACTION_KEY, hidden=(8,)
    )
    rb = make_replay_buffer(agent.buffer_keys, 1000, 16, valid_key=("total", "valid"), prepare=agent.prepare, env=env)
    config = TrainerConfig(
        total_frames=100,
        frames_per_batch=50,
        update_after=10,
        eval_every=100,
        eval_episodes=1,
        eval_max_steps=20,
        checkpoint_every=0,
    )
    collector = make_collector(env, agent.policy, rb, frames_per_batch=50, total_frames=100)
    kwargs = dict(
        collector=collector,
        replay_buffer=rb,
        updater=agent,
        policy=agent.policy,
        eval_env=env,
        run_dir=tmp_path,
        progress=False,
    )
    assert OffPolicyTrainer(config, **kwargs).policy.valid_key == ("total", "valid")  # the buffer's, by default
    trainer = OffPolicyTrainer(config, valid_key=("lazy", "valid"), **kwargs)
    assert trainer.policy.valid_key == ("lazy", "valid")
    td = TensorDict(
        {("lazy", "augmented"): torch.zeros(2, 4 + O + A), ("lazy", "valid"): torch.tensor([[False], [True]])}, [2]
    )
    assert trainer.policy(td)["action"][0].abs().sum() == 0  # a no-op only where the agent's state is not valid
    collector.shutdown()
