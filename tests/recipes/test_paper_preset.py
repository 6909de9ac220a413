"""``preset=paper`` starts the temperature at Table 10's 0.2 and tunes it to ``-dim A``; the defaults
start it at 1.0 (the official BPQL code); DC/AC keeps its fixed 0.2 under the preset."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from recipe_utils import sac_kwargs

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "recipes" / "config")


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name=name, overrides=overrides)


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("lazy_bpql", ["preset=paper"]),
        ("sac", ["preset=paper"]),
        ("delayed_sac", ["preset=paper"]),
        ("train", ["algo=lazy_bpql", "preset=paper"]),
        ("train", ["algo=bpql_constant", "preset=paper"]),
    ],
)
def test_paper_preset_starts_a_tuned_temperature_at_table_10s_value(name, overrides):
    cfg = _compose(name, overrides)
    kwargs = sac_kwargs(cfg)
    assert (kwargs["alpha_init"], kwargs["fixed_alpha"]) == (0.2, False)
    assert cfg.loss.target_entropy in (None, "auto") or float(cfg.loss.target_entropy) < 0
    assert cfg.collector.total_frames == 1_000_000  # the rest of the preset still applies


def test_defaults_start_the_tuned_temperature_at_one():
    kwargs = sac_kwargs(_compose("train", ["algo=lazy_bpql"]))
    assert (kwargs["alpha_init"], kwargs["fixed_alpha"]) == (1.0, False)


def test_paper_preset_keeps_dcac_fixed_temperature():
    kwargs = sac_kwargs(_compose("train", ["algo=dcac_newest", "preset=paper"]))
    assert (kwargs["alpha_init"], kwargs["fixed_alpha"]) == (0.2, True)


def test_an_explicit_temperature_overrides_the_preset():
    kwargs = sac_kwargs(_compose("lazy_bpql", ["preset=paper", "loss.alpha_init=1.0"]))
    assert kwargs["alpha_init"] == 1.0
