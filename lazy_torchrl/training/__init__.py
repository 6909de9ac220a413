"""Factories and the training loop shared by the recipes (``recipes/*.py``) and their tests.

* envs: :func:`make_delay`, :func:`make_env`, :func:`make_parallel_env`;
* agents: :func:`make_sac_agent` (BPQL and the SAC variants), :class:`Agent`;
* the loop: :class:`OffPolicyTrainer` with :class:`TrainerConfig`, :class:`WarmupPolicy`;
* :func:`make_logger`, :func:`trainer_config` (from a recipe config).
"""
from .agents import Agent, make_sac_agent
from .envs import DELAY_KINDS, RETIMERS, make_delay, make_env, make_parallel_env
from .logging import LOGGER_BACKENDS, make_logger
from .policy import WarmupPolicy
from .trainer import OffPolicyTrainer, TrainerConfig, evaluate, write_learning_curve

__all__ = [
    "Agent",
    "DELAY_KINDS",
    "LOGGER_BACKENDS",
    "OffPolicyTrainer",
    "RETIMERS",
    "TrainerConfig",
    "WarmupPolicy",
    "evaluate",
    "make_delay",
    "make_env",
    "make_logger",
    "make_parallel_env",
    "make_sac_agent",
    "trainer_config",
    "write_learning_curve",
]


def trainer_config(cfg) -> TrainerConfig:
    """The :class:`TrainerConfig` of a recipe config (``collector``, ``optim``, ``eval``, ``checkpoint``, ``seed``)."""
    return TrainerConfig(
        total_frames=int(cfg.collector.total_frames),
        frames_per_batch=int(cfg.collector.frames_per_batch),
        init_random_frames=int(cfg.collector.init_random_frames),
        batch_size=int(cfg.optim.batch_size),
        utd_ratio=float(cfg.optim.utd_ratio),
        update_after=int(cfg.optim.update_after),
        buffer_size=int(cfg.optim.buffer_size),
        eval_every=int(cfg.eval.every),
        eval_episodes=int(cfg.eval.episodes),
        eval_max_steps=int(cfg.eval.max_steps),
        checkpoint_every=int(cfg.checkpoint.every),
        seed=int(cfg.seed),
    )
