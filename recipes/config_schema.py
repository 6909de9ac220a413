"""The recipes' config schema: the type of every key, checked when Hydra composes a config.

Dataclasses registered in Hydra's ConfigStore (:data:`SCHEMAS`) give the type of every key of
``recipes/config/common.yaml`` (:class:`RecipeConfig`) and of each recipe's own keys
(:class:`LazyBPQLConfig`, :class:`SACConfig`, :class:`DelayedSACConfig`, :class:`DCACConfig`,
:class:`EvaluateConfig`); each recipe's YAML lists its schema first in its defaults
(``- lazy_bpql_schema``), so that a misspelt key (``optim.bach_size=1``) or a value of the wrong
type (``collector.total_frames=abc``) fails when the config is composed, naming the key, before
anything runs. The schema holds types only (every field is ``MISSING``): the default values are
the YAML's, written once. Importing this module registers the schema (``recipe_utils`` imports it,
so a recipe has it registered before its ``@hydra.main`` composes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

__all__ = [
    "SCHEMAS",
    "DCACConfig",
    "DelayedSACConfig",
    "EvaluateConfig",
    "LazyBPQLConfig",
    "RecipeConfig",
    "SACConfig",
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
    mode: str | None = MISSING  # sync | overlap | async, or null (from async and seeds: overlap by default)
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
        >>> import config_schema  # registers the schema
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
    seeds: list[int] | None = MISSING  # null, or the seeds of one process
    threads: int | str = MISSING  # auto, or a count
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
