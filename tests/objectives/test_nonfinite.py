"""The updaters' non-finite check (``on_nonfinite``): a batch with a NaN reward or observation
raises naming the update with nothing stepped (``"error"``), or is dropped leaving the
parameters, targets and optimizer state bit-identical (``"skip"``); finite batches give
bit-identical results with the check on and off (``"ignore"``). BPQL on both its hand-written
(fused) and autograd paths, DC/AC."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch

from lazy_torchrl.objectives import BPQLUpdater, DCACUpdater, NonFiniteError
from tests.objectives import test_bpql as bpql
from tests.objectives import test_dcac as dcac


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def _bpql_updater(path, on_nonfinite):
    updater = BPQLUpdater(bpql.make_loss(fixed_alpha=False), fused=path == "fused", on_nonfinite=on_nonfinite)
    assert updater.uses_fused is (path == "fused")
    return updater


def _dcac_updater(path, on_nonfinite):
    return DCACUpdater(dcac.make_loss(fixed_alpha=False), on_nonfinite=on_nonfinite)


#: (updater factory, its path, batch factory, reward key): each updater with its own batches
CASES = [
    pytest.param(_bpql_updater, "fused", lambda s: bpql.make_batch(seed=s), ("next", "reward"), id="bpql-fused"),
    pytest.param(_bpql_updater, "autograd", lambda s: bpql.make_batch(seed=s), ("next", "reward"), id="bpql-autograd"),
    pytest.param(_dcac_updater, None, lambda s: dcac.make_data(seed=s), ("next", "ordered", "reward"), id="dcac"),
]
#: the state inputs the networks read, now and next
STATES = {
    "bpql": ["observation", ("lazy", "augmented"), ("next", "observation"), ("next", "lazy", "augmented")],
    "dcac": [("ordered", "augmented"), ("next", "ordered", "augmented")],
}


def _state(updater):
    """Everything a step may change: the loss's parameters and targets, the optimizer's state."""
    return copy.deepcopy({"loss": updater.loss_module.state_dict(), "optimizer": updater.optimizer.state_dict()})


def _assert_identical(a, b, path=""):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_identical(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_identical(x, y, f"{path}[{i}]")
    else:
        assert a == b, path


def _poisoned(batch, key, value=float("nan"), row=3, columns=slice(None)):
    batch = batch.clone()
    entry = batch.get(key)
    entry[row, ..., columns] = value
    return batch


@pytest.mark.parametrize("make, path, data, reward", CASES)
def test_error_raises_naming_the_update_and_steps_nothing(make, path, data, reward):
    updater = make(path, "error")
    updater.step(data(0))
    updater.step(data(1))  # two good updates: Adam's state exists
    before = _state(updater)
    with pytest.raises(
        NonFiniteError,
        match=r"non-finite loss or gradient in update 2 .*loss_qvalue=nan|"
        r"non-finite loss or gradient in update 2 .*loss_value=nan",
    ):
        updater.step(_poisoned(data(2), reward))
    _assert_identical(before, _state(updater))
    assert updater.updates == 2 and updater.nonfinite_updates == 0


@pytest.mark.parametrize("make, path, data, reward", CASES)
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_skip_leaves_parameters_targets_and_optimizer_bit_identical(make, path, data, reward, value):
    twin = None
    for _role in ("twin", "updater"):  # the same updater twice; the twin never sees the bad batch
        torch.manual_seed(0)
        updater = make(path, "skip")
        updater.step(data(0))
        twin = twin or updater
    before = _state(updater)
    _assert_identical(before, _state(twin))
    logs = updater.step(_poisoned(data(1), reward, value))
    assert bool(logs["nonfinite_skipped"])
    _assert_identical(before, _state(updater))
    assert (updater.updates, updater.nonfinite_updates) == (2, 1)
    assert all(p.grad is None for g in updater.optimizer.param_groups for p in g["params"])
    # the next update is exactly the one the twin makes: the skipped batch left nothing behind
    for u in (updater, twin):
        torch.manual_seed(7)
        out = u.step(data(2))
        assert "nonfinite_skipped" not in out.keys()
    _assert_identical(_state(twin), _state(updater))


@pytest.mark.parametrize("make, path, data, reward", CASES)
def test_nan_state_inputs_are_caught_too(make, path, data, reward):
    batch = data(0)
    # a row that bootstraps (a terminated row's next state is multiplied away, rightly unchecked)
    row = int((~batch.get(("next", "terminated")).reshape(batch.shape[0], -1).any(-1)).nonzero()[0])
    for key in STATES["bpql" if make is _bpql_updater else "dcac"]:
        updater = make(path, "error")
        with pytest.raises(NonFiniteError, match="update 0"):
            # (DC/AC's augmented state ends with the integer age, which the NaN would make garbage)
            updater.step(_poisoned(batch, key, row=row, columns=slice(0, -1)))


def test_a_nan_next_state_that_is_not_bootstrapped_from_changes_nothing_and_passes():
    """On a terminated row the next state is masked out of the target: losses and gradients stay
    finite and the update is the one without the NaN (the check looks at what is applied)."""
    batch = bpql.make_batch()
    row = int(batch.get(("next", "terminated")).reshape(-1).nonzero()[0])
    states = []
    for b in (batch, _poisoned(batch, ("next", "observation"), row=row)):
        torch.manual_seed(0)
        updater = _bpql_updater("fused", "error")
        assert "nonfinite_skipped" not in updater.step(b).keys()
        states.append(_state(updater))
    _assert_identical(*states)


@pytest.mark.parametrize("make, path, data, reward", CASES)
@pytest.mark.parametrize("mode", ["error", "skip"])
def test_finite_batches_give_bit_identical_results_with_the_check(make, path, data, reward, mode):
    results = []
    for on_nonfinite in ("ignore", mode):
        torch.manual_seed(0)
        updater = make(path, on_nonfinite)
        logs = [updater.step(data(s)) for s in range(3)]
        results.append((_state(updater), [dict(log.items()) for log in logs]))
    _assert_identical(*results)


def test_bad_on_nonfinite_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match=r"on_nonfinite=.*'raise'"):
        BPQLUpdater(bpql.make_loss(), on_nonfinite="raise")
    with pytest.raises(ValueError, match=r"on_nonfinite=None"):
        DCACUpdater(dcac.make_loss(), on_nonfinite=None)


def test_a_finite_loss_with_a_huge_reward_that_overflows_is_caught():
    """Finite data, a diverging update: (Q - 1e30)² is inf in float32."""
    updater = _bpql_updater("fused", "error")
    with pytest.raises(NonFiniteError, match=r"loss_qvalue=inf"):
        updater.step(_poisoned(bpql.make_batch(), ("next", "reward"), 1e30))
