"""What a run leaves in its folder when it ends badly, and what a resume makes of it.

* every run file (``summary.json``, ``eval.csv``, ``learning_curve.png``, ``policy.pt``) is written
  whole or not at all: a disk that fills up during the write ends the run with an ``OSError``
  naming the file, and no partial file is left;
* a cut-short or unreadable ``summary.json`` is a run that has not finished: ``resume=auto``
  continues it from its checkpoint and writes the summary again, with a warning naming the file;
* a resumed run logs every step once: the scalar logs are cut back to the checkpoint's step;
* ``checkpoint.trash-*`` folders left by a kill during a checkpoint's cleanup are removed when a
  run starts or resumes.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.trainers import close_logger, finished_run, make_logger, resumes
from lazy_torchrl.trainers.checkpoint import CheckpointError
from tests._trainer import build_trainer

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

TOTAL = 400
RUN_CONFIG = {"seed": 0, "collector": {"total_frames": TOTAL}}


def _trainer(run_dir, logger=None, **cfg):
    """A tiny undelayed SAC run on the counting env: checkpoints at 200 and (the final one) 400 frames."""
    torch.manual_seed(0)
    train_env, eval_env = StepCountingEnv(50, obs_dim=2), StepCountingEnv(50, obs_dim=2)
    agent = make_sac_agent(eval_env, actor_key="observation", critic_key="observation", hidden=(8,))
    config = dict(
        total_frames=TOTAL,
        frames_per_batch=50,
        init_random_frames=50,
        batch_size=8,
        update_after=50,
        eval_every=200,
        eval_episodes=1,
        eval_max_steps=5,
        checkpoint_every=200,
    )
    return build_trainer(
        train_env, eval_env, agent, run_dir, valid_key=None, logger=logger, run_config=RUN_CONFIG, **{**config, **cfg}
    )


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run's folder and summary."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = tmp_path_factory.mktemp("finished") / "run"
        return run, _trainer(run).train()
    finally:
        torch.set_num_threads(threads)


@pytest.fixture
def run_copy(finished, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished[0], run)
    return run


# -- a disk that fills up during a write ------------------------------------------------------------
class _FillsUp:
    """A file on a disk that fills up: half of the first write lands, then ``ENOSPC``."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        self._f.write(data[: len(data) // 2])
        self._f.flush()
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def _full_disk_for(monkeypatch, name: str) -> None:
    """Every file opened for writing whose name starts with ``name`` fills the disk up."""
    real = io.open

    def fake_open(file, mode="r", *args, **kwargs):
        f = real(file, mode, *args, **kwargs)
        if isinstance(file, (str, os.PathLike)) and Path(file).name.startswith(name) and set(mode) & set("wax"):
            return _FillsUp(f)
        return f

    monkeypatch.setattr("builtins.open", fake_open)
    monkeypatch.setattr(io, "open", fake_open)


def test_write_atomic_leaves_the_file_whole_or_as_it_was(tmp_path, monkeypatch):
    from lazy_torchrl.trainers.checkpoint import write_atomic

    path = tmp_path / "notes.txt"
    write_atomic(path, "first\n")
    assert path.read_text() == "first\n"
    _full_disk_for(monkeypatch, "notes.txt")
    with pytest.raises(OSError, match=f"No space left on device.*{path}") as err:
        write_atomic(path, "second, longer\n")
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(path)
    monkeypatch.undo()
    assert path.read_text() == "first\n" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("name", ["summary.json", "eval.csv", "learning_curve.png", "policy.pt"])
def test_a_full_disk_at_the_end_of_a_run_names_the_file_and_leaves_no_partial_one(run_copy, monkeypatch, name):
    # a run killed between its final checkpoint and summary.json: the resume writes the run files again
    (run_copy / "summary.json").unlink()
    before = _snapshot(run_copy)
    trainer = _trainer(run_copy)
    _full_disk_for(monkeypatch, name)
    with pytest.raises((OSError, CheckpointError)) as err:  # policy.pt: a CheckpointError, as the checkpoints'
        trainer.train(resume=True)
    monkeypatch.undo()
    assert str(run_copy / name) in str(err.value) and "No space left on device" in str(err.value)
    cause = err.value if isinstance(err.value, OSError) else err.value.__cause__
    assert cause.errno == errno.ENOSPC
    after = _snapshot(run_copy)
    assert not [f for f in after if f.startswith(name) and f != name], "a temporary file is left"
    if name in before:  # written by the run before: kept as it was
        assert after[name] == before[name]
    else:
        assert name not in after


