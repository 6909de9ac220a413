"""Hydra's joblib launcher (``hydra/launcher=joblib``, the ``[sweep]`` extra): two tiny runs at once
in its worker processes, each with 2 ``ParallelEnv`` collection workers, whose spawned processes
would not know the workers' ``"loky"`` start method (``setup`` makes it ``"spawn"``)."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.sweep.test_run_folders import ROOT, _sweep

#: its own pool of processes (Ray, joblib): the README's command runs it after the -n 2 pass, alone
pytestmark = [pytest.mark.slow, pytest.mark.serial]


def test_two_runs_with_parallel_env_workers_run_in_joblib_workers(tmp_path):
    command = _sweep(
        tmp_path,
        "algo=sac_normal",
        "seed=0,1",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        "collector.num_workers=2",
        "collector.mode=sync",  # ParallelEnv workers: the synchronous mode's
        "collector.total_frames=400",
    )
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in out.stdout + out.stderr
    for seed in (0, 1):
        summary = json.loads((tmp_path / f"sac_normal/InvertedPendulum-v5/uniform3/s{seed}/summary.json").read_text())
        assert summary["frames"] == 400 and summary["config"]["collector"]["num_workers"] == 2
