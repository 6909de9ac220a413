"""Checkpoints through a recipe (``recipes/lazy_bpql.py``, the tiny run of ``test_recipes``: 2 envs, the
default collection mode, overlap): a kill during the first checkpoint's folder swap resumes from the
complete ``checkpoint.tmp`` and ends as the uninterrupted run; ``resume=true`` on a finished run changes
nothing, and with more frames continues it; on a mistyped folder it is an error; ``policy.pt``
rebuilds the acting policy from the run's config; a synchronous run with its env in the learner's
process, and an asynchronous one, resume after SIGKILL.

The tests that read the uninterrupted run, or a copy of the killed one, share them with ``test_recipes``
(one xdist group)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
import torch

from tests import _launcher
from tests.recipes.test_recipes import (
    ONE,
    ROOT,
    SYNC,
    TINY,
    _command,
    _run,
    kill_after_first_checkpoint,
    shared_killed_run,
    shared_run,
)

pytestmark = pytest.mark.slow
#: the tests that read lazy-BPQL's uninterrupted (or killed) run: on the xdist worker where ``test_recipes`` has it
SHARED = pytest.mark.xdist_group("recipe_lazy_bpql")

#: what a finished run's resume must leave as it was (hydra rewrites .hydra/, the logger logs/)
OUTPUTS = ("summary.json", "eval.csv", "learning_curve.png", "policy.pt", "checkpoint")


def _outputs(run_dir: Path) -> dict:
    files = {}
    for name in OUTPUTS:
        path = run_dir / name
        for file in [path] if path.is_file() else sorted(path.rglob("*")):
            files[str(file.relative_to(run_dir))] = file.read_bytes()
    return files


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> tuple[Path, dict]:
    return shared_run("lazy_bpql", tmp_path_factory)


@SHARED
def test_a_kill_during_the_first_swap_resumes_from_the_complete_tmp_and_matches_uninterrupted(
    uninterrupted, tmp_path, tmp_path_factory
):
    _, full = uninterrupted
    run_dir = tmp_path / "run"
    shared_killed_run("lazy_bpql", tmp_path_factory, run_dir)  # SIGKILL after the first checkpoint
    # a kill between the swap's two renames: the first checkpoint, complete, is still checkpoint.tmp
    # (the kill may have come later: keep the newest checkpoint only, as checkpoint.tmp)
    for name in ("checkpoint.tmp", "checkpoint.old"):
        shutil.rmtree(run_dir / name, ignore_errors=True)
    (run_dir / "checkpoint").rename(run_dir / "checkpoint.tmp")
    frames = json.loads((run_dir / "checkpoint.tmp" / "manifest.json").read_text())["progress"]["frames"]
    out = _launcher.run(_command("lazy_bpql", run_dir, "resume=true"), cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"from checkpoint.tmp at {frames} frames" in out.stdout  # resumed, not restarted from 0
    resumed = json.loads((run_dir / "summary.json").read_text())
    for key in ("frames", "stored_frames", "buffer_frames", "updates"):
        assert resumed[key] == full[key], key
    assert resumed["buffer_checksum"] == pytest.approx(full["buffer_checksum"], rel=1e-12)
    assert resumed["final_eval_return"] == pytest.approx(full["final_eval_return"], rel=1e-9)


@SHARED
def test_resume_of_a_finished_run_changes_nothing_and_more_frames_continue_it(uninterrupted, tmp_path):
    source, full = uninterrupted
    run_dir = tmp_path / "run"
    shutil.copytree(source, run_dir)
    before = _outputs(run_dir)
    out = _launcher.run(_command("lazy_bpql", run_dir, "resume=true"), cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "holds a finished run (600 of collector.total_frames=600 frames)" in out.stdout
    assert _outputs(run_dir) == before
    more = _run("lazy_bpql", run_dir, "resume=true", "collector.total_frames=800")
    assert more["frames"] == 800 and more["updates"] > full["updates"]
    rows = (run_dir / "eval.csv").read_text().strip().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [200, 400, 600, 800]


def test_resume_in_a_mistyped_folder_is_an_error(tmp_path):
    run_dir = tmp_path / "no_such_run"
    out = _launcher.run(  # one collection worker: the error comes once the trainer is built
        _command("lazy_bpql", run_dir, "resume=true", ONE), cwd=ROOT, timeout=300
    )
    assert out.returncode != 0
    assert f"run folder {run_dir} holds no checkpoint" in out.stderr
    assert not (run_dir / "summary.json").exists() and not (run_dir / "checkpoint").exists()


@SHARED
def test_the_policy_file_rebuilds_the_acting_policy_from_the_run_config(uninterrupted):
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.envs import make_env

    run_dir, full = uninterrupted
    saved = torch.load(run_dir / "policy.pt", weights_only=True)
    config = saved["config"]
    assert config == full["config"] and saved["frames"] == 600 and saved["updates"] == full["updates"]
    env = make_env(config["env"]["name"], config["env"]["kwargs"], config["delay"], "lazy")
    policy = make_sac_agent(env, hidden=config["network"]["hidden"]).policy
    policy.load_state_dict(saved["state_dict"])  # strict: every weight, of the right shape
    final = torch.load(run_dir / "checkpoint" / "state.pt", weights_only=True)["updater"]["loss"]
    for key, value in saved["state_dict"].items():  # the final checkpoint's actor: after the last update
        assert torch.equal(value, final[f"actor_network_params.{key}"]), key


def test_async_sigkill_then_resume_loses_and_duplicates_no_frame(tmp_path):
    """collector.async=true is not bit-exact, but its counts are: after a SIGKILL at a random
    moment past the first checkpoint and a resume, the run has collected exactly total_frames,
    stored each frame once (no two stored rows alike) and made one update per stored frame."""
    run_dir = tmp_path / "run"
    # one collection worker: the env runs in the async collector's own process
    extra = ("collector.async=true", "collector.sync_every=10", "optim.update_after=0", ONE)
    kill_after_first_checkpoint(_command("lazy_bpql", run_dir, *extra), run_dir)
    resumed = _run("lazy_bpql", run_dir, *extra, "resume=true")
    assert resumed["frames"] == 600 and resumed["config"]["collector"]["async"] is True
    assert resumed["updates"] == resumed["stored_frames"] == resumed["buffer_frames"] > 0
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env
    from lazy_torchrl.trainers.checkpoint import find_checkpoint

    config = resumed["config"]
    env = make_env(config["env"]["name"], config["env"]["kwargs"], config["delay"], "lazy")
    rb = make_replay_buffer(make_sac_agent(env, hidden=config["network"]["hidden"]).buffer_keys, 1_000_000, 32, env=env)
    find_checkpoint(run_dir).load(rb)
    rows = rb.storage[: len(rb)]
    frame = torch.cat([rows["observation"], rows["action"], rows["next", "observation"]], -1)
    assert frame.shape[0] == resumed["stored_frames"] and torch.unique(frame, dim=0).shape[0] == frame.shape[0]


def test_sigkill_then_resume_with_one_worker_matches_uninterrupted(tmp_path):
    # collector.mode=sync collector.num_workers=1: the env runs in the learner's process and draws its
    # delays' seeds from the learner's RNG, which a resume restores after the collector was built
    one = [a if not a.startswith("collector.num_workers=") else ONE for a in TINY] + [SYNC]
    script = ROOT / "recipes" / "lazy_bpql.py"

    def command(run_dir, *extra):
        return [sys.executable, str(script), *one, f"hydra.run.dir={run_dir}", *extra]

    def run(run_dir, *extra):
        out = _launcher.run(command(run_dir, *extra), cwd=ROOT, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads((run_dir / "summary.json").read_text())

    full = run(tmp_path / "full")
    run_dir = tmp_path / "killed"
    kill_after_first_checkpoint(command(run_dir), run_dir)
    resumed = run(run_dir, "resume=true")
    for key in ("frames", "stored_frames", "buffer_frames", "updates", "buffer_checksum", "final_eval_return"):
        assert resumed[key] == full[key], key
