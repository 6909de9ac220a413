"""``benchmarks/gpu_training_check.py`` on the CPU at tiny sizes: its update (eager) and K-seed parts time
what they name and report positive rates; without CUDA its default run says so and exits cleanly."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
spec = importlib.util.spec_from_file_location("gpu_training_check", ROOT / "benchmarks" / "gpu_training_check.py")
check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check)


def test_update_and_seed_parts_report_positive_rates_on_the_cpu():
    cpu = torch.device("cpu")
    rates = check.update_rates(cpu, hidden=(8,), batch=8, reps=1, updates=2, variants=("eager",))  # compiling: seconds
    assert set(rates) == {"eager"} and rates["eager"] > 0
    scaling = check.seed_scaling(cpu, hidden=(8,), batch=8, seeds=(1, 2), reps=1, updates=2)
    assert set(scaling) == {1, 2}
    for r in scaling.values():
        assert r["stacked_updates_of_every_seed_per_s"] > 0 and r["singles_updates_of_every_seed_per_s"] > 0
        assert r["ratio"] == pytest.approx(
            r["stacked_updates_of_every_seed_per_s"] / r["singles_updates_of_every_seed_per_s"], rel=0.05
        )


@pytest.mark.skipif(torch.cuda.is_available(), reason="the message is for machines without CUDA")
def test_without_cuda_it_says_so_and_returns(capsys):
    assert check.main([]) is None
    assert "no CUDA device here" in capsys.readouterr().out
