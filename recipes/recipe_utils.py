"""The one module that reads a Hydra config: a recipe config turned into the library's plain keyword values.

A recipe (``recipes/*.py``) reads top to bottom, as TorchRL's ``sota-implementations`` do:
:func:`setup` (the config checked, the process's threads and seed, the resolved config with the
collection mode it resolved); :func:`finished` (a finished run asked to resume: its summary, and
nothing built); :func:`make_envs` (:func:`~lazy_torchrl.envs.make_run_envs`: the collection and
evaluation envs of the algorithm's stream); its agent (:meth:`AgentSpec.build
<lazy_torchrl.agents.AgentSpec.build>` with :func:`sac_kwargs`); the replay buffer
(:func:`~lazy_torchrl.data.make_replay_buffer` with :func:`buffer_kwargs`); the collector
(:func:`~lazy_torchrl.collectors.make_collector` with :func:`collector_kwargs`); the
:class:`~lazy_torchrl.trainers.OffPolicyTrainer` (:func:`make_trainer`: :func:`trainer_config`,
:func:`learner_precision`, :func:`learner_threads`, :func:`make_run_logger`); then :func:`run`. With
``seeds`` a list, :func:`run_seeds` builds that pipeline once per seed (:func:`seed_config`, its folder
:func:`seed_run_dir`) and trains them in one process (:class:`~lazy_torchrl.trainers.MultiSeedTrainer`). Each
helper translates config keys into the library's keywords, and names a bad value by its dotted key
(``delay.o_max``); what it computes is the library's. The keys' types are checked when Hydra
composes the config (the schema, ``config_schema``, imported here so that a recipe has it
registered). Nothing in :mod:`lazy_torchrl` reads a Hydra config.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import config_schema  # noqa: F401  (registers the schema that the recipe configs list first)
from lazy_torchrl.agents import AgentSpec, resolve_device
from lazy_torchrl.collectors.collector import collector_mode
from lazy_torchrl.envs import (
    APPLIED_ACTION_KEY,
    TOTAL_PREFIX,
    action_delay_of,
    lazy_kwargs_of,
    make_action_delay,
    make_delay,
    make_run_envs,
)
from lazy_torchrl.objectives import (
    PRECISIONS,
    PrecisionChoice,
    alpha_init_or_default,
    check_on_nonfinite,
)
from lazy_torchrl.trainers import (
    OffPolicyTrainer,
    ThreadsChoice,
    TrainerConfig,
    choose_threads,
    make_logger,
    prepare_process,
    resumes,
    run_name,
    set_learner_precision,
    train_and_close,
    train_seeds,
)
from lazy_torchrl.trainers.resume import finished_summary, resume_mode

if TYPE_CHECKING:
    from omegaconf import DictConfig

__all__ = [
    "buffer_kwargs",
    "collector_kwargs",
    "finished",
    "lazy_kwargs",
    "learner_precision",
    "learner_threads",
    "learning_keys",
    "make_envs",
    "make_run_logger",
    "make_trainer",
    "run",
    "run_seeds",
    "sac_kwargs",
    "seed_config",
    "seed_run_dir",
    "seeds_of",
    "setup",
    "trainer_config",
]


# A library call's error names its keyword (``o_max``, ``total_frames``); a config's value is named by
# its dotted key: keyword -> key, for the calls a config's section reaches.
_DELAY_KEYS = {
    "kind": "delay.kind",
    "o_max": "delay.o_max",
    "o": "delay.o_max",  # ConstantDelay's
    "o_min": "delay.o_min",
    "probs": "delay.probs",
    "p": "delay.p",
    "sequence": "delay.sequence",
    "transition": "delay.transition",
}
_ACTION_DELAY_KEYS = {
    **{k: v.replace("delay.", "action_delay.") for k, v in _DELAY_KEYS.items()},
    "o_max": "action_delay.a_max",  # make_action_delay hands a_max and a_min on as o_max and o_min
    "o": "action_delay.a_max",
    "a_max": "action_delay.a_max",
    "o_min": "action_delay.a_min",
    "a_min": "action_delay.a_min",
}
_TRAINER_KEYS = {
    "total_frames": "collector.total_frames",
    "frames_per_batch": "collector.frames_per_batch",
    "utd_ratio": "optim.utd_ratio",
    "update_after": "optim.update_after",
    "eval_every": "eval.every",
    "eval_episodes": "eval.episodes",
    "eval_max_steps": "eval.max_steps",
    "checkpoint_every": "checkpoint.every",
    "keep_policies": "checkpoint.keep_policies",
    "asynchronous": "collector.async",
    "sync_every": "collector.sync_every",
    "mode": "collector.mode",
}


@contextlib.contextmanager
def _named_by_keys(keys: Mapping[str, str]):
    """Re-raise a ``ValueError`` or ``TypeError`` of the calls inside with the config's dotted keys
    (``keys``: keyword -> key) in place of the keywords its message names (``o_max=-1``,
    ``o_max must``), the original error chained."""
    try:
        yield
    except (ValueError, TypeError) as e:
        message = str(e)
        for name in sorted(keys, key=len, reverse=True):  # o_max before o
            pattern = rf"(?<![\w.])(?<!'s ){re.escape(name)}(?==|\s+(?:must|is|has|disagrees)\b)"
            message = re.sub(pattern, keys[name], message)
        if type(e) not in (ValueError, TypeError) or message == str(e):
            raise
        raise type(e)(message) from e


def _check_delays(delay: Mapping | None, action_delay: Mapping | None) -> None:
    """Build the delay models of the config once (small objects), so that a bad value stops the run
    before any env is built, named by its key (``delay.o_max``, ``action_delay.a_max``)."""
    if delay is not None:
        with _named_by_keys(_DELAY_KEYS):
            make_delay(**{k: v for k, v in delay.items() if k != "agent_o_max"})
    if action_delay is not None:
        with _named_by_keys(_ACTION_DELAY_KEYS):
            make_action_delay(**action_delay)


def _resolved(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def trainer_config(cfg) -> TrainerConfig:
    """The :class:`TrainerConfig` of a recipe config (``collector``, ``optim``, ``eval``, ``checkpoint``, ``seed``).

    A bad value is a ``ValueError`` naming the config's key (``collector.total_frames``), not the
    field's (``total_frames``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import trainer_config
        >>> cfg = OmegaConf.load("recipes/config/common.yaml")
        >>> trainer_config(OmegaConf.merge(cfg, {"collector": {"async": True}})).asynchronous
        True
        >>> trainer_config(cfg).mode, trainer_config(OmegaConf.merge(cfg, {"seeds": [0, 1]})).mode
        ('overlap', 'sync')
        >>> trainer_config(OmegaConf.merge(cfg, {"collector": {"total_frames": 0}}))
        Traceback (most recent call last):
        ...
        ValueError: collector.total_frames must be a positive int, got collector.total_frames=0.
    """
    with _named_by_keys(_TRAINER_KEYS):
        return _trainer_config(cfg)


def _trainer_config(cfg) -> TrainerConfig:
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
        sync_every=int(cfg.collector.sync_every),
        device=str(cfg.device),
        mode=_mode(cfg),
    )


def _flag(cfg, section: str, key: str) -> bool:
    """``cfg.<section>.<key>``, a ``ValueError`` naming the dotted key unless a bool (a config built
    without the schema, e.g. ``OmegaConf.load``, is not type-checked)."""
    value = cfg[section][key]
    if not isinstance(value, bool):
        raise ValueError(f"{section}.{key} must be true or false, got {section}.{key}={value!r}")
    return value


def _asynchronous(cfg) -> bool:
    return _flag(cfg, "collector", "async")


def _mode(cfg) -> str:
    """``collector.mode`` with ``collector.async`` and ``seeds``: null is ``async`` with ``collector.async=true``,
    ``sync`` with ``seeds`` a list (several seeds in one process run in lock-step, synchronously), else ``overlap``."""
    mode, asynchronous = cfg.collector.get("mode"), _asynchronous(cfg)
    if mode is None and not asynchronous:
        return "sync" if cfg.get("seeds") is not None else "overlap"
    with _named_by_keys(_TRAINER_KEYS):
        return collector_mode(mode, asynchronous)


def learner_threads(cfg) -> ThreadsChoice:
    """``cfg.threads`` resolved (:func:`~lazy_torchrl.trainers.choose_threads`): an int as it is, ``auto``
    ``min(2, the CPUs this process may use)``; the count and the reason, which :func:`make_trainer` prints
    (``learner threads: 2 (auto: min(2, 2 CPUs this process may use))``) and the run's provenance records.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import learner_threads
        >>> learner_threads(OmegaConf.create({"threads": 1}))
        ThreadsChoice(threads=1, reason='asked')
        >>> choice = learner_threads(OmegaConf.load("recipes/config/common.yaml"))  # threads: auto
        >>> 1 <= choice.threads <= 2, choice.reason.startswith("auto: min(2, ")
        (True, True)
        >>> learner_threads(OmegaConf.create({"threads": "many"}))
        Traceback (most recent call last):
        ...
        ValueError: threads must be auto or an int >= 1, got threads='many'
    """
    return choose_threads(cfg.threads)


def buffer_kwargs(cfg) -> dict:
    """The replay buffer's settings of a recipe config, as keywords of
    :func:`~lazy_torchrl.data.make_replay_buffer`: ``capacity`` (``optim.buffer_size``),
    ``batch_size`` (``optim.batch_size``), ``on_nonfinite`` (``optim.on_nonfinite``), ``storage``
    (``optim.buffer_storage``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import buffer_kwargs
        >>> buffer_kwargs(OmegaConf.load("recipes/config/common.yaml"))
        {'capacity': 1000000, 'batch_size': 256, 'on_nonfinite': 'error', 'storage': 'history'}
    """
    return dict(
        capacity=int(cfg.optim.buffer_size),
        batch_size=int(cfg.optim.batch_size),
        on_nonfinite=check_on_nonfinite(cfg.optim.on_nonfinite, "optim.on_nonfinite"),
        storage=_storage(cfg),
    )


def _storage(cfg) -> str:
    value = cfg.optim.buffer_storage
    if value not in ("history", "tensor"):
        raise ValueError(f"optim.buffer_storage must be history or tensor, got optim.buffer_storage={value!r}")
    return value


def collector_kwargs(cfg) -> dict:
    """The collector's settings of a recipe config, as keywords of
    :func:`~lazy_torchrl.collectors.make_collector`: ``frames_per_batch``, ``total_frames``,
    ``init_random_frames`` (``collector.*``), ``mode`` (``collector.mode`` with ``collector.async`` and
    ``seeds``: ``"sync"``, ``"overlap"`` or ``"async"``; null is ``"overlap"``, ``"async"`` with
    ``collector.async=true``, ``"sync"`` with ``seeds`` a list) and ``device``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import collector_kwargs
        >>> cfg = OmegaConf.load("recipes/config/common.yaml")
        >>> collector_kwargs(cfg)["init_random_frames"], collector_kwargs(cfg)["mode"]
        (5000, 'overlap')
        >>> collector_kwargs(OmegaConf.merge(cfg, {"collector": {"mode": "sync"}}))["mode"]
        'sync'
    """
    return dict(
        frames_per_batch=int(cfg.collector.frames_per_batch),
        total_frames=int(cfg.collector.total_frames),
        init_random_frames=int(cfg.collector.init_random_frames),
        mode=_mode(cfg),
        device=str(cfg.device),
    )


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
            ``optim.target_eps``, ``optim.on_nonfinite``, ``compile``, ``device``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import sac_kwargs
        >>> cfg = OmegaConf.merge(OmegaConf.load("recipes/config/common.yaml"), {"loss": {"fixed_alpha": True}})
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
        on_nonfinite=check_on_nonfinite(cfg.optim.on_nonfinite, "optim.on_nonfinite"),
        device=str(cfg.device),
    )


def setup(cfg: DictConfig) -> dict:
    """Check ``cfg.device``, ``cfg.resume``, ``cfg.precision``, ``cfg.threads`` and the trainer's settings
    (:func:`trainer_config`: a bad value named by its key), make the process ready
    (:func:`~lazy_torchrl.trainers.prepare_process`: the threads :func:`learner_threads` resolves,
    ``cfg.seed``); return the resolved config as a plain dict, its ``collector.mode`` the mode the run
    collects in (a null one resolved: ``summary.json`` and the checkpoints record the mode that ran, and a
    resume in another mode is refused naming the key). Nothing is built."""
    resolve_device(cfg.device)  # before any env is built
    resume_mode(cfg.resume)
    _precision(cfg)
    seeds_of(cfg)
    trainer_config(cfg)  # the budgets and schedules, checked before anything is built
    prepare_process(threads=learner_threads(cfg).threads, seed=int(cfg.seed))
    run_config = _resolved(cfg)
    run_config["collector"]["mode"] = _mode(cfg)
    return run_config


def finished(cfg: DictConfig, run_config: dict) -> dict | None:
    """The summary of the finished run in ``cfg.logger.dir`` that ``cfg.resume`` skips, or ``None``
    (:func:`~lazy_torchrl.trainers.finished_summary`: with ``resume=true`` a folder without a
    checkpoint stops here, before anything is built)."""
    return finished_summary(cfg.logger.dir, run_config, resume=cfg.resume)


def lazy_kwargs(cfg) -> dict:
    """The ``LazyRetiming`` settings of a recipe config (its ``lazy`` group), as keyword arguments
    (:func:`~lazy_torchrl.envs.lazy_kwargs_of`). A config without a ``lazy`` group gives ``{}``.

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
    retiming: AgentSpec | str | None = "lazy",
    *,
    with_reward: bool = False,
    retiming_kwargs=None,
    action_delays: bool = False,
):
    """The collection env (``cfg.collector.num_workers`` workers; in the ``async`` and ``overlap``
    modes a factory of them, built in the collector's own process) and an evaluation env:
    :func:`~lazy_torchrl.envs.make_run_envs`.

    Args:
        cfg (DictConfig): the recipe config (``env``, ``delay``, ``action_delay``, ``collector``,
            ``seeds``, ``threads``, ``seed``).
        retiming (AgentSpec, str or None): the algorithm, whose
            :meth:`~lazy_torchrl.agents.AgentSpec.env_kwargs` give the env's settings; or the re-timed
            stream the agent sees (``"lazy"``, ``"ordered"``, ``"unordered"``, ``"newest"``; ``None``:
            the delay-free env) with the keywords below.

    Keyword Args:
        with_reward (bool): the re-timer also writes the reward and terminated flag of the used state.
        retiming_kwargs (mapping, optional): more keyword arguments of the re-timer (:func:`lazy_kwargs`).
        action_delays (bool): whether the recipe supports ``action_delay`` (lazy-BPQL and DC/AC
            do); a config with ``action_delay.kind`` other than ``none`` is otherwise a ``ValueError``.

    Returns:
        ``(train_env, eval_env)``: both with the same delay models (each draws its own delays).
    """
    run_config = _resolved(cfg)
    action_delay = action_delay_of(run_config)
    if isinstance(retiming, AgentSpec):  # its stream, `lazy` group, action delays and own env settings
        kwargs, action_delays = retiming.env_kwargs(run_config), retiming.action_delays
    else:
        kwargs = dict(retiming=retiming, with_reward=with_reward, retiming_kwargs=retiming_kwargs)
        kwargs["action_delay"] = action_delay if action_delays else None
    if action_delay is not None and not action_delays:
        raise ValueError(
            f"action_delay.kind={action_delay['kind']!r}: action delays are supported by recipes/lazy_bpql.py only "
            "among the SAC-based recipes, and by recipes/dcac.py (set action_delay.kind=none)"
        )
    delay = None if kwargs["retiming"] is None else run_config["delay"]
    _check_delays(delay, action_delay)  # a bad value named by its key
    return make_run_envs(
        cfg.env.name,
        run_config["env"]["kwargs"],
        delay,
        num_workers=int(cfg.collector.num_workers),
        seed=int(cfg.seed),
        env_factory=_mode(cfg) != "sync",
        num_threads=learner_threads(cfg).threads,
        **kwargs,
    )


