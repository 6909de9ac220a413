"""The agent registry (``lazy_torchrl.agents.registry``): every ``algo=`` of ``recipes/train.py`` is a
registered algorithm trained by its recipe; every algorithm's agent builds on its own env, acts on
its stream and reads what its valid key flags; unknown names are refused with the known ones."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import recipe_utils  # noqa: F401  (registers the config schema the recipe configs list first)
from lazy_torchrl.agents import ALGORITHMS, RECIPES, Agent, agent_spec, recipe_of, spec_of
from lazy_torchrl.envs import make_env

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = ROOT / "recipes" / "config"
ALGOS = sorted(p.stem for p in (CONFIG_DIR / "algo").glob("*.yaml"))


def _compose(name: str, *overrides: str) -> dict:
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(name, overrides=[*overrides, "logger.dir=run", "network.hidden=[8]", "delay.o_max=2"])
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_train_algo_is_registered_and_trained_by_its_recipe(algo):
    config = _compose("train", f"algo={algo}")
    spec = spec_of(config)
    assert algo in ALGORITHMS and spec.recipe == agent_spec(algo).recipe == recipe_of(config)
    recipe_file = OmegaConf.load(CONFIG_DIR / "algo" / f"{algo}.yaml").defaults[0]  # /lazy_bpql, /sac, ...
    assert recipe_file == f"/{spec.recipe}" and spec.recipe in RECIPES


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_algorithm_builds_an_agent_acting_on_its_stream(name, one_thread):
    spec = agent_spec(name)
    # the recipe's key that picks the algorithm (its config's `algorithm` is made of it)
    key = {"sac": "variant", "delayed_sac": "retiming", "dcac": "dcac.retiming"}.get(spec.recipe)
    value = spec.fixed.get(key.split(".")[-1]) if key else None
    config = _compose(spec.recipe, *([f"{key}={value}"] if key else []))
    assert spec_of(config).name == (name if name != "bpql_constant" else "lazy_bpql")
    delay = None if spec.retiming is None else config["delay"]  # the delay-free env has none
    env = make_env(config["env"]["name"], {}, delay, **spec.env_kwargs(config))
    agent = spec.build(env, **{**spec.agent_kwargs(config), **spec.policy_kwargs(config)})
    assert isinstance(agent, Agent)
    keys = set(env.observation_spec.keys(True, True))
    assert set(agent.policy.in_keys) <= keys
    assert spec.valid_key is None if spec.retiming is None else spec.valid_key in keys
    if spec.retiming is not None:
        assert {k[0] for k in agent.policy.in_keys if isinstance(k, tuple)} == {spec.retiming}
    assert spec.title(config).startswith(f"{spec.label}, InvertedPendulum-v5, ")


def test_unknown_algorithm_names_the_known_ones():
    with pytest.raises(ValueError, match=r"run/policy.pt: unknown algorithm 'ppo': one of lazy_bpql, bpql_constant"):
        agent_spec("ppo", where="run/policy.pt")
    with pytest.raises(ValueError, match=r"the run config has no 'algorithm'"):
        spec_of({})


def test_the_unordered_agents_reading_comes_from_its_config_and_old_runs_stay_informed():
    from lazy_torchrl import UnorderedRetiming
    from lazy_torchrl.envs import make_env

    spec = spec_of({"algorithm": "delayed_sac_unordered"})
    delay = {"kind": "uniform", "o_max": 2}
    for config, informed in (({"unordered": {"informed": False}}, False), ({}, True)):
        kwargs = spec.env_kwargs(config)
        assert kwargs.get("informed", True) is informed
        env = make_env("InvertedPendulum-v5", delay=delay, **kwargs)
        (retimer,) = [t for t in env.transform if isinstance(t, UnorderedRetiming)]
        assert retimer.informed is informed
    assert "informed" not in spec_of({"algorithm": "delayed_sac_ordered"}).env_kwargs(
        {"unordered": {"informed": False}}
    )
    with pytest.raises(
        ValueError, match="informed is the unordered re-timer's, got informed=False with retiming='ordered'"
    ):
        make_env("InvertedPendulum-v5", delay=delay, retiming="ordered", informed=False)
