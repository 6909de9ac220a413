"""The one registry of the algorithms the recipes train: algorithm name → :class:`AgentSpec`.

An :class:`AgentSpec` holds what a script needs to know about an algorithm besides its training
settings: the recipe that trains it (``recipes/<recipe>.py``), the re-timed stream it acts on
(``retiming``; ``None``: the delay-free env) and whether that re-timer also writes the used state's
reward (``with_reward``), where its policy acts (``valid_key``; no-ops elsewhere), whether its env
reads the run config's ``lazy`` group and ``action_delay`` (lazy-BPQL), which run-config keys are
its own settings, and how its agent is built from the env and plain keyword values
(:meth:`AgentSpec.build`).

The names are the run configs' ``algorithm`` (and ``recipes/train.py``'s ``algo=<name>``):

* ``lazy_bpql`` (and ``bpql_constant``, lazy-BPQL run under ``delay.kind=constant``, whose runs are
  named ``lazy_bpql``): :func:`~lazy_torchrl.agents.make_sac_agent` with the actor on
  ``("lazy", "augmented")`` and the critics on ``"observation"``;
* ``sac_<variant>`` for every :data:`~lazy_torchrl.agents.SAC_VARIANTS` (``sac_delay_free``,
  ``sac_normal``, ``sac_lazy_augmented``): :func:`~lazy_torchrl.agents.make_sac_variant_agent`;
* ``delayed_sac_<retiming>`` (``ordered``, ``unordered``, ``lazy``, ``newest``):
  :func:`~lazy_torchrl.agents.make_delayed_sac_agent`;
* ``dcac_<retiming>`` (``newest``, ``ordered``, ``unordered``): :func:`~lazy_torchrl.agents.make_dcac_agent`;
  ``dcac_rlrd``: the same on the newest stream in rlrd's setting (``recipes/dcac_rlrd.py``, whose
  config sets full windows, the action delay and the delayed ``done``).

The recipes, ``recipes/train.py``, playback (:func:`~lazy_torchrl.trainers.load_policy`,
:func:`~lazy_torchrl.trainers.make_eval_env`) and the tests look algorithms up here
(:func:`agent_spec`, :func:`spec_of`): no script re-encodes what an algorithm is.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from torchrl.envs import EnvBase

from ..envs.factories import action_delay_of, lazy_kwargs_of
from ..modules.forward_model import STREAM_LAYOUTS
from .agent import Agent
from .dcac_agent import DCAC_RETIMINGS, make_dcac_agent
from .delayed_sac import make_delayed_sac_agent
from .sac import SAC_VARIANTS, make_sac_agent, make_sac_variant_agent

__all__ = ["ALGORITHMS", "RECIPES", "AgentSpec", "agent_spec", "config_value", "recipe_of", "spec_of"]


def config_value(config: Mapping, dotted: str, *, where: str = "config"):
    """``config["a"]["b"]`` for ``dotted="a.b"`` in a plain run config (e.g. ``summary.json``'s ``"config"``).

    Args:
        config (mapping): the run's resolved config.
        dotted (str): the key, its parts joined by dots.

    Keyword Args:
        where (str): names the config's source in the error message (e.g. the policy file).

    Raises:
        ValueError: the key is absent (the message names it and ``where``).

    Examples:
        >>> from lazy_torchrl.agents.registry import config_value
        >>> config_value({"network": {"hidden": [8, 8]}}, "network.hidden")
        [8, 8]
        >>> config_value({}, "network.hidden", where="run/policy.pt")
        Traceback (most recent call last):
        ...
        ValueError: run/policy.pt: the run config has no 'network.hidden' (is it a lazy_torchrl run's config?)
    """
    value = config
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            raise ValueError(f"{where}: the run config has no {dotted!r} (is it a lazy_torchrl run's config?)")
        value = value[part]
    return value


def _present(config: Mapping, keys: Mapping[str, str]) -> dict:
    """``{keyword: value}`` for the dotted ``keys`` a plain run config has (a missing one is left out)."""
    out = {}
    for keyword, dotted in keys.items():
        try:
            out[keyword] = _plain(config_value(config, dotted))
        except ValueError:
            continue
    return out


def _plain(value):
    """A list for a sequence read from a config (a resolved config's lists are lists already)."""
    return list(value) if isinstance(value, (list, tuple)) else value


@dataclass(frozen=True)
class AgentSpec:
    """What one algorithm is: the recipe, the stream it acts on, its own config keys, its agent builder.

    Args:
        name (str): the algorithm's name, a run config's ``algorithm``.
        recipe (str): the script that trains it, ``recipes/<recipe>.py``: ``"lazy_bpql"``, ``"sac"``,
            ``"delayed_sac"`` or ``"dcac"``.
        label (str): how the learning curve's title names it (e.g. ``"SAC (normal)"``).
        retiming (str or None): the re-timer of :func:`~lazy_torchrl.envs.make_env` whose stream the
            agent acts on; ``None``: the delay-free env.
        with_reward (bool): the re-timer also writes the reward and terminated flag of the used state.
        valid_key (nested key or None): where the policy acts (the collector and the evaluation play
            no-ops elsewhere); ``None``: always.
        builder (callable): ``builder(env, **keywords) -> Agent``, called by :meth:`build`.

    Keyword Args:
        fixed (mapping): the builder's keywords that make this algorithm (e.g. ``retiming``).
        config_keys (mapping): builder keyword → dotted run-config key: the algorithm's own settings
            (those of every agent, ``network``, ``loss``, ``optim``, are the recipes' ``sac_kwargs``).
        policy_keys (mapping): builder keyword → dotted run-config key: the settings that shape the
            acting policy, all that :func:`~lazy_torchrl.trainers.load_policy` reads.
        lazy_group (bool): its env reads the config's ``lazy`` group (``LazyRetiming``'s settings).
        action_delays (bool or str): it supports the config's ``action_delay``: ``True`` as the lazy
            agent's ``LazyActuation`` (``make_env(action_delay=...)``), ``"sent"`` as rlrd's actuator,
            ``RandomActionDelay`` (``make_env(sent_action_delay=...)``, DC/AC).
        optional_keys (mapping): builder keyword → dotted run-config key, like :attr:`config_keys`,
            left to the builder's default where the config lacks it.
        env_keys (mapping): :func:`~lazy_torchrl.envs.make_env` keyword → dotted run-config key: the
            algorithm's own env settings (DC/AC's ``delayed_done``); a config without the key (a run
            saved before it existed) gets ``make_env``'s default.

    Examples:
        >>> from lazy_torchrl.agents import agent_spec
        >>> from lazy_torchrl.envs import make_env
        >>> spec = agent_spec("dcac_ordered")
        >>> spec.recipe, spec.retiming, spec.with_reward, spec.valid_key
        ('dcac', 'ordered', True, ('ordered', 'valid'))
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}, **spec.env_kwargs({}))
        >>> agent = spec.build(env, hidden=(8,))
        >>> agent.policy.in_keys, agent.slice_len
        ([('ordered', 'augmented')], 2)
        >>> spec.agent_kwargs({"dcac": {"actor_weight": 0.2, "reward_scale": 1.0, "age_one_hot": True}})
        {'actor_weight': 0.2, 'reward_scale': 1.0, 'age_one_hot': True}
    """

    name: str
    recipe: str
    label: str
    retiming: str | None
    with_reward: bool
    valid_key: Any
    builder: Callable[..., Agent]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    config_keys: Mapping[str, str] = field(default_factory=dict)
    policy_keys: Mapping[str, str] = field(default_factory=lambda: {"hidden": "network.hidden"})
    lazy_group: bool = False
    action_delays: bool | str = False
    optional_keys: Mapping[str, str] = field(default_factory=dict)
    env_keys: Mapping[str, str] = field(default_factory=dict)

    def build(self, env: EnvBase, **kwargs) -> Agent:
        """The agent: ``builder(env, **fixed, **kwargs)``.

        Args:
            env (EnvBase): an unbatched env of the algorithm's stream (its specs size the networks).

        Keyword Args:
            kwargs: the builder's other keywords (a recipe's ``sac_kwargs(cfg)`` and
                :meth:`agent_kwargs`; playback's :meth:`policy_kwargs`).
        """
        return self.builder(env, **self.fixed, **kwargs)

    def agent_kwargs(self, config: Mapping, *, where: str = "config") -> dict:
        """The algorithm's own settings from a plain run config, as :meth:`build`'s keywords (:attr:`config_keys`,
        and the :attr:`optional_keys` the config has)."""
        out = {k: _plain(config_value(config, key, where=where)) for k, key in self.config_keys.items()}
        return out | _present(config, self.optional_keys)

    def policy_kwargs(self, config: Mapping, *, where: str = "config") -> dict:
        """The settings that shape the acting policy from a plain run config (:attr:`policy_keys`)."""
        return {k: _plain(config_value(config, key, where=where)) for k, key in self.policy_keys.items()}

    def env_kwargs(self, config: Mapping) -> dict:
        """:func:`~lazy_torchrl.envs.make_env`'s keywords for the algorithm's env from a plain run config:
        ``retiming``, ``with_reward``, ``retiming_kwargs`` (the ``lazy`` group, if it reads it:
        :func:`~lazy_torchrl.envs.lazy_kwargs_of`) and ``action_delay`` (if it supports them:
        :func:`~lazy_torchrl.envs.action_delay_of`) and its :attr:`env_keys`. An estimated bound is
        left to the caller (:func:`~lazy_torchrl.envs.with_calibrated_bound`)."""
        return dict(
            retiming=self.retiming,
            with_reward=self.with_reward,
            retiming_kwargs=lazy_kwargs_of(config) if self.lazy_group else {},
            action_delay=action_delay_of(config) if self.action_delays is True else None,
            **self.env_options(config),
        )

    def env_options(self, config: Mapping) -> dict:
        """The algorithm's own :func:`~lazy_torchrl.envs.make_env` keywords from a plain run config: its
        :attr:`env_keys` the config has, and ``sent_action_delay`` (``action_delays="sent"``)."""
        out = _present(config, self.env_keys)
        if self.action_delays == "sent":
            out["sent_action_delay"] = action_delay_of(config)
        return out

    def title(self, config: Mapping) -> str:
        """The learning curve's title: the algorithm, the task, the delays (and action delays)."""
        env = config_value(config, "env.name")
        if self.retiming is None:
            return f"{self.label}, {env}, no delays"
        delay = config_value(config, "delay")
        title = f"{self.label}, {env}, {delay['kind']} delays, o_max={delay['o_max']}"
        action_delay = action_delay_of(config) if self.action_delays else None
        if action_delay is not None:
            title += f", {action_delay['kind']} action delays, a_max={action_delay['a_max']}"
        return title


def _sac_variant_agent(env: EnvBase, *, variant: str, **kwargs) -> Agent:
    return make_sac_variant_agent(variant, env, **kwargs)


def _registry() -> dict[str, AgentSpec]:
    lazy = dict(
        recipe="lazy_bpql",
        label="lazy-BPQL",
        retiming="lazy",
        with_reward=False,
        valid_key=("lazy", "valid"),
        builder=make_sac_agent,
        fixed={"actor_key": ("lazy", "augmented"), "critic_key": "observation"},
        lazy_group=True,
        action_delays=True,
    )
    specs = [AgentSpec("lazy_bpql", **lazy), AgentSpec("bpql_constant", **lazy)]
    for v in SAC_VARIANTS.values():
        specs.append(
            AgentSpec(
                f"sac_{v.name}",
                "sac",
                f"SAC ({v.name})",
                v.retiming,
                v.with_reward,
                v.valid_key,
                _sac_variant_agent,
                fixed={"variant": v.name},
            )
        )
    model = {"model_hidden": "model.hidden", "model_normalize": "model.normalize"}
    for r in STREAM_LAYOUTS:
        specs.append(
            AgentSpec(
                f"delayed_sac_{r}",
                "delayed_sac",
                f"delayed-SAC ({r})",
                r,
                False,
                (r, "valid"),
                make_delayed_sac_agent,
                fixed={"retiming": r},
                config_keys={
                    "model_hidden": "model.hidden",
                    "model_lr": "model.lr",
                    "model_normalize": "model.normalize",
                },
                policy_keys={"hidden": "network.hidden", **model},
                # the unordered agent's reading (UnorderedRetiming(informed=...)); a run saved without the key: informed
                env_keys={"informed": "unordered.informed"} if r == "unordered" else {},
            )
        )
    for r in DCAC_RETIMINGS:
        specs.append(
            AgentSpec(
                f"dcac_{r}",
                "dcac",
                f"DC/AC ({r})",
                r,
                True,
                (r, "valid"),
                make_dcac_agent,
                fixed={"retiming": r},
                config_keys={
                    "actor_weight": "dcac.actor_weight",
                    "reward_scale": "dcac.reward_scale",
                    "age_one_hot": "dcac.age_one_hot",
                },
                optional_keys={"full_windows": "dcac.full_windows"},
                policy_keys={"hidden": "network.hidden", "age_one_hot": "dcac.age_one_hot"},
                action_delays="sent",
                env_keys={"delayed_done": "dcac.delayed_done"},
            )
        )
    # DC/AC in rlrd's setting (recipes/config/algo/dcac_rlrd.yaml): the newest stream, full windows,
    # actions delayed by 1-2 steps, the episode ending when the stream shows the terminal state
    dcac = next(s for s in specs if s.name == "dcac_newest")
    specs.append(replace(dcac, name="dcac_rlrd", recipe="dcac_rlrd", label="DC/AC (rlrd's setting)"))
    return {s.name: s for s in specs}


#: every algorithm the recipes train, by name (a run config's ``algorithm``)
ALGORITHMS: dict[str, AgentSpec] = _registry()
#: the recipes (``recipes/<recipe>.py``) that train them
RECIPES: tuple[str, ...] = tuple(dict.fromkeys(s.recipe for s in ALGORITHMS.values()))


def agent_spec(name: str, *, where: str = "config") -> AgentSpec:
    """The :class:`AgentSpec` of algorithm ``name`` (one of :data:`ALGORITHMS`).

    Args:
        name (str): the algorithm, e.g. ``"lazy_bpql"``, ``"sac_normal"``, ``"delayed_sac_ordered"``.

    Keyword Args:
        where (str): names the name's source in the error message.

    Raises:
        ValueError: an unknown name (the message lists the known ones).

    Examples:
        >>> from lazy_torchrl.agents import agent_spec
        >>> spec = agent_spec("sac_normal")
        >>> spec.recipe, spec.retiming, spec.valid_key
        ('sac', 'ordered', ('ordered', 'fresh'))
        >>> agent_spec("ppo")
        Traceback (most recent call last):
        ...
        ValueError: config: unknown algorithm 'ppo': one of lazy_bpql, bpql_constant, sac_delay_free, ...
    """
    spec = ALGORITHMS.get(name) if isinstance(name, str) else None
    if spec is None:
        raise ValueError(f"{where}: unknown algorithm {name!r}: one of {', '.join(ALGORITHMS)}")
    return spec


def spec_of(config: Mapping, *, where: str = "config") -> AgentSpec:
    """The :class:`AgentSpec` of the algorithm a run config names (its ``algorithm``).

    Args:
        config (mapping): a run's config (``summary.json``'s ``"config"``, or a recipe config).

    Keyword Args:
        where (str): names the config's source in error messages (e.g. the policy file).

    Raises:
        ValueError: no ``algorithm``, or an unknown one.

    Examples:
        >>> from lazy_torchrl.agents import spec_of
        >>> spec_of({"algorithm": "delayed_sac_unordered"}).fixed
        {'retiming': 'unordered'}
    """
    return agent_spec(config_value(config, "algorithm", where=where), where=where)


def recipe_of(config: Mapping, *, where: str = "config") -> str:
    """Which recipe trained a run: one of :data:`RECIPES`, from its config's ``algorithm``.

    Args:
        config (mapping): the run's resolved config (``summary.json``'s ``"config"``).

    Keyword Args:
        where (str): names the config's source in error messages (e.g. the policy file).

    Raises:
        ValueError: no ``algorithm``, or an unknown one.

    Examples:
        >>> from lazy_torchrl.agents import recipe_of
        >>> recipe_of({"algorithm": "lazy_bpql"}), recipe_of({"algorithm": "sac_normal", "variant": "normal"})
        ('lazy_bpql', 'sac')
        >>> recipe_of({"algorithm": "ppo"})
        Traceback (most recent call last):
        ...
        ValueError: config: unknown algorithm 'ppo': one of lazy_bpql, bpql_constant, sac_delay_free, ...
    """
    return spec_of(config, where=where).recipe
