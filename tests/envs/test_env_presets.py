"""The ``env=`` presets (``recipes/config/env/*.yaml``): gymnasium ``-v5`` tasks set as close to the
paper's ``-v3`` (mujoco-py >= 2, contact forces all zeros) as their keyword arguments allow."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf

ENV_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config" / "env"

# preset: (gymnasium id, the keyword arguments it must set, state size, action size)
PRESETS = {
    "ant": ("Ant-v5", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}, 27, 8),
    "halfcheetah": ("HalfCheetah-v5", {}, 17, 6),
    "hopper": ("Hopper-v5", {}, 11, 3),
    "humanoid": ("Humanoid-v5", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}, 270, 17),
    "inverted_pendulum": ("InvertedPendulum-v5", {}, 4, 1),
    "walker2d": ("Walker2d-v5", {"xml_file": "walker2d.xml"}, 17, 6),
}

# the -v3 (-v2 for InvertedPendulum) settings the presets keep: v5's attribute -> v3's value
V3_SETTINGS = {
    "ant": {
        "frame_skip": 5,
        "_ctrl_cost_weight": 0.5,
        "_healthy_reward": 1.0,
        "_healthy_z_range": (0.2, 1.0),
        "_reset_noise_scale": 0.1,
        "_contact_cost_weight": 0.0,
    },
    "halfcheetah": {
        "frame_skip": 5,
        "_forward_reward_weight": 1.0,
        "_ctrl_cost_weight": 0.1,
        "_reset_noise_scale": 0.1,
    },
    "hopper": {
        "frame_skip": 4,
        "_ctrl_cost_weight": 1e-3,
        "_healthy_reward": 1.0,
        "_healthy_z_range": (0.7, float("inf")),
        "_healthy_angle_range": (-0.2, 0.2),
        "_healthy_state_range": (-100.0, 100.0),
        "_reset_noise_scale": 5e-3,
    },
    "humanoid": {
        "frame_skip": 5,
        "_forward_reward_weight": 1.25,
        "_ctrl_cost_weight": 0.1,
        "_healthy_reward": 5.0,
        "_healthy_z_range": (1.0, 2.0),
        "_reset_noise_scale": 1e-2,
        "_contact_cost_weight": 0.0,
    },
    "inverted_pendulum": {"frame_skip": 2, "_reset_noise_scale": 0.01},
    "walker2d": {
        "frame_skip": 4,
        "_ctrl_cost_weight": 1e-3,
        "_healthy_reward": 1.0,
        "_healthy_z_range": (0.8, 2.0),
        "_healthy_angle_range": (-1.0, 1.0),
        "_reset_noise_scale": 5e-3,
    },
}


def _preset(name: str):
    cfg = OmegaConf.to_container(OmegaConf.load(ENV_DIR / f"{name}.yaml"))
    return cfg["name"], cfg["kwargs"]


def _steps(env, n: int, seed: int = 0):
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return [env.step(env.action_space.sample())[-1] for _ in range(n)]


def test_every_preset_file_is_checked():
    assert sorted(p.stem for p in ENV_DIR.glob("*.yaml")) == sorted(PRESETS)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_preset_builds_the_paper_task(preset):
    env_id, expected_kwargs, state_dim, action_dim = PRESETS[preset]
    name, kwargs = _preset(preset)
    assert (name, kwargs) == (env_id, expected_kwargs)
    env = gym.make(name, **kwargs)
    try:
        assert env.observation_space.shape == (state_dim,)
        assert env.action_space.shape == (action_dim,)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (state_dim,)
        for attr, value in V3_SETTINGS[preset].items():
            assert getattr(env.unwrapped, attr) == value, attr
    finally:
        env.close()


@pytest.mark.parametrize("preset", ["ant", "humanoid"])
def test_contact_cost_is_zero_as_in_v3(preset):
    name, kwargs = _preset(preset)
    env, default = gym.make(name, **kwargs), gym.make(name)
    try:
        infos = _steps(env, 20)
        assert all(info["reward_contact"] == 0.0 for info in infos)
        if preset == "ant":  # the v5 default charges the ant's real contact forces within a few steps
            assert any(info["reward_contact"] < 0.0 for info in _steps(default, 20))
        assert default.unwrapped._contact_cost_weight > 0.0
    finally:
        env.close()
        default.close()


def _foot_friction(env) -> dict:
    model = env.unwrapped.model
    return {
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i): float(model.geom_friction[i, 0])
        for i in range(model.ngeom)
        if "foot" in (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "")
    }


def test_walker2d_has_v3_foot_friction():
    name, kwargs = _preset("walker2d")
    env, default = gym.make(name, **kwargs), gym.make(name)
    try:
        assert _foot_friction(env) == {"foot_geom": 0.9, "foot_left_geom": 1.9}  # v2-v4's feet
        assert _foot_friction(default) == {"foot_geom": 1.9, "foot_left_geom": 1.9}  # v5's
        assert np.isfinite(_steps(env, 5)[-1]["reward_ctrl"])
    finally:
        env.close()
        default.close()


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets_build_through_make_env(preset):
    from lazy_torchrl.envs import make_env

    name, kwargs = _preset(preset)
    env = make_env(name, kwargs, {"kind": "uniform", "o_max": 2}, "lazy")
    try:
        td = env.rollout(3)
        assert td["observation"].shape[-1] == PRESETS[preset][2]
    finally:
        env.close()
