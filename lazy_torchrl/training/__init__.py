"""Factories and the training loop shared by the recipes (``recipes/*.py``) and their tests.

* envs: :func:`make_delay`, :func:`make_env`, :func:`make_parallel_env`;
* agents: :func:`make_sac_agent` (BPQL and plain SAC), :class:`Agent`; the SAC baselines
  :data:`SAC_VARIANTS` and :func:`make_sac_variant_agent`;
* the loop: :class:`OffPolicyTrainer` with :class:`TrainerConfig`, :class:`WarmupPolicy`;
* loggers: :func:`make_logger`, :func:`run_name`, :func:`log_hparams`; what every recipe does around its agent: :func:`setup`,
  :func:`make_envs`, :func:`train`, :func:`trainer_config` (from a recipe config).
"""
from .agents import Agent, make_sac_agent
from .dcac import make_dcac_agent
from .delayed_sac import DelayedSACAgent, make_delayed_sac_agent
from .envs import DELAY_KINDS, RETIMERS, make_delay, make_env, make_parallel_env
from .logging import LOGGER_BACKENDS, close_logger, hparams, log_hparams, make_logger, run_name
from .policy import WarmupPolicy
from .recipe import make_envs, sac_kwargs, setup, train, trainer_config
from .sac_variants import SAC_VARIANTS, SACVariant, make_sac_variant_agent, sac_variant
from .trainer import EPISODE_KEY, OffPolicyTrainer, TrainerConfig, evaluate, write_learning_curve

__all__ = [
    "Agent",
    "DELAY_KINDS",
    "DelayedSACAgent",
    "EPISODE_KEY",
    "LOGGER_BACKENDS",
    "OffPolicyTrainer",
    "RETIMERS",
    "SACVariant",
    "SAC_VARIANTS",
    "TrainerConfig",
    "WarmupPolicy",
    "close_logger",
    "evaluate",
    "hparams",
    "log_hparams",
    "make_dcac_agent",
    "make_delay",
    "make_delayed_sac_agent",
    "make_env",
    "make_envs",
    "make_logger",
    "make_parallel_env",
    "make_sac_agent",
    "make_sac_variant_agent",
    "run_name",
    "sac_kwargs",
    "sac_variant",
    "setup",
    "train",
    "trainer_config",
    "write_learning_curve",
]

