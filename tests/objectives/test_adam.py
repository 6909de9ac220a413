"""``adam_step`` against ``torch.optim.Adam.step``: the same parameters and state, bit for bit."""
from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from lazy_torchrl.objectives._adam import _kernel_calls, adam_step


def _model_and_optimizer(seed=0, **adam_kwargs):
    torch.manual_seed(seed)
    model = nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 2))
    groups = [{"params": model[0].parameters()}, {"params": model[2].parameters(), "lr": 1e-2}]
    return model, torch.optim.Adam(groups, lr=3e-3, **{"fused": True, **adam_kwargs})


def _grads(model, step):
    g = torch.Generator().manual_seed(100 + step)
    for p in model.parameters():
        p.grad = torch.randn(p.shape, generator=g)


def _assert_same(a, b):
    (ma, oa), (mb, ob) = a, b
    for pa, pb in zip(ma.parameters(), mb.parameters()):
        assert torch.equal(pa, pb)
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(oa.state[pa][key], ob.state[pb][key]), key


@pytest.mark.parametrize("adam_kwargs", [{}, {"weight_decay": 0.1, "betas": (0.8, 0.95), "eps": 1e-6}])
def test_same_numbers_as_adam_step_with_lr_changes_and_a_reloaded_state(adam_kwargs):
    ref, ours = _model_and_optimizer(**adam_kwargs), _model_and_optimizer(**adam_kwargs)
    for step in range(6):
        if step == 3:  # a scheduler's change, then a checkpoint round trip of our optimizer
            for _, opt in (ref, ours):
                opt.param_groups[0]["lr"] = 5e-4
            ours[1].load_state_dict(copy.deepcopy(ours[1].state_dict()))
        for model, _ in (ref, ours):
            _grads(model, step)
        if step > 0:  # the first step initialises the state: Adam.step itself
            assert _kernel_calls(ours[1]) is not None
        ref[1].step()
        adam_step(ours[1])
        _assert_same(ref, ours)


@pytest.mark.parametrize("case", ["amsgrad", "foreach", "missing_grad", "hook", "sgd"])
def test_everything_else_is_the_optimizer_own_step(case):
    kwargs = {"amsgrad": {"amsgrad": True}, "foreach": {"fused": False, "foreach": True}}.get(case, {})
    ref, ours = _model_and_optimizer(**kwargs), _model_and_optimizer(**kwargs)
    if case == "sgd":
        ref = (ref[0], torch.optim.SGD(ref[0].parameters(), lr=0.1))
        ours = (ours[0], torch.optim.SGD(ours[0].parameters(), lr=0.1))
    calls = []
    if case == "hook":
        ours[1].register_step_pre_hook(lambda *args: calls.append(1))
    for step in range(3):
        for model, _ in (ref, ours):
            _grads(model, step)
            if case == "missing_grad":
                model[2].bias.grad = None
        if step > 0 and case != "sgd":
            assert _kernel_calls(ours[1]) is None
        ref[1].step()
        adam_step(ours[1])
    for pa, pb in zip(ref[0].parameters(), ours[0].parameters()):
        assert torch.equal(pa, pb)
    assert calls == ([1, 1, 1] if case == "hook" else [])