def learning_keys(cfg) -> dict:
    """Where lazy-BPQL's loss reads the actor's input, its ``valid`` flag and the critic's action.

    Without action delays: the lazy stream and the sent action. Under action delays
    (``action_delay.kind`` not ``none``): the stream of the constant total delay ``o_max + a_max``
    and the applied action, which pair every action with the state it is applied at
    (``docs/action_delays.md``); the agent still acts on ``("lazy", ...)``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import learning_keys
        >>> learning_keys(OmegaConf.create({"action_delay": {"kind": "uniform", "a_max": 3}}))["augmented"]
        ('total', 'augmented')
    """
    delayed = action_delay_of({"action_delay": _resolved(cfg.action_delay)}) is not None
    prefix, action = (TOTAL_PREFIX, APPLIED_ACTION_KEY) if delayed else ("lazy", "action")
    return {"augmented": (prefix, "augmented"), "valid": (prefix, "valid"), "action": action}


def make_run_logger(cfg: DictConfig, run_config: dict, *, delayed: bool = True):
    """The run's logger (``cfg.logger.backend``, :func:`~lazy_torchrl.trainers.make_logger`), the
    resolved config logged as its hyperparameters.

    The run is named ``cfg.logger.exp_name`` or, when that is null, :func:`~lazy_torchrl.trainers.run_name`'s
    name of ``cfg.algorithm``, the task, the delay (none when ``delayed`` is False) and the seed; the
    name is written into ``run_config`` (so into ``summary.json``) before it is logged.
    """
    exp_name = cfg.logger.exp_name
    if exp_name is None:
        delay = run_config["delay"] if delayed else None
        exp_name = run_name(cfg.algorithm, cfg.env.name, delay, cfg.seed, action_delay=action_delay_of(run_config))
    run_config.setdefault("logger", {})["exp_name"] = exp_name
    trainer_config(cfg)  # checked before a logger (a W&B or MLflow run) is opened
    return make_logger(cfg.logger.backend, cfg.logger.dir, exp_name, project=cfg.logger.project, config=run_config)


