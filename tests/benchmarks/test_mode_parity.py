"""``benchmarks/mode_parity.py`` on two hand-made report folders: settings matched across the sides,
unfinished runs and other algorithms left out, the IQM of four seeds (the mean of the middle two), its
bootstrap interval, the inside flag, the table and the curves written."""

from __future__ import annotations

import csv
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
spec = importlib.util.spec_from_file_location("mode_parity", ROOT / "benchmarks" / "mode_parity.py")
mode_parity = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mode_parity)

SETTING = dict(
    algorithm="lazy_bpql", task="HalfCheetah", env_version="v5", delay_kind="uniform", o_max="5", agent_o_max="5"
)


def _side(folder: Path, finals: dict, *, unfinished: int | None = None, other: bool = False) -> Path:
    folder.mkdir(parents=True)
    runs = [dict(SETTING, seed=s, budget=2000, finished=True, frames=2000, final_return=r) for s, r in finals.items()]
    if unfinished is not None:
        runs.append(dict(SETTING, seed=unfinished, budget=2000, finished=False, frames=1000, final_return=""))
    if other:
        runs.append(
            dict(SETTING, algorithm="sac_normal", seed=0, budget=2000, finished=True, frames=2000, final_return=1)
        )
    with open(folder / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(runs[0]))
        w.writeheader()
        w.writerows(runs)
    evals = [
        dict(SETTING, seed=s, budget=2000, frames=fr, return_mean=r * fr / 2000, return_std=0)
        for s, r in finals.items()
        for fr in (1000, 2000)
    ]
    with open(folder / "evaluations.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(evals[0]))
        w.writeheader()
        w.writerows(evals)
    return folder


def test_compare_matches_settings_and_reports_iqm_interval_and_inside(tmp_path, capsys):
    a = _side(tmp_path / "a", {0: 100.0, 1: 200.0, 2: 300.0, 3: 400.0}, other=True)
    b = _side(tmp_path / "b", {0: 260.0, 1: 240.0, 2: 250.0, 3: 9000.0}, unfinished=4)
    rows = mode_parity.compare(
        a, b, a_label="sync", b_label="overlap", algorithm="lazy_bpql", out=tmp_path / "out", reps=2000
    )
    assert len(rows) == 1
    (row,) = rows
    assert row["seeds"] == "0 1 2 3"  # the unfinished seed 4 of b is left out
    assert row["sync_iqm"] == pytest.approx(250.0)  # the middle two of 100..400
    assert row["overlap_iqm"] == pytest.approx(255.0)  # the middle two of 240, 250, 260, 9000
    assert row["sync_mean"] == pytest.approx(250.0) and row["overlap_mean"] == pytest.approx(2437.5)
    assert row["sync_low"] < 250.0 < row["sync_high"]
    assert row["overlap_iqm_inside_sync_interval"] is True
    table = (tmp_path / "out" / "parity.md").read_text()
    assert "| HalfCheetah | 5 | 2000 | 0 1 2 3 | 100.0 200.0 300.0 400.0 |" in table
    assert table.strip().endswith("| yes |")
    assert (tmp_path / "out" / "parity_lazy_bpql_HalfCheetah_o5.png").stat().st_size > 0
    assert "IQM [95%]" in capsys.readouterr().out


def test_an_iqm_outside_the_interval_says_no(tmp_path):
    a = _side(tmp_path / "a", {0: 100.0, 1: 101.0, 2: 102.0, 3: 103.0})
    b = _side(tmp_path / "b", {0: 10.0, 1: 11.0, 2: 12.0, 3: 13.0})
    (row,) = mode_parity.compare(
        a, b, a_label="sync", b_label="overlap", algorithm=None, out=tmp_path / "out", reps=500
    )
    assert row["overlap_iqm_inside_sync_interval"] is False
    assert (tmp_path / "out" / "parity.md").read_text().strip().endswith("| no |")


def test_a_side_of_several_folders_merges_their_seeds_and_refuses_a_seed_twice(tmp_path):
    a = [_side(tmp_path / "a0", {0: 100.0, 1: 200.0}), _side(tmp_path / "a1", {2: 300.0, 3: 400.0})]
    b = _side(tmp_path / "b", {0: 260.0, 1: 240.0, 2: 250.0, 3: 9000.0})
    (row,) = mode_parity.compare(
        a, b, a_label="sync", b_label="overlap", algorithm=None, out=tmp_path / "out", reps=500
    )
    assert row["seeds"] == "0 1 2 3" and row["sync_iqm"] == pytest.approx(250.0)
    _, curves = mode_parity.read_side(a)
    assert sorted(curves[next(iter(curves))]) == [0, 1, 2, 3]
    twice = _side(tmp_path / "a2", {1: 500.0})
    with pytest.raises(ValueError, match=r"seed 1 of .* is in both"):
        mode_parity.read_side([*a, twice])
