"""What a recipe checks before it builds anything: ``resume=true`` needs a checkpoint in the run
folder, and a bad config value is named by its dotted key (``delay.o_max``), not by the keyword of
the library call it reaches (``o_max``, or ``o`` for a constant delay).

The recipes are called in this process (``main(cfg)`` with a composed config); the env factories
are replaced by one that fails the test, so a check that comes after an env is built fails too.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from lazy_torchrl.trainers.checkpoint import CheckpointError

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "recipes" / "config")
RECIPES = ("lazy_bpql", "sac", "delayed_sac", "dcac")


@pytest.fixture
def no_env(monkeypatch):
    """The recipes' env factories fail the test: nothing may be built."""
    from lazy_torchrl.envs import run_envs  # what recipe_utils.make_envs builds the envs with

    def built(*args, **kwargs):
        raise AssertionError("an env was built")

    for name in ("make_env", "make_parallel_env", "make_serial_env", "with_calibrated_bound"):
        monkeypatch.setattr(run_envs, name, built)
    threads = torch.get_num_threads()  # setup() sets the learner's threads
    yield
    torch.set_num_threads(threads)


def _main(recipe: str, run_dir: Path, *overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(recipe, overrides=[*overrides, f"logger.dir={run_dir}"])
    return importlib.import_module(recipe).main(cfg)


@pytest.mark.parametrize("recipe", RECIPES)
def test_resume_true_without_a_checkpoint_stops_before_anything_is_built(tmp_path, no_env, recipe):
    for run_dir in (tmp_path / "mistyped", tmp_path / "empty"):
        if run_dir.name == "empty":
            run_dir.mkdir()
        with pytest.raises(CheckpointError, match=re.escape(f"run folder {run_dir} holds no checkpoint")):
            _main(recipe, run_dir, "resume=true")
    assert not (tmp_path / "mistyped").exists() and not list((tmp_path / "empty").iterdir())


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["delay.o_max=-1"], "delay.o_max must be >= 0, got delay.o_max=-1"),
        (["preset=constant_delay", "delay.o_max=-1"], "delay.o_max must be >= 0, got delay.o_max=-1"),
        (["delay.kind=geometric", "delay.p=2.0"], "delay.p must be in (0, 1], got delay.p=2.0"),
        (["action_delay.kind=uniform", "action_delay.a_max=-1"], "action_delay.a_max must be >= 0"),
        (["collector.total_frames=0"], "collector.total_frames must be a positive int, got collector.total_frames=0"),
        (["eval.every=1500"], "eval.every=1500 must be a multiple of collector.frames_per_batch=1000"),
    ],
)
def test_a_bad_config_value_is_named_by_its_key(tmp_path, no_env, overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        _main("lazy_bpql", tmp_path / "run", *overrides)