def _precision(cfg) -> str:
    if cfg.precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got precision={cfg.precision!r}")
    return cfg.precision


def learner_precision(cfg, agent) -> PrecisionChoice:
    """``cfg.precision`` resolved on ``cfg.device`` and set on ``agent.updater``
    (:func:`~lazy_torchrl.trainers.set_learner_precision`; ``auto`` probes updates of
    ``optim.batch_size`` rows).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> from recipe_utils import learner_precision
        >>> agent = make_sac_agent(make_env("InvertedPendulum-v5"), actor_key="observation", hidden=(8,))
        >>> cfg = OmegaConf.create({"precision": "fp32", "device": "cpu", "optim": {"batch_size": 256}})
        >>> learner_precision(cfg, agent).precision
        learner precision: fp32 (fp32: asked)
        'fp32'
    """
    return set_learner_precision(agent.updater, _precision(cfg), str(cfg.device), rows=int(cfg.optim.batch_size))


def make_trainer(
    cfg: DictConfig, run_config: dict, spec: AgentSpec, *, agent, collector, replay_buffer, eval_env
) -> OffPolicyTrainer:
    """The run's :class:`~lazy_torchrl.trainers.OffPolicyTrainer` over the parts a recipe built.

    Its settings are :func:`trainer_config`'s with the precision that :func:`learner_precision` sets
    on ``agent.updater`` and the learner's threads of :func:`learner_threads` (both printed, both
    recorded in the run's provenance); its logger :func:`make_run_logger`'s (opened last, once the
    settings are checked); its folder ``cfg.logger.dir``; it evaluates ``agent.policy`` where
    ``spec.valid_key`` (as the collector acts) and titles the learning curve :meth:`spec.title <lazy_torchrl.agents.AgentSpec.title>`.

    Args:
        cfg (DictConfig): the recipe config.
        run_config (dict): the resolved config (:func:`setup`'s), written into ``summary.json``.
        spec (AgentSpec): the algorithm.

    Keyword Args:
        agent (Agent): the updater (``step``, ``state_dict``) and its ``policy``.
        collector: the collector writing ``replay_buffer``.
        replay_buffer (DelayReplayBuffer): the buffer.
        eval_env (EnvBase): the evaluation env.
    """
    threads = learner_threads(cfg)
    print(f"learner threads: {threads.threads} ({threads.reason})")
    config = dataclasses.replace(
        trainer_config(cfg), precision=learner_precision(cfg, agent).precision, threads=threads.threads
    )
    logger = make_run_logger(cfg, run_config, delayed=spec.retiming is not None)
    return OffPolicyTrainer(
        config,
        collector=collector,
        replay_buffer=replay_buffer,
        updater=agent,
        policy=agent.policy,
        eval_env=eval_env,
        run_dir=cfg.logger.dir,
        logger=logger,
        run_config=run_config,
        title=spec.title(run_config),
        progress=cfg.progress,
        valid_key=spec.valid_key,
    )


