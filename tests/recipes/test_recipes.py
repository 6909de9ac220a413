"""Smoke tests of every recipe (``recipes/*.py``, each SAC variant) in the recipes' default collection mode
(``collector.mode: null``: overlap, the envs in the collector's own process; 2 envs for lazy-BPQL, one for
the others), and of lazy-BPQL in the synchronous mode (``collector.mode=sync``, 2 ``ParallelEnv`` workers):
a tiny run, and a run killed with SIGKILL after its first checkpoint that resumes and ends exactly as the
uninterrupted run does (frames, replay buffer, updates, evaluation).

Each recipe's tests run in one xdist group (``--dist loadgroup``, pyproject.toml), so that its
uninterrupted run is trained once; lazy-BPQL's, and its killed run, are shared with
``test_checkpoint_recipes`` and ``test_overlap_recipe`` (:func:`shared_run`, :func:`shared_killed_run`)."""

from __future__ import annotations

import json
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest

from tests import _launcher

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow  # every test here runs whole recipes (subprocesses with ParallelEnv workers)

#: one collection env (TINY's 2: lazy_bpql; in the synchronous mode, the env in the learner's process)
ONE = "collector.num_workers=1"
#: the synchronous mode (collect, then update), where the recipes' default is the overlap mode
SYNC = "collector.mode=sync"

#: name -> (script, extra overrides, whether every frame after warm-up is stored)
RECIPES = {
    "lazy_bpql": ("lazy_bpql.py", [], False),
    "lazy_bpql_sync": ("lazy_bpql.py", [SYNC], False),
    "lazy_bpql_constant": ("lazy_bpql.py", ["preset=constant_delay", ONE], False),
    "lazy_bpql_action_delay": ("lazy_bpql.py", ["action_delay.kind=uniform", "action_delay.a_max=2", ONE], False),
    "sac_delay_free": ("sac.py", ["variant=delay_free", ONE], True),
    "sac_normal": ("sac.py", ["variant=normal", ONE], False),
    "sac_lazy_augmented": ("sac.py", ["variant=lazy_augmented", ONE], False),
    "delayed_sac": ("delayed_sac.py", ["retiming=ordered", ONE], False),
    "dcac": ("dcac.py", [ONE], False),
}

#: name -> the run's default name (logger.exp_name: null), with TINY's delay.o_max=3
RUN_NAMES = {
    "lazy_bpql": "lazy_bpql_InvertedPendulum-v5_uniform3_s0",
    "lazy_bpql_sync": "lazy_bpql_InvertedPendulum-v5_uniform3_s0",
    "lazy_bpql_constant": "lazy_bpql_InvertedPendulum-v5_constant3_s0",
    "lazy_bpql_action_delay": "lazy_bpql_InvertedPendulum-v5_uniform3_actuniform2_s0",
    "sac_delay_free": "sac_delay_free_InvertedPendulum-v5_nodelay_s0",
    "sac_normal": "sac_normal_InvertedPendulum-v5_uniform3_s0",
    "sac_lazy_augmented": "sac_lazy_augmented_InvertedPendulum-v5_uniform3_s0",
    "delayed_sac": "delayed_sac_ordered_InvertedPendulum-v5_uniform3_s0",
    "dcac": "dcac_newest_InvertedPendulum-v5_uniform3_s0",
}

#: 600 frames: 200 of warm-up, evaluations and checkpoints every 200; one learner thread (conftest's one-thread rule:
#: ``threads: auto``'s two beside the other xdist worker's runs would oversubscribe the cores)
TINY = [
    "collector.total_frames=600",
    "collector.frames_per_batch=100",
    "collector.num_workers=2",
    "collector.init_random_frames=200",
    "optim.batch_size=32",
    "optim.update_after=100",
    "network.hidden=[16]",
    "eval.every=200",
    "eval.episodes=1",
    "eval.max_steps=50",
    "checkpoint.every=200",
    "delay.o_max=3",
    "threads=1",
    "progress=false",
]


def _command(recipe: str, run_dir: Path, *extra: str) -> list[str]:
    script, overrides, _ = RECIPES[recipe]
    return [sys.executable, str(ROOT / "recipes" / script), *TINY, *overrides, f"hydra.run.dir={run_dir}", *extra]


