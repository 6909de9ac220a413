"""
Delays in your own TorchRL pipeline
===================================

Random observation delays are two TorchRL transforms: :class:`~lazy_torchrl.transforms.RandomDelay`
turns every state into a packet that arrives late, and a re-timer (here the lazy agent,
:class:`~lazy_torchrl.transforms.LazyRetiming`) decides which arrived state the agent uses. This
tutorial puts them on a Gymnasium task, checks their specs, collects frames with a TorchRL
collector and runs the env in ``ParallelEnv`` workers: nothing else of the package is needed.
"""

# %%
# A delayed env
# -------------
#
# ``InvertedPendulum-v5`` has a 4-dimensional state and a 1-dimensional action. Each generated state
# gets a delay drawn from ``UniformDelay(3)`` (0, 1, 2 or 3 steps, the paper's model); the lazy
# agent uses every state exactly ``o_max = 3`` steps after it was generated, whatever its real
# delay. ``DoubleToFloat`` makes MuJoCo's float64 observations float32, as the recipes do.
import torch
from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay


def make_env():
    """One delayed env; a module-level function, so that ParallelEnv's workers can build it."""
    return TransformedEnv(
        GymEnv("InvertedPendulum-v5"),
        Compose(DoubleToFloat(), RandomDelay(UniformDelay(3)), LazyRetiming()),
    )


torch.manual_seed(0)  # the delays come from torch's RNG
env = make_env()
env.set_seed(0)  # the env's own randomness
for key, spec in env.observation_spec["lazy"].items():
    print(key, spec.shape, spec.dtype)

# %%
# The transforms declare what they write, so TorchRL's own spec check passes: ``("lazy",
# "augmented")`` has ``|S| + o_max·|A| = 4 + 3·1 = 7`` entries and ``("lazy", "valid")`` is a flag.
check_env_specs(env)

# %%
# A policy and a rollout
# ----------------------
#
# ``"observation"`` stays the true, undelayed state: it is privileged (a critic may read it, an acting
# policy may not). The agent reads the re-timed keys. The policy here is a tiny untrained actor on
# the augmented state; a real one is trained with :class:`~lazy_torchrl.objectives.BPQLLoss` (next
# tutorial). For ``t < o_max`` nothing is usable yet (``valid`` False) and the agent must apply a
# no-op: :class:`~lazy_torchrl.modules.WarmupPolicy` masks the actor's actions there.
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP

from lazy_torchrl.modules import WarmupPolicy

net = nn.Sequential(MLP(in_features=7, out_features=1, num_cells=[16]), nn.Tanh())
actor = TensorDictModule(net, in_keys=[("lazy", "augmented")], out_keys=["action"])
policy = WarmupPolicy(actor, env.action_spec)

# %%
# From ``t = o_max`` on, the lazy state at step ``t`` is the true state of step ``t - 3``: a constant
# delay, whatever the random delays were (the paper's Proposition 5.1). The rollout stops at the end
# of the episode, when the pendulum falls.
with torch.no_grad():
    td = env.rollout(20, policy)
print(td["lazy", "augmented"].shape)  # [steps, 7]: s_{t-3} (4) + a_{t-3}, a_{t-2}, a_{t-1} (3 x 1)
print(td["lazy", "valid"][:5].squeeze(-1))  # False for t < 3
print(torch.equal(td["lazy", "observation"][3:], td["observation"][:-3]))  # True

# %%
# The augmented vector is the used state followed by the actions sent since, oldest first:
t = 8
print(td["lazy", "augmented"][t])
print(torch.cat([td["observation"][t - 3], td["action"][t - 3 : t].flatten()]))

# %%
# A collector
# -----------
#
# Any TorchRL collector runs the delayed env. ``torchrl.collectors.Collector`` is TorchRL 0.14's
# single-process collector (the successor of ``SyncDataCollector``). It resets the env when an
# episode ends, and every reset starts a new warm-up.
from torchrl.collectors import Collector

collector = Collector(make_env, policy, frames_per_batch=50, total_frames=100, auto_register_policy_transforms=False)
for batch in collector:
    valid = batch["lazy", "valid"].squeeze(-1)
    print(f"{batch.numel()} frames, {int(valid.sum())} with a usable lazy state,", end=" ")
    print("no-ops in the others:", bool((batch["action"][~valid] == 0).all()))
collector.shutdown()

# %%
# Only the frames with ``valid`` True go to the learner:
# :class:`~lazy_torchrl.data.DelayReplayBuffer` stores them (and only the keys the loss reads).
#
# In ``ParallelEnv`` workers
# --------------------------
#
# The transforms work inside ``ParallelEnv`` workers (built by the env factory, one instance per
# worker, so each worker draws its own delays) and outside them, on the batched env. TorchRL starts
# the workers with ``spawn``, which imports the main script in every worker: the code that starts
# them needs the ``__main__`` guard (in a script of your own, put everything under it; the cells
# above run again in each worker when this file runs as a script).
from torchrl.envs import ParallelEnv


def make_parallel_env():
    return ParallelEnv(2, make_env)


if __name__ == "__main__":
    collector = Collector(
        make_parallel_env, policy, frames_per_batch=100, total_frames=200, auto_register_policy_transforms=False
    )
    for batch in collector:
        print(batch.batch_size, batch["lazy", "augmented"].shape)  # [2, 50]: 2 workers x 50 steps
    collector.shutdown()

# %%
# The next tutorial trains lazy-BPQL with the package's factories, which build exactly this
# pipeline.
