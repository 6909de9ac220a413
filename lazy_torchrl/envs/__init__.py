"""Envs and env factories: small envs that make delay semantics visible, and the recipes' delayed envs.

* :class:`StepCountingEnv` (``counting``): observation = step index, to read delays off the data.
* :class:`BatchedCountingEnv` (``batched``): a batch of such counters with their own episode lengths,
  in torch ops on any device.
* ``factories``: :func:`make_delay` and :func:`make_action_delay` (delay models from config values),
  :func:`make_env` (one delayed env: ``GymEnv`` → ``RandomDelay`` → a re-timer of :data:`RETIMERS`),
  :func:`make_parallel_env` and :func:`make_serial_env` (workers of it); :func:`action_delay_of` and
  :func:`lazy_kwargs_of` read a run config's ``action_delay`` and ``lazy`` groups.
* ``calibrate``: :func:`calibrate_bound`, the one bound estimate of an ``agent_o_max=auto`` run.
* ``run_envs``: :func:`make_run_envs`, a training run's collection and evaluation envs.
"""

from .batched import BatchedCountingEnv
from .calibrate import calibrate_bound, with_calibrated_bound
from .counting import StepCountingEnv
from .factories import (
    ACTION_AGE_KEY,
    APPLIED_ACTION_KEY,
    DELAY_KINDS,
    PENDING_KEY,
    RETIMERS,
    TOTAL_PREFIX,
    action_delay_of,
    lazy_kwargs_of,
    make_action_delay,
    make_delay,
    make_env,
    make_parallel_env,
    make_serial_env,
)
from .run_envs import make_run_envs

__all__ = [
    "ACTION_AGE_KEY",
    "APPLIED_ACTION_KEY",
    "DELAY_KINDS",
    "PENDING_KEY",
    "RETIMERS",
    "TOTAL_PREFIX",
    "BatchedCountingEnv",
    "StepCountingEnv",
    "action_delay_of",
    "calibrate_bound",
    "lazy_kwargs_of",
    "make_action_delay",
    "make_delay",
    "make_env",
    "make_parallel_env",
    "make_run_envs",
    "make_serial_env",
    "with_calibrated_bound",
]
