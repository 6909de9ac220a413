"""``recipes/lazy_bpql.py seeds=[0,1]``: two seeds trained in one process (the synchronous collection mode, to
which ``collector.mode: null`` resolves with ``seeds``), each in the folder a sweep over ``seed`` gives it, each
equal to its single-seed run (``seed=k collector.mode=sync``) to float tolerance, each folder read by
``benchmarks/report.py`` as a single run's; a relaunch with ``resume=auto`` skips the finished seeds, a run
killed with SIGKILL resumes each seed from its own checkpoint and ends as the uninterrupted run; and what the
key refuses."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from recipe_utils import seeds_of
from tests import _launcher
from tests.recipes.test_recipes import ONE, SYNC, TINY, kill_after_first_checkpoint

ROOT = Path(__file__).resolve().parents[2]
#: the folders below hydra.sweep.dir (hydra.sweep.subdir with TINY's delay.o_max=3)
SUBDIR = "lazy_bpql/InvertedPendulum-v5/uniform3/s{}"
#: the stacked update's batched products differ in the last bit of some entries from the single-seed update's
TOL = {"rel": 1e-4, "abs": 1e-5}


def _report():
    spec = importlib.util.spec_from_file_location("report", ROOT / "benchmarks" / "report.py")
    module = sys.modules.setdefault("report", importlib.util.module_from_spec(spec))  # its dataclasses look it up
    spec.loader.exec_module(module)
    return module


def _recipe(*extra: str):
    command = [sys.executable, str(ROOT / "recipes" / "lazy_bpql.py"), *TINY, ONE, *extra]
    out = _launcher.run(command, cwd=ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def _multi_command(sweep: Path, launch: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        str(ROOT / "recipes" / "lazy_bpql.py"),
        *TINY,
        ONE,
        "seeds=[0,1]",
        f"hydra.sweep.dir={sweep}",
        f"hydra.run.dir={launch}",
        *extra,
    ]


@pytest.fixture(scope="module")
def multi_run(tmp_path_factory) -> Path:
    """The sweep folder of one uninterrupted ``seeds=[0,1]`` run."""
    root = tmp_path_factory.mktemp("seeds")
    out = _launcher.run(_multi_command(root / "multi", root / "launch"), cwd=ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    return root / "multi"


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.slow
@pytest.mark.xdist_group("seeds_multi_run")  # one worker builds the module's run
def test_seeds_in_one_process_equal_their_single_runs(tmp_path, multi_run):
    sweep = multi_run
    report = _report()
    for seed in (0, 1):
        single_dir = tmp_path / "single" / f"s{seed}"
        _recipe(f"seed={seed}", SYNC, f"hydra.run.dir={single_dir}")  # the mode of the seeds' runs
        run_dir = sweep / SUBDIR.format(seed)
        mine, theirs = _summary(run_dir), _summary(single_dir)
        for key in ("frames", "stored_frames", "updates", "buffer_frames"):
            assert mine[key] == theirs[key], key
        for key in ("buffer_checksum", "final_eval_return"):
            assert mine[key] == pytest.approx(theirs[key], **TOL), key
        assert mine["config"]["seed"] == seed and mine["config"]["seeds"] is None
        assert mine["config"]["collector"]["mode"] == theirs["config"]["collector"]["mode"] == "sync"
        assert mine["config"]["logger"]["exp_name"] == f"lazy_bpql_InvertedPendulum-v5_uniform3_s{seed}"
        # summary.json, eval.csv, logs, checkpoint, policy.pt, .hydra/config.yaml, ...; not Hydra's job log
        names = lambda d: sorted(p.name for p in d.iterdir() if p.name != "lazy_bpql.log")  # noqa: E731
        assert names(run_dir) == names(single_dir)
        assert (run_dir / ".hydra" / "config.yaml").exists()
        run, single = report.read_run(run_dir), report.read_run(single_dir)  # read as a sweep's run folder
        assert (run.seed, run.algorithm, run.budget) == (seed, "lazy_bpql", 600)
        assert [e[0] for e in run.evals] == [e[0] for e in single.evals]
        assert [e[1] for e in run.evals] == pytest.approx([e[1] for e in single.evals], **TOL)


@pytest.mark.slow
@pytest.mark.xdist_group("seeds_multi_run")
def test_a_relaunch_skips_the_finished_seeds(tmp_path, multi_run):
    sweep = tmp_path / "multi"
    shutil.copytree(multi_run, sweep)
    before = (sweep / SUBDIR.format(1) / "summary.json").read_text()
    out = _launcher.run(_multi_command(sweep, tmp_path / "launch", "resume=auto"), cwd=ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("holds a finished run") == 2
    assert (sweep / SUBDIR.format(1) / "summary.json").read_text() == before


@pytest.mark.slow
@pytest.mark.xdist_group("seeds_multi_run")
def test_sigkill_then_resume_matches_the_uninterrupted_run(tmp_path, multi_run):
    """SIGKILL once seed 1's first checkpoint is complete; resume=auto continues each seed from its own."""
    sweep = tmp_path / "multi"
    command = _multi_command(sweep, tmp_path / "launch")
    kill_after_first_checkpoint(command, sweep / SUBDIR.format(1))
    out = _launcher.run([*command, "resume=auto"], cwd=ROOT, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("resuming run folder") == 2
    for seed in (0, 1):
        resumed, full = _summary(sweep / SUBDIR.format(seed)), _summary(multi_run / SUBDIR.format(seed))
        for key in ("frames", "stored_frames", "buffer_frames", "updates"):
            assert resumed[key] == full[key], key
        for key in ("buffer_checksum", "final_eval_return"):
            assert resumed[key] == pytest.approx(full[key], **TOL), key


def _compose(name: str, *overrides: str):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        return compose(name, overrides=list(overrides))


@pytest.mark.parametrize(
    "name, overrides, message",
    [
        ("sac", ["seeds=[0,1]"], "lazy_bpql only, got algorithm='sac_delay_free'"),
        ("lazy_bpql", ["seeds=[0,1]", "collector.mode=overlap"], "got collector.mode='overlap'"),
        ("lazy_bpql", ["seeds=[0,1]", "collector.async=true"], "got collector.mode='async'"),
        ("lazy_bpql", ["seeds=[0,1]", "precision=bf16"], "got precision='bf16'"),
        ("lazy_bpql", ["seeds=[0,1]", "optim.on_nonfinite=skip"], "optim.on_nonfinite='skip'"),
        ("lazy_bpql", ["seeds=[0,0]"], r"distinct ints, got seeds=\[0, 0\]"),
        ("lazy_bpql", ["seeds=[]"], r"got seeds=\[\]"),
    ],
)
def test_what_seeds_refuses(name, overrides, message):
    with pytest.raises(ValueError, match=message):
        seeds_of(_compose(name, *overrides))


def test_seeds_default_to_the_one_seed():
    assert seeds_of(_compose("lazy_bpql")) is None
    assert seeds_of(_compose("lazy_bpql", "seeds=[2,0]")) == [2, 0]
