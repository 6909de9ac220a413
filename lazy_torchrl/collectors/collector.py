"""``make_collector``: the TorchRL collector of a recipe, feeding its replay buffer.

The collector acts in the delayed env with the agent's policy behind a no-op mask
(:class:`~lazy_torchrl.modules.WarmupPolicy`: zeros while the re-timed state is not valid,
Algorithm 1's no-op actions), with uniform random actions for the first ``init_random_frames``
collected frames (the collector's own warm-up), and its batches go to the replay buffer. The mask
also checks the policy's input: a frame whose state holds a NaN or inf acts with the no-op and is
flagged (the replay buffer counts it) or, with ``on_nonfinite="error"``, stops the run before its
action is sent to the env.

Three modes, chosen by ``mode`` (the recipe key ``collector.mode``; ``asynchronous=True``, the
recipe key ``collector.async=true``, is ``mode="async"``). This function's default is the
synchronous mode, over an env built in this process, as TorchRL's ``Collector``; the recipes'
default is the overlap mode (their ``collector.mode: null``), for which they build the env as a
factory (:func:`~lazy_torchrl.envs.make_run_envs` with ``env_factory=True``) and pass ``mode="overlap"``
here and to :class:`~lazy_torchrl.trainers.TrainerConfig`:

* synchronous (this function's default): a ``Collector`` in the learner's process over the env
  (usually a ``ParallelEnv``), writing every batch into the buffer itself (``Collector(replay_buffer=...)``;
  its ``init_random_frames`` counts the buffer's ``write_count``, the collected frames, so a
  resumed run continues the warm-up where it stopped). The learner iterates it: collect a batch,
  then update. The policy is the learner's own module: every batch acts with the newest weights.
* asynchronous: a ``MultiAsyncCollector`` with one collector process of its own, which builds
  the env from ``env`` (a picklable env factory, e.g. ``functools.partial(make_serial_env, ...)``)
  and acts with its own copy of the policy. It collects the next batch while the learner
  stores the last one and makes the updates it owes, so env steps and policy calls run beside the
  updates (on another core, outside the learner's GIL); the trainer copies the learner's weights
  to it every ``sync_every`` updates (``collector.update_policy_weights_``), whenever the process
  takes them: not bit-exact.
* overlap (the recipes' default): an :class:`~lazy_torchrl.collectors.OverlapCollector`, a process
  of its own (built, like the asynchronous one, from an env factory) that collects batch ``k + 1``
  during the updates on batch ``k``, acting with the weights the learner had when batch ``k`` arrived: a policy one batch
  older than the synchronous mode's, always, so the run stays a function of its seed (bit-exact
  resume included).
"""

from __future__ import annotations

import copy

import torch
from torchrl.collectors import Collector, MultiAsyncCollector
from torchrl.envs import EnvBase

from ..modules.warmup import WarmupPolicy
from .overlap import OverlapCollector

__all__ = ["COLLECTOR_MODES", "make_collector"]

#: the collection modes (``make_collector(mode=...)``, ``TrainerConfig.mode``, the recipe key ``collector.mode``)
COLLECTOR_MODES = ("sync", "overlap", "async")


def collector_mode(mode: str | None, asynchronous: bool) -> str:
    """The mode that ``mode`` and the older flag ``asynchronous`` name together (``None``: from the flag).

    Examples:
        >>> from lazy_torchrl.collectors.collector import collector_mode
        >>> collector_mode(None, True), collector_mode("overlap", False)
        ('async', 'overlap')
        >>> collector_mode("overlap", True)
        Traceback (most recent call last):
        ...
        ValueError: asynchronous=True is mode='async', got mode='overlap' with it.
    """
    if not isinstance(asynchronous, bool):
        raise ValueError(f"asynchronous must be True or False, got asynchronous={asynchronous!r}.")
    if mode is None:
        return "async" if asynchronous else "sync"
    if mode not in COLLECTOR_MODES:
        raise ValueError(f"mode must be one of {COLLECTOR_MODES} or None, got mode={mode!r}.")
    if asynchronous and mode != "async":
        raise ValueError(f"asynchronous=True is mode='async', got mode={mode!r} with it.")
    return mode


