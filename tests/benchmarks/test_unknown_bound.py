"""``benchmarks/unknown_bound.py``: the delay's ``p`` (99% of delays <= 10), the effective-delay
measurement of each agent, and the tables (runs are faked: their summaries exist, nothing is trained)."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

from lazy_torchrl import TruncatedGeometricDelay

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("unknown_bound_benchmark", ROOT / "benchmarks" / "unknown_bound.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_the_delay_has_99_percent_of_its_mass_at_10_or_less():
    p = bench.geometric_p()
    pmf = TruncatedGeometricDelay(30, p).pmf()
    assert float(pmf[:11].sum()) == pytest.approx(0.99, abs=1e-4)
    assert float(pmf[:10].sum()) < 0.99 < float(pmf[:12].sum())


def test_effective_delays_of_the_three_agents():
    p = bench.geometric_p()
    true = bench.effective_delay("true", 0, p, 3000, warmup=1000)
    assert true == {"mean_effective_delay": 30.0, "missing_fraction": 0.0, "bound": 30}
    held = bench.effective_delay("o10_hold", 0, p, 3000, warmup=1000)
    assert held["bound"] == 10 and 0.003 < held["missing_fraction"] < 0.02  # about 1% later than 10
    assert 10.0 < held["mean_effective_delay"] < 10.1  # a held state ages one step per step held
    auto = bench.effective_delay("auto", 0, p, 3000, warmup=1000)
    assert 10 <= auto["bound"] <= 14 and auto["mean_effective_delay"] >= auto["bound"]


def test_tables_from_finished_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(
        bench,
        "effective_delay",
        lambda agent, seed, p, steps: {
            "mean_effective_delay": {"true": 30.0, "auto": 11.0, "o10_hold": 10.02}[agent],
            "missing_fraction": 0.01,
            "bound": 7,
        },
    )
    for agent, returns in (("true", (100.0, 300.0)), ("auto", (900.0, 1000.0)), ("o10_hold", (1000.0, 1000.0))):
        for seed, ret in enumerate(returns):
            folder = tmp_path / "runs" / f"{agent}_s{seed}"
            folder.mkdir(parents=True)
            (folder / "summary.json").write_text(
                json.dumps({"frames": 2000, "final_eval_return": ret, "final_eval_return_std": 0.0, "wall_time_s": 1.0})
            )
    bench.main(["--frames", "2000", "--out", str(tmp_path)])
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["agent"], r["seed"], float(r["final_eval_return"])) for r in rows] == [
        ("true", "0", 100.0),
        ("true", "1", 300.0),
        ("auto", "0", 900.0),
        ("auto", "1", 1000.0),
        ("o10_hold", "0", 1000.0),
        ("o10_hold", "1", 1000.0),
    ]
    table = (tmp_path / "results.md").read_text()
    assert "| true | 7 | 200.0 ± 141.4 | 30.00 | 1.00% |" in table
    assert "| auto | 7 | 950.0 ± 70.7 | 11.00 | 1.00% |" in table
