"""Factories and the training loop shared by the recipes (``recipes/*.py``) and their tests.

* envs: :func:`make_delay`, :func:`make_env`, :func:`make_parallel_env`;
* agents: :func:`make_sac_agent` (BPQL and the SAC variants), :class:`Agent`;
* the loop: :class:`OffPolicyTrainer` with :class:`TrainerConfig`, :class:`WarmupPolicy`;
* :func:`make_logger`; what every recipe does around its agent: :func:`setup`,
  :func:`make_envs`, :func:`train`, :func:`trainer_config` (from a recipe config).
"""
from .agents import Agent, make_sac_agent
from .envs import DELAY_KINDS, RETIMERS, make_delay, make_env, make_parallel_env
from .logging import LOGGER_BACKENDS, make_logger
from .policy import WarmupPolicy
from .recipe import make_envs, setup, train, trainer_config
from .trainer import EPISODE_KEY, OffPolicyTrainer, TrainerConfig, evaluate, write_learning_curve

__all__ = [
    "Agent",
    "DELAY_KINDS",
    "EPISODE_KEY",
    "LOGGER_BACKENDS",
    "OffPolicyTrainer",
    "RETIMERS",
    "TrainerConfig",
    "WarmupPolicy",
    "evaluate",
    "make_delay",
    "make_env",
    "make_envs",
    "make_logger",
    "make_parallel_env",
    "make_sac_agent",
    "setup",
    "train",
    "trainer_config",
    "write_learning_curve",
]

