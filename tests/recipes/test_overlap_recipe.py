"""``collector.mode=overlap`` through a recipe (``recipes/lazy_bpql.py``, the tiny run of ``test_recipes``):
a run killed with SIGKILL after its first checkpoint, its next batch in flight in the collector's
process, resumes and ends exactly as the uninterrupted run does (frames, replay buffer, updates,
evaluation, the final policy's weights)."""

from __future__ import annotations

import pytest
import torch

from tests.recipes.test_recipes import _command, _run, kill_after_first_checkpoint

pytestmark = pytest.mark.slow

OVERLAP = "collector.mode=overlap"


def test_overlap_sigkill_then_resume_matches_uninterrupted(tmp_path):
    full = _run("lazy_bpql", tmp_path / "full", OVERLAP)
    assert full["config"]["collector"]["mode"] == "overlap" and full["updates"] > 0
    run_dir = tmp_path / "killed"
    kill_after_first_checkpoint(_command("lazy_bpql", run_dir, OVERLAP), run_dir)
    resumed = _run("lazy_bpql", run_dir, OVERLAP, "resume=true")
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert resumed[key] == full[key], key
    assert (run_dir / "eval.csv").read_text() == (tmp_path / "full" / "eval.csv").read_text()
    policies = [torch.load(d / "policy.pt", weights_only=True)["state_dict"] for d in (tmp_path / "full", run_dir)]
    for key, value in policies[0].items():
        assert torch.equal(value, policies[1][key]), key
