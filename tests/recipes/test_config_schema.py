"""The recipe configs' schema (``recipes/config_schema.py``): a misspelt key or a value of the wrong type
fails when the config is composed, naming the key, before anything is built; every recipe config is
typed by it and composes to the YAML's values."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import config_schema
from tests import _launcher

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = str(ROOT / "recipes" / "config")
RECIPES = {
    "lazy_bpql": config_schema.LazyBPQLConfig,
    "sac": config_schema.SACConfig,
    "delayed_sac": config_schema.DelayedSACConfig,
    "dcac": config_schema.DCACConfig,
}


def _compose(name: str, *overrides: str):
    with initialize_config_dir(CONFIG_DIR, version_base="1.3"):
        return compose(name, overrides=list(overrides))


def _message(error: BaseException) -> str:
    """The error's message and those of its causes (Hydra wraps OmegaConf's validation error)."""
    parts = []
    while error is not None:
        parts.append(str(error))
        error = error.__cause__
    return "\n".join(parts)


@pytest.mark.parametrize("recipe", [*RECIPES, "train"])
@pytest.mark.parametrize(
    "override, key",
    [
        ("optim.bach_size=1", "optim.bach_size"),  # misspelt
        ("collector.total_frames=abc", "collector.total_frames"),  # not an int
        ("collector.async=maybe", "collector.async"),  # not a bool
        ("network.hidden=[64,wide]", "network.hidden"),  # not a list of ints
        ("delay.agent_o_max=1.5", "delay.agent_o_max"),  # a bound, auto or null
        ("sed=1", "sed"),  # misspelt, at the top
    ],
)
def test_a_misspelt_key_or_a_wrong_type_fails_at_compose_time_naming_the_key(recipe, override, key):
    with pytest.raises(ConfigCompositionException) as error:
        _compose(recipe, override)
    assert key in _message(error.value)


@pytest.mark.parametrize(
    "recipe, override",
    [("lazy_bpql", "lazy.o_cap=ten"), ("delayed_sac", "model.normalize=sometimes"), ("dcac", "dcac.actor_weight=high")],
)
def test_the_recipes_own_keys_are_typed(recipe, override):
    key = override.split("=")[0]
    with pytest.raises(ConfigCompositionException) as error:
        _compose(recipe, override)
    assert key in _message(error.value)


def test_evaluate_config_is_typed():
    with pytest.raises(ConfigCompositionException) as error:
        _compose("evaluate", "episodes=many")
    assert "episodes" in _message(error.value)
    assert _compose("evaluate", "true_state=no").true_state == "no"  # evaluate.py names this one itself


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_recipe_config_is_typed_by_its_schema_and_keeps_the_yaml_values(recipe):
    cfg = _compose(recipe, "logger.dir=run")
    assert OmegaConf.get_type(cfg.collector) is config_schema.CollectorSchema
    assert OmegaConf.get_type(cfg.optim) is config_schema.OptimSchema
    own = {
        "lazy_bpql": ("lazy", config_schema.LazySchema),
        "delayed_sac": ("model", config_schema.ModelSchema),
        "dcac": ("dcac", config_schema.DCACSchema),
    }
    if recipe in own:
        section, schema = own[recipe]
        assert OmegaConf.get_type(cfg[section]) is schema
    # the values are the YAML's: common.yaml's, then the recipe's own file
    common = OmegaConf.load(Path(CONFIG_DIR) / "common.yaml")
    resolved = OmegaConf.to_container(cfg, resolve=True)
    for section in ("collector", "optim", "network", "eval", "checkpoint", "action_delay"):
        assert resolved[section] == OmegaConf.to_container(common[section]), section
    assert set(resolved) == {f.name for f in dataclasses.fields(RECIPES[recipe])}


def test_a_script_stops_before_building_anything(tmp_path):
    run = tmp_path / "run"
    out = _launcher.run(
        [sys.executable, str(ROOT / "recipes" / "sac.py"), "optim.bach_size=1", f"hydra.run.dir={run}"],
        cwd=ROOT,
        timeout=300,
    )
    assert out.returncode != 0 and "optim.bach_size" in out.stderr
    assert not run.exists() or not any(run.rglob("*"))
