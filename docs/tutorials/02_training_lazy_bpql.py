"""
Training lazy-BPQL and reading its run folder
=============================================

Lazy-BPQL (the paper's Algorithm 1) is BPQL on the lazy agent's stream: the actor ``π(a | x)`` reads
the augmented state ``x_t = (s_{t-o_max}, a_{t-o_max}, …, a_{t-1})``, the twin beta critics
``Q(s, a)`` read the true state. ``recipes/lazy_bpql.py`` builds it from the package's factories, in
the order TorchRL's own recipes use: envs, agent (loss and update step), replay buffer, collector,
trainer. This tutorial builds the same parts at a tiny budget (2,000 frames, small networks: a few
seconds, far too short to learn to balance), trains, and reads what the run writes.
"""

# %%
# Envs
# ----
#
# :func:`~lazy_torchrl.envs.make_env` builds ``GymEnv → DoubleToFloat → RandomDelay → LazyRetiming →
# RewardSum, StepCounter`` from plain values (the recipes' ``delay`` keys). One env collects and one
# evaluates; the recipe collects in 2 ``ParallelEnv`` workers
# (:func:`~lazy_torchrl.envs.make_parallel_env`).
import json
import tempfile
from pathlib import Path

import torch

from lazy_torchrl.envs import make_env

torch.manual_seed(0)
delay = {"kind": "uniform", "o_max": 3}
train_env = make_env("InvertedPendulum-v5", delay=delay)
eval_env = make_env("InvertedPendulum-v5", delay=delay)
print(eval_env.observation_spec["lazy", "augmented"].shape)  # 4 + 3 x 1

# %%
# Agent
# -----
#
# Every algorithm the recipes train has one entry in the registry of :mod:`lazy_torchrl.agents`
# (:func:`~lazy_torchrl.agents.agent_spec`): the recipe that trains it, the re-timed stream it acts
# on, where its policy acts, and its factory. Lazy-BPQL's is
# :func:`~lazy_torchrl.agents.make_sac_agent` with the actor on ``("lazy", "augmented")`` and the
# critics on ``"observation"``; ``spec.build`` calls it, with the network sizes here.
from lazy_torchrl.agents import ALGORITHMS, agent_spec

for name in ALGORITHMS:
    stream = agent_spec(name).retiming or "none (the delay-free env)"
    print(f"{name:22s} recipes/{agent_spec(name).recipe}.py, stream: {stream}")

# %%
# The agent holds the acting policy (``agent.policy``), the loss
# (:class:`~lazy_torchrl.objectives.BPQLLoss`) and its update step
# (:class:`~lazy_torchrl.objectives.BPQLUpdater`: losses, gradients, Adam and the target update in
# one call); ``agent.buffer_keys`` are what the loss reads.
spec = agent_spec("lazy_bpql")
agent = spec.build(eval_env, hidden=(32, 32))
print(spec.fixed)
print(agent.policy.in_keys)
print(agent.buffer_keys)

# %%
# Replay buffer and collector
# ---------------------------
#
# :func:`~lazy_torchrl.data.make_replay_buffer` stores only the frames whose lazy state is valid, and
# only the loss's keys, each state and action once (the augmented vectors are rebuilt when a batch is
# sampled). :func:`~lazy_torchrl.collectors.make_collector` is a TorchRL ``Collector`` that writes
# every batch into it, acting with no-ops while the lazy state is not valid.
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer

replay_buffer = make_replay_buffer(
    agent.buffer_keys, 10_000, 64, valid_key=("lazy", "valid"), prepare=agent.prepare, env=eval_env
)
collector = make_collector(
    train_env,
    agent.policy,
    replay_buffer,
    frames_per_batch=250,
    total_frames=2000,
    init_random_frames=250,
    valid_key=spec.valid_key,
)

# %%
# Trainer
# -------
#
# :class:`~lazy_torchrl.trainers.OffPolicyTrainer` is handed the built parts and runs the loop:
# collect a batch, ``utd_ratio`` updates per stored frame, a deterministic evaluation every
# ``eval_every`` frames, checkpoints. ``run_config`` is what the run records of its settings (the
# recipes pass their resolved Hydra config); :func:`~lazy_torchrl.trainers.load_policy` reads it back
# to rebuild the policy.
from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig

run_dir = Path(tempfile.mkdtemp(prefix="lazy_bpql_"))
config = TrainerConfig(
    total_frames=2000,
    frames_per_batch=250,
    update_after=250,
    eval_every=1000,
    eval_episodes=2,
    eval_max_steps=200,
    checkpoint_every=1000,
)
run_config = {
    "algorithm": "lazy_bpql",
    "env": {"name": "InvertedPendulum-v5", "kwargs": {}},
    "delay": delay,
    "network": {"hidden": [32, 32]},
}
trainer = OffPolicyTrainer(
    config,
    collector=collector,
    replay_buffer=replay_buffer,
    updater=agent,
    policy=agent.policy,
    eval_env=eval_env,
    run_dir=run_dir,
    run_config=run_config,
    progress=False,
)
summary = trainer.train()

# %%
# The run folder
# --------------
#
# The same files as a recipe's run (``outputs/<date>/<time>/``; the recipe adds its Hydra config and
# CSV logs): ``eval.csv`` (one row per evaluation), ``summary.json`` (the final result and counts,
# with the machine and package versions it ran on), ``learning_curve.png``, ``policy.pt`` (the acting
# policy) and ``checkpoint/`` (everything a resume needs).
for path in sorted(run_dir.iterdir()):
    print(path.name)

# %%
print((run_dir / "eval.csv").read_text())

# %%
# ``learning_curve.png`` plots ``eval.csv``:
import matplotlib.pyplot as plt

plt.figure(figsize=(5, 3.5))
plt.imshow(plt.imread(run_dir / "learning_curve.png"))
plt.axis("off")

# %%
summary = json.loads((run_dir / "summary.json").read_text())
print({k: summary[k] for k in ("final_eval_return", "frames", "stored_frames", "updates", "wall_time_s")})
print(summary["provenance"][0]["torchrl"])

# %%
# ``stored_frames`` is below ``frames``: the first 3 frames of every episode have no usable lazy
# state and are not stored. ``updates`` counts the gradient steps after ``update_after``.
#
# Playing the trained policy back
# -------------------------------
#
# :func:`~lazy_torchrl.trainers.load_policy` rebuilds the policy from ``policy.pt`` and the run's
# config; ``recipes/evaluate.py`` does the same from the command line (and records videos).
from lazy_torchrl.trainers import load_policy, run_episodes

trained = load_policy(run_dir)
print(trained.describe())
env = trained.make_env()
episodes = run_episodes(env, trained.acting_policy(env), 3, max_steps=200, seed=0)
print("returns:", episodes.returns)

# %%
# The full recipe, with the paper's settings and a progress bar: ``python recipes/lazy_bpql.py``
# (30,000 frames, collected beside the updates in the default overlap mode, the learner on
# ``threads: auto``'s 2 threads) takes about 6 minutes on 2 CPU cores and reaches the maximum
# return of 1000; ``collector.mode=sync threads=1``, collect then update, about 8 minutes.
