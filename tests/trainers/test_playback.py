"""``lazy_torchrl.trainers.playback``: a policy saved with ``save_policy`` comes back, for every recipe,
acting exactly as the trained one; its env is the run's; episodes are the trainer's evaluation's;
clear errors; the video helpers (a stand-in renderer, so that these tests run anywhere)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.record import CSVLogger

from lazy_torchrl.agents import recipe_of, spec_of
from lazy_torchrl.modules import WarmupPolicy
from lazy_torchrl.trainers import evaluate, playback
from lazy_torchrl.trainers.checkpoint import save_policy
from lazy_torchrl.trainers.playback import (
    find_render_backend,
    load_policy,
    make_eval_env,
    recording_env,
    run_episodes,
)
from recipe_utils import sac_kwargs

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"

#: name -> (recipe config, overrides): every recipe and SAC variant, small networks
ALGORITHMS = {
    "lazy_bpql": ("lazy_bpql", []),
    "sac_delay_free": ("sac", ["variant=delay_free"]),
    "sac_normal": ("sac", ["variant=normal"]),
    "sac_lazy_augmented": ("sac", ["variant=lazy_augmented"]),
    "delayed_sac_ordered": ("delayed_sac", ["retiming=ordered"]),
    "delayed_sac_unordered": ("delayed_sac", ["retiming=unordered"]),
    "dcac_newest": ("dcac", []),
}


def recipe_config(name: str, *extra: str) -> dict:
    """The resolved config of a recipe, as its run saves it (``logger.dir`` set: no Hydra run here)."""
    from hydra import compose, initialize_config_dir

    config_name, overrides = ALGORITHMS[name]
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(
            config_name, overrides=[*overrides, "network.hidden=[16]", "delay.o_max=2", "logger.dir=unused", *extra]
        )
    return OmegaConf.to_container(cfg, resolve=True)


def trained_agent(config: dict, env):
    """The agent as its recipe builds it (``recipes/*.py``: the registry's builder with the recipe's
    keys), its acting policy's weights moved off their initialisation so that loading them is visible."""
    cfg = OmegaConf.create(config)
    kwargs = sac_kwargs(cfg)
    spec = spec_of(config)
    agent = spec.build(env, **spec.agent_kwargs(config), **kwargs)
    with torch.no_grad():
        for value in list(agent.policy.parameters()) + list(agent.policy.buffers()):
            if value.is_floating_point():
                value.add_(0.1 * torch.rand_like(value))  # positive: normaliser scales stay positive
    return agent


@pytest.fixture(scope="module", params=sorted(ALGORITHMS))
def saved(request, tmp_path_factory):
    """(name, config, trained agent, run folder holding its policy.pt)."""
    torch.manual_seed(0)
    config = recipe_config(request.param)
    agent = trained_agent(config, make_eval_env(config))
    run_dir = tmp_path_factory.mktemp(request.param)
    save_policy(run_dir / "policy.pt", agent.policy, config=config, frames=123, updates=45)
    return request.param, config, agent, run_dir


def _frames(env, steps: int = 12):
    """Frames of a random-action rollout: warm-up (not valid) and valid ones."""
    torch.manual_seed(1)
    env.set_seed(1)
    return env.rollout(steps, break_when_any_done=False)


def test_loaded_policy_acts_as_the_trained_one(saved, one_thread):
    name, config, agent, run_dir = saved
    loaded = load_policy(run_dir)
    assert loaded.recipe == recipe_of(config) and loaded.config["algorithm"] == name
    assert loaded.info["frames"] == 123 and loaded.info["updates"] == 45
    assert loaded.policy.state_dict().keys() == agent.policy.state_dict().keys()
    for key, value in agent.policy.state_dict().items():
        assert torch.equal(loaded.policy.state_dict()[key], value), key

    # frames of the run's env (constant delays, so that every stream starts with warm-up steps)
    env = make_eval_env({**config, "delay": {**config["delay"], "kind": "constant"}})
    frames = _frames(env)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = agent.policy(frames.clone())["action"]
        actual = loaded.policy(frames.clone())["action"]
        assert torch.equal(actual, expected)
        # behind the trainer's WarmupPolicy: zeros wherever the re-timed state is not valid
        warm = WarmupPolicy(agent.policy, env.action_spec, valid_key=loaded.valid_key)(frames.clone())["action"]
        assert torch.equal(loaded.acting_policy(env)(frames.clone())["action"], warm)
    if loaded.valid_key is not None:
        valid = frames[loaded.valid_key].squeeze(-1)
        assert (~valid).any() and valid.any(), "the frames should hold warm-up and valid steps"
        assert (loaded.acting_policy(env)(frames.clone())["action"][~valid] == 0).all()


def test_episodes_are_the_trainers_evaluation(saved, one_thread):
    _name, config, agent, run_dir = saved
    loaded = load_policy(run_dir)
    env = loaded.make_env()
    episodes = run_episodes(env, loaded.acting_policy(env), 3, max_steps=30, seed=5)
    assert len(episodes.returns) == len(episodes.lengths) == 3
    assert all(1 <= n <= 30 for n in episodes.lengths)

    other = make_eval_env(config)  # the trained agent in the trainer's evaluation, same seeding
    torch.manual_seed(5)
    other.set_seed(5)
    mean, std = evaluate(other, WarmupPolicy(agent.policy, other.action_spec, valid_key=loaded.valid_key), 3, 30)
    assert (episodes.mean, episodes.std) == (mean, std)
    again = run_episodes(env, loaded.acting_policy(env), 3, max_steps=30, seed=5)
    assert again.returns == episodes.returns and again.lengths == episodes.lengths


def test_true_state_acts_with_the_sac_actor_on_the_undelayed_state(saved, one_thread):
    """``acting_policy(env, true_state=True)``: delayed-SAC's actor on ``"observation"`` at the same
    steps (the same no-ops), not on the model's prediction; any other recipe is refused."""
    name, config, agent, run_dir = saved
    loaded = load_policy(run_dir)
    env = (
        make_eval_env({**config, "delay": {**config["delay"], "kind": "constant"}})
        if loaded.valid_key
        else loaded.make_env()
    )
    if spec_of(config).recipe != "delayed_sac":
        with pytest.raises(ValueError, match=f"true_state=True: only a delayed-SAC policy.*'{name}'"):
            loaded.acting_policy(env, true_state=True)
        return
    with pytest.raises(TypeError, match="true_state must be a bool, got true_state=1"):
        loaded.acting_policy(env, true_state=1)
    frames = _frames(env)
    valid = frames[loaded.valid_key].squeeze(-1)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        oracle = loaded.acting_policy(env, true_state=True)(frames.clone())["action"]
        modelled = loaded.acting_policy(env)(frames.clone())["action"]
        on_true = agent.policy.actor(frames.select("observation").clone())["action"]
    assert (oracle[~valid] == 0).all() and torch.equal(oracle[valid], on_true[valid])
    assert not torch.allclose(oracle[valid], modelled[valid])  # a tiny model's predictions are not the true states


def test_eval_env_is_the_runs(saved):
    name, config, _agent, _run_dir = saved
    env = make_eval_env(config)
    keys = set(env.observation_spec.keys(True, True))
    retiming = {
        "lazy_bpql": "lazy",
        "sac_normal": "ordered",
        "sac_lazy_augmented": "lazy",
        "sac_delay_free": None,
        "delayed_sac_ordered": "ordered",
        "delayed_sac_unordered": "unordered",
        "dcac_newest": "newest",
    }[name]
    if retiming is None:
        assert not any(isinstance(k, tuple) for k in keys)  # no delay transforms at all
    else:
        assert (retiming, "augmented") in keys
        delay = env.transform[1]
        assert delay.delay.o_max == config["delay"]["o_max"] == 2
        assert ((retiming, "reward") in keys) == (name in ("sac_normal", "dcac_newest"))  # with_reward as the recipe
    assert env.base_env._env.spec.id == config["env"]["name"]


def test_load_policy_leaves_the_rng_alone(saved):
    torch.manual_seed(3)
    state = torch.get_rng_state()
    load_policy(saved[3])
    assert torch.equal(torch.get_rng_state(), state)


def test_policy_file_path_and_run_folder_load_the_same(saved):
    run_dir = saved[3]
    a, b = load_policy(run_dir), load_policy(run_dir / "policy.pt")
    assert a.path == b.path == run_dir / "policy.pt"


def test_lazy_returns_do_not_depend_on_the_delays(tmp_path, one_thread):
    """Prop. 5.1 at play time: the lazy agent under uniform delays <= o_max plays exactly the episodes
    it plays under the constant delay o_max."""
    torch.manual_seed(0)
    config = recipe_config("lazy_bpql", "delay.o_max=3")
    agent = trained_agent(config, make_eval_env(config))
    save_policy(tmp_path / "policy.pt", agent.policy, config=config)
    loaded = load_policy(tmp_path)
    results = []
    for kind in ("uniform", "constant"):
        env = make_eval_env({**config, "delay": {**config["delay"], "kind": kind}})
        results.append(run_episodes(env, loaded.acting_policy(env), 3, max_steps=40, seed=2))
    assert results[0].returns == results[1].returns and results[0].lengths == results[1].lengths


# -- errors -----------------------------------------------------------------------------------------
def test_missing_folder_or_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nope")):
        load_policy(tmp_path / "nope")
    (tmp_path / "run").mkdir()
    with pytest.raises(FileNotFoundError, match=f"{tmp_path / 'run' / 'policy.pt'} not found"):
        load_policy(tmp_path / "run")


def test_damaged_or_foreign_file(saved, tmp_path):
    data = (saved[3] / "policy.pt").read_bytes()
    damaged = tmp_path / "policy.pt"
    damaged.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=f"{damaged} does not load"):
        load_policy(tmp_path)
    torch.save({"state_dict": {}}, damaged)
    with pytest.raises(ValueError, match="is not a lazy_torchrl policy file"):
        load_policy(damaged)


def test_unknown_algorithm_and_missing_keys(saved, tmp_path):
    _name, config, agent, _ = saved
    path = tmp_path / "policy.pt"
    save_policy(path, agent.policy, config={**config, "algorithm": "ppo"})
    with pytest.raises(ValueError, match=f"{path}: unknown algorithm 'ppo'"):
        load_policy(path)
    save_policy(path, agent.policy, config={k: v for k, v in config.items() if k != "network"})
    with pytest.raises(ValueError, match=r"no 'network.hidden'"):
        load_policy(path)
    save_policy(path, agent.policy)  # no config at all
    with pytest.raises(ValueError, match="no 'algorithm'"):
        load_policy(path)


def test_weights_that_do_not_fit(saved, tmp_path):
    _name, config, agent, _ = saved
    path = tmp_path / "policy.pt"
    save_policy(path, agent.policy, config={**config, "network": {"hidden": [8]}})
    with pytest.raises(ValueError, match="the saved weights do not fit"):
        load_policy(path)


def test_run_episodes_checks_its_arguments():
    env = make_eval_env(recipe_config("lazy_bpql"))
    with pytest.raises(ValueError, match="episodes must be a positive int"):
        run_episodes(env, None, 0, 10)
    with pytest.raises(ValueError, match="max_steps must be a positive int"):
        run_episodes(env, None, 1, 0)


# -- video --------------------------------------------------------------------------------------------
def test_no_headless_backend_says_why(monkeypatch):
    tried = []

    def fail(backend, timeout):
        tried.append(backend)
        return f"no {backend} here"

    monkeypatch.setattr(playback, "_probe", fail)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    backend, why = find_render_backend()
    assert backend is None and tried == ["egl", "osmesa"]
    assert "MUJOCO_GL=egl: no egl here" in why and "MUJOCO_GL=osmesa: no osmesa here" in why
    assert "libegl1" in why and "libosmesa6" in why and "\n" not in why

    tried.clear()
    monkeypatch.setenv("MUJOCO_GL", "egl")  # the user's choice is the only one tried
    backend, why = find_render_backend()
    assert backend is None and tried == ["egl"] and "unset MUJOCO_GL" in why


def test_first_working_backend_is_chosen(monkeypatch):
    monkeypatch.setattr(playback, "_probe", lambda backend, timeout: None if backend == "osmesa" else "no")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    assert find_render_backend() == ("osmesa", "")


def test_recording_leaves_the_episodes_as_they_are(saved, tmp_path, one_thread):
    """The recorded first episode and the others are those of the same env without a recorder.
    (A stand-in renderer: the real one is tested in tests/recipes/test_evaluate.py where MuJoCo renders.)"""
    loaded = load_policy(saved[3])
    plain = loaded.make_env()
    expected = run_episodes(plain, loaded.acting_policy(plain), 3, max_steps=30, seed=4)

    env = loaded.make_env()
    drawn = []

    def render():
        drawn.append(1)
        return torch.full((8, 10, 3), len(drawn) % 256, dtype=torch.uint8).numpy()

    env.base_env.render = render
    wrapper, recorder = recording_env(env, CSVLogger("video", log_dir=str(tmp_path), video_format="pt"), fps=10)
    episodes = run_episodes(env, loaded.acting_policy(env), 3, max_steps=30, seed=4, first_env=wrapper)
    assert episodes.returns == expected.returns and episodes.lengths == expected.lengths
    recorder.dump()
    video = torch.load(tmp_path / "video" / "videos" / "episode_0.pt")
    assert video.shape == (1, episodes.lengths[0] + 1, 3, 8, 10)  # the reset frame and one per step
    assert len(drawn) == 1 + episodes.lengths[0] + 1  # one frame for the spec, then the recorded episode only