def run(trainer: OffPolicyTrainer, cfg: DictConfig) -> dict:
    """Train, resuming as ``cfg.resume`` says; close the eval env and the logger; print the summary and
    return it (:func:`~lazy_torchrl.trainers.train_and_close`)."""
    return train_and_close(trainer, resume=cfg.resume)


# -- several seeds in one process (``seeds: [0, 1, 2]``) ------------------------------------------------
def seeds_of(cfg) -> list[int] | None:
    """``cfg.seeds`` checked: ``None`` (the one run of ``cfg.seed``), or the distinct seeds to train in one
    process, which lazy-BPQL offers in the synchronous collection mode (what ``collector.mode: null``
    resolves to with ``seeds`` a list), in fp32, without ``compile`` and without
    ``optim.on_nonfinite=skip`` (``ValueError`` naming the key otherwise).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import seeds_of
        >>> cfg = OmegaConf.load("recipes/config/lazy_bpql.yaml")
        >>> cfg = OmegaConf.merge(OmegaConf.load("recipes/config/common.yaml"), cfg)
        >>> seeds_of(cfg) is None, seeds_of(OmegaConf.merge(cfg, {"seeds": [0, 1, 2]}))  # collector.mode: null
        (True, [0, 1, 2])
        >>> seeds_of(OmegaConf.merge(cfg, {"seeds": [0, 1], "collector": {"mode": "overlap"}}))
        Traceback (most recent call last):
        ...
        ValueError: seeds=[0, 1] trains the seeds in lock-step in the synchronous collection mode only, got collector.mode='overlap'
    """
    seeds = cfg.get("seeds")
    if seeds is None:
        return None
    seeds = list(seeds)
    if not seeds or len(set(seeds)) != len(seeds) or any(isinstance(s, bool) or not isinstance(s, int) for s in seeds):
        raise ValueError(f"seeds must be null or a non-empty list of distinct ints, got seeds={seeds!r}")
    if cfg.algorithm != "lazy_bpql":
        raise ValueError(
            f"seeds={seeds}: several seeds in one process are offered for lazy_bpql only, got "
            f"algorithm={cfg.algorithm!r}: sweep the seed instead (-m seed={','.join(map(str, seeds))})"
        )
    checks = {
        "collector.mode": (_mode(cfg), "sync", "trains the seeds in lock-step in the synchronous collection mode only"),
        "precision": (cfg.precision, "fp32", "stacks the hand-written fp32 gradients"),
        "compile": (bool(cfg.compile), False, "runs the stacked update uncompiled"),
    }
    for key, (value, wanted, why) in checks.items():
        if value != wanted:
            raise ValueError(f"seeds={seeds} {why}, got {key}={value!r}")
    if cfg.optim.on_nonfinite == "skip":
        raise ValueError(
            f"seeds={seeds}: one update covers every seed, so one seed cannot skip an update alone, got "
            "optim.on_nonfinite='skip' (error or ignore)"
        )
    return seeds


