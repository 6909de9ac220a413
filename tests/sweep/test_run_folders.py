"""Sweeps of ``recipes/train.py``: every run's folder named by what the run is (algorithm, task, delay,
seed), each ``algo=`` the recipe's own config, a finished run skipped before anything is built, a
killed run continued exactly, a relaunched sweep changing nothing."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from lazy_torchrl.agents import recipe_of
from tests import _launcher
from tests.recipes.test_checkpoint_recipes import _outputs
from tests.recipes.test_recipes import kill_after_first_checkpoint

ROOT = Path(__file__).resolve().parents[2]
CONFIG_DIR = str(ROOT / "recipes" / "config")
spec = importlib.util.spec_from_file_location("recipes_train", ROOT / "recipes" / "train.py")
train = importlib.util.module_from_spec(spec)
spec.loader.exec_module(train)

#: a tiny run: one collection env, 600 frames, checkpoints every 200
TINY = [
    "collector.total_frames=600",
    "collector.frames_per_batch=100",
    "collector.num_workers=1",
    "collector.init_random_frames=100",
    "optim.batch_size=32",
    "optim.update_after=50",
    "network.hidden=[16]",
    "eval.every=300",
    "eval.episodes=1",
    "eval.max_steps=20",
    "checkpoint.every=200",
    "delay.o_max=3",
    "threads=1",  # one learner thread (conftest's one-thread rule), not threads: auto's 2
    # the env in the learner's process: the sweeps' folders and relaunches do not depend on the mode, whose
    # default (overlap, a collector process per run) tests/recipes covers, kills and resumes included
    "collector.mode=sync",
    "progress=false",
]
#: the o_max sensitivity's folder names (benchmarks/learning.py's TOLD)
TOLD = "delay_tag=${delay.kind}${delay.o_max}_agent${delay.agent_o_max}"


def _compose(name: str, overrides, *, hydra: bool = True):
    with initialize_config_dir(CONFIG_DIR, version_base="1.3"):
        return compose(name, overrides=list(overrides), return_hydra_config=hydra)


def _subdir(name: str, *overrides: str) -> str:
    return OmegaConf.select(_compose(name, overrides), "hydra.sweep.subdir")


@pytest.mark.parametrize(
    "algo, overrides, folder",
    [
        ("lazy_bpql", [], "lazy_bpql/HalfCheetah-v5/uniform5/s2"),
        ("bpql_constant", [], "lazy_bpql/HalfCheetah-v5/constant5/s2"),
        ("sac_delay_free", [], "sac_delay_free/HalfCheetah-v5/nodelay/s2"),
        ("sac_normal", ["delay.o_max=20"], "sac_normal/HalfCheetah-v5/uniform20/s2"),
        ("delayed_sac_unordered", [], "delayed_sac_unordered/HalfCheetah-v5/uniform5/s2"),
        ("dcac_ordered", ["delay.kind=geometric"], "dcac_ordered/HalfCheetah-v5/geometric5/s2"),
        (
            "lazy_bpql",
            ["delay.o_max=10", "delay.agent_o_max=20", TOLD],
            "lazy_bpql/HalfCheetah-v5/uniform10_agent20/s2",
        ),
    ],
)
def test_a_run_folder_is_named_by_the_run(algo, overrides, folder):
    assert _subdir("train", f"algo={algo}", "env=halfcheetah", "delay.o_max=5", "seed=2", *overrides) == folder


def test_a_recipe_sweep_names_its_folders_the_same_way():
    assert _subdir("sac", "variant=lazy_augmented", "seed=1") == "sac_lazy_augmented/InvertedPendulum-v5/uniform5/s1"
    assert (
        _subdir("lazy_bpql", "preset=constant_delay", "delay.o_max=10") == "lazy_bpql/InvertedPendulum-v5/constant10/s0"
    )
    assert OmegaConf.select(_compose("lazy_bpql", []), "hydra.sweep.dir") == "multirun"  # the same folder every launch


@pytest.mark.parametrize(
    "algo, recipe, keys",
    [
        ("lazy_bpql", "lazy_bpql", []),
        ("bpql_constant", "lazy_bpql", ["delay.kind=constant"]),  # preset=constant_delay, which preset=paper replaces
        ("sac_delay_free", "sac", ["variant=delay_free", "delay_tag=nodelay"]),
        ("sac_normal", "sac", ["variant=normal"]),
        ("sac_lazy_augmented", "sac", ["variant=lazy_augmented"]),
        ("delayed_sac_ordered", "delayed_sac", ["retiming=ordered"]),
        ("delayed_sac_unordered", "delayed_sac", ["retiming=unordered"]),
        ("dcac_newest", "dcac", ["dcac.retiming=newest"]),
        ("dcac_ordered", "dcac", ["dcac.retiming=ordered"]),
        ("dcac_unordered", "dcac", ["dcac.retiming=unordered"]),
    ],
)
def test_each_algo_is_its_recipes_config_with_the_same_keys(algo, recipe, keys):
    """``train.py algo=<name>`` runs what ``recipes/<recipe>.py <keys>`` runs: the same config (but
    ``resume``, whose default is ``auto`` for sweeps), whatever the task, delay and preset."""
    common = ["env=hopper", "delay.o_max=10", "preset=paper", "seed=3", "logger.dir=run"]
    swept = OmegaConf.to_container(_compose("train", [f"algo={algo}", *common], hydra=False), resolve=True)
    plain = OmegaConf.to_container(_compose(recipe, [*keys, *common], hydra=False), resolve=True)
    assert swept.pop("resume") == "auto" and plain.pop("resume") is False
    assert swept == plain
    assert recipe_of(swept) == recipe  # the recipe train.py hands the config to


def test_a_finished_run_is_skipped_before_any_env_is_built(tmp_path, monkeypatch, one_thread, capsys):
    """resume=auto (and true) on a finished run: its summary, read from summary.json; no env, agent,
    buffer or logger is built and no file written."""
    import lazy_torchrl.data as data
    import recipe_utils
    from lazy_torchrl.envs import run_envs

    run = tmp_path / "run"
    run.mkdir()
    cfg = _compose("train", ["algo=sac_normal", *TINY, f"logger.dir={run}"], hydra=False)
    saved = OmegaConf.to_container(cfg, resolve=True)
    saved["collector"]["mode"] = recipe_utils.collector_kwargs(cfg)["mode"]  # a run records its mode (null: overlap)
    (run / "summary.json").write_text(json.dumps({"frames": 600, "final_eval_return": 7.0, "config": saved}))
    before = sorted(run.rglob("*"))

    def refuse(*args, **kwargs):
        raise AssertionError("an env was built for a finished run")

    for module, name in (
        (recipe_utils, "make_envs"),
        (run_envs, "make_env"),
        (run_envs, "make_parallel_env"),
        (recipe_utils, "make_run_logger"),
        (data, "make_replay_buffer"),
    ):
        monkeypatch.setattr(module, name, refuse)
    main = train.recipe_main("sac")
    for resume in ("auto", True):
        summary = main(OmegaConf.merge(cfg, {"resume": resume}))
        assert summary["final_eval_return"] == 7.0
        assert (
            f"run folder {run} holds a finished run (600 of collector.total_frames=600 frames)"
            in capsys.readouterr().out
        )
    assert sorted(run.rglob("*")) == before
    with pytest.raises(AssertionError, match="an env was built"):  # resume=false: a new run over it
        main(OmegaConf.merge(cfg, {"resume": False}))


def _sweep(sweep_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "recipes" / "train.py"), "-m", *TINY, f"hydra.sweep.dir={sweep_dir}", *extra]


def _launch(command) -> str:
    out = _launcher.run(command, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


@pytest.mark.slow
def test_a_relaunched_sweep_continues_its_killed_run_exactly_and_skips_its_finished_ones(tmp_path):
    reference = tmp_path / "reference"
    _launch(_sweep(reference, "algo=lazy_bpql"))
    full = json.loads((reference / "lazy_bpql/InvertedPendulum-v5/uniform3/s0/summary.json").read_text())

    sweep = tmp_path / "sweep"
    command = _sweep(sweep, "algo=lazy_bpql,sac_delay_free")
    killed, fresh = (
        sweep / "lazy_bpql/InvertedPendulum-v5/uniform3/s0",
        sweep / "sac_delay_free/InvertedPendulum-v5/nodelay/s0",
    )
    kill_after_first_checkpoint(command, killed)  # the sweep's first run, after its first checkpoint
    assert not fresh.exists()

    out = _launch(command)  # the same command again
    frames = json.loads((killed / "checkpoint" / "manifest.json").read_text())["progress"]["frames"]
    assert f"resuming run folder {killed} from checkpoint" in out and frames == 600
    resumed = json.loads((killed / "summary.json").read_text())
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert resumed[key] == full[key], key
    assert json.loads((fresh / "summary.json").read_text())["frames"] == 600  # started in its empty folder

    before = {run: _outputs(run) for run in (killed, fresh)}
    out = _launch(command)  # and once more: nothing left to do
    assert out.count("holds a finished run (600 of collector.total_frames=600 frames)") == 2
    assert "resuming" not in out and {run: _outputs(run) for run in (killed, fresh)} == before