# -- a cut-short summary.json -------------------------------------------------------------------------
@pytest.mark.parametrize("content", [b"", b'{"final_eval_return": 12.5, "fra'], ids=["empty", "truncated"])
def test_a_cut_short_summary_is_a_run_that_has_not_finished(tmp_path, content):
    (tmp_path / "summary.json").write_bytes(content)
    with pytest.warns(RuntimeWarning, match=f"{tmp_path / 'summary.json'} is cut short or unreadable"):
        assert finished_run(tmp_path, RUN_CONFIG, resume="auto") is None


@pytest.mark.parametrize("content", [b"", b'{"final_eval_return": 12.5, "fra'], ids=["empty", "truncated"])
def test_resume_auto_of_a_run_with_a_cut_short_summary_finishes_it(finished, run_copy, content):
    full = finished[1]
    summary = run_copy / "summary.json"
    summary.write_bytes(content)
    with pytest.warns(RuntimeWarning, match=f"{summary} is cut short or unreadable"):
        assert finished_run(run_copy, RUN_CONFIG, resume="auto") is None
    assert resumes("auto", run_copy)
    with pytest.warns(RuntimeWarning, match=f"{summary} is cut short or unreadable"):
        resumed = _trainer(run_copy).train(resume=True)
    assert json.loads(summary.read_text()) == resumed
    for key in ("frames", "stored_frames", "updates", "buffer_frames", "buffer_checksum", "final_eval_return"):
        assert resumed[key] == full[key], key
    assert finished_run(run_copy, RUN_CONFIG, resume="auto") == resumed  # finished now


# -- the scalar logs of a resumed run -----------------------------------------------------------------
class _Killed(Exception):
    pass


def _killed_after(trainer, frames: int) -> None:
    """Make ``trainer`` stop as if killed once the batch that reaches ``frames`` is logged."""
    after = trainer._after_batch

    def after_batch(new, **kwargs):
        after(new, **kwargs)
        if trainer.counts.frames == frames:
            raise _Killed

    trainer._after_batch = after_batch


def _run_killed_and_resumed(run_dir: Path, backend: str) -> None:
    trainer = _trainer(run_dir, logger=make_logger(backend, run_dir, "demo"))
    _killed_after(trainer, 300)  # the checkpoint is at 200 frames: 250 and 300 are logged again
    with pytest.raises(_Killed):
        trainer.train()
    close_logger(trainer.logger)
    resumed = _trainer(run_dir, logger=make_logger(backend, run_dir, "demo"))
    try:
        resumed.train(resume=True)
    finally:
        close_logger(resumed.logger)


def _csv_steps(run_dir: Path) -> dict:
    scalars = run_dir / "logs" / "demo" / "scalars"
    return {
        str(p.relative_to(scalars)): [int(line.split(",")[0]) for line in p.read_text().splitlines()]
        for p in sorted(scalars.rglob("*.csv"))
    }


def test_a_resumed_run_has_one_row_per_step_in_every_scalar_csv(tmp_path):
    full = _trainer(tmp_path / "full", logger=make_logger("csv", tmp_path / "full", "demo"))
    full.train()
    close_logger(full.logger)
    _run_killed_and_resumed(tmp_path / "run", "csv")
    expected, got = _csv_steps(tmp_path / "full"), _csv_steps(tmp_path / "run")
    assert "train/nonfinite_frames.csv" in got and "eval/return_mean.csv" in got
    assert got == expected  # the same steps, each once
    assert all(steps == sorted(set(steps)) for steps in got.values())


def test_a_resumed_run_purges_the_tensorboard_steps_after_the_checkpoint(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _run_killed_and_resumed(tmp_path / "run", "tensorboard")
    events = EventAccumulator(str(tmp_path / "run" / "logs" / "demo"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert "train/nonfinite_frames" in tags
    for tag in tags:
        steps = [e.step for e in events.Scalars(tag)]
        assert steps == sorted(set(steps)), tag


# -- checkpoint.trash-* -------------------------------------------------------------------------------
def _trash(run_dir: Path) -> Path:
    trash = run_dir / "checkpoint.trash-0123abcd"
    trash.mkdir(parents=True)
    (trash / "state.pt").write_bytes(b"the old checkpoint, half removed")
    return trash


def test_stale_trash_is_removed_when_a_finished_run_resumes(run_copy):
    before = _snapshot(run_copy)
    trash = _trash(run_copy)
    _trainer(run_copy).train(resume=True)  # finished: nothing else changes
    assert not trash.exists() and _snapshot(run_copy) == before


def test_stale_trash_is_removed_when_a_run_starts(tmp_path, monkeypatch):
    trash = _trash(tmp_path)
    trainer = _trainer(tmp_path)
    _killed_after(trainer, 50)  # before its first checkpoint
    with pytest.raises(_Killed):
        trainer.train()
    assert not trash.exists()