def seed_run_dir(cfg, seed: int) -> Path:
    """The folder a sweep over ``seed`` gives the run of ``seed``: ``hydra.sweep.dir`` /
    ``hydra.sweep.subdir`` resolved with ``seed=seed`` (``multirun/lazy_bpql/<task>/<delay>/s<seed>`` by
    default), a relative ``hydra.sweep.dir`` from the directory the run was launched in. Needs Hydra's
    config (inside a ``hydra.main``).

    Args:
        cfg (DictConfig): the recipe config.
        seed (int): the seed.
    """
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    hydra_cfg = HydraConfig.get()
    template = OmegaConf.to_container(hydra_cfg.sweep, resolve=False)["subdir"]
    values = OmegaConf.to_container(cfg, resolve=False)
    values["seed"] = seed
    values["_seed_subdir"] = template
    subdir = str(OmegaConf.create(values)["_seed_subdir"])
    root = Path(str(hydra_cfg.sweep.dir))
    if not root.is_absolute():
        root = Path(str(hydra_cfg.runtime.cwd)) / root
    return root / subdir


def seed_config(cfg, seed: int, run_dir) -> DictConfig:
    """The config of seed ``seed``'s own run: ``cfg`` with ``seed=seed``, ``seeds=null``, ``logger.dir=run_dir``
    and the collection mode of ``cfg`` (``sync``, to which a null ``collector.mode`` resolves with ``seeds``),
    the config a single run of that seed in that folder has.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import seed_config
        >>> cfg = OmegaConf.merge(OmegaConf.load("recipes/config/common.yaml"), {"seeds": [0, 1]})
        >>> one = seed_config(cfg, 1, "/tmp/s1")
        >>> one.seed, one.seeds, one.logger.dir, one.collector.mode
        (1, None, '/tmp/s1', 'sync')
    """
    one = cfg.copy()
    one.collector.mode = _mode(cfg)  # seeds=null alone would resolve a null mode to overlap
    one.seed = seed
    one.seeds = None
    one.logger.dir = str(run_dir)
    return one


