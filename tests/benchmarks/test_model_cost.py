"""``benchmarks/model_cost.py`` on a tiny delayed-SAC run that kept its policies: one row per kept
policy, the same returns as ``recipes/evaluate.py`` with and without ``true_state``, and clear
errors for a run without kept policies or of another recipe."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest

from tests.recipes.test_evaluate import _evaluate_in_process, train  # its tiny recipe runs and evaluate.py's main

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("model_cost_benchmark", ROOT / "benchmarks" / "model_cost.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)

pytestmark = pytest.mark.slow  # trains a recipe (a subprocess)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A tiny delayed-SAC run keeping its policies at its checkpoints, 300 and 600 frames."""
    return train(
        "delayed_sac",
        tmp_path_factory.mktemp("dsac") / "run",
        "eval.every=300",
        "checkpoint.every=300",
        "checkpoint.keep_policies=true",
    )


def _evaluate(policy: Path, out: Path | None, *args: str) -> dict:
    """``recipes/evaluate.py``'s result for ``policy`` (its ``main``, in this process: no interpreter to start)."""
    _evaluate_in_process(f"run={policy}", "episodes=2", "seed=1", *([f"out={out}"] if out else []), *args)
    return json.loads(out.read_text()) if out else {}


def test_one_row_per_kept_policy_with_evaluate_py_returns(run, tmp_path):
    assert sorted(p.name for p in (run / "policies").iterdir()) == ["000000300.pt", "000000600.pt"]
    rows = bench.main(["--run", str(run), "--episodes", "2", "--out", str(tmp_path)])
    assert [r["frames"] for r in rows] == [300, 600]
    with open(tmp_path / "model_cost.csv") as f:
        written = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in written] == [300, 600] and list(written[0]) == bench.FIELDS
    assert (tmp_path / "model_cost.png").stat().st_size > 0
    for row in rows:  # the returns evaluate.py gives the same kept policy, with the model and on the true state
        policy = run / "policies" / f"{row['frames']:09d}.pt"
        model = _evaluate(policy, tmp_path / "model.json")
        true = _evaluate(policy, tmp_path / "true.json", "true_state=true")
        assert model["frames"] == true["frames"] == row["frames"]
        assert row["model_return_mean"] == model["return_mean"] and row["true_state_return_mean"] == true["return_mean"]
        assert row["gap"] == pytest.approx(true["return_mean"] - model["return_mean"])
        expected = row["gap"] / true["return_mean"] if true["return_mean"] > 0 else None
        assert row["cost"] == (pytest.approx(expected) if expected is not None else None)
    # evaluate.py's own file for a kept policy: <run>/evaluate_<frames>.json, naming the run folder
    _evaluate(run / "policies" / "000000300.pt", None)
    saved = json.loads((run / "evaluate_000000300.json").read_text())
    assert saved["run"] == str(run) and saved["frames"] == 300 and not (run / "policies" / "evaluate.json").exists()


def test_a_run_without_kept_policies_or_of_another_recipe_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"holds no policies/<frames>.pt: train it with checkpoint.keep_policies=true"):
        bench.measure(tmp_path)
    other = train("sac_normal", tmp_path / "sac", "checkpoint.keep_policies=true")
    with pytest.raises(ValueError, match="is a 'sac_normal' run: the model's cost needs a delayed-SAC run"):
        bench.measure(other, episodes=1)
    with pytest.raises(SystemExit):
        bench.main(["--run", str(tmp_path), "--episodes", "1"])
    assert "model_cost.py: run=" in capsys.readouterr().err
