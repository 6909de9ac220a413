"""``benchmarks/learning.py`` aggregates finished runs: the CSV, the table beside the paper's
numbers with delay-free normalised scores, and the curves (runs are faked: their summaries exist,
so nothing is trained)."""
from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("learning_benchmark", ROOT / "benchmarks" / "learning.py")
learning = importlib.util.module_from_spec(spec)
spec.loader.exec_module(learning)


def _fake_run(out: Path, alg: str, seed: int, final: float):
    folder = learning.run_dir(out, alg, "inverted_pendulum", 10, seed)
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text(json.dumps(
        {"frames": 2000, "final_eval_return": final, "final_eval_return_std": 0.0, "wall_time_s": 1.0}))
    (folder / "eval.csv").write_text(f"frames,eval_return_mean,eval_return_std\n1000,{final / 2},0\n2000,{final},0\n")


def test_table_normalises_by_our_delay_free_run_and_quotes_the_paper(tmp_path, monkeypatch):
    monkeypatch.setattr(learning, "random_return", lambda env, episodes: 10.0)
    for seed, (free, lazy) in enumerate([(1000.0, 800.0), (900.0, 600.0)]):
        _fake_run(tmp_path, "delay_free_sac", seed, free)
        _fake_run(tmp_path, "lazy_bpql", seed, lazy)
    learning.main(["--algorithms", "delay_free_sac", "lazy_bpql", "--seeds", "0", "1", "--frames", "2000", "--out", str(tmp_path)])
    rows = list(csv.DictReader(open(tmp_path / "results.csv")))
    assert [(r["algorithm"], float(r["final_eval_return"])) for r in rows] == [
        ("delay_free_sac", 1000.0), ("delay_free_sac", 900.0), ("lazy_bpql", 800.0), ("lazy_bpql", 600.0)]
    table = (tmp_path / "results.md").read_text()
    lazy_row = next(line for line in table.splitlines() if line.startswith("| lazy_bpql |"))
    cells = [c.strip() for c in lazy_row.strip("|").split("|")]
    assert cells[1] == "Lazy-BPQL" and cells[2] == "700.0 ± 100.0"
    assert float(cells[4]) == pytest.approx((700 - 10) / (950 - 10), abs=0.005)
    assert cells[3] == "936.9 ± 38"  # the paper's Table 1 row for InvertedPendulum-v2, o_max 10
    assert (tmp_path / "curves_inverted_pendulum_o10.png").stat().st_size > 1000
