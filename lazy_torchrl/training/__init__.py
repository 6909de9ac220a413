"""Factories and the training loop shared by the recipes (``recipes/*.py``) and their tests.

* envs: :func:`make_delay`, :func:`make_action_delay`, :func:`make_env`, :func:`make_parallel_env`;
  :func:`calibrate_bound` (the one bound estimate of an ``agent_o_max=auto`` run);
* agents: :func:`make_sac_agent` (BPQL and plain SAC), :class:`Agent`; the SAC baselines
  :data:`SAC_VARIANTS` and :func:`make_sac_variant_agent`;
* data: :func:`make_replay_buffer` (:class:`DelayReplayBuffer`: valid frames, loss keys, checked
  finite, :class:`StoreCounts`), :func:`make_collector` (a TorchRL ``Collector`` writing into it,
  behind the :class:`WarmupPolicy` no-op mask);
* the loop: :class:`OffPolicyTrainer` with :class:`TrainerConfig`;
* playback (``recipes/evaluate.py``): :func:`load_policy`, :func:`make_eval_env`, :func:`run_episodes`;
* loggers: :func:`make_logger`, :func:`run_name`, :func:`log_hparams`;
* resume modes (``resume=false|true|auto``): :func:`finished_run`, :func:`resumes`;
* provenance (:mod:`lazy_torchrl.training.provenance`): what a run records of its CPU, device and package versions, per segment;
* from a recipe config: :func:`setup`, :func:`finished`, :func:`make_envs`, :func:`lazy_kwargs`, :func:`buffer_kwargs`,
  :func:`collector_kwargs`, :func:`sac_kwargs`, :func:`trainer_config`, :func:`make_run_logger`, :func:`run`.
"""

from .agents import Agent, make_sac_agent, resolve_device, store_action
from .calibrate import calibrate_bound
from .collect import make_collector
from .dcac import make_dcac_agent
from .delayed_sac import DelayedSACAgent, make_delayed_sac_agent
from .envs import (
    APPLIED_ACTION_KEY,
    DELAY_KINDS,
    PENDING_KEY,
    RETIMERS,
    TOTAL_PREFIX,
    action_delay_of,
    make_action_delay,
    make_delay,
    make_env,
    make_parallel_env,
    make_serial_env,
)
from .logging import LOGGER_BACKENDS, close_logger, hparams, log_hparams, make_logger, run_name
from .playback import Episodes, TrainedPolicy, load_policy, make_eval_env, run_episodes
from .policy import WarmupPolicy
from .recipe import (
    buffer_kwargs,
    collector_kwargs,
    finished,
    lazy_kwargs,
    learning_keys,
    make_envs,
    make_run_logger,
    run,
    sac_kwargs,
    setup,
    trainer_config,
)
from .replay import DelayReplayBuffer, StoreCounts, make_replay_buffer
from .resume import finished_run, resumes
from .sac_variants import SAC_VARIANTS, SACVariant, make_sac_variant_agent, sac_variant
from .trainer import EPISODE_KEY, OffPolicyTrainer, TrainerConfig, evaluate, write_learning_curve

__all__ = [
    "APPLIED_ACTION_KEY",
    "DELAY_KINDS",
    "EPISODE_KEY",
    "LOGGER_BACKENDS",
    "PENDING_KEY",
    "RETIMERS",
    "SAC_VARIANTS",
    "TOTAL_PREFIX",
    "Agent",
    "DelayReplayBuffer",
    "DelayedSACAgent",
    "Episodes",
    "OffPolicyTrainer",
    "SACVariant",
    "StoreCounts",
    "TrainedPolicy",
    "TrainerConfig",
    "WarmupPolicy",
    "action_delay_of",
    "buffer_kwargs",
    "calibrate_bound",
    "close_logger",
    "collector_kwargs",
    "evaluate",
    "finished",
    "finished_run",
    "hparams",
    "lazy_kwargs",
    "learning_keys",
    "load_policy",
    "log_hparams",
    "make_action_delay",
    "make_collector",
    "make_dcac_agent",
    "make_delay",
    "make_delayed_sac_agent",
    "make_env",
    "make_envs",
    "make_eval_env",
    "make_logger",
    "make_parallel_env",
    "make_replay_buffer",
    "make_run_logger",
    "make_sac_agent",
    "make_sac_variant_agent",
    "make_serial_env",
    "resolve_device",
    "resumes",
    "run",
    "run_episodes",
    "run_name",
    "sac_kwargs",
    "sac_variant",
    "setup",
    "store_action",
    "trainer_config",
    "write_learning_curve",
]