def _run(recipe: str, run_dir: Path, *extra: str) -> dict:
    out = _launcher.run(_command(recipe, run_dir, *extra), cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads((run_dir / "summary.json").read_text())


#: the finished runs of this test process by (recipe, extra overrides), see :func:`shared_run`
_RUNS: dict[tuple[str, ...], tuple[Path, dict]] = {}


def shared_run(recipe: str, tmp_path_factory, *extra: str) -> tuple[Path, dict]:
    """The run folder and summary of ``_command(recipe, <folder>, *extra)``, trained once per test process.

    The tests that read it must leave its folder as it is (copy it to change it) and share an
    ``xdist_group`` (``"recipe_<recipe>"``), so that one xdist worker trains it."""
    key = (recipe, *extra)
    if key not in _RUNS:
        run_dir = tmp_path_factory.mktemp(recipe) / "run"
        _RUNS[key] = run_dir, _run(recipe, run_dir, *extra)
    return _RUNS[key]


@pytest.fixture(
    scope="module", params=[pytest.param(r, marks=pytest.mark.xdist_group(f"recipe_{r}")) for r in sorted(RECIPES)]
)
def uninterrupted(request, tmp_path_factory) -> tuple[str, Path, dict]:
    return (request.param, *shared_run(request.param, tmp_path_factory))


def test_tiny_run_writes_its_outputs(uninterrupted):
    recipe, run_dir, summary = uninterrupted
    assert summary["frames"] == 600
    if RECIPES[recipe][2]:
        assert summary["buffer_frames"] == summary["stored_frames"] == 600
    else:
        assert 0 < summary["buffer_frames"] == summary["stored_frames"] < 600  # warm-up frames are not stored
    assert summary["updates"] > 0
    assert summary["config"]["delay"]["o_max"] == 3
    assert summary["config"]["delay"]["kind"] == ("constant" if recipe == "lazy_bpql_constant" else "uniform")
    # the mode that ran, recorded (collector.mode: null resolved to overlap)
    assert summary["config"]["collector"]["mode"] == ("sync" if SYNC in RECIPES[recipe][1] else "overlap")
    rows = (run_dir / "eval.csv").read_text().strip().splitlines()
    assert rows[0] == "frames,eval_return_mean,eval_return_std"
    assert [int(r.split(",")[0]) for r in rows[1:]] == [200, 400, 600]
    assert float(rows[-1].split(",")[1]) == summary["final_eval_return"]
    assert (run_dir / "learning_curve.png").stat().st_size > 1000
    assert summary["config"]["logger"]["exp_name"] == RUN_NAMES[recipe]
    assert list((run_dir / "logs" / RUN_NAMES[recipe] / "scalars").rglob("*.csv")), "the CSV logger wrote nothing"
    assert "seed: 0" in (run_dir / "logs" / RUN_NAMES[recipe] / "texts" / "hparams0.txt").read_text().splitlines()


def kill_after_first_checkpoint(command: list[str], run_dir: Path) -> None:
    """Start ``command``, SIGKILL it (and its workers) once its first checkpoint is complete."""
    proc = _launcher.Started(command, cwd=ROOT)
    try:
        deadline = time.time() + 240
        while not (run_dir / "checkpoint" / "manifest.json").exists():  # the manifest is written last
            assert proc.poll() is None, proc.stderr[-3000:]
            assert time.time() < deadline, "no checkpoint written"
            time.sleep(0.02)
        proc.kill_group()  # the recipe and its ParallelEnv workers
    finally:
        if proc.poll() is None:
            proc.kill_group()
    assert proc.returncode == -signal.SIGKILL
    assert not (run_dir / "summary.json").exists(), "the run finished before it was killed"


#: the killed runs of this test process by recipe, see :func:`shared_killed_run`
_KILLED: dict[str, Path] = {}


def shared_killed_run(recipe: str, tmp_path_factory, run_dir: Path) -> None:
    """Copy to ``run_dir`` the folder of ``_command(recipe, ...)`` killed with SIGKILL after its first
    checkpoint (:func:`kill_after_first_checkpoint`), killed once per test process (as :func:`shared_run`)."""
    if recipe not in _KILLED:
        killed = tmp_path_factory.mktemp(f"{recipe}_killed") / "run"
        kill_after_first_checkpoint(_command(recipe, killed), killed)
        _KILLED[recipe] = killed
    shutil.copytree(_KILLED[recipe], run_dir)


def test_sigkill_after_first_checkpoint_then_resume_matches_uninterrupted(uninterrupted, tmp_path, tmp_path_factory):
    recipe, _, full = uninterrupted
    run_dir = tmp_path / "run"
    shared_killed_run(recipe, tmp_path_factory, run_dir)

    resumed = _run(recipe, run_dir, "resume=true")
    for key in ("frames", "stored_frames", "buffer_frames", "updates"):
        assert resumed[key] == full[key], key
    assert resumed["buffer_checksum"] == pytest.approx(full["buffer_checksum"], rel=1e-12)
    assert resumed["final_eval_return"] == pytest.approx(full["final_eval_return"], rel=1e-9)
