"""``precision`` through a recipe: ``precision=bf16`` runs the tiny lazy-BPQL run with bf16 updates, says
so in its log and records it in ``summary.json``'s provenance; a value that is not a precision stops
the run before anything is built, naming the key."""

from __future__ import annotations

import json

import pytest

from tests import _launcher
from tests.recipes.test_recipes import ONE, ROOT, _command

pytestmark = pytest.mark.slow


def test_bf16_is_logged_and_recorded_in_the_provenance(tmp_path):
    run_dir = tmp_path / "run"
    out = _launcher.run(_command("lazy_bpql", run_dir, "precision=bf16", ONE), cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "learner precision: bf16 (bf16: asked)" in out.stdout
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["provenance"][-1]["precision"] == "bf16" and summary["updates"] > 0
    assert summary["config"]["precision"] == "bf16"


def test_a_bad_precision_stops_before_anything_is_built(tmp_path):
    run_dir = tmp_path / "run"
    out = _launcher.run(_command("lazy_bpql", run_dir, "precision=fp16", ONE), cwd=ROOT, timeout=300)
    assert out.returncode != 0 and "precision must be one of" in out.stderr and "fp16" in out.stderr
    assert not (run_dir / "checkpoint").exists()
