"""``calibrate_bound``: the one bound estimate of an ``agent_o_max=auto`` run, which every env of the
run uses (the collection workers, the evaluation env, the playback env), from the first step.

Left to estimate its own bound, the evaluation env, which steps only during evaluations, would act
with ``o_cap`` for the many short episodes its own warm-up takes: an ``auto`` run's evaluation would
measure the untrained warm-up policy (benchmarks/results/unknown_bound_inverted_pendulum).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from lazy_torchrl import LazyRetiming
from lazy_torchrl.envs import calibrate_bound
from lazy_torchrl.trainers.playback import make_eval_env
from recipe_utils import lazy_kwargs, make_envs

ROOT = Path(__file__).resolve().parents[2]
DELAY = {"kind": "uniform", "o_max": 3}
LAZY = {"o_cap": 8, "warmup": 300, "quantile": 1.0, "margin": 1, "on_missing": "hold"}


def _lazy(env) -> LazyRetiming:
    (lazy,) = [t for t in env.transform if isinstance(t, LazyRetiming)]
    return lazy


def _valid_from(env, bound) -> bool:
    """Whether every frame of a rollout has a valid lazy state exactly from episode step ``bound`` on
    (every delay is below ``bound``: the state due has always arrived), with episodes that reach it."""
    td = env.rollout(40, lambda td: td.set("action", env.action_spec.zero()), break_when_any_done=False)
    steps, valid = td["next", "step_count"], td["next", "lazy", "valid"]
    return bool((steps >= bound).any()) and torch.equal(valid, steps >= bound)


def test_estimate_is_the_delays_bound_plus_margin_and_deterministic():
    est = calibrate_bound(DELAY, LAZY, seed=3)
    assert est == 4  # every delay 0..3 is seen in 300 steps: quantile 1.0 gives 3, margin 1
    assert calibrate_bound({**DELAY, "agent_o_max": 9}, {**LAZY, "estimate": 7}, seed=3) == est


def test_calibration_leaves_the_global_rng_alone():
    torch.manual_seed(0)
    before = torch.get_rng_state()
    calibrate_bound({"kind": "geometric", "o_max": 8, "p": 0.5}, {**LAZY, "quantile": 0.9}, seed=0)
    assert torch.equal(torch.get_rng_state(), before)


def test_no_reset_cuts_a_long_delay_short():
    # truncated geometric on 0..30 with 99% of the delays <= 10: the 0.99-quantile is 10 (9 or 11 by
    # sampling), plus margin 1. (From the arrivals alone, in random-action InvertedPendulum episodes,
    # whose resets drop the packets in flight, the same warm-up gave 7 or 8.)
    delay = {"kind": "geometric", "o_max": 30, "p": 0.3418}
    estimates = [calibrate_bound(delay, {"o_cap": 30, "warmup": 1000}, seed=s) for s in range(4)]
    assert all(10 <= e <= 12 for e in estimates), estimates


@pytest.mark.parametrize("workers, mode", [(1, "sync"), (2, "sync"), (2, "overlap")])
def test_every_env_of_an_auto_run_uses_the_one_estimate_from_its_first_step(workers, mode, tmp_path):
    overrides = [
        f"collector.mode={mode}",  # overlap: the collector's process builds the train env from a factory
        "env=inverted_pendulum",
        "delay.kind=uniform",
        "delay.o_max=3",
        "delay.agent_o_max=auto",
        *(f"lazy.{k}={v}" for k, v in LAZY.items()),
        f"collector.num_workers={workers}",
        "seed=1",
        f"logger.dir={tmp_path}",
    ]
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("lazy_bpql", overrides=overrides)
    train_env, eval_env = make_envs(cfg, "lazy", retiming_kwargs=lazy_kwargs(cfg))
    if mode == "overlap":
        train_env = train_env()  # what the collector's process builds
    try:
        assert _lazy(eval_env).estimate == 4 and _lazy(eval_env).bounds.tolist() == 4
        assert eval_env.observation_spec["lazy", "augmented"].shape == (4 + 8,)  # o_cap action slots
        assert _valid_from(eval_env, 4)  # not o_cap = 8: the estimate holds from the first episode
        train_env.set_seed(0)
        assert _valid_from(train_env, 4)  # in every collection worker too
    finally:
        train_env.close()
        eval_env.close()
    playback = make_eval_env(OmegaConf.to_container(cfg, resolve=True))  # recipes/evaluate.py: the same bound
    assert _lazy(playback).estimate == 4
