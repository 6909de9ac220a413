"""Smoke tests of every recipe (``recipes/*.py``, each SAC variant): a tiny run with 2 collection
workers, and a run killed with SIGKILL after its first checkpoint that resumes and ends exactly
as the uninterrupted run does (frames, replay buffer, updates, evaluation)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow  # every test here runs whole recipes (subprocesses with ParallelEnv workers)

#: name -> (script, extra overrides, whether every frame after warm-up is stored)
RECIPES = {
    "lazy_bpql": ("lazy_bpql.py", [], False),
    "lazy_bpql_constant": ("lazy_bpql.py", ["preset=constant_delay"], False),
    "lazy_bpql_action_delay": ("lazy_bpql.py", ["action_delay.kind=uniform", "action_delay.a_max=2"], False),
    "sac_delay_free": ("sac.py", ["variant=delay_free"], True),
    "sac_normal": ("sac.py", ["variant=normal"], False),
    "sac_lazy_augmented": ("sac.py", ["variant=lazy_augmented"], False),
    "delayed_sac": ("delayed_sac.py", ["retiming=ordered"], False),
    "dcac": ("dcac.py", [], False),
}

#: name -> the run's default name (logger.exp_name: null), with TINY's delay.o_max=3
RUN_NAMES = {
    "lazy_bpql": "lazy_bpql_InvertedPendulum-v5_uniform3_s0",
    "lazy_bpql_constant": "lazy_bpql_InvertedPendulum-v5_constant3_s0",
    "lazy_bpql_action_delay": "lazy_bpql_InvertedPendulum-v5_uniform3_actuniform2_s0",
    "sac_delay_free": "sac_delay_free_InvertedPendulum-v5_nodelay_s0",
    "sac_normal": "sac_normal_InvertedPendulum-v5_uniform3_s0",
    "sac_lazy_augmented": "sac_lazy_augmented_InvertedPendulum-v5_uniform3_s0",
    "delayed_sac": "delayed_sac_ordered_InvertedPendulum-v5_uniform3_s0",
    "dcac": "dcac_newest_InvertedPendulum-v5_uniform3_s0",
}

TINY = [
    "collector.total_frames=1200",
    "collector.frames_per_batch=100",
    "collector.num_workers=2",
    "collector.init_random_frames=200",
    "optim.batch_size=32",
    "optim.update_after=100",
    "network.hidden=[32,32]",
    "eval.every=400",
    "eval.episodes=1",
    "eval.max_steps=50",
    "checkpoint.every=200",
    "delay.o_max=3",
    "progress=false",
]


def _command(recipe: str, run_dir: Path, *extra: str) -> list[str]:
    script, overrides, _ = RECIPES[recipe]
    return [sys.executable, str(ROOT / "recipes" / script), *TINY, *overrides, f"hydra.run.dir={run_dir}", *extra]


def _run(recipe: str, run_dir: Path, *extra: str) -> dict:
    out = subprocess.run(_command(recipe, run_dir, *extra), capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads((run_dir / "summary.json").read_text())


@pytest.fixture(scope="module", params=sorted(RECIPES))
def uninterrupted(request, tmp_path_factory) -> tuple[str, Path, dict]:
    run_dir = tmp_path_factory.mktemp(request.param) / "run"
    return request.param, run_dir, _run(request.param, run_dir)


def test_tiny_run_writes_its_outputs(uninterrupted):
    recipe, run_dir, summary = uninterrupted
    assert summary["frames"] == 1200
    if RECIPES[recipe][2]:
        assert summary["buffer_frames"] == summary["stored_frames"] == 1200
    else:
        assert 0 < summary["buffer_frames"] == summary["stored_frames"] < 1200  # warm-up frames are not stored
    assert summary["updates"] > 0
    assert summary["config"]["delay"]["o_max"] == 3
    assert summary["config"]["delay"]["kind"] == ("constant" if recipe == "lazy_bpql_constant" else "uniform")
    rows = (run_dir / "eval.csv").read_text().strip().splitlines()
    assert rows[0] == "frames,eval_return_mean,eval_return_std"
    assert [int(r.split(",")[0]) for r in rows[1:]] == [400, 800, 1200]
    assert float(rows[-1].split(",")[1]) == summary["final_eval_return"]
    assert (run_dir / "learning_curve.png").stat().st_size > 1000
    assert summary["config"]["logger"]["exp_name"] == RUN_NAMES[recipe]
    assert list((run_dir / "logs" / RUN_NAMES[recipe] / "scalars").rglob("*.csv")), "the CSV logger wrote nothing"
    assert "seed: 0" in (run_dir / "logs" / RUN_NAMES[recipe] / "texts" / "hparams0.txt").read_text().splitlines()


def kill_after_first_checkpoint(command: list[str], run_dir: Path) -> None:
    """Start ``command``, SIGKILL it (and its workers) once its first checkpoint is complete."""
    proc = subprocess.Popen(
        command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        deadline = time.time() + 240
        while not (run_dir / "checkpoint" / "manifest.json").exists():  # the manifest is written last
            assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
            assert time.time() < deadline, "no checkpoint written"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # the recipe and its ParallelEnv workers
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    assert not (run_dir / "summary.json").exists(), "the run finished before it was killed"


def test_sigkill_after_first_checkpoint_then_resume_matches_uninterrupted(uninterrupted, tmp_path):
    recipe, _, full = uninterrupted
    run_dir = tmp_path / "run"
    kill_after_first_checkpoint(_command(recipe, run_dir), run_dir)

    resumed = _run(recipe, run_dir, "resume=true")
    for key in ("frames", "stored_frames", "buffer_frames", "updates"):
        assert resumed[key] == full[key], key
    assert resumed["buffer_checksum"] == pytest.approx(full["buffer_checksum"], rel=1e-12)
    assert resumed["final_eval_return"] == pytest.approx(full["final_eval_return"], rel=1e-9)
