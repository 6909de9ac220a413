"""MultiSeedTrainer: each seed of a K-seed run equals its single-seed run (OffPolicyTrainer, same seed) to
float tolerance on a tiny run (frames, stored frames and updates exactly; replay buffer, evaluations and
parameters to float32 rounding), writes a single run's folder, and a run killed with its seeds' checkpoints
at different frames resumes each from its own and ends as the uninterrupted run does."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from lazy_torchrl.envs import make_env
from lazy_torchrl.objectives import MultiSeedBPQLUpdater
from lazy_torchrl.trainers import MultiSeedTrainer, OffPolicyTrainer, TrainerConfig, seed_agent

SEEDS = (0, 1, 2)
# the stacked update's batched products differ from the single-seed update's plain ones in the last bit of
# some entries (tests/objectives/test_multi_seed.py), which a run's updates carry on
TOL = {"rtol": 1e-4, "atol": 1e-5}


def config(seed, total_frames=300):
    return TrainerConfig(
        total_frames=total_frames,
        frames_per_batch=100,
        update_after=50,
        eval_every=100,
        eval_episodes=1,
        eval_max_steps=30,
        checkpoint_every=100,
        seed=seed,
    )


def parts(seed):
    """One seed's envs, agent and buffer, built after torch.manual_seed(seed) (as a recipe builds them)."""
    torch.manual_seed(seed)
    env, eval_env = (make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}) for _ in range(2))
    agent = make_sac_agent(eval_env, hidden=(16,))
    rb = make_replay_buffer(agent.buffer_keys, 1000, 16, env=eval_env)
    return env, eval_env, agent, rb


def trainer(seed, run_dir, updater, total_frames=300):
    env, eval_env, agent, rb = parts(seed)
    return OffPolicyTrainer(
        config(seed, total_frames),
        collector=make_collector(env, agent.policy, rb, frames_per_batch=100, total_frames=total_frames),
        replay_buffer=rb,
        updater=updater(agent),
        policy=agent.policy,
        eval_env=eval_env,
        run_dir=run_dir,
        progress=False,
    )


def multi_seed(root, total_frames=300):
    """K seeds' trainers and their stacked updater."""
    agents, trainers = [], []
    for seed in SEEDS:
        trainers.append(trainer(seed, root / f"s{seed}", lambda agent: agents.append(agent) or agent, total_frames))
    updater = MultiSeedBPQLUpdater([a.loss for a in agents], optimizers="per_seed")
    for k, (t, agent) in enumerate(zip(trainers, agents)):
        t.updater = seed_agent(updater, k, agent)
    return MultiSeedTrainer(trainers, updater), agents


@pytest.fixture(scope="module")
def singles(tmp_path_factory):
    root = tmp_path_factory.mktemp("single")
    out = {}
    for seed in SEEDS:
        t = trainer(seed, root / f"s{seed}", lambda agent: agent)
        out[seed] = (t.train(), {k: v.clone() for k, v in t.updater.loss.state_dict().items()}, root / f"s{seed}")
    return out


def assert_seed_equals_single(summary, state, run_dir, single):
    expected, expected_state, single_dir = single
    for key in ("frames", "stored_frames", "updates", "buffer_frames", "nonfinite_updates"):
        assert summary[key] == expected[key], key
    for key in ("buffer_checksum", "final_eval_return"):
        torch.testing.assert_close(summary[key], expected[key], **TOL, msg=key)
    for key, value in expected_state.items():
        torch.testing.assert_close(state[key], value, **TOL, msg=lambda m, key=key: f"{key}: {m}")
    mine, theirs = (list(csv.reader((d / "eval.csv").read_text().splitlines())) for d in (run_dir, single_dir))
    assert [r[0] for r in mine] == [r[0] for r in theirs]  # the same evaluation frames
    torch.testing.assert_close(
        torch.tensor([[float(x) for x in r[1:]] for r in mine[1:]]),
        torch.tensor([[float(x) for x in r[1:]] for r in theirs[1:]]),
        **TOL,
    )


@pytest.mark.xdist_group("multi_seed_singles")  # one worker builds the single runs
def test_each_seed_equals_its_single_seed_run(tmp_path, singles):
    multi, agents = multi_seed(tmp_path)
    summaries = multi.train()
    for k, seed in enumerate(SEEDS):
        state = dict(agents[k].loss.state_dict())
        assert_seed_equals_single(summaries[k], state, tmp_path / f"s{seed}", singles[seed])
        # a single run's folder: the same files
        run_dir, single_dir = tmp_path / f"s{seed}", singles[seed][2]
        assert sorted(p.name for p in run_dir.iterdir()) == sorted(p.name for p in single_dir.iterdir())
        assert json.loads((run_dir / "summary.json").read_text())["frames"] == 300


@pytest.mark.xdist_group("multi_seed_singles")
def test_a_killed_run_resumes_each_seed_from_its_own_checkpoint(tmp_path, singles):
    """Killed after seed 0's checkpoint at 200 frames and before seed 1's and 2's: seed 0 resumes at 200 frames,
    the others at 100, and every seed ends as its single-seed run."""
    multi, _ = multi_seed(tmp_path)

    class Killed(Exception):
        pass

    after = multi.trainers[1]._after_batch

    def killed(new, **kwargs):
        if multi.trainers[1].counts.frames == 200:
            raise Killed
        after(new, **kwargs)

    multi.trainers[1]._after_batch = killed
    with pytest.raises(Killed):
        multi.train()
    resumed, agents = multi_seed(tmp_path)
    summaries = resumed.train(resume=True)
    for k, seed in enumerate(SEEDS):
        assert_seed_equals_single(summaries[k], dict(agents[k].loss.state_dict()), tmp_path / f"s{seed}", singles[seed])


def test_what_it_refuses(tmp_path):
    multi, _ = multi_seed(tmp_path)
    with pytest.raises(ValueError, match="one per seed"):
        MultiSeedTrainer(multi.trainers[:2], multi.updater)
    with pytest.raises(ValueError, match="seed_agent"):
        MultiSeedTrainer(multi.trainers[::-1], multi.updater)
    with pytest.raises(ValueError, match="optimizers='per_seed'"):
        MultiSeedTrainer(multi.trainers, MultiSeedBPQLUpdater([make_sac_agent(parts(0)[1]).loss]))
    multi.trainers[2].cfg.mode = "overlap"
    with pytest.raises(ValueError, match="mode='overlap'"):
        MultiSeedTrainer(multi.trainers, multi.updater)
    multi.trainers[2].cfg.mode = "sync"
    with pytest.raises(ValueError, match="resume must be"):
        multi.train(resume=[True])
    for t in multi.trainers:
        t.collector.shutdown()
