"""Resume modes (``lazy_torchrl.trainers.resume``): ``resume=false|true|auto``; a finished run known
from its ``summary.json`` alone and checked to be the run asked for; ``auto`` continuing only from a
complete checkpoint."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from lazy_torchrl.trainers import finished_run, resumes
from lazy_torchrl.trainers.checkpoint import MANIFEST, CheckpointError, save_checkpoint
from lazy_torchrl.trainers.resume import config_differences, resume_mode

CONFIG = {
    "algorithm": "lazy_bpql",
    "seed": 0,
    "collector": {"total_frames": 1000, "num_workers": 2},
    "optim": {"lr": 3e-4},
    "logger": {"dir": "/somewhere", "exp_name": None},
    "progress": True,
    "resume": "auto",
}


def _files(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _finished(folder: Path, frames: int = 1000, **config) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    saved = {
        **CONFIG,
        "logger": {"dir": str(folder), "exp_name": "lazy_bpql_x_s0"},
        "progress": False,
        "resume": False,
        **config,
    }
    (folder / "summary.json").write_text(json.dumps({"frames": frames, "final_eval_return": 12.5, "config": saved}))
    return folder


@pytest.mark.parametrize("value", [False, True, "auto"])
def test_the_three_modes_are_accepted(value):
    assert resume_mode(value) is value or resume_mode(value) == value


@pytest.mark.parametrize("value", ["true", "yes", 1, None])
def test_other_values_are_an_error_naming_resume(value):
    with pytest.raises(ValueError, match=re.escape(f"resume must be true, false or auto, got resume={value!r}")):
        resume_mode(value)


def test_config_differences_name_each_key_and_skip_how_a_run_is_computed_or_recorded():
    requested = {
        **CONFIG,
        "threads": 2,
        "device": "cuda",
        "compile": True,
        "delay_tag": "uniform5",
        "logger": {"backend": "wandb"},
        "optim": {"lr": 1e-3},
        "collector": {"total_frames": 1000, "num_workers": 1},
        "checkpoint": {"keep_policies": True},
    }
    assert config_differences(CONFIG, requested) == [
        "collector.num_workers: 2 there, 1 here",
        "optim.lr: 0.0003 there, 0.001 here",
    ]
    # a key the saved config lacks (an older version) is None there: equal when the new key is null
    assert config_differences(CONFIG, {**CONFIG, "delay": {"agent_o_max": None}}) == []
    assert config_differences(CONFIG, {**CONFIG, "delay": {"agent_o_max": 20}}) == [
        "delay.agent_o_max: None there, 20 here"
    ]
    assert config_differences(CONFIG, {**CONFIG, "optim": {"lr": 1e-3}}, ignore=("optim",)) == []


def test_a_finished_run_is_read_from_its_summary_alone_and_nothing_is_written(tmp_path, capsys):
    run = _finished(tmp_path / "run")
    before = _files(run)
    for resume in (True, "auto"):
        summary = finished_run(run, CONFIG, resume=resume)
        assert summary["final_eval_return"] == 12.5 and summary["frames"] == 1000
        assert (
            f"run folder {run} holds a finished run (1000 of collector.total_frames=1000 frames)"
            in capsys.readouterr().out
        )
    assert finished_run(run, CONFIG, resume=False) is None  # a new run over it
    assert _files(run) == before


def test_no_summary_or_another_budget_is_a_run_to_do(tmp_path):
    assert finished_run(tmp_path / "empty", CONFIG, resume="auto") is None
    short = _finished(tmp_path / "short", frames=800)  # raised to 1000 frames: continue it
    assert finished_run(short, CONFIG, resume="auto") is None
    longer = _finished(tmp_path / "longer", frames=1200)  # the trainer refuses a budget below the checkpoint's
    assert finished_run(longer, CONFIG, resume="auto") is None


def test_a_finished_run_of_another_config_is_an_error_naming_the_keys(tmp_path):
    run = _finished(tmp_path / "run", seed=1, optim={"lr": 1e-3})
    before = _files(run)
    message = f"run folder {run} holds a finished run of another config (optim.lr: 0.001 there, 0.0003 here; seed: 1 there, 0 here)"
    with pytest.raises(ValueError, match=re.escape(message)):
        finished_run(run, CONFIG, resume="auto")
    assert _files(run) == before


def test_auto_resumes_only_from_a_complete_checkpoint(tmp_path):
    run = tmp_path / "run"
    assert resumes("auto", run) is False and resumes(True, run) is True and resumes(False, run) is False
    save_checkpoint(run, {"w": [1.0]}, progress={"frames": 100})
    (run / "checkpoint").rename(run / "checkpoint.tmp")
    (run / "checkpoint.tmp" / MANIFEST).unlink()  # a write cut short: no manifest, nothing to resume from
    assert resumes("auto", run) is False
    save_checkpoint(run, {"w": [2.0]}, progress={"frames": 200})
    assert resumes("auto", run) is True
    (run / "checkpoint" / "state.pt").write_bytes(b"damaged")
    with pytest.raises(CheckpointError, match=r"state.pt"):  # a damaged checkpoint is never skipped over
        resumes("auto", run)
