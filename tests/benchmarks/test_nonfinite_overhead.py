"""``benchmarks/nonfinite_overhead.py`` times both updater paths with and without the non-finite
check (tiny networks, two rounds: what is checked is the wiring, not the speed)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("nonfinite_overhead_benchmark", ROOT / "benchmarks" / "nonfinite_overhead.py")
nonfinite_overhead = importlib.util.module_from_spec(spec)
spec.loader.exec_module(nonfinite_overhead)


def test_both_paths_and_settings_run_and_the_thread_count_and_rng_are_restored():
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    result = nonfinite_overhead.run(reps=2, updates=2, batch=8, hidden=(8, 8))
    assert list(result["updates_per_s"]) == ["fused", "autograd"]
    for path, rates in result["updates_per_s"].items():
        assert set(rates) == {"error", "ignore"} and all(v > 0 for v in rates.values())
        assert len(result["samples"][path]["error"]) == 2 and result["overhead"][path] < 1
    assert torch.get_num_threads() == threads and torch.equal(torch.get_rng_state(), rng)


def test_the_two_settings_are_the_check_and_no_check():
    batch = nonfinite_overhead.make_batch(8)
    batch["next", "reward"][0] = float("nan")
    checked = nonfinite_overhead._updater("fused", "error", 17, 47, 6, (8,))
    unchecked = nonfinite_overhead._updater("fused", "ignore", 17, 47, 6, (8,))
    from lazy_torchrl.objectives import NonFiniteError

    with pytest.raises(NonFiniteError):
        checked.step(batch)
    unchecked.step(batch)  # goes through, as every update did before the check
    assert not all(torch.isfinite(p).all() for p in unchecked.loss_module.parameters())
    with pytest.raises(ValueError, match="paths"):
        nonfinite_overhead.run(reps=1, updates=1, paths=("compiled",))
