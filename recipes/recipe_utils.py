"""What every recipe shares around its own parts: config to factory keywords, setup, the run.

A recipe (``recipes/*.py``) reads top to bottom, as TorchRL's ``sota-implementations`` do:
:func:`setup` (threads, seed, the resolved config); :func:`finished` (a finished run asked to
resume: its summary, and nothing built); :func:`make_envs` (parallel collection envs
and an evaluation env with the same delay model, seen through one re-timer or none); its agent
factory (networks, loss, updater); the replay buffer
(:func:`~lazy_torchrl.data.make_replay_buffer` with :func:`buffer_kwargs`); the collector
(:func:`~lazy_torchrl.collectors.make_collector` with :func:`collector_kwargs`); the logger
(:func:`make_run_logger`); the :class:`~lazy_torchrl.trainers.OffPolicyTrainer` with
:func:`trainer_config`; then :func:`run`. The ``*_kwargs`` helpers turn the recipe config's
``collector``, ``optim``, ``network``, ``loss`` keys into the factories' keywords, so that a
recipe's factory calls are one line each and what differs between recipes stands out.
"""

from __future__ import annotations

import multiprocessing
from functools import partial
from typing import TYPE_CHECKING

import torch

from lazy_torchrl.agents import resolve_device
from lazy_torchrl.envs import (
    APPLIED_ACTION_KEY,
    TOTAL_PREFIX,
    action_delay_of,
    lazy_kwargs_of,
    make_env,
    make_parallel_env,
    make_serial_env,
    with_calibrated_bound,
)
from lazy_torchrl.objectives import alpha_init_or_default, check_on_nonfinite
from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig, close_logger, log_hparams, make_logger, run_name
from lazy_torchrl.trainers.resume import finished_run, resume_mode, resumes

if TYPE_CHECKING:  # hydra/omegaconf come with the ``recipes`` extra
    from omegaconf import DictConfig

__all__ = [
    "buffer_kwargs",
    "collector_kwargs",
    "finished",
    "lazy_kwargs",
    "learning_keys",
    "make_envs",
    "make_run_logger",
    "run",
    "sac_kwargs",
    "setup",
    "trainer_config",
]


