"""Non-finite values in training (``on_nonfinite``): an inf reward from the env stops the run before
the batch is stored, naming the frame, the key and the worker row, and a NaN observation stops it
before the action on that state is sent, naming the key and the row, with the parameters those of
the last update and the last checkpoint kept (``"error"``), or is
dropped frame by frame and counted in the logs and ``summary.json`` (``"skip"``); an update the
updater rejects is named with its number in the run or counted; delayed-SAC's model update is
checked with its SAC update; the config key ``optim.on_nonfinite`` reaches the trainer and every
agent factory."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs import Transform, TransformedEnv

from lazy_torchrl.agents import make_dcac_agent, make_delayed_sac_agent, make_sac_agent
from lazy_torchrl.data import make_replay_buffer
from lazy_torchrl.envs import StepCountingEnv, make_env
from lazy_torchrl.objectives import NonFiniteError
from recipe_utils import buffer_kwargs, sac_kwargs
from tests._trainer import build_trainer

EPISODE = 50  # StepCountingEnv's episode length: frame n of a run without checkpoints holds s = n % 50
COMMON = Path(__file__).resolve().parents[2] / "recipes" / "config" / "common.yaml"


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


class InjectNonFinite(Transform):
    """Writes NaN into the next observation at the env's ``nan_at``-th step and inf into the
    reward at its ``inf_at``-th step (steps counted over the env's life, resets included), in
    every batch row or only in ``row``."""

    def __init__(self, nan_at: int | None = None, inf_at: int | None = None, row: int | None = None):
        super().__init__()
        self.nan_at, self.inf_at, self.row = nan_at, inf_at, row
        self.steps = 0

    def _step(self, tensordict, next_tensordict):
        for at, key, value in ((self.nan_at, "observation", math.nan), (self.inf_at, "reward", math.inf)):
            if at == self.steps:
                entry = next_tensordict.get(key).clone()
                if self.row is None:
                    entry.fill_(value)
                else:
                    entry[self.row] = value
                next_tensordict.set(key, entry)
        self.steps += 1
        return next_tensordict


class RecordingLogger:
    """A logger (``log_scalar``) that keeps what it is given."""

    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, value, step))


def _run(
    tmp_path,
    mode="error",
    *,
    nan_at=None,
    inf_at=None,
    row=None,
    batch_size=(),
    checkpoint_every=0,
    agent_mode=None,
    wrap_step=None,
    total_frames=200,
):
    """A tiny undelayed SAC run on the counting env, with the faults injected; returns the pieces."""
    torch.manual_seed(0)
    train_env = TransformedEnv(
        StepCountingEnv(EPISODE, obs_dim=2, batch_size=batch_size), InjectNonFinite(nan_at, inf_at, row)
    )
    eval_env = StepCountingEnv(EPISODE, obs_dim=2)
    agent = make_sac_agent(
        eval_env, actor_key="observation", critic_key="observation", hidden=(8,), on_nonfinite=agent_mode or mode
    )
    seen = []  # the parameters after every update the agent made
    step = agent.step

    def recording_step(batch):
        if wrap_step is not None:
            batch = wrap_step(len(seen), batch)
        out = step(batch)
        seen.append([p.detach().clone() for p in agent.loss.parameters()])
        return out

    agent.step = recording_step
    logger = RecordingLogger()
    trainer = build_trainer(
        train_env,
        eval_env,
        agent,
        tmp_path,
        valid_key=None,
        logger=logger,
        on_nonfinite=mode,
        total_frames=total_frames,
        frames_per_batch=20,
        init_random_frames=40,
        batch_size=8,
        update_after=20,
        eval_every=total_frames,
        eval_episodes=1,
        eval_max_steps=5,
        checkpoint_every=checkpoint_every,
    )
    return trainer, agent, seen, logger


def _assert_parameters_are_the_last_update_s(agent, seen):
    assert seen, "the run made updates before the fault"
    for p, q in zip(agent.loss.parameters(), seen[-1]):
        assert torch.equal(p.detach(), q)


@pytest.mark.parametrize(
    "fault, frame, message",
    [
        # frame 87's NaN next observation is the state frame 88 acts on: the acting policy stops there
        ({"nan_at": 87}, 88, "non-finite 'observation' in the acting policy's input: the run stops before the action"),
        (
            {"inf_at": 63},
            63,
            "non-finite ('next', 'reward') = inf in frame 63 (step 3 of the collection batch that starts at frame 60)",
        ),
    ],
)
def test_error_names_the_frame_and_key_keeps_the_parameters_and_the_last_checkpoint(tmp_path, fault, frame, message):
    trainer, agent, seen, _ = _run(tmp_path, checkpoint_every=40, **fault)
    batch_start = frame // 20 * 20
    with pytest.raises(NonFiniteError, match=re.escape(message)):
        trainer.train()
    _assert_parameters_are_the_last_update_s(agent, seen)
    assert trainer.counts.frames == batch_start and len(trainer.buffer) == batch_start  # the batch was not stored
    assert not (tmp_path / "summary.json").exists()
    other, _, _, _ = _run(tmp_path, checkpoint_every=40, **fault)
    assert other.load_checkpoint() and other.counts.frames == 40 * (batch_start // 40)  # the last good one


def test_error_in_a_batched_env_names_the_worker_row(tmp_path):
    # 2 rows, 10 steps per batch: env step 33's next observation in row 1 is the state worker 1 acts on next
    trainer, agent, seen, _ = _run(tmp_path, nan_at=33, row=1, batch_size=(2,))
    with pytest.raises(
        NonFiniteError, match=re.escape("non-finite 'observation' in the acting policy's input, batch rows [1]")
    ):
        trainer.train()
    _assert_parameters_are_the_last_update_s(agent, seen)


def test_skip_drops_exactly_those_frames_and_counts_them(tmp_path):
    trainer, agent, seen, logger = _run(tmp_path, "skip", nan_at=87, inf_at=63)
    summary = trainer.train()
    # frame 87's next state is NaN, and so is frame 88's state (the same s_88); frame 63's reward is inf
    dropped = {63, 87, 88}
    kept = [n for n in range(200) if n not in dropped]
    stored = trainer.buffer.storage[: len(trainer.buffer)]
    assert stored["observation"][:, 0].tolist() == [float(n % EPISODE) for n in kept]
    assert stored["next", "reward"].squeeze(-1).tolist() == [float(n % EPISODE + 1) for n in kept]
    assert summary["nonfinite_frames"] == 3 and summary["stored_frames"] == 197 and summary["nonfinite_updates"] == 0
    assert json.loads((tmp_path / "summary.json").read_text())["nonfinite_frames"] == 3
    logged = {step: v for name, v, step in logger.scalars if name == "train/nonfinite_frames"}
    assert logged[60] == 0 and logged[80] == 1 and logged[100] == 3 and logged[200] == 3
    assert all(torch.isfinite(p).all() for p in agent.loss.parameters())
    assert summary["updates"] == len(seen) > 0


def _poison_update(at):
    def wrap(i, batch):
        if i == at:
            batch = batch.clone()
            batch["next", "reward"][0] = math.nan
        return batch

    return wrap


def test_an_update_the_updater_rejects_is_named_with_its_number_in_the_run(tmp_path):
    trainer, agent, seen, _ = _run(tmp_path, wrap_step=_poison_update(5))
    with pytest.raises(
        NonFiniteError,
        match=r"^update 5 of the run \(counted from 0, after 20 frames\): "
        r"BPQLUpdater: non-finite loss or gradient in update 5",
    ):
        trainer.train()
    assert len(seen) == 5
    _assert_parameters_are_the_last_update_s(agent, seen)
    assert not (tmp_path / "summary.json").exists()


def test_skipped_updates_are_counted_in_logs_and_summary(tmp_path):
    trainer, agent, seen, logger = _run(tmp_path, "skip", wrap_step=_poison_update(5))
    summary = trainer.train()
    assert summary["nonfinite_updates"] == 1 and summary["nonfinite_frames"] == 0
    assert summary["updates"] == len(seen)
    assert torch.equal(torch.stack([p.flatten()[0] for p in seen[5]]), torch.stack([p.flatten()[0] for p in seen[4]]))
    logged = [v for name, v, _ in logger.scalars if name == "train/nonfinite_updates"]
    assert logged[0] == 1 and logged[-1] == 1  # update 5 is among the first batch's updates (after frame 20)
    assert all(math.isfinite(v) for name, v, _ in logger.scalars if name.startswith("train/loss"))
    assert all(torch.isfinite(p).all() for p in agent.loss.parameters())


# ------------------------------------------------------------------------------- delayed-SAC
def _delayed_sac(on_nonfinite):
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}, retiming="ordered")
    torch.manual_seed(0)
    agent = make_delayed_sac_agent(env, hidden=(16,), model_hidden=(16,), on_nonfinite=on_nonfinite)
    env.set_seed(0)
    batch = env.rollout(40, break_when_any_done=False).select(*agent.buffer_keys)[8:40].clone()
    return agent, batch


def _everything(agent):
    return [
        t.detach().clone()
        for t in (
            *agent.loss.state_dict().values(),
            *agent.model.state_dict().values(),
            *[v for s in agent.updater.optimizer.state.values() for v in s.values()],
            *[v for s in agent.model_optimizer.state.values() for v in s.values()],
        )
    ]


def _assert_same(a, b):
    assert len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize(
    "key, who",
    [
        (("next", "observation"), "DelayedSACAgent: non-finite forward-model loss"),
        (("next", "reward"), "BPQLUpdater: non-finite loss"),
    ],
)
def test_delayed_sac_checks_both_updates_before_either_steps(key, who):
    agent, batch = _delayed_sac("error")
    agent.step(batch)
    before = _everything(agent)
    bad = batch.clone()
    bad[key][3] = math.nan
    with pytest.raises(NonFiniteError, match=re.escape(who) + ".* update 1"):
        agent.step(bad)
    _assert_same(before, _everything(agent))  # nothing was stepped, the model's statistics restored

    agent, batch = _delayed_sac("skip")
    agent.step(batch)
    before = _everything(agent)
    logs = agent.step(bad)
    assert bool(logs["nonfinite_skipped"]) and agent.updater.nonfinite_updates == 1 and agent.updater.updates == 2
    _assert_same(before, _everything(agent))  # the model's running statistics restored too


def test_delayed_sac_with_finite_data_is_bit_identical_with_the_check():
    results = []
    for mode in ("ignore", "error", "skip"):
        agent, batch = _delayed_sac(mode)
        torch.manual_seed(1)
        agent.step(batch)
        agent.step(batch)
        results.append(_everything(agent))
    _assert_same(results[0], results[1])
    _assert_same(results[0], results[2])


# ------------------------------------------------------------------------------ config wiring
def _cfg(**optim):
    cfg = OmegaConf.load(COMMON)
    cfg.optim.update(optim)
    return cfg


def test_config_key_reaches_the_replay_buffer_and_every_agent_factory():
    assert _cfg().optim.on_nonfinite == "error"  # common.yaml's default
    assert buffer_kwargs(_cfg())["on_nonfinite"] == "error" and sac_kwargs(_cfg())["on_nonfinite"] == "error"
    cfg = _cfg(on_nonfinite="skip")
    assert (
        make_replay_buffer(["x"], valid_key=None, **{**buffer_kwargs(cfg), "storage": "tensor"}).on_nonfinite == "skip"
    )
    kwargs = {**sac_kwargs(cfg), "hidden": [8]}
    assert kwargs["on_nonfinite"] == "skip"
    delay = {"kind": "uniform", "o_max": 2}
    sac = make_sac_agent(make_env("InvertedPendulum-v5", delay=delay), **kwargs)
    delayed = make_delayed_sac_agent(
        make_env("InvertedPendulum-v5", delay=delay, retiming="ordered"), model_hidden=(8,), **kwargs
    )
    dcac = make_dcac_agent(make_env("InvertedPendulum-v5", delay=delay, retiming="ordered", with_reward=True), **kwargs)
    assert [a.updater.on_nonfinite for a in (sac, delayed, dcac)] == ["skip"] * 3


def test_bad_values_are_value_errors_naming_the_argument_and_value():
    with pytest.raises(ValueError, match=re.escape("optim.on_nonfinite='drop'")):
        sac_kwargs(_cfg(on_nonfinite="drop"))
    with pytest.raises(ValueError, match=re.escape("optim.on_nonfinite='drop'")):
        buffer_kwargs(_cfg(on_nonfinite="drop"))
    with pytest.raises(ValueError, match=re.escape("on_nonfinite=True")):
        make_replay_buffer(["x"], 10, 2, on_nonfinite=True, storage="tensor")
    env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
    with pytest.raises(ValueError, match=re.escape("on_nonfinite='Error'")):
        make_sac_agent(env, hidden=(8,), on_nonfinite="Error")
