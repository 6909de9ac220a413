"""The envs of a training run: the collection env of its workers and an evaluation env, built alike.

:func:`make_run_envs` builds both from one set of :func:`~lazy_torchrl.envs.make_env` arguments:
with ``delay["agent_o_max"] == "auto"`` the bound is estimated once, before training
(:func:`~lazy_torchrl.envs.with_calibrated_bound`), and every env of the run uses that estimate.
The collection env is a ``ParallelEnv`` of the workers (:func:`~lazy_torchrl.envs.make_parallel_env`;
one worker: the env itself) or, for a collector that builds and steps its envs in a process of its
own, a factory of them (:func:`~lazy_torchrl.envs.make_serial_env`).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

from .calibrate import with_calibrated_bound
from .factories import make_env, make_parallel_env, make_serial_env

__all__ = ["make_run_envs"]


def make_run_envs(
    env_name: str,
    env_kwargs: Mapping[str, Any] | None = None,
    delay: Mapping[str, Any] | None = None,
    retiming: str | None = "lazy",
    *,
    num_workers: int,
    seed: int,
    env_factory: bool = False,
    num_threads: int = 1,
    retiming_kwargs: Mapping[str, Any] | None = None,
    **kwargs,
):
    """The collection env (``num_workers`` workers) and an evaluation env, with the same delay models.

    Args:
        env_name (str): a Gymnasium id, e.g. ``"InvertedPendulum-v5"``.
        env_kwargs (mapping, optional): keyword arguments of ``gymnasium.make``.
        delay (mapping, optional): :func:`~lazy_torchrl.envs.make_env`'s ``delay`` (with
            ``agent_o_max: "auto"``, the bound is estimated once for every env); ``None``: the
            delay-free env.
        retiming (str, optional): :func:`~lazy_torchrl.envs.make_env`'s ``retiming``.

    Keyword Args:
        num_workers (int): the collection env's workers.
        seed (int): the run's seed, from which an estimated bound's calibration rollout is seeded.
        env_factory (bool): the collection env is a factory of the workers, stepped in turn
            (:func:`~lazy_torchrl.envs.make_serial_env`), which a collector's own process builds
            (``make_collector``'s ``overlap`` and ``async`` modes). Defaults to False: a
            ``ParallelEnv`` (:func:`~lazy_torchrl.envs.make_parallel_env`).
        num_threads (int): this process's torch thread count, which ``ParallelEnv`` keeps. Defaults to 1.
        retiming_kwargs (mapping, optional): more keyword arguments of the re-timer
            (:func:`~lazy_torchrl.envs.lazy_kwargs_of`), with the calibrated ``estimate`` added
            when the bound is estimated.
        kwargs: the other keywords of :func:`~lazy_torchrl.envs.make_env` (``with_reward``,
            ``action_delay``, ``sent_action_delay``, ``delayed_done``, ``informed``).

    Returns:
        ``(train_env, eval_env)``: each env draws its own delays.

    Examples:
        >>> from lazy_torchrl.envs import make_run_envs
        >>> delay = {"kind": "uniform", "o_max": 2}
        >>> train_env, eval_env = make_run_envs("InvertedPendulum-v5", {}, delay, num_workers=1, seed=0)
        >>> train_env.observation_spec["lazy", "augmented"].shape == eval_env.observation_spec["lazy", "augmented"].shape
        True
        >>> factory, _ = make_run_envs("InvertedPendulum-v5", {}, delay, num_workers=2, seed=0, env_factory=True)
        >>> factory().batch_size
        torch.Size([2])
    """
    # delay.agent_o_max=auto: one bound estimate, before training, for every env (calibrate.py)
    retiming_kwargs = with_calibrated_bound(delay, retiming_kwargs or {}, seed=seed)
    kwargs = dict(retiming_kwargs=retiming_kwargs, **kwargs)
    if env_factory:  # built in the collector's own process: its factory, the envs stepped in turn there
        train_env = partial(make_serial_env, num_workers, env_name, env_kwargs, delay, retiming, **kwargs)
    else:
        train_env = make_parallel_env(
            num_workers, env_name, env_kwargs, delay, retiming, num_threads=num_threads, **kwargs
        )
    eval_env = make_env(env_name, env_kwargs, delay, retiming, **kwargs)
    return train_env, eval_env
