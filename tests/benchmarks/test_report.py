"""``benchmarks/report.py`` on a hand-made results set whose scores, IQM and means are known: run
identities read from the saved configs (not the folder names), delay-free normalised scores from a
cached R_random and the delay-free runs of the same budget, rliable's IQM with a stratified bootstrap
interval, the tables beside the paper's numbers, the comparisons, unfinished runs left out."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("report", ROOT / "benchmarks" / "report.py")
report = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = report  # its dataclasses look their module up there
spec.loader.exec_module(report)

BUDGET = 2000
R_RANDOM = 10.0
#: the delay-free runs' final returns: R_delay_free = 100, so a return R scores (R - 10) / 90
FREE = {0: 110.0, 1: 90.0}
#: lazy-BPQL's 8 seeds score 0.1, 0.2, ..., 0.8 (R = 10 + 90 k / 10)
LAZY = {seed: R_RANDOM + 9.0 * (seed + 1) for seed in range(8)}


def _write_run(
    folder: Path,
    algorithm: str,
    seed: int,
    final: float | None,
    *,
    kind="uniform",
    o_max=10,
    agent_o_max=None,
    budget=BUDGET,
    env="InvertedPendulum-v5",
):
    """A run folder as a recipe leaves it: ``.hydra/config.yaml`` (unresolved, as Hydra saves it),
    ``eval.csv`` and, when finished (``final`` given), ``summary.json``."""
    recipe_keys = {
        "lazy_bpql": "algorithm: lazy_bpql\n",
        "sac_delay_free": "algorithm: sac_${variant}\nvariant: delay_free\n",
        "delayed_sac_ordered": "algorithm: delayed_sac_${retiming}\nretiming: ordered\n",
        "delayed_sac_unordered": "algorithm: delayed_sac_${retiming}\nretiming: unordered\n",
    }[algorithm]
    agent = "null" if agent_o_max is None else agent_o_max
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text(
        f"delay:\n  kind: {kind}\n  o_max: {o_max}\n  agent_o_max: {agent}\n"
        f"collector:\n  total_frames: {budget}\neval:\n  max_steps: 1000\n"
        "logger:\n  dir: ${hydra:runtime.output_dir}\n"
        f"seed: {seed}\nenv:\n  name: {env}\n  kwargs: {{}}\n{recipe_keys}"
        "delay_tag: ${delay.kind}${delay.o_max}\n"
    )
    last = final if final is not None else 1.0
    (folder / "eval.csv").write_text(
        f"frames,eval_return_mean,eval_return_std\n1000,{last / 2},1.0\n"
        + (f"{budget},{final},0.5\n" if final is not None else "")
    )
    if final is not None:
        (folder / "summary.json").write_text(
            json.dumps({"frames": budget, "final_eval_return": final, "final_eval_return_std": 0.5})
        )


@pytest.fixture
def results(tmp_path):
    """The runs (sweep folders and old-style folders, one of them misleadingly named) and a report folder
    whose random_returns.json already holds R_random."""
    runs = tmp_path / "runs"
    for seed, final in FREE.items():
        _write_run(runs / f"sac_delay_free/InvertedPendulum-v5/nodelay/s{seed}", "sac_delay_free", seed, final)
    for seed, final in LAZY.items():
        # the older folder layout, its names wrong on purpose: the identity comes from the config
        _write_run(runs / f"old/lazy_bpql_inverted_pendulum_o99_s{seed + 50}", "lazy_bpql", seed, final)
    _write_run(runs / "lazy_bpql/InvertedPendulum-v5/uniform10/s8", "lazy_bpql", 8, None)  # killed: unfinished
    for seed, final in {0: 46.0, 1: 64.0}.items():  # BPQL under a constant delay: scores 0.4, 0.6
        _write_run(
            runs / f"lazy_bpql/InvertedPendulum-v5/constant10/s{seed}", "lazy_bpql", seed, final, kind="constant"
        )
    _write_run(runs / "lazy_bpql/InvertedPendulum-v5/uniform10_agent20/s0", "lazy_bpql", 0, 55.0, agent_o_max=20)
    for alg, final in (("delayed_sac_ordered", 91.0), ("delayed_sac_unordered", 19.0)):
        _write_run(runs / f"{alg}/InvertedPendulum-v5/uniform10/s0", alg, 0, final)
    out = tmp_path / "report"
    out.mkdir()
    (out / "random_returns.json").write_text(
        json.dumps(
            {
                "InvertedPendulum-v5 {}": {
                    "env": "InvertedPendulum-v5",
                    "kwargs": {},
                    "episodes": 20,
                    "seed": 0,
                    "max_steps": 1000,
                    "mean": R_RANDOM,
                    "std": 1.0,
                }
            }
        )
    )
    return runs, out


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _md_row(lines: list[str], heading: str, first_cell: str) -> list[str]:
    start = lines.index(heading)
    row = next(line for line in lines[start:] if line.startswith(f"| {first_cell} |"))
    return [c.strip() for c in row.strip("|").split("|")]


def test_scores_iqm_and_tables_of_a_known_results_set(results, monkeypatch):
    runs, out = results
    monkeypatch.setattr(report, "random_return", lambda *a, **k: pytest.fail("R_random is cached: nothing to compute"))
    lines = report.main(["--runs", str(runs), "--out", str(out), "--reps", "2000"])

    by_run = {(r["algorithm"], r["delay_kind"], r["agent_o_max"], int(r["seed"])): r for r in _rows(out / "runs.csv")}
    assert len(by_run) == 2 + 8 + 1 + 2 + 1 + 2
    for seed in range(8):  # the old folders' names said o_max 99 and seeds 50-57: the configs say otherwise
        row = by_run[("lazy_bpql", "uniform", "10", seed)]
        assert row["o_max"] == "10" and row["task"] == "InvertedPendulum" and row["env_version"] == "v5"
        assert float(row["score"]) == pytest.approx((seed + 1) / 10)
    assert (
        by_run[("lazy_bpql", "uniform", "10", 8)]["finished"] == "False"
        and by_run[("lazy_bpql", "uniform", "10", 8)]["score"] == ""
    )
    assert float(by_run[("bpql_constant", "constant", "10", 1)]["score"]) == pytest.approx(0.6)  # (64 - 10) / 90
    assert float(by_run[("sac_delay_free", "none", "", 0)]["score"]) == pytest.approx(100 / 90)  # (110 - 10) / 90
    # each run named below its --runs root, led by the root's name: no machine's paths in a committed report
    assert by_run[("lazy_bpql", "uniform", "10", 8)]["run"] == "runs/lazy_bpql/InvertedPendulum-v5/uniform10/s8"
    assert by_run[("lazy_bpql", "uniform", "10", 0)]["run"] == "runs/old/lazy_bpql_inverted_pendulum_o99_s50"

    # every evaluation of every run, the unfinished one's included
    evaluations = _rows(out / "evaluations.csv")
    assert len(evaluations) == 2 * (2 + 8 + 2 + 1 + 2) + 1
    assert {e["finished"] for e in evaluations if e["seed"] == "8"} == {"False"}
    assert {e["run"] for e in evaluations if e["seed"] == "8"} == {"runs/lazy_bpql/InvertedPendulum-v5/uniform10/s8"}

    # rliable's IQM of the scores 0.1 ... 0.8: the mean of the middle half, 0.3 ... 0.6
    (lazy,) = [a for a in _rows(out / "aggregates.csv") if a["algorithm"] == "lazy_bpql"]
    assert (lazy["tasks"], lazy["seeds"], lazy["o_max"], lazy["budget"]) == ("1", "8", "10", str(BUDGET))
    assert float(lazy["iqm"]) == pytest.approx(0.45)
    assert float(lazy["mean"]) == pytest.approx(0.45) and float(lazy["std"]) == pytest.approx(math.sqrt(5.25) / 10)
    assert 0.1 <= float(lazy["iqm_low"]) < 0.45 < float(lazy["iqm_high"]) <= 0.8
    (free,) = [a for a in _rows(out / "aggregates.csv") if a["algorithm"] == "sac_delay_free"]
    assert float(free["mean"]) == pytest.approx(1.0) and float(free["std"]) == pytest.approx(10 / 90)

    # the task's table: ours beside the paper's Table 1 (InvertedPendulum-v2, o_max 10, at 1M frames)
    cells = _md_row(lines, "### InvertedPendulum-v5, o_max = 10", "lazy_bpql")
    assert cells[1:4] == ["Lazy-BPQL", "uniform", "8"]
    assert cells[4] == f"{np.mean(list(LAZY.values())):.1f} ± {np.std(list(LAZY.values())):.1f}"
    assert cells[5] == "936.9 ± 38" and cells[6] == "0.45 ± 0.23"
    assert cells[7] == f"{(936.9 - 5.6) / (964.3 - 5.6):.2f}"  # the paper's score, from its own Table 1 numbers
    assert "R_random: ours 10.0, paper's InvertedPendulum-v2 5.6; R_delay_free: ours 100.0" in "\n".join(lines)
    assert (
        "Unfinished (left out of the tables): `runs/lazy_bpql/InvertedPendulum-v5/uniform10/s8` (1000 of 2000 frames)"
        in lines
    )
    agg = _md_row(lines, "### Over the tasks, o_max = 10: scores", "lazy_bpql")
    assert agg[1:3] == ["1", "8"] and agg[3].startswith("0.45 [") and agg[4] == "0.45 ± 0.23"

    # the comparisons: random vs constant delay, ordered vs unordered, the agent told 2x o_max
    prop = _md_row(lines, "### Random vs constant delay (Prop. 5.1, Table 3)", "InvertedPendulum-v5")
    assert prop[2:5] == [
        f"{np.mean(list(LAZY.values())):.1f} ± {np.std(list(LAZY.values())):.1f} (8)",
        "55.0 ± 9.0 (2)",
        f"{np.mean(list(LAZY.values())) - 55.0:+.1f}",
    ]
    assert prop[7] == "936.9 / 934.7"
    order = _md_row(lines, "### Ordered vs unordered agent (Table 8)", "InvertedPendulum-v5")
    assert order[2:5] == ["91.0 ± 0.0 (1)", "19.0 ± 0.0 (1)", "+72.0"] and order[7] == "947.6 / 739.5"
    start = lines.index("### The agent told a larger o_max than the true bound")
    told = [line for line in lines[start:] if line.startswith("| InvertedPendulum-v5 | lazy_bpql |")]
    assert [c.split("|")[4].strip() for c in told] == ["10 (1x)", "20 (2x)"]
    assert told[1].split("|")[7].strip() == "0.50 ± 0.00"  # (55 - 10) / 90
    assert (out / f"curves_{BUDGET}_InvertedPendulum_o10.png").stat().st_size > 1000
    assert (out / f"profile_{BUDGET}_o10.png").stat().st_size > 1000


def test_the_same_run_in_two_folders_is_an_error(results):
    runs, _ = results
    _write_run(runs / "copy", "lazy_bpql", 3, 37.0)
    with pytest.raises(ValueError, match="the same run is in two folders"):
        report.find_runs([runs])


def test_a_run_with_an_estimated_bound_is_refused(tmp_path):
    _write_run(tmp_path / "runs" / "auto", "lazy_bpql", 0, 40.0, agent_o_max="auto")
    with pytest.raises(ValueError, match=r"an estimated bound \(delay.agent_o_max=auto\)"):
        report.find_runs([tmp_path / "runs"])


def test_a_run_without_a_delay_free_run_at_its_budget_has_no_score(results, tmp_path):
    runs, out = results
    _write_run(runs / "longer", "lazy_bpql", 0, 40.0, budget=4000)
    found = report.find_runs([runs])
    r_random = report.random_returns(found, out, episodes=20, seed=0, max_steps=1000)
    scores = report.Results(found, r_random).scores
    assert math.isnan(scores[runs / "longer"]) and scores[
        runs / "lazy_bpql/InvertedPendulum-v5/constant10/s0"
    ] == pytest.approx(0.4)


def test_r_random_is_computed_once_per_task_and_setting_and_cached(tmp_path):
    run = tmp_path / "runs" / "r"
    _write_run(run, "lazy_bpql", 0, 5.0)
    runs = report.find_runs([tmp_path / "runs"])
    calls = []

    def compute(env_id, kwargs, episodes, seed, max_steps):
        calls.append((env_id, episodes))
        return report.random_return(env_id, kwargs, episodes, seed, max_steps)

    out = tmp_path / "out"
    first = report.random_returns(runs, out, episodes=2, seed=0, max_steps=50, compute=compute)
    again = report.random_returns(runs, out, episodes=2, seed=0, max_steps=50, compute=compute)
    assert calls == [("InvertedPendulum-v5", 2)] and first == again
    mean, _ = first[("InvertedPendulum-v5", "{}")]
    assert 1 <= mean <= 50  # random actions topple the pendulum within the 50 steps
    report.random_returns(runs, out, episodes=3, seed=0, max_steps=50, compute=compute)  # another setting: computed
    assert calls == [("InvertedPendulum-v5", 2), ("InvertedPendulum-v5", 3)]
    assert json.loads((out / "random_returns.json").read_text())["InvertedPendulum-v5 {}"]["episodes"] == 3


def test_the_bootstrap_resamples_runs_within_each_task():
    # task A's runs all score 0, task B's all 1: every stratified resample keeps two of each, IQM 0.5
    scores = np.array([[0.0, 1.0], [0.0, 1.0]])
    lo, hi = report.stratified_bootstrap(scores, lambda x: np.array([report.iqm(x)]), reps=500)
    assert (lo[0], hi[0]) == (0.5, 0.5)
    # one task, runs 0 and 1: resamples {0, 0}, {0, 1}, {1, 1}; the 95% interval spans them
    lo, hi = report.stratified_bootstrap(np.array([[0.0], [1.0]]), lambda x: np.array([report.iqm(x)]), reps=2000)
    assert (lo[0], hi[0]) == (0.0, 1.0)


def test_the_performance_profile_is_the_fraction_of_runs_above_each_threshold():
    scores = np.arange(1, 9).reshape(8, 1) / 10  # 0.1 ... 0.8
    assert report.profile(scores, np.array([0.0, 0.45, 0.8])).tolist() == [1.0, 0.5, 0.0]
    assert report.iqm(np.arange(1.0, 9.0)) == 4.5  # the mean of 3, 4, 5, 6


def test_what_each_run_was_computed_on_is_listed_per_run_and_counted_in_the_report(results):
    runs, out = results
    one = {"from_frames": 0, "python": "3.11.7", "cpu": "AMD EPYC (AVX2)", "mujoco": "4.0.1"}
    for folder, record in (
        (runs / "sac_delay_free/InvertedPendulum-v5/nodelay/s0", [one]),
        (
            runs / "sac_delay_free/InvertedPendulum-v5/nodelay/s1",
            [one, {**one, "from_frames": 1000, "mujoco": "4.2.0"}],
        ),
    ):
        summary = json.loads((folder / "summary.json").read_text())
        (folder / "summary.json").write_text(json.dumps({**summary, "provenance": record}))
    lines = report.main(["--runs", str(runs), "--out", str(out), "--reps", "200"])
    by_run = {r["run"]: r["provenance"] for r in _rows(out / "runs.csv")}
    assert (
        by_run["runs/sac_delay_free/InvertedPendulum-v5/nodelay/s0"]
        == "python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.0.1"
    )
    assert by_run["runs/sac_delay_free/InvertedPendulum-v5/nodelay/s1"] == (
        "python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.0.1 | from 1000 frames: python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.2.0"
    )
    assert by_run["runs/lazy_bpql/InvertedPendulum-v5/uniform10/s8"] == ""  # unfinished, and not recorded
    start = lines.index("What the finished runs were computed on (their `summary.json`; `runs.csv` names each run's):")
    assert lines[start + 2 : start + 6] == [
        "- not recorded (summaries written before the runs kept it): 13 runs",
        "- python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.0.1: 1 run",
        "- python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.0.1 | from 1000 frames: python 3.11.7, cpu AMD EPYC (AVX2), mujoco 4.2.0: 1 run",
        "",
    ]
