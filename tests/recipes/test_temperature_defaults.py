"""The temperature each recipe config gives: tuned from 1.0 by default, 0.2 when only fixed, an
explicit ``loss.alpha_init`` kept (``sac_kwargs`` on the composed Hydra configs)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.envs import make_env
from lazy_torchrl.modules import make_bpql_modules
from lazy_torchrl.objectives import BPQLLoss
from recipe_utils import sac_kwargs

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "recipes" / "config")
SAC_RECIPES = ["lazy_bpql", "sac", "delayed_sac"]


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


@pytest.mark.parametrize("recipe", SAC_RECIPES)
@pytest.mark.parametrize(
    "overrides, fixed, alpha",
    [
        ([], False, 1.0),  # tuned from 1.0, as the official BPQL code
        (["loss.fixed_alpha=true"], True, 0.2),  # the paper's Table 10 value
        (["loss.fixed_alpha=true", "loss.alpha_init=0.5"], True, 0.5),
        (["loss.alpha_init=0.5"], False, 0.5),
    ],
)
def test_recipe_temperature_defaults(recipe, overrides, fixed, alpha):
    kwargs = sac_kwargs(_compose(recipe, overrides))
    assert (kwargs["fixed_alpha"], kwargs["alpha_init"]) == (fixed, alpha)
    assert isinstance(kwargs["alpha_init"], float)


def test_dcac_keeps_its_explicit_fixed_temperature():
    kwargs = sac_kwargs(_compose("dcac", []))
    assert (kwargs["fixed_alpha"], kwargs["alpha_init"]) == (True, 0.2)


def test_common_config_leaves_alpha_init_unset():
    common = OmegaConf.load(Path(CONFIG_DIR) / "common.yaml")
    assert common.loss.alpha_init is None and common.loss.fixed_alpha is False


@pytest.mark.parametrize(
    "loss, match",
    [
        ({"alpha_init": 0.0}, "loss.alpha_init"),
        ({"alpha_init": "big"}, "loss.alpha_init"),
        ({"alpha_init": float("inf")}, "loss.alpha_init"),
        ({"fixed_alpha": "yes"}, "loss.fixed_alpha"),
    ],
)
def test_sac_kwargs_rejects_bad_temperatures(loss, match):
    # an untyped copy: sac_kwargs' own checks (the schema rejects "big" and "yes" when a config is composed)
    cfg = OmegaConf.merge(OmegaConf.create(OmegaConf.to_container(_compose("lazy_bpql", []))), {"loss": loss})
    with pytest.raises(ValueError, match=match):
        sac_kwargs(cfg)


@pytest.mark.parametrize("fixed, alpha_init, alpha", [(False, None, 1.0), (True, None, 0.2), (True, 0.5, 0.5)])
def test_loss_and_agent_defaults_match_the_config(fixed, alpha_init, alpha):
    kwargs = {"fixed_alpha": fixed} if alpha_init is None else {"fixed_alpha": fixed, "alpha_init": alpha_init}
    loss = BPQLLoss(*make_bpql_modules(3, 5, 1, hidden=(8,)), **kwargs)
    agent = make_sac_agent(make_env("InvertedPendulum-v5"), actor_key="observation", hidden=(8,), **kwargs)
    for module in (loss, agent.loss):
        assert module.log_alpha.exp().item() == pytest.approx(alpha, rel=1e-6)
        assert module.fixed_alpha is fixed