def run_seeds(cfg: DictConfig, build: Callable) -> dict:
    """Train the seeds of ``cfg.seeds`` in one process; each seed's summary, by seed.

    Each seed's run is built as the recipe builds a single run, in its own folder (:func:`seed_run_dir`),
    from :func:`seed_config`'s config: :func:`setup` (which seeds torch with the seed), :func:`finished`
    (``resume=auto`` skips a finished seed before building it), Hydra's ``.hydra/config.yaml`` of the
    seed written into its folder (what ``benchmarks/report.py`` reads), then ``build(cfg, run_config)``,
    which returns the seed's trainer (:func:`make_trainer`'s) and its agent. The agents' losses are
    stacked into one :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater` (``optimizers="per_seed"``)
    and trained by :func:`~lazy_torchrl.trainers.train_seeds`, each seed resuming as
    ``cfg.resume`` says for its folder.

    Args:
        cfg (DictConfig): the recipe config, ``seeds`` a list (:func:`seeds_of`).
        build (callable): ``build(cfg, run_config) -> (trainer, agent)``, the recipe's pipeline of one seed.
    """
    from omegaconf import OmegaConf

    seeds = seeds_of(cfg)
    if seeds is None:
        raise ValueError("run_seeds needs seeds: a list of seeds, got seeds=None")
    trainer_config(cfg)
    summaries, todo, built = {}, [], []
    for seed in seeds:  # every seed checked (resume=true without a checkpoint stops here) before any is built
        run_dir = seed_run_dir(cfg, seed)
        one = seed_config(cfg, seed, run_dir)
        if (summary := finished(one, setup(one))) is not None:
            summaries[seed] = summary
        else:
            todo.append((seed, run_dir, one))
    for seed, run_dir, one in todo:
        run_config = setup(one)  # torch seeded with the seed, as the single run's is before it builds
        (run_dir / ".hydra").mkdir(parents=True, exist_ok=True)
        OmegaConf.save(one, run_dir / ".hydra" / "config.yaml")
        trainer, agent = build(one, run_config)
        built.append((seed, trainer, agent))
    if not built:
        return summaries
    kwargs = sac_kwargs(cfg)
    trainers = [trainer for _, trainer, _ in built]
    done = train_seeds(
        trainers,
        [agent for _, _, agent in built],
        eps=kwargs["target_eps"],
        lr=kwargs["lr"],
        on_nonfinite=kwargs["on_nonfinite"],
        resume=[resumes(cfg.resume, t.run_dir) for t in trainers],
    )
    for (seed, trainer, _), summary in zip(built, done):
        summaries[seed] = summary
        print(
            f"seed {seed}: final evaluation return {summary['final_eval_return']:.1f} ± "
            f"{summary['final_eval_return_std']:.1f} after {summary['frames']} frames, {summary['updates']} updates, "
            f"{summary['wall_time_s']:.0f} s -> {trainer.run_dir}"
        )
    return {seed: summaries[seed] for seed in seeds}
