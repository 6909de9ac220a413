"""The one module that reads a Hydra config: the recipes' config schema, and config → plain keyword values.

**The schema.** Dataclasses registered in Hydra's ConfigStore (:data:`SCHEMAS`) give the type of
every key of ``recipes/config/common.yaml`` (:class:`RecipeConfig`) and of each recipe's own keys
(:class:`LazyBPQLConfig`, :class:`SACConfig`, :class:`DelayedSACConfig`, :class:`DCACConfig`,
:class:`EvaluateConfig`); each recipe's YAML lists its schema first in its defaults
(``- lazy_bpql_schema``), so that a misspelt key (``optim.bach_size=1``) or a value of the wrong
type (``collector.total_frames=abc``) fails when the config is composed, naming the key, before
anything runs. The schema holds types only (every field is ``MISSING``): the default values are
the YAML's, written once. Importing this module registers the schema (a recipe imports it before
its ``@hydra.main`` composes).

**Config → plain values.** A recipe (``recipes/*.py``) reads top to bottom, as TorchRL's
``sota-implementations`` do: :func:`setup` (threads, seed, the resolved config); :func:`finished`
(a finished run asked to resume: its summary, and nothing built); :func:`make_envs` (parallel
collection envs and an evaluation env with the same delay model, seen through the algorithm's
re-timer or none); its agent (:meth:`AgentSpec.build <lazy_torchrl.agents.AgentSpec.build>` with
:func:`sac_kwargs`); the replay buffer (:func:`~lazy_torchrl.data.make_replay_buffer` with
:func:`buffer_kwargs`); the collector (:func:`~lazy_torchrl.collectors.make_collector` with
:func:`collector_kwargs`); the :class:`~lazy_torchrl.trainers.OffPolicyTrainer` with
:func:`trainer_config` and the logger (:func:`make_run_logger`); then :func:`run`. The ``*_kwargs``
helpers turn the config's ``collector``, ``optim``, ``network``, ``loss`` keys into the
library's keywords, so that a recipe's calls are one line each and what differs between
recipes stands out. Nothing in :mod:`lazy_torchrl` reads a Hydra config.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from lazy_torchrl.agents import AgentSpec, resolve_device
from lazy_torchrl.collectors.collector import collector_mode
from lazy_torchrl.envs import (
    APPLIED_ACTION_KEY,
    TOTAL_PREFIX,
    action_delay_of,
    lazy_kwargs_of,
    make_action_delay,
    make_delay,
    make_env,
    make_parallel_env,
    make_serial_env,
    with_calibrated_bound,
)
from lazy_torchrl.objectives import (
    PRECISIONS,
    BPQLUpdater,
    PrecisionChoice,
    alpha_init_or_default,
    bf16_update_probe,
    check_on_nonfinite,
    choose_precision,
)
from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig, close_logger, log_hparams, make_logger, run_name
from lazy_torchrl.trainers.resume import check_resume, finished_run, resume_mode, resumes

if TYPE_CHECKING:
    from omegaconf import DictConfig

__all__ = [
    "SCHEMAS",
    "DCACConfig",
    "DelayedSACConfig",
    "EvaluateConfig",
    "LazyBPQLConfig",
    "RecipeConfig",
    "SACConfig",
    "buffer_kwargs",
    "collector_kwargs",
    "finished",
    "lazy_kwargs",
    "learner_precision",
    "learning_keys",
    "make_envs",
    "make_run_logger",
    "make_trainer",
    "run",
    "sac_kwargs",
    "setup",
    "trainer_config",
]


# The schema: one dataclass per config section, its fields in the YAML's order (so that a resolved
# config, and summary.json, keeps the YAML's key order); types only, every default MISSING.


@dataclass
class DelaySchema:
    """``delay``: the observation delay model (common.yaml)."""

    kind: str = MISSING
    o_max: int = MISSING
    o_min: int = MISSING
    probs: Any = MISSING  # a pmf, or [K, o_max + 1] regime pmfs
    p: float = MISSING
    sequence: list[int] | None = MISSING
    transition: Any = MISSING  # a [K, K] matrix
    agent_o_max: int | str | None = MISSING  # a bound, auto, or null


@dataclass
class ActionDelaySchema:
    """``action_delay``: the action delay model (common.yaml; lazy-BPQL and DC/AC)."""

    kind: str = MISSING
    a_max: int = MISSING
    a_min: int = MISSING
    probs: Any = MISSING
    p: float = MISSING
    sequence: list[int] | None = MISSING
    transition: Any = MISSING


@dataclass
class CollectorSchema:
    """``collector`` (common.yaml); its ``async`` key is a Python keyword, named so below."""

    total_frames: int = MISSING
    frames_per_batch: int = MISSING
    num_workers: int = MISSING
    init_random_frames: int = MISSING
    mode: str | None = MISSING  # sync | overlap | async, or null (from async)
    async_: bool = MISSING
    sync_every: int = MISSING


def _rename_field(cls, old: str, new: str):
    """Name the dataclass field ``old`` of ``cls`` ``new`` (a name no class body can hold: ``async``).

    OmegaConf reads a schema class's fields (:func:`dataclasses.fields`) and their type hints; the
    class is never instantiated: its section is ``MISSING``, typed, and OmegaConf builds the node from
    the class when the YAML fills it (the other sections are default instances, all fields ``MISSING``)."""
    cls.__dataclass_fields__[old].name = new
    cls.__dataclass_fields__ = {(new if k == old else k): v for k, v in cls.__dataclass_fields__.items()}
    cls.__annotations__ = {(new if k == old else k): v for k, v in cls.__annotations__.items()}


_rename_field(CollectorSchema, "async_", "async")


@dataclass
class OptimSchema:
    """``optim`` (common.yaml)."""

    batch_size: int = MISSING
    utd_ratio: float = MISSING
    lr: float = MISSING
    update_after: int = MISSING
    gamma: float = MISSING
    target_eps: float = MISSING
    buffer_size: int = MISSING
    buffer_storage: str = MISSING
    on_nonfinite: str = MISSING


@dataclass
class NetworkSchema:
    """``network`` (common.yaml)."""

    hidden: list[int] = MISSING


@dataclass
class LossSchema:
    """``loss`` (common.yaml; dcac.yaml sets its own values)."""

    alpha_init: float | None = MISSING
    fixed_alpha: bool = MISSING
    target_entropy: float | int | str = MISSING  # auto, or a number


@dataclass
class EvalSchema:
    """``eval`` (common.yaml)."""

    every: int = MISSING
    episodes: int = MISSING
    max_steps: int = MISSING


@dataclass
class LoggerSchema:
    """``logger`` (common.yaml)."""

    backend: str = MISSING
    dir: str = MISSING
    exp_name: str | None = MISSING
    project: str = MISSING


@dataclass
class CheckpointSchema:
    """``checkpoint`` (common.yaml)."""

    every: int = MISSING
    keep_policies: bool = MISSING


@dataclass
class EnvSchema:
    """``env`` (recipes/config/env/*.yaml): the Gymnasium id and its ``gymnasium.make`` keywords."""

    name: str = MISSING
    kwargs: dict[str, Any] = MISSING


@dataclass
class RecipeConfig:
    """The keys every recipe shares: common.yaml's, the ``env`` group and the recipe's ``algorithm``.

    Examples:
        >>> from hydra import compose, initialize_config_dir
        >>> from pathlib import Path
        >>> import recipe_utils  # registers the schema
        >>> with initialize_config_dir(str(Path("recipes/config").resolve()), version_base="1.3"):
        ...     cfg = compose("sac", ["optim.batch_size=64"])
        >>> cfg.optim.batch_size, type(cfg.optim.utd_ratio).__name__
        (64, 'float')
        >>> with initialize_config_dir(str(Path("recipes/config").resolve()), version_base="1.3"):
        ...     compose("sac", ["optim.bach_size=64"])
        Traceback (most recent call last):
        ...
        hydra.errors.ConfigCompositionException: Could not override 'optim.bach_size'...
    """

    delay: DelaySchema = field(default_factory=DelaySchema)
    action_delay: ActionDelaySchema = field(default_factory=ActionDelaySchema)
    collector: CollectorSchema = MISSING
    optim: OptimSchema = field(default_factory=OptimSchema)
    network: NetworkSchema = field(default_factory=NetworkSchema)
    loss: LossSchema = field(default_factory=LossSchema)
    eval: EvalSchema = field(default_factory=EvalSchema)
    logger: LoggerSchema = field(default_factory=LoggerSchema)
    checkpoint: CheckpointSchema = field(default_factory=CheckpointSchema)
    device: str = MISSING
    seed: int = MISSING
    threads: int = MISSING
    compile: bool = MISSING
    precision: str = MISSING  # fp32, bf16 or auto
    progress: bool = MISSING
    resume: bool | str = MISSING  # false, true or auto
    delay_tag: str = MISSING
    env: EnvSchema = field(default_factory=EnvSchema)
    algorithm: str = MISSING


@dataclass
class LazySchema:
    """``lazy`` (lazy_bpql.yaml): the lazy agent's ``LazyRetiming`` settings."""

    on_missing: str | None = MISSING
    o_cap: int | None = MISSING
    warmup: int = MISSING
    quantile: float = MISSING
    margin: int = MISSING


@dataclass
class LazyBPQLConfig(RecipeConfig):
    """recipes/lazy_bpql.py's config: the shared keys and ``lazy``."""

    lazy: LazySchema = field(default_factory=LazySchema)


@dataclass
class SACConfig(RecipeConfig):
    """recipes/sac.py's config: the shared keys and ``variant``."""

    variant: str = MISSING


@dataclass
class ModelSchema:
    """``model`` (delayed_sac.yaml): the forward model."""

    hidden: list[int] = MISSING
    lr: float = MISSING
    normalize: bool = MISSING


@dataclass
class UnorderedSchema:
    """``unordered`` (delayed_sac.yaml): the unordered agent's reading."""

    informed: bool = MISSING


@dataclass
class DelayedSACConfig(RecipeConfig):
    """recipes/delayed_sac.py's config: the shared keys, ``retiming``, ``model`` and ``unordered``."""

    retiming: str = MISSING
    model: ModelSchema = field(default_factory=ModelSchema)
    unordered: UnorderedSchema = field(default_factory=UnorderedSchema)


@dataclass
class DCACSchema:
    """``dcac`` (dcac.yaml): DC/AC's own settings."""

    retiming: str = MISSING
    actor_weight: float = MISSING
    reward_scale: float = MISSING
    age_one_hot: bool = MISSING
    full_windows: bool = MISSING
    delayed_done: bool = MISSING


@dataclass
class DCACConfig(RecipeConfig):
    """recipes/dcac.py's config: the shared keys and ``dcac``."""

    dcac: DCACSchema = field(default_factory=DCACSchema)


@dataclass
class EvaluateConfig:
    """recipes/evaluate.py's config (evaluate.yaml). ``true_state`` is checked by the script itself."""

    run: str | None = MISSING
    episodes: int = MISSING
    seed: int = MISSING
    max_steps: int | None = MISSING
    out: str | None = MISSING
    true_state: Any = MISSING
    threads: int = MISSING
    video: bool = MISSING
    video_format: str = MISSING
    video_size: list[int] = MISSING


#: the schema of each recipe config, by its name in Hydra's ConfigStore (the first entry of the
#: YAML's defaults list)
SCHEMAS = {
    "lazy_bpql_schema": LazyBPQLConfig,
    "sac_schema": SACConfig,
    "delayed_sac_schema": DelayedSACConfig,
    "dcac_schema": DCACConfig,
    "evaluate_schema": EvaluateConfig,
}
for _name, _schema in SCHEMAS.items():
    ConfigStore.instance().store(name=_name, node=_schema)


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
    """``collector.mode`` with ``collector.async`` (null, or a config saved before the key: from ``async``)."""
    with _named_by_keys(_TRAINER_KEYS):
        return collector_mode(cfg.collector.get("mode"), _asynchronous(cfg))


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
    ``init_random_frames`` (``collector.*``), ``mode`` (``collector.mode`` with ``collector.async``:
    ``"sync"``, ``"overlap"`` or ``"async"``) and ``device``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from recipe_utils import collector_kwargs
        >>> cfg = OmegaConf.load("recipes/config/common.yaml")
        >>> collector_kwargs(cfg)["init_random_frames"], collector_kwargs(cfg)["mode"]
        (5000, 'sync')
        >>> collector_kwargs(OmegaConf.merge(cfg, {"collector": {"mode": "overlap"}}))["mode"]
        'overlap'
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
    """Check ``cfg.device``, ``cfg.resume`` and the trainer's settings (:func:`trainer_config`: a bad
    value named by its key), set the learner's torch threads and seed; return the resolved config as
    a plain dict. Nothing is built.

    In a process whose default start method is none of Python's (a joblib launcher's worker:
    ``"loky"``), it becomes ``"spawn"``: the workers a run spawns (``ParallelEnv``, the async
    collector) read it when they start, and would not know ``"loky"``.
    """
    resolve_device(cfg.device)  # before any env is built
    resume_mode(cfg.resume)
    _precision(cfg)
    trainer_config(cfg)  # the budgets and schedules, checked before anything is built
    if multiprocessing.get_start_method(allow_none=True) not in (None, *multiprocessing.get_all_start_methods()):
        multiprocessing.set_start_method("spawn", force=True)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(int(cfg.seed))  # network initialisation and the in-process eval env's delays
    return _resolved(cfg)


def finished(cfg: DictConfig, run_config: dict) -> dict | None:
    """With ``resume=true`` or ``resume=auto``: the summary of the finished run already in
    ``cfg.logger.dir``, read before anything is built (:func:`~lazy_torchrl.trainers.resume.finished_run`);
    ``None`` when there is a run to do. A recipe returns it at once: a sweep relaunched over its
    run folders skips the finished ones in a moment. With ``resume=true`` a run to do needs a
    checkpoint to continue from, and a folder without one stops here, before anything is built
    (:func:`~lazy_torchrl.trainers.resume.check_resume`).

    Raises:
        ValueError: the folder holds a finished run of another config.
        CheckpointError: ``resume=true`` and the folder holds no checkpoint (the message names it).
    """
    summary = finished_run(cfg.logger.dir, run_config, resume=cfg.resume)
    if summary is None:
        check_resume(cfg.logger.dir, resume=cfg.resume)
    return summary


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
    retiming: AgentSpec | str | None = "lazy",
    *,
    with_reward: bool = False,
    retiming_kwargs=None,
    action_delays: bool = False,
):
    """The collection env (``cfg.collector.num_workers`` workers) and an evaluation env.

    A recipe passes its algorithm's :class:`~lazy_torchrl.agents.AgentSpec`, which says the rest:
    its re-timer (``spec.retiming``), ``with_reward``, the ``lazy`` group as ``retiming_kwargs``
    (:func:`lazy_kwargs`, when ``spec.lazy_group``) and whether it supports action delays.

    The collection env is a ``ParallelEnv`` of the workers (one worker: the env itself); in the
    ``async`` and ``overlap`` modes (``collector.mode``, ``collector.async=true``) it is a factory of
    them (:func:`make_serial_env`), which the collector's own process builds and steps.

    Args:
        cfg (DictConfig): the recipe config (``env``, ``delay``, ``action_delay``, ``collector``, ``threads``).
        retiming (AgentSpec, str or None): the algorithm (the keywords below then come from it),
            or ``"lazy"``, ``"ordered"``, ``"unordered"``, ``"newest"``: which re-timed stream the
            agent sees; ``None`` builds the delay-free env (no delay transforms, the config's
            ``delay`` unused).

    Keyword Args:
        with_reward (bool): the re-timer also writes the reward and terminated flag of the used state.
        retiming_kwargs (mapping, optional): more keyword arguments of the re-timer (the lazy
            recipe's :func:`lazy_kwargs`).
        action_delays (bool): whether the recipe supports ``action_delay`` (lazy-BPQL and DC/AC
            do); a config with ``action_delay.kind`` other than ``none`` is otherwise a ``ValueError``.

    Returns:
        ``(train_env, eval_env)``: both with the same delay models (each draws its own delays).
    """
    run_config = _resolved(cfg)
    options = {}  # the algorithm's own env settings (DC/AC's delayed_done)
    if isinstance(retiming, AgentSpec):
        spec = retiming
        retiming, with_reward, action_delays = spec.retiming, spec.with_reward, spec.action_delays
        retiming_kwargs = lazy_kwargs(cfg) if spec.lazy_group else None
        options = spec.env_options(run_config)
    delay = None if retiming is None else run_config["delay"]
    action_delay = action_delay_of(run_config)
    if options.pop("sent_action_delay", None) is not None:  # DC/AC: rlrd's actuator (make_env(sent_action_delay=))
        options["sent_action_delay"], action_delay, action_delays = action_delay, None, True
    if action_delay is not None and not action_delays:
        raise ValueError(
            f"action_delay.kind={action_delay['kind']!r}: action delays are supported by recipes/lazy_bpql.py only "
            "among the SAC-based recipes, and by recipes/dcac.py (set action_delay.kind=none)"
        )
    _check_delays(delay, action_delay or options.get("sent_action_delay"))  # a bad value named by its key
    env_kwargs = run_config["env"]["kwargs"]
    workers = int(cfg.collector.num_workers)
    # delay.agent_o_max=auto: one bound estimate, before training, for every env (calibrate.py)
    retiming_kwargs = with_calibrated_bound(delay, retiming_kwargs or {}, seed=int(cfg.seed))
    extra = dict(with_reward=with_reward, retiming_kwargs=retiming_kwargs, action_delay=action_delay, **options)
    if _mode(cfg) != "sync":  # built in the collector's own process: its factory, the envs stepped in turn there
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
    delayed = action_delay_of({"action_delay": _resolved(cfg.action_delay)}) is not None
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
    exp_name = cfg.logger.exp_name
    if exp_name is None:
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


def _precision(cfg) -> str:
    value = cfg.get("precision", "fp32")  # a config saved before the key: fp32
    if value not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got precision={value!r}")
    return value


def learner_precision(cfg, agent) -> PrecisionChoice:
    """Resolve ``cfg.precision`` on ``cfg.device`` (:func:`~lazy_torchrl.objectives.choose_precision`;
    ``auto``: a timed bf16 matmul, then, where bf16 is native and ``agent.updater`` is a
    :class:`~lazy_torchrl.objectives.BPQLUpdater`, a bf16 update timed against an fp32 one on
    throw-away copies at ``optim.batch_size`` rows), set it on ``agent.updater`` and print the
    choice with its reason.

    bf16 needs an updater with a bf16 path (:meth:`BPQLUpdater.set_precision
    <lazy_torchrl.objectives.BPQLUpdater.set_precision>`: lazy_bpql, sac): ``precision=bf16`` with
    another is a ``ValueError``, ``precision=auto`` falls back to fp32 and says so.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> from recipe_utils import learner_precision
        >>> agent = make_sac_agent(make_env("InvertedPendulum-v5"), actor_key="observation", hidden=(8,))
        >>> learner_precision(OmegaConf.create({"precision": "bf16", "device": "cpu"}), agent).precision
        learner precision: bf16 (bf16: asked)
        'bf16'
        >>> agent.updater.precision, agent.updater.uses_fused
        ('bf16', False)
    """
    requested = _precision(cfg)
    updater = agent.updater if isinstance(agent.updater, BPQLUpdater) else None
    rows = int(cfg.optim.batch_size) if "optim" in cfg and "batch_size" in cfg.optim else 256
    choice = choose_precision(
        requested, str(cfg.device), updater=updater, update_probe=partial(bf16_update_probe, rows=rows)
    )
    if choice.precision == "bf16":
        if callable(getattr(agent.updater, "set_precision", None)):
            agent.updater.set_precision("bf16")
        elif requested == "bf16":
            raise ValueError(
                f"precision=bf16: this algorithm's updater ({type(agent.updater).__name__}) has no bf16 path "
                "(lazy_bpql and sac have); use precision=fp32"
            )
        else:
            name = type(agent.updater).__name__
            choice = PrecisionChoice("fp32", f"{choice.reason}; but {name} has no bf16 path: fp32", choice.probe)
    print(f"learner precision: {choice.precision} ({choice.reason})")
    return choice


def make_trainer(
    cfg: DictConfig, run_config: dict, spec: AgentSpec, *, agent, collector, replay_buffer, eval_env
) -> OffPolicyTrainer:
    """The run's :class:`~lazy_torchrl.trainers.OffPolicyTrainer` over the parts a recipe built.

    Its settings are :func:`trainer_config`'s, with the learner's precision that :func:`learner_precision`
    resolves and sets on ``agent.updater``; its logger :func:`make_run_logger`'s (opened last,
    once the settings are checked), its folder ``cfg.logger.dir``; the evaluated policy is
    ``agent.policy`` behind no-ops where ``spec.valid_key`` is False, as the collector's; the learning
    curve is titled :meth:`spec.title <lazy_torchrl.agents.AgentSpec.title>`.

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
    config = dataclasses.replace(trainer_config(cfg), precision=learner_precision(cfg, agent).precision)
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