def _resolved(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def trainer_config(cfg) -> TrainerConfig:
    """The :class:`TrainerConfig` of a recipe config (``collector``, ``optim``, ``eval``, ``checkpoint``, ``seed``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import trainer_config
        >>> cfg = OmegaConf.load("recipes/config/common.yaml")
        >>> trainer_config(OmegaConf.merge(cfg, {"collector": {"async": True}})).asynchronous
        True
    """
    return TrainerConfig(
        total_frames=int(cfg.collector.total_frames),
        frames_per_batch=int(cfg.collector.frames_per_batch),
        utd_ratio=float(cfg.optim.utd_ratio),
        update_after=int(cfg.optim.update_after),
        eval_every=int(cfg.eval.every),
        eval_episodes=int(cfg.eval.episodes),
        eval_max_steps=int(cfg.eval.max_steps),
        checkpoint_every=int(cfg.checkpoint.every),
        keep_policies=_flag(cfg, "checkpoint", "keep_policies"),
        seed=int(cfg.seed),
        asynchronous=_asynchronous(cfg),
        sync_every=int(cfg.collector.get("sync_every", 50)),
        device=str(cfg.get("device", "cpu")),
    )


def _flag(cfg, section: str, key: str) -> bool:
    """``cfg.<section>.<key>`` (False if absent), a ``ValueError`` naming the dotted key unless a bool."""
    value = cfg[section].get(key, False)
    if not isinstance(value, bool):
        raise ValueError(f"{section}.{key} must be true or false, got {section}.{key}={value!r}")
    return value


def _asynchronous(cfg) -> bool:
    return _flag(cfg, "collector", "async")


def buffer_kwargs(cfg) -> dict:
    """The replay buffer's settings of a recipe config, as keywords of
    :func:`~lazy_torchrl.data.make_replay_buffer`: ``capacity`` (``optim.buffer_size``),
    ``batch_size`` (``optim.batch_size``), ``on_nonfinite`` (``optim.on_nonfinite``, ``"error"``
    when absent), ``storage`` (``optim.buffer_storage``, ``"history"`` when absent).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import buffer_kwargs
        >>> buffer_kwargs(OmegaConf.load("recipes/config/common.yaml"))
        {'capacity': 1000000, 'batch_size': 256, 'on_nonfinite': 'error', 'storage': 'history'}
    """
    return dict(
        capacity=int(cfg.optim.buffer_size),
        batch_size=int(cfg.optim.batch_size),
        on_nonfinite=check_on_nonfinite(_on_nonfinite(cfg), "optim.on_nonfinite"),
        storage=_storage(cfg),
    )


def _storage(cfg) -> str:
    value = cfg.optim.get("buffer_storage", "history")
    if value not in ("history", "tensor"):
        raise ValueError(f"optim.buffer_storage must be history or tensor, got optim.buffer_storage={value!r}")
    return value


def collector_kwargs(cfg) -> dict:
    """The collector's settings of a recipe config, as keywords of
    :func:`~lazy_torchrl.collectors.make_collector`: ``frames_per_batch``, ``total_frames``,
    ``init_random_frames`` (``collector.*``), ``asynchronous`` (``collector.async``: a collector
    process beside the learner) and ``device``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import collector_kwargs
        >>> collector_kwargs(OmegaConf.load("recipes/config/common.yaml"))["init_random_frames"]
        5000
    """
    return dict(
        frames_per_batch=int(cfg.collector.frames_per_batch),
        total_frames=int(cfg.collector.total_frames),
        init_random_frames=int(cfg.collector.init_random_frames),
        asynchronous=_asynchronous(cfg),
        device=str(cfg.get("device", "cpu")),
    )


def _on_nonfinite(cfg) -> str:
    """``optim.on_nonfinite``, ``"error"`` if the config has none; checked where it is used."""
    return cfg.optim.get("on_nonfinite", "error")


def sac_kwargs(cfg) -> dict:
    """The SAC settings of a recipe config (``network``, ``loss``, ``optim``, ``compile``), as keyword
    arguments of :func:`~lazy_torchrl.agents.make_sac_agent` and the agent factories built on it
    (``make_dcac_agent`` and ``make_delayed_sac_agent`` take the same keywords).

    ``loss.alpha_init: null`` (common.yaml's default) is resolved here: a tuned temperature starts
    from 1.0 (the official BPQL code), a fixed one (``loss.fixed_alpha=true``) is 0.2 (the paper's
    Table 10); a number set explicitly is kept either way.

    Args:
        cfg (DictConfig): the recipe config (``network.hidden``, ``loss.alpha_init``,
            ``loss.fixed_alpha``, ``loss.target_entropy``, ``optim.gamma``, ``optim.lr``,
            ``optim.target_eps``, ``optim.on_nonfinite`` (``"error"`` when absent), ``compile``,
            ``device`` (``"cpu"`` when absent)).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import sac_kwargs
        >>> cfg = OmegaConf.create({"network": {"hidden": [8]}, "compile": False,
        ...     "loss": {"alpha_init": None, "fixed_alpha": True, "target_entropy": "auto"},
        ...     "optim": {"gamma": 0.99, "lr": 3e-4, "target_eps": 0.995}})
        >>> sac_kwargs(cfg)["alpha_init"], sac_kwargs(OmegaConf.merge(cfg, {"loss": {"fixed_alpha": False}}))["alpha_init"]
        (0.2, 1.0)
        >>> sac_kwargs(cfg)["on_nonfinite"]
        'error'
    """
    fixed_alpha = cfg.loss.fixed_alpha
    if not isinstance(fixed_alpha, bool):
        raise ValueError(f"loss.fixed_alpha must be true or false, got loss.fixed_alpha={fixed_alpha!r}")
    try:
        alpha_init = alpha_init_or_default(cfg.loss.alpha_init, fixed_alpha)  # 1.0 tuned, 0.2 fixed unless set
    except ValueError:
        raise ValueError(
            f"loss.alpha_init must be a finite number > 0 or null, got loss.alpha_init={cfg.loss.alpha_init!r}"
        ) from None
    return dict(
        hidden=list(cfg.network.hidden),
        alpha_init=alpha_init,
        fixed_alpha=fixed_alpha,
        target_entropy=cfg.loss.target_entropy,
        gamma=float(cfg.optim.gamma),
        lr=float(cfg.optim.lr),
        target_eps=float(cfg.optim.target_eps),
        compile=bool(cfg.compile),
        on_nonfinite=check_on_nonfinite(_on_nonfinite(cfg), "optim.on_nonfinite"),
        device=str(cfg.get("device", "cpu")),
    )


def setup(cfg: DictConfig) -> dict:
    """Check ``cfg.device`` and ``cfg.resume``, set the learner's torch threads and seed; return the
    resolved config as a plain dict.

    In a process whose default start method is none of Python's (a joblib launcher's worker:
    ``"loky"``), it becomes ``"spawn"``: the workers a run spawns (``ParallelEnv``, the async
    collector) read it when they start, and would not know ``"loky"``.
    """
    resolve_device(cfg.get("device", "cpu"))  # before any env is built
    resume_mode(cfg.resume)
    if multiprocessing.get_start_method(allow_none=True) not in (None, *multiprocessing.get_all_start_methods()):
        multiprocessing.set_start_method("spawn", force=True)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(int(cfg.seed))  # network initialisation and the in-process eval env's delays
    return _resolved(cfg)


def finished(cfg: DictConfig, run_config: dict) -> dict | None:
    """With ``resume=true`` or ``resume=auto``: the summary of the finished run already in
    ``cfg.logger.dir``, read before anything is built (:func:`~lazy_torchrl.trainers.resume.finished_run`);
    ``None`` when there is a run to do. A recipe returns it at once: a sweep relaunched over its
    run folders skips the finished ones in a moment.

    Raises:
        ValueError: the folder holds a finished run of another config.
    """
    return finished_run(cfg.logger.dir, run_config, resume=cfg.resume)


def lazy_kwargs(cfg) -> dict:
    """The ``LazyRetiming`` settings of a recipe config (its ``lazy`` group), as keyword arguments.

    ``lazy.on_missing`` and, when the bound is estimated (``delay.agent_o_max: auto``), ``o_cap``,
    ``warmup``, ``quantile`` and ``margin``: :func:`~lazy_torchrl.envs.lazy_kwargs_of` of the config.
    A config without a ``lazy`` group gives ``{}`` (the defaults).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import lazy_kwargs
        >>> cfg = OmegaConf.load("recipes/config/lazy_bpql.yaml")
        >>> lazy_kwargs(cfg)
        {}
        >>> lazy_kwargs(OmegaConf.merge(cfg, {"delay": {"agent_o_max": "auto"}, "lazy": {"o_cap": 30, "on_missing": "hold"}}))
        {'on_missing': 'hold', 'o_cap': 30, 'warmup': 1000, 'quantile': 0.99, 'margin': 1}
    """
    return lazy_kwargs_of(cfg)


def make_envs(
    cfg: DictConfig,
    retiming: str | None = "lazy",
    *,
    with_reward: bool = False,
    retiming_kwargs=None,
    action_delays: bool = False,
):
    """The collection env (``cfg.collector.num_workers`` workers) and an evaluation env.

    The collection env is a ``ParallelEnv`` of the workers (one worker: the env itself); with
    ``collector.async=true`` it is a factory of them (:func:`make_serial_env`), which the
    collector's own process builds and steps.

    Args:
        cfg (DictConfig): the recipe config (``env``, ``delay``, ``action_delay``, ``collector``, ``threads``).
        retiming (str or None): ``"lazy"``, ``"ordered"`` or ``"unordered"``: which re-timed
            stream the agent sees; ``None`` builds the delay-free env (no delay transforms, the
            config's ``delay`` unused).

    Keyword Args:
        with_reward (bool): the re-timer also writes the reward and terminated flag of the used state.
        retiming_kwargs (mapping, optional): more keyword arguments of the re-timer (the lazy
            recipe's :func:`lazy_kwargs`).
        action_delays (bool): whether the recipe supports ``action_delay`` (lazy-BPQL does); a
            config with ``action_delay.kind`` other than ``none`` is otherwise a ``ValueError``.

    Returns:
        ``(train_env, eval_env)``: both with the same delay models (each draws its own delays).
    """
    run_config = _resolved(cfg)
    delay = None if retiming is None else run_config["delay"]
    action_delay = action_delay_of(run_config)
    if action_delay is not None and not action_delays:
        raise ValueError(
            f"action_delay.kind={action_delay['kind']!r}: action delays are supported by recipes/lazy_bpql.py only "
            "(set action_delay.kind=none)"
        )
    env_kwargs = run_config["env"]["kwargs"]
    workers = int(cfg.collector.num_workers)
    # delay.agent_o_max=auto: one bound estimate, before training, for every env (calibrate.py)
    retiming_kwargs = with_calibrated_bound(delay, retiming_kwargs or {}, seed=int(cfg.seed))
    extra = dict(with_reward=with_reward, retiming_kwargs=retiming_kwargs, action_delay=action_delay)
    if _asynchronous(cfg):  # built in the collector's own process: its factory, the envs stepped in turn there
        train_env = partial(make_serial_env, workers, cfg.env.name, env_kwargs, delay, retiming, **extra)
    else:
        train_env = make_parallel_env(
            workers, cfg.env.name, env_kwargs, delay, retiming, num_threads=int(cfg.threads), **extra
        )
    eval_env = make_env(cfg.env.name, env_kwargs, delay, retiming, **extra)
    return train_env, eval_env


def learning_keys(cfg) -> dict:
    """Where lazy-BPQL's loss reads the actor's input, its ``valid`` flag and the critic's action.

    Without action delays: the lazy stream and the sent action (``("lazy", "augmented")``,
    ``("lazy", "valid")``, ``"action"``). Under action delays (``action_delay.kind`` not ``none``):
    the stream of the constant total delay ``o_max + a_max`` and the applied action
    (``("total", "augmented")``, ``("total", "valid")``, ``("actuator", "action")``), which pair
    every action with the state it is applied at (``docs/action_delays.md``); the agent still acts
    on ``("lazy", ...)``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import learning_keys
        >>> learning_keys(OmegaConf.create({"action_delay": {"kind": "uniform", "a_max": 3}}))["augmented"]
        ('total', 'augmented')
    """
    node = cfg.get("action_delay")
    delayed = node is not None and action_delay_of({"action_delay": _resolved(node)}) is not None
    prefix, action = (TOTAL_PREFIX, APPLIED_ACTION_KEY) if delayed else ("lazy", "action")
    return {"augmented": (prefix, "augmented"), "valid": (prefix, "valid"), "action": action}


def make_run_logger(cfg: DictConfig, run_config: dict, *, delayed: bool = True):
    """The run's logger (``cfg.logger.backend``, :func:`~lazy_torchrl.trainers.make_logger`), its
    hyperparameters logged.

    The run is named ``cfg.logger.exp_name`` or, when that is null,
    :func:`~lazy_torchrl.trainers.run_name`'s ``<cfg.algorithm>_<task>_<delay kind><o_max>_s<seed>``
    (``nodelay`` when ``delayed`` is False: an undelayed env). The name is written into
    ``run_config`` (so into ``summary.json``) before the resolved config is logged as the run's
    hyperparameters. Close it with :func:`run` (or :func:`~lazy_torchrl.trainers.close_logger`).
    """
    exp_name = cfg.logger.get("exp_name")
    if exp_name is None:
        if cfg.get("algorithm") is None:
            raise ValueError("the recipe config needs an `algorithm` key to name the run (or set logger.exp_name)")
        exp_name = run_name(
            cfg.algorithm,
            cfg.env.name,
            run_config["delay"] if delayed else None,
            cfg.seed,
            action_delay=action_delay_of(run_config),
        )
    run_config.setdefault("logger", {})["exp_name"] = exp_name
    trainer_config(cfg)  # checked before a logger (a W&B or MLflow run) is opened
    logger = make_logger(cfg.logger.backend, cfg.logger.dir, exp_name, project=cfg.logger.project)
    try:
        log_hparams(logger, run_config)
    except BaseException:
        close_logger(logger)
        raise
    return logger


def run(trainer: OffPolicyTrainer, cfg: DictConfig) -> dict:
    """Train, resuming as ``cfg.resume`` says (``auto``: when the run folder holds a complete
    checkpoint, see :func:`~lazy_torchrl.trainers.resume.resumes`); then close the eval env and the
    logger, print the summary, return it."""
    try:
        summary = trainer.train(resume=resumes(cfg.resume, trainer.run_dir))
    finally:
        trainer.eval_env.close()
        close_logger(trainer.logger)
    print(
        f"final evaluation return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f} "
        f"after {summary['frames']} frames, {summary['updates']} updates, {summary['wall_time_s']:.0f} s "
        f"-> {cfg.logger.dir}"
    )
    return summary
