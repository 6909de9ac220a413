"""``make_collector``: the TorchRL collector of a recipe, writing into its replay buffer.

The collector acts in the delayed env with the agent's policy behind a no-op mask
(:class:`~lazy_torchrl.training.WarmupPolicy`: zeros while the re-timed state is not valid,
Algorithm 1's no-op actions), with uniform random actions for the first ``init_random_frames``
collected frames (the collector's own warm-up; it counts the buffer's ``write_count``, the
collected frames, so a resumed run continues the warm-up where it stopped), and hands every
batch to the replay buffer (``Collector(replay_buffer=...)``).

Two modes, chosen by the trainer (``TrainerConfig.asynchronous``):

* synchronous (``asynchronous=False``): the learner iterates the collector; each batch is stored,
  then the learner updates. The policy is the learner's own module: every batch is collected with
  the newest weights. Bit-exact resume.
* asynchronous (``asynchronous=True``): ``collector.start()`` collects in a background thread
  while the learner updates; the collector acts with its *own copy* of the policy
  (``copy_policy=True``), whose weights the trainer refreshes every ``sync_every`` updates
  through ``collector.update_policy_weights_``. The env workers step while the learner computes.
"""
from __future__ import annotations

import copy

import torch

from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from .policy import WarmupPolicy

__all__ = ["make_collector"]


def make_collector(
    env: EnvBase,
    policy,
    replay_buffer,
    *,
    frames_per_batch: int,
    total_frames: int,
    init_random_frames: int = 0,
    valid_key=("lazy", "valid"),
    copy_policy: bool = False,
    device="cpu",
) -> Collector:
    """A ``Collector`` over ``env`` acting with ``policy`` (masked), extending ``replay_buffer``.

    Args:
        env (EnvBase): the (usually ``ParallelEnv``) delayed env.
        policy (TensorDictModuleBase): the agent's stochastic acting policy.
        replay_buffer: where every collected batch goes (a :class:`~lazy_torchrl.training.DelayReplayBuffer`).

    Keyword Args:
        frames_per_batch (int): frames per collection batch (all workers together).
        total_frames (int): frames to collect.
        init_random_frames (int): first collected frames acted with uniform random actions.
        valid_key (nested key or None): the re-timer's ``valid`` flag, under which actions are
            no-ops; ``None`` for an undelayed env.
        copy_policy (bool): act with a copy of ``policy`` (for a collector running beside the
            learner, refreshed by ``collector.update_policy_weights_``). Defaults to False: the
            learner's own module.
        device: where the policy runs (the agent's device); the envs and the collected batches
            stay on the CPU. Defaults to ``"cpu"``.

    Examples:
        >>> from lazy_torchrl.training import make_collector, make_env, make_replay_buffer, make_sac_agent
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
        >>> agent = make_sac_agent(env, hidden=(8,))
        >>> rb = make_replay_buffer(agent.buffer_keys, 1000, 4, env=env)
        >>> collector = make_collector(env, agent.policy, rb, frames_per_batch=20, total_frames=40, init_random_frames=20)
        >>> for _ in collector:
        ...     pass
        >>> rb.counts.frames, len(rb) == rb.counts.stored
        (40, True)
        >>> collector.shutdown()
    """
    for name, value in (("frames_per_batch", frames_per_batch), ("total_frames", total_frames)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {name}={value!r}")
    if isinstance(init_random_frames, bool) or not isinstance(init_random_frames, int) or init_random_frames < 0:
        raise ValueError(f"init_random_frames must be a non-negative int, got init_random_frames={init_random_frames!r}")
    for name, value in (("total_frames", total_frames), ("init_random_frames", init_random_frames)):
        if value % frames_per_batch:
            raise ValueError(
                f"{name}={value} must be a multiple of frames_per_batch={frames_per_batch} "
                "(budgets are exact, in whole collection batches)"
            )
    actor = copy.deepcopy(policy) if copy_policy else policy
    return Collector(
        env,
        WarmupPolicy(actor, env.action_spec, valid_key=valid_key),
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        init_random_frames=init_random_frames,
        replay_buffer=replay_buffer,
        auto_register_policy_transforms=False,  # the policy needs no extra env transforms
        **({} if torch.device(device).type == "cpu" else {"policy_device": device, "env_device": "cpu", "storing_device": "cpu"}),
    )
