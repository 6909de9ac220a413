"""The lazy recipe's ``lazy`` config group: ``lazy_kwargs`` and the factories that pass it on
(``make_env``/``make_envs`` with ``retiming_kwargs``), and a tiny ``recipes/lazy_bpql.py`` run with an
estimated bound and held states (slow)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from lazy_torchrl import LazyRetiming
from lazy_torchrl.envs import make_env
from recipe_utils import lazy_kwargs
from tests import _launcher

ROOT = Path(__file__).resolve().parents[2]
CFG = OmegaConf.load(ROOT / "recipes" / "config" / "lazy_bpql.yaml")


def _with(agent_o_max=None, **lazy):
    return OmegaConf.merge(CFG, {"lazy": lazy, "delay": {"agent_o_max": agent_o_max}})


def test_defaults_keep_the_plain_lazy_agent():
    assert lazy_kwargs(CFG) == {}
    assert lazy_kwargs(OmegaConf.create({})) == {}
    assert lazy_kwargs(_with(7)) == {}  # the bound itself goes to make_env with the delay
    assert lazy_kwargs(_with(3, on_missing="hold")) == {"on_missing": "hold"}


def test_auto_passes_the_estimate_settings():
    kw = lazy_kwargs(_with("auto", o_cap=12, warmup=50, quantile=0.9, margin=2, on_missing="hold"))
    assert kw == {"on_missing": "hold", "o_cap": 12, "warmup": 50, "quantile": 0.9, "margin": 2}
    lazy = LazyRetiming("auto", **kw)
    assert (lazy.o_cap, lazy.warmup, lazy.quantile, lazy.margin, lazy.on_missing) == (12, 50, 0.9, 2, "hold")
    with pytest.raises(ValueError, match="needs o_cap"):
        LazyRetiming("auto", **lazy_kwargs(_with("auto")))


def test_make_env_passes_the_agent_bound_with_the_lazy_group():
    delay = {"kind": "geometric", "o_max": 8, "p": 0.5}
    env = make_env(
        "InvertedPendulum-v5",
        delay={**delay, "agent_o_max": 3},
        retiming_kwargs=lazy_kwargs(_with(3, on_missing="hold")),
    )
    assert env.observation_spec["lazy", "augmented"].shape == (4 + 3,)  # below the delay's bound: later states held
    with pytest.raises(ValueError, match=r"agent_o_max=3 .* must be an int >= the delay's o_max=8"):
        make_env(
            "InvertedPendulum-v5", delay={**delay, "agent_o_max": 3}
        )  # without on_missing: states would be missing
    with pytest.raises(ValueError, match=r"agent_o_max='auto' .* for the lazy re-timer only"):
        make_env("InvertedPendulum-v5", delay={**delay, "agent_o_max": "auto"}, retiming="ordered")


def test_predict_is_refused_from_a_config():
    with pytest.raises(ValueError, match=r"lazy.on_missing must be error or hold"):
        lazy_kwargs(_with(on_missing="predict"))


def test_make_env_builds_the_configured_lazy_agent():
    env = make_env(
        "InvertedPendulum-v5",
        delay={"kind": "geometric", "o_max": 8, "p": 0.5, "agent_o_max": "auto"},
        retiming_kwargs=lazy_kwargs(_with("auto", o_cap=8, warmup=20, on_missing="hold")),
    )
    (lazy,) = [t for t in env.transform if isinstance(t, LazyRetiming)]
    assert lazy.auto and lazy.on_missing == "hold"
    assert env.observation_spec["lazy", "augmented"].shape == (4 + 8,)
    assert ("lazy", "missing") in env.observation_spec.keys(True)
    env.rollout(30, break_when_any_done=False)
    assert lazy.estimate is not None and lazy.estimate <= 8


def test_playback_env_has_the_run_s_lazy_agent():
    from lazy_torchrl.trainers.playback import make_eval_env

    config = {
        "algorithm": "lazy_bpql",
        "env": {"name": "InvertedPendulum-v5", "kwargs": {}},
        "delay": {"kind": "geometric", "o_max": 30, "p": 0.34, "agent_o_max": 10},
        "lazy": {"on_missing": "hold"},
    }
    env = make_eval_env(config)
    assert env.observation_spec["lazy", "augmented"].shape == (4 + 10,)  # the trained actor's input
    assert ("lazy", "missing") in env.observation_spec.keys(True)
    del config["lazy"], config["delay"]["agent_o_max"]  # a run from before the group: the delay's bound
    assert make_eval_env(config).observation_spec["lazy", "augmented"].shape == (4 + 30,)


@pytest.mark.slow
def test_tiny_recipe_run_with_an_estimated_bound(tmp_path):
    from tests.recipes.test_recipes import ONE, TINY

    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "lazy_bpql.py"),
        *TINY,
        ONE,  # one env (the estimate in every worker: tests/envs/test_calibrate.py)
        "delay.agent_o_max=auto",
        "lazy.o_cap=4",
        "lazy.warmup=100",
        "lazy.on_missing=hold",
        f"hydra.run.dir={run_dir}",
    ]
    out = _launcher.run(cmd, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == 600 and summary["updates"] > 0
    assert summary["config"]["delay"]["agent_o_max"] == "auto" and summary["config"]["lazy"]["on_missing"] == "hold"
    from lazy_torchrl.trainers import load_policy, run_episodes

    trained = load_policy(run_dir)  # playback rebuilds the same agent (o_cap slots) with the run's estimate
    env = trained.make_env()
    assert env.observation_spec["lazy", "augmented"].shape == (4 + 4,)
    (lazy,) = [t for t in env.transform if isinstance(t, LazyRetiming)]
    assert f"calibration steps: {lazy.estimate} (o_cap 4)" in out.stdout  # the bound the run trained with
    episodes = run_episodes(env, trained.acting_policy(env), 2, max_steps=20, seed=0)
    assert len(episodes.returns) == 2


def test_an_estimated_bound_holds_late_states_by_default_and_error_stays_available():
    assert CFG.lazy.on_missing is None  # the recipe's default: decided by the bound
    assert lazy_kwargs(_with("auto", o_cap=12))["on_missing"] == "hold"
    assert lazy_kwargs(_with("auto", o_cap=12, on_missing="error"))["on_missing"] == "error"
    assert lazy_kwargs(_with(7)) == {} and lazy_kwargs(_with(7, on_missing="error")) == {}
    with pytest.raises(ValueError, match=r"lazy.on_missing must be error or hold \(or null"):
        lazy_kwargs(_with("auto", o_cap=12, on_missing="drop"))
