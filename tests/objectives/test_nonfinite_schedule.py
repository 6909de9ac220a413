"""When the updaters check their gradients (``grad_check_every``): the losses at every update, every
gradient at every ``grad_check_every``-th update (0, N, 2N, ...). A non-finite gradient with finite
losses is caught at its own update when that update is checked (``"error"``: nothing stepped;
``"skip"``: dropped); between two checks it is applied, and the next update, whose losses it made
non-finite, raises in both modes naming the updates since the last check."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch

from lazy_torchrl.objectives import GRAD_CHECK_EVERY, BPQLUpdater, DCACUpdater, NonFiniteError
from tests.objectives import test_bpql as bpql
from tests.objectives import test_dcac as dcac


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


class _PoisonedFused:
    """The fused gradients, then a NaN written into one gradient at the updates in ``at``."""

    def __init__(self, updater, at):
        self.inner, self.updater, self.at = updater._fused, updater, set(at)
        self.loss = self.inner.loss

    def __call__(self, batch):
        out = self.inner(batch)
        if self.updater.updates in self.at:
            next(iter(self.updater.optimizer.param_groups[0]["params"])).grad[0] = float("nan")
        return out


def _poison_hook(updater, at):
    """Autograd paths: a hook on one parameter that makes its gradient NaN at the updates in ``at``."""
    param = next(iter(updater.optimizer.param_groups[0]["params"]))
    param.register_hook(lambda g: torch.full_like(g, float("nan")) if updater.updates in at else g)


def _bpql_fused(on_nonfinite, every, at):
    updater = BPQLUpdater(bpql.make_loss(fixed_alpha=False), on_nonfinite=on_nonfinite, grad_check_every=every)
    assert updater.uses_fused
    updater._fused = _PoisonedFused(updater, at)
    return updater, lambda s: bpql.make_batch(seed=s)


def _bpql_autograd(on_nonfinite, every, at):
    updater = BPQLUpdater(
        bpql.make_loss(fixed_alpha=False), fused=False, on_nonfinite=on_nonfinite, grad_check_every=every
    )
    _poison_hook(updater, at)
    return updater, lambda s: bpql.make_batch(seed=s)


def _dcac(on_nonfinite, every, at):
    updater = DCACUpdater(dcac.make_loss(fixed_alpha=False), on_nonfinite=on_nonfinite, grad_check_every=every)
    _poison_hook(updater, at)
    return updater, lambda s: dcac.make_data(seed=s)


CASES = [
    pytest.param(_bpql_fused, id="bpql-fused"),
    pytest.param(_bpql_autograd, id="bpql-autograd"),
    pytest.param(_dcac, id="dcac"),
]


def _state(updater):
    return copy.deepcopy({"loss": updater.loss_module.state_dict(), "optimizer": updater.optimizer.state_dict()})


def _equal(a, b) -> bool:
    fa, fb = torch.utils._pytree.tree_flatten(a)[0], torch.utils._pytree.tree_flatten(b)[0]
    return len(fa) == len(fb) and all(
        torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y for x, y in zip(fa, fb, strict=True)
    )


def test_the_default_checks_the_gradients_every_tenth_update():
    assert GRAD_CHECK_EVERY == 10
    updater = BPQLUpdater(bpql.make_loss())
    assert updater.grad_check_every == 10 and DCACUpdater(dcac.make_loss()).grad_check_every == 10
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match=f"grad_check_every=.*{bad!r}"):
            BPQLUpdater(bpql.make_loss(), grad_check_every=bad)


@pytest.mark.parametrize("make", CASES)
def test_a_nan_gradient_at_a_checked_update_raises_there_with_nothing_stepped(make):
    updater, data = make("error", 3, at={3})
    for s in range(3):
        updater.step(data(s))
    before = _state(updater)
    with pytest.raises(NonFiniteError, match=r"non-finite loss or gradient in update 3 .*non-finite gradients of"):
        updater.step(data(3))
    assert _equal(before, _state(updater)) and updater.updates == 3


@pytest.mark.parametrize("make", CASES)
def test_a_nan_gradient_at_a_checked_update_is_skipped_with_nothing_changed(make):
    updater, data = make("skip", 2, at={2})
    for s in range(2):
        updater.step(data(s))
    before = _state(updater)
    assert bool(updater.step(data(2))["nonfinite_skipped"])
    assert _equal(before, _state(updater)) and (updater.updates, updater.nonfinite_updates) == (3, 1)
    assert "nonfinite_skipped" not in updater.step(data(3)).keys()  # the run goes on, finite


@pytest.mark.parametrize("on_nonfinite", ["error", "skip"])
@pytest.mark.parametrize("make", CASES)
def test_a_nan_gradient_between_two_checks_is_applied_and_the_next_update_raises_naming_the_window(make, on_nonfinite):
    updater, data = make(on_nonfinite, 4, at={5})
    for s in range(6):  # update 5 is not checked (4 and 8 are): its NaN gradient is applied
        out = updater.step(data(s))
        assert "nonfinite_skipped" not in out.keys()
    assert not all(torch.isfinite(p).all() for g in updater.optimizer.param_groups for p in g["params"])
    with pytest.raises(
        NonFiniteError, match=r"no longer finite at update 6 .*after update 4, the last whose gradients"
    ):
        updater.step(data(6))


@pytest.mark.parametrize("make", CASES)
def test_every_update_is_checked_with_grad_check_every_1(make):
    updater, data = make("error", 1, at={5})
    for s in range(5):
        updater.step(data(s))
    with pytest.raises(NonFiniteError, match="in update 5 "):
        updater.step(data(5))
