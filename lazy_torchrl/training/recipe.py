"""What every recipe does around its agent: set up, build the envs, train, report.

A recipe (``recipes/*.py``) reads top to bottom: :func:`setup` (threads, seed, the resolved
config), :func:`make_envs` (parallel collection envs and an evaluation env with the same delay
model, seen through one re-timer or none), its own agent factory, then :func:`train` (the shared
:class:`~lazy_torchrl.training.OffPolicyTrainer`, with the recipe config's ``collector``,
``optim``, ``eval``, ``logger`` and ``checkpoint`` keys). The agent is any object with
``policy``, ``buffer_keys``, ``step(batch)``, ``state_dict()`` and ``load_state_dict()``, and
optionally ``sampler``, ``slice_len`` and ``prepare`` (see :class:`~lazy_torchrl.training.Agent`).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from ..objectives._modules import alpha_init_or_default, check_on_nonfinite
from .envs import make_env, make_parallel_env
from .logging import close_logger, log_hparams, make_logger, run_name
from .trainer import OffPolicyTrainer, TrainerConfig

if TYPE_CHECKING:  # hydra/omegaconf come with the ``recipes`` extra
    from omegaconf import DictConfig

__all__ = ["make_envs", "sac_kwargs", "setup", "train", "trainer_config"]


def _resolved(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def trainer_config(cfg) -> TrainerConfig:
    """The :class:`TrainerConfig` of a recipe config (``collector``, ``optim``, ``eval``, ``checkpoint``, ``seed``).

    ``optim.on_nonfinite`` (``"error"`` when absent) sets what the trainer does with a NaN or inf
    frame; :func:`sac_kwargs` passes the same setting to the updater.
    """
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
        on_nonfinite=_on_nonfinite(cfg),
    )


def _on_nonfinite(cfg) -> str:
    """``optim.on_nonfinite``, ``"error"`` if the config has none; checked where it is used."""
    return cfg.optim.get("on_nonfinite", "error")


def sac_kwargs(cfg) -> dict:
    """The SAC settings of a recipe config (``network``, ``loss``, ``optim``, ``compile``), as keyword
    arguments of :func:`~lazy_torchrl.training.make_sac_agent` and the agent factories built on it
    (``make_dcac_agent`` and ``make_delayed_sac_agent`` take the same keywords).

    ``loss.alpha_init: null`` (common.yaml's default) is resolved here: a tuned temperature starts
    from 1.0 (the official BPQL code), a fixed one (``loss.fixed_alpha=true``) is 0.2 (the paper's
    Table 10); a number set explicitly is kept either way.

    Args:
        cfg (DictConfig): the recipe config (``network.hidden``, ``loss.alpha_init``,
            ``loss.fixed_alpha``, ``loss.target_entropy``, ``optim.gamma``, ``optim.lr``,
            ``optim.target_eps``, ``optim.on_nonfinite`` (``"error"`` when absent), ``compile``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from lazy_torchrl.training import sac_kwargs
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
    )


def setup(cfg: DictConfig) -> dict:
    """Set the learner's torch threads and seed; return the resolved config as a plain dict."""
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(int(cfg.seed))  # network initialisation and the in-process eval env's delays
    return _resolved(cfg)


def make_envs(cfg: DictConfig, retiming: str | None = "lazy", *, with_reward: bool = False):
    """The collection env (``cfg.collector.num_workers`` workers) and an evaluation env.

    Args:
        cfg (DictConfig): the recipe config (``env``, ``delay``, ``collector``, ``threads``).
        retiming (str or None): ``"lazy"``, ``"ordered"`` or ``"unordered"``: which re-timed
            stream the agent sees; ``None`` builds the delay-free env (no delay transforms, the
            config's ``delay`` unused).

    Keyword Args:
        with_reward (bool): the re-timer also writes the reward and terminated flag of the used state.

    Returns:
        ``(train_env, eval_env)``: both with the same delay model (each draws its own delays).
    """
    run_config = _resolved(cfg)
    delay = None if retiming is None else run_config["delay"]
    env_kwargs = run_config["env"]["kwargs"]
    train_env = make_parallel_env(
        int(cfg.collector.num_workers), cfg.env.name, env_kwargs, delay, retiming, num_threads=int(cfg.threads),
        with_reward=with_reward,
    )
    eval_env = make_env(cfg.env.name, env_kwargs, delay, retiming, with_reward=with_reward)
    return train_env, eval_env


def train(cfg: DictConfig, run_config: dict, agent, train_env, eval_env, *, valid_key, title: str) -> dict:
    """Train ``agent`` with the shared :class:`OffPolicyTrainer`; print and return the summary.

    Args:
        cfg (DictConfig): the recipe config.
        run_config (dict): the resolved config (:func:`setup`), written into ``summary.json``.
        agent: the algorithm (``policy``, ``buffer_keys``, ``step``, ``state_dict``,
            ``load_state_dict``, optionally ``sampler``, ``slice_len`` and ``prepare``).
        train_env, eval_env: from :func:`make_envs`.

    Keyword Args:
        valid_key (nested key or None): frames where it is False act with no-ops and are not stored.
        title (str): the learning curve's title.

    The logger is ``cfg.logger.backend``'s (:func:`~lazy_torchrl.training.make_logger`), its run
    named ``cfg.logger.exp_name`` or, when that is null, :func:`~lazy_torchrl.training.run_name`'s
    ``<cfg.algorithm>_<task>_<delay kind><o_max>_s<seed>`` (``nodelay`` when ``valid_key`` is
    ``None``: an undelayed env). The name is written into ``run_config`` (so into
    ``summary.json``), and the resolved config is logged as the run's hyperparameters.
    """
    exp_name = cfg.logger.get("exp_name")
    if exp_name is None:
        if cfg.get("algorithm") is None:
            raise ValueError("the recipe config needs an `algorithm` key to name the run (or set logger.exp_name)")
        delay = None if valid_key is None else run_config["delay"]
        exp_name = run_name(cfg.algorithm, cfg.env.name, delay, cfg.seed)
    run_config.setdefault("logger", {})["exp_name"] = exp_name
    config = trainer_config(cfg)  # checked before a logger (a W&B or MLflow run) is opened
    logger = make_logger(cfg.logger.backend, cfg.logger.dir, exp_name, project=cfg.logger.project)
    try:
        log_hparams(logger, run_config)
        trainer = OffPolicyTrainer(
            config,
            train_env,
            eval_env,
            agent.policy,
            agent,
            agent.buffer_keys,
            cfg.logger.dir,
            valid_key=valid_key,
            logger=logger,
            sampler=getattr(agent, "sampler", None),
            slice_len=getattr(agent, "slice_len", 1),
            run_config=run_config,
            title=title,
            progress=bool(cfg.progress),
        )
        summary = trainer.train(resume=bool(cfg.resume))
    finally:
        eval_env.close()
        close_logger(logger)
    print(
        f"final evaluation return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f} "
        f"after {summary['frames']} frames, {summary['updates']} updates, {summary['wall_time_s']:.0f} s "
        f"-> {cfg.logger.dir}"
    )
    return summary
