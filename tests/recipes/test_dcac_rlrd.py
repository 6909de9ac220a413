"""``recipes/train.py algo=dcac_rlrd``: DC/AC in rlrd's setting (newest stream, full windows, actions
applied 1-2 steps late, the episode ending when the stream shows the terminal state); each of the
three settings put back to our default by one override that changes that setting alone; a tiny run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from lazy_torchrl.agents import spec_of
from recipe_utils import _resolved, make_envs, sac_kwargs
from tests import _launcher

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = str(ROOT / "recipes" / "config")
BASE = ["algo=dcac_rlrd", "delay.o_max=3", "collector.num_workers=1", "logger.dir=unused"]

#: the override that puts one of rlrd's settings back to our default -> the config keys it changes
ABLATIONS = {
    "dcac.full_windows=false": {"dcac.full_windows"},
    "action_delay.kind=none": {"action_delay.kind"},
    "dcac.delayed_done=false": {"dcac.delayed_done"},
}


def _config(*overrides: str) -> dict:
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="train", overrides=[*BASE, *overrides])


def _flat(tree, prefix="") -> dict:
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}
    return {prefix[:-1]: tree}


def _built(cfg):
    """What the config builds: the agent's sampler, the eval env's transforms, the augmented size."""
    run_config = _resolved(cfg)
    spec = spec_of(run_config)
    _train, env = make_envs(cfg, spec)
    agent = spec.build(env, **spec.agent_kwargs(run_config), **sac_kwargs(cfg))
    inner = env.base_env.transform if hasattr(env.base_env, "transform") else []
    names = [type(t).__name__ for t in (*inner, *env.transform)]
    return agent, names, env.observation_spec["newest", "augmented"].shape[-1]


def test_the_preset_sets_rlrds_setting():
    cfg = _config()
    assert cfg.algorithm == "dcac_rlrd" and cfg.dcac.retiming == "newest"
    assert cfg.dcac.full_windows is True and cfg.dcac.delayed_done is True
    assert (cfg.action_delay.kind, cfg.action_delay.a_min, cfg.action_delay.a_max) == ("uniform", 1, 2)
    agent, names, size = _built(cfg)
    assert agent.sampler.partial is False
    assert {"HoldTerminal", "RandomActionDelay", "DelayedDone"} <= set(names) and "LazyActuation" not in names
    # |S| + (o_max + a_max) |A| + the age and the action age; K = o_max + a_max
    assert size == 4 + (3 + 2) + 2 and agent.slice_len == 3 + 2
    assert (sac_kwargs(cfg)["alpha_init"], sac_kwargs(cfg)["fixed_alpha"]) == (0.2, True)  # DC/AC's own


@pytest.mark.parametrize("override", sorted(ABLATIONS))
def test_each_ablation_changes_exactly_its_setting(override):
    preset, ablated = _flat(_resolved(_config())), _flat(_resolved(_config(override)))
    changed = {k for k in preset.keys() | ablated.keys() if preset.get(k) != ablated.get(k)}
    assert changed == ABLATIONS[override]
    agent, names, size = _built(_config(override))
    assert agent.sampler.partial is (override == "dcac.full_windows=false")
    assert ("RandomActionDelay" in names) is (override != "action_delay.kind=none")
    assert ("DelayedDone" in names and "HoldTerminal" in names) is (override != "dcac.delayed_done=false")
    assert size == 4 + 3 + (0 + 1 if override == "action_delay.kind=none" else 2 + 2)  # the action age too


def test_our_dcac_has_none_of_them():
    agent, names, _ = _built(_config("algo=dcac_newest"))
    assert agent.sampler.partial is True
    assert not {"HoldTerminal", "RandomActionDelay", "DelayedDone"} & set(names)


def _tiny_command(run_dir: Path) -> list[str]:
    return [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        "algo=dcac_rlrd",
        "delay.o_max=3",
        "collector.num_workers=1",
        "collector.total_frames=400",
        "collector.frames_per_batch=100",
        "collector.init_random_frames=200",
        "optim.batch_size=8",
        "optim.update_after=100",
        "network.hidden=[16]",
        "eval.every=200",
        "eval.episodes=1",
        "eval.max_steps=50",
        "checkpoint.every=200",
        "threads=1",  # one learner thread (conftest's one-thread rule), not threads: auto's 2
        "progress=false",
        f"hydra.run.dir={run_dir}",
    ]


def _tiny_run(run_dir: Path) -> tuple[dict, dict]:
    """A tiny run in ``run_dir`` (forked from the tests' fork server): its summary and policy weights."""
    import torch

    out = _launcher.run(_tiny_command(run_dir), cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    return summary, torch.load(run_dir / "policy.pt", weights_only=True)["state_dict"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[dict, dict]:
    return _tiny_run(tmp_path_factory.mktemp("dcac_rlrd") / "run")


@pytest.mark.slow
@pytest.mark.xdist_group("dcac_rlrd_tiny_run")  # one worker builds the module's run
def test_tiny_run(tiny_run):
    summary, _ = tiny_run
    assert summary["frames"] == 400 and summary["updates"] > 0
    config = summary["config"]
    assert config["algorithm"] == "dcac_rlrd" and config["dcac"]["full_windows"] and config["dcac"]["delayed_done"]


@pytest.mark.slow
@pytest.mark.xdist_group("dcac_rlrd_tiny_run")
def test_tiny_run_learns_from_the_total_delay_and_is_deterministic(tmp_path, tiny_run):
    """Two runs of the same config: the same frames, buffer, updates, evaluation and policy weights; the
    policy reads [s, (o_max + a_max) slots, age, β] with both delays one-hot encoded."""
    import torch

    (first, weights), (second, again) = tiny_run, _tiny_run(tmp_path / "b")
    assert first["updates"] > 0
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert first[key] == second[key], key
    assert weights.keys() == again.keys() and all(torch.equal(weights[k], again[k]) for k in weights)
    layer = next(v for k, v in weights.items() if k.endswith("weight"))
    assert layer.shape[-1] == 4 + (3 + 2) + 2 * (3 + 2 + 1)  # |S| + the slots + one-hot age and β
