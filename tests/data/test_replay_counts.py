"""``DelayReplayBuffer``'s counts of held states: the frames whose re-timer held or predicted a state that had
not arrived, as the re-timer itself counts them, through ``state()`` (checkpoints)."""

from __future__ import annotations

import pytest
from torchrl.data import LazyTensorStorage

from lazy_torchrl import LazyRetiming, TraceDelay
from lazy_torchrl.data import DelayReplayBuffer, StoreCounts
from lazy_torchrl.modules import ForwardModel
from tests.transforms._reference import StepPolicy, delayed_env


@pytest.mark.parametrize("on_missing", ["hold", "predict"])
def test_held_steps_are_the_retimers_substituted_states(on_missing):
    # told a bound of 1 while s_1, s_4, ... come 3 steps late: some states are due before they arrive
    kwargs = {"forward_model": ForwardModel(1, 1, hidden=(4,))} if on_missing == "predict" else {}
    lazy = LazyRetiming(1, on_missing=on_missing, **kwargs)
    env = delayed_env(lazy, TraceDelay([0, 3, 1], o_max=3))
    td = env.rollout(40, StepPolicy(1))
    rb = DelayReplayBuffer([("lazy", "observation")], LazyTensorStorage(100), valid_key=("lazy", "valid"))
    rb.extend(td)
    held = int((td["lazy", "missing"] & td["lazy", "valid"]).sum())
    assert held > 0 and rb.counts.held_steps == held
    assert rb.counts.state()["held_steps"] == held and StoreCounts(**rb.counts.state()).held_steps == held


def test_no_missing_flag_counts_nothing():
    env = delayed_env(LazyRetiming(), TraceDelay([0, 3, 1], o_max=3))
    td = env.rollout(20, StepPolicy(1))
    rb = DelayReplayBuffer([("lazy", "observation")], LazyTensorStorage(100), valid_key=("lazy", "valid"))
    rb.extend(td)
    assert rb.counts.held_steps == 0 and ("lazy", "missing") not in td.keys(True)
    undelayed = DelayReplayBuffer(["observation"], LazyTensorStorage(100), valid_key=None)
    undelayed.extend(td)
    assert undelayed.counts.held_steps == 0 and undelayed.counts.state()["held_steps"] == 0