def make_collector(
    env,
    policy,
    replay_buffer,
    *,
    frames_per_batch: int,
    total_frames: int,
    init_random_frames: int = 0,
    valid_key=("lazy", "valid"),
    asynchronous: bool = False,
    device="cpu",
    on_nonfinite: str | None = None,
    mode: str | None = None,
):
    """A TorchRL collector over ``env`` acting with ``policy`` (masked), feeding ``replay_buffer``.

    Args:
        env (EnvBase or callable): the delayed env (usually a ``ParallelEnv``); in the
            asynchronous and overlap modes a picklable factory of it, built in the collector's process.
        policy (TensorDictModuleBase): the agent's stochastic acting policy.
        replay_buffer: where every collected batch goes (a :class:`~lazy_torchrl.data.DelayReplayBuffer`):
            written by the collector itself in the synchronous mode, by the trainer otherwise.

    Keyword Args:
        frames_per_batch (int): frames per collection batch (all envs together).
        total_frames (int): frames to collect.
        init_random_frames (int): first collected frames acted with uniform random actions.
        valid_key (nested key or None): the re-timer's ``valid`` flag, under which actions are
            no-ops; ``None`` for an undelayed env.
        asynchronous (bool): ``mode="async"`` (the older flag). Defaults to False.
        mode (str, optional): ``"sync"``, ``"overlap"`` or ``"async"`` (see the module docstring);
            ``None`` (default): ``"async"`` with ``asynchronous=True``, else ``"sync"`` (the recipes
            pass ``"overlap"`` for their ``collector.mode: null``).
        device: where the policy runs in the synchronous mode (the agent's device); the envs and
            the collected batches stay on the CPU, and an asynchronous collector acts on the CPU.
            Defaults to ``"cpu"``.
        on_nonfinite (str, optional): what the acting policy does on a frame whose state holds a NaN
            or inf (:class:`~lazy_torchrl.modules.WarmupPolicy`): ``"error"`` raises before the
            action is sent (asynchronous: the collector's process acts with the no-op and flags the
            frame, and the replay buffer raises when it is stored), ``"skip"`` acts with the no-op
            and flags the frame, ``"ignore"`` does not check. Defaults to the replay buffer's
            ``on_nonfinite`` (``"error"`` if it has none).

    Examples:
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import make_collector
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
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
        raise ValueError(
            f"init_random_frames must be a non-negative int, got init_random_frames={init_random_frames!r}"
        )
    for name, value in (("total_frames", total_frames), ("init_random_frames", init_random_frames)):
        if value % frames_per_batch:
            raise ValueError(
                f"{name}={value} must be a multiple of frames_per_batch={frames_per_batch} "
                "(budgets are exact, in whole collection batches)"
            )
    if on_nonfinite is None:
        on_nonfinite = getattr(replay_buffer, "on_nonfinite", "error")
    mode = collector_mode(mode, asynchronous)
    if mode == "overlap":
        return OverlapCollector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            init_random_frames=init_random_frames,
            valid_key=valid_key,
            on_nonfinite=on_nonfinite,
        )
    if mode == "async":
        if isinstance(env, EnvBase) or not callable(env):
            raise TypeError(
                "asynchronous=True builds the env in the collector's own process: pass a picklable env factory "
                f"(e.g. functools.partial(make_serial_env, ...)), got env={type(env).__name__}"
            )
        actor = copy.deepcopy(policy).to("cpu")  # the collector process's own copy
        # no action spec: the mask needs none, and the random warm-up is the collector's own. An
        # error in that process would end it with no message for the learner: it acts with the
        # no-op and flags the frame, and the replay buffer raises when the batch is stored
        acting = "skip" if on_nonfinite == "error" else on_nonfinite
        return MultiAsyncCollector(
            [env],
            WarmupPolicy(actor, None, valid_key=valid_key, on_nonfinite=acting),
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            init_random_frames=init_random_frames,
        )
    return Collector(
        env,
        WarmupPolicy(policy, env.action_spec, valid_key=valid_key, on_nonfinite=on_nonfinite),
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        init_random_frames=init_random_frames,
        replay_buffer=replay_buffer,
        auto_register_policy_transforms=False,  # the policy needs no extra env transforms
        **(
            {}
            if torch.device(device).type == "cpu"
            else {"policy_device": device, "env_device": "cpu", "storing_device": "cpu"}
        ),
    )
