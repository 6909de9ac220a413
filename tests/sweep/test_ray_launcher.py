"""The ``ray_tasks`` Hydra launcher (``hydra_plugins/lazy_torchrl_ray_launcher``): a sweep of two tiny
runs on a local Ray instance of 2 CPUs, each run a Ray task of 1 CPU, both run at once and to the
end; the Ray instance the launcher started is gone afterwards."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.sweep.test_run_folders import ROOT, _sweep

#: its own pool of processes (Ray, joblib): the README's command runs it after the -n 2 pass, alone
pytestmark = [pytest.mark.slow, pytest.mark.serial]


def _processes_naming(text: str) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                pids.append(int(proc.name))
        except OSError:  # gone meanwhile
            pass
    return pids


def test_two_tiny_runs_run_at_once_as_ray_tasks_and_ray_is_shut_down(tmp_path):
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's own files: a short path (its sockets' names are limited)
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # a Ray instance of its own, not a cluster
    command = _sweep(
        tmp_path,
        "algo=lazy_bpql",
        "seed=0,1",
        "hydra/launcher=ray_tasks",
        "hydra.launcher.num_cpus=1",
        "hydra.launcher.init.num_cpus=2",
        f"+hydra.launcher.init._temp_dir={temp}",
    )
    try:
        out = subprocess.run(command, capture_output=True, text=True, timeout=240, cwd=ROOT, env=env)
        assert out.returncode == 0, out.stderr[-3000:]
        assert "Ray (2 CPUs) is launching 2 jobs, 1 CPUs each" in out.stdout + out.stderr
        spans = []
        for seed in (0, 1):
            run = tmp_path / f"lazy_bpql/InvertedPendulum-v5/uniform3/s{seed}"
            summary = json.loads((run / "summary.json").read_text())
            assert summary["frames"] == 600 and summary["config"]["seed"] == seed
            # a job starts by writing its .hydra/ folder and ends with summary.json
            spans.append(((run / ".hydra" / "overrides.yaml").stat().st_mtime, (run / "summary.json").stat().st_mtime))
        (start0, end0), (start1, end1) = spans
        assert start0 < end1 and start1 < end0, f"the two runs did not overlap: {spans}"
        assert _processes_naming(temp) == [], "processes of the sweep's Ray instance are left"
    finally:
        shutil.rmtree(temp, ignore_errors=True)
