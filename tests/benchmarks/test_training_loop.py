"""``benchmarks/training_loop.py``: its phases name real collection modes and bad arguments are refused
before anything runs (the loops themselves are timed in ``benchmarks/``, not here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("training_loop_benchmark", ROOT / "benchmarks" / "training_loop.py")
training_loop = importlib.util.module_from_spec(spec)
spec.loader.exec_module(training_loop)


def test_the_phases_are_modes_the_trainer_knows_and_the_fastest_is_overlap():
    from lazy_torchrl.trainers import TrainerConfig

    for name, (mode, threads, compile) in training_loop.PHASES.items():
        assert threads in (1, 2) and isinstance(compile, bool)
        if mode != "plain":
            assert TrainerConfig(mode=mode).mode == mode, name
    assert training_loop.PHASES[training_loop.FASTEST] == ("overlap", 2, False)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"phases": ("sync", "fast")}, "phases must be among"),
        ({"phases": ()}, "phases must be among"),
        ({"frames": 2000, "warmup": 1000, "frames_per_batch": 1000}, "fewer than 2 batches"),
    ],
)
def test_bad_arguments_are_refused_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        training_loop.run(**kwargs)
