"""The recipes' default collection mode, overlap (``collector.mode: null``, or ``collector.mode=overlap``),
through a recipe (``recipes/lazy_bpql.py``, the tiny run of ``test_recipes``, whose uninterrupted and killed
runs it shares): a run killed with SIGKILL after its first checkpoint, its next batch in flight in the
collector's process, resumes (here with the mode named) and ends exactly as the uninterrupted run does
(frames, replay buffer, updates, evaluation, the final policy's weights)."""

from __future__ import annotations

import pytest
import torch

from tests.recipes.test_recipes import _run, shared_killed_run, shared_run

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("recipe_lazy_bpql")]  # test_recipes' runs, on its worker

OVERLAP = "collector.mode=overlap"


def test_overlap_sigkill_then_resume_matches_uninterrupted(tmp_path, tmp_path_factory):
    full_dir, full = shared_run("lazy_bpql", tmp_path_factory)  # the default: overlap
    assert full["config"]["collector"]["mode"] == "overlap" and full["updates"] > 0
    run_dir = tmp_path / "killed"
    shared_killed_run("lazy_bpql", tmp_path_factory, run_dir)  # SIGKILL after the first checkpoint
    resumed = _run("lazy_bpql", run_dir, OVERLAP, "resume=true")
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert resumed[key] == full[key], key
    assert (run_dir / "eval.csv").read_text() == (full_dir / "eval.csv").read_text()
    policies = [torch.load(d / "policy.pt", weights_only=True)["state_dict"] for d in (full_dir, run_dir)]
    for key, value in policies[0].items():
        assert torch.equal(value, policies[1][key]), key
