"""BPQLUpdater: its hand-written (fused) gradients against BPQLLoss's autograd gradients from the
same noise draws, its fallback to autograd and the reasons it gives, the target update, and where
its tensors are created (the parameters' device, never torch's default one)."""

from __future__ import annotations

import copy
import re
import warnings

import pytest
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP
from torchrl.objectives import SoftUpdate

from lazy_torchrl.modules import make_bpql_modules
from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater
from lazy_torchrl.objectives._bpql_gradients import FusedGradients
from tests.objectives.test_bpql import AUG, BOUNDS, GAMMA, HIDDEN, A, B, S, assert_same, make_batch, make_loss, run


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def run_fused(loss, td, seed=1, fused=None):
    """What ``run`` returns, from the hand-written gradients (``fused``: a FusedGradients of ``loss``)."""
    torch.manual_seed(seed)
    loss.zero_grad(set_to_none=True)
    out = (fused or FusedGradients(loss))(td)
    return out, {k: None if p.grad is None else p.grad.clone() for k, p in loss.named_parameters()}


def make(actor_critic, **kwargs):
    loss = BPQLLoss(*actor_critic, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


@pytest.mark.parametrize("fixed_alpha", [False, True])
@pytest.mark.parametrize("bounded", [False, True])
def test_fused_gradients_equal_the_loss_autograd_gradients(fixed_alpha, bounded):
    loss = make_loss(spec=BOUNDS if bounded else A, fixed_alpha=fixed_alpha, alpha_init=0.2 if fixed_alpha else 0.7)
    td = make_batch()
    (out_f, grads_f), (out_a, grads_a) = run_fused(loss, tdf := td.clone()), run(loss, tda := td.clone())
    assert_same((out_f, grads_f), (out_a, grads_a))
    torch.testing.assert_close(tdf["td_error"], tda["td_error"], rtol=1e-5, atol=1e-6)
    assert ("log_alpha" in grads_f) is not fixed_alpha  # a fixed temperature is a buffer


@pytest.mark.parametrize("num_qvalue_nets", [1, 3])
def test_fused_gradients_other_critic_counts_and_batch_dims(num_qvalue_nets):
    loss = make_loss(num_qvalue_nets=num_qvalue_nets)
    td = make_batch(batch=(4, 8))
    (out_f, g_f), (out_a, g_a) = run_fused(loss, tdf := td.clone()), run(loss, tda := td.clone())
    assert_same((out_f, g_f), (out_a, g_a))
    assert tdf["td_error"].shape == (4, 8)
    torch.testing.assert_close(tdf["td_error"], tda["td_error"], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("hidden", [(16,), (16, 8, 4)])
def test_fused_gradients_for_other_depths(hidden):
    """Actor and critic with one or three hidden layers."""
    torch.manual_seed(0)
    loss = make(make_bpql_modules(S, AUG, A, hidden=hidden))
    assert BPQLUpdater(loss).uses_fused
    td = make_batch(4)
    assert_same(run_fused(loss, td.clone()), run(loss, td.clone()))


@pytest.mark.parametrize("critic_hidden", [HIDDEN, (16,), ()])
def test_fused_gradients_with_the_action_first_and_a_custom_scale_mapping(critic_hidden):
    """A critic reading [action, observation] (with 2, 1 or no hidden layers) and a biased softplus
    of other constants: the fused gradients still equal autograd's."""
    torch.manual_seed(0)
    actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    actor.module[0].module[1].scale_mapping = NormalParamExtractor("biased_softplus_0.5_0.05").scale_mapping
    actor.module[0].module[1].scale_lb = 0.52  # binds on some entries: their scale gets no gradient
    critic = TensorDictModule(
        MLP(in_features=S + A, out_features=1, num_cells=critic_hidden, activation_class=nn.ReLU),
        in_keys=["action", "observation"],
        out_keys=["state_action_value"],
    )
    loss = make((actor, critic))
    assert BPQLUpdater(loss).uses_fused
    td = make_batch(3)
    extractor = actor.module[0].module[1]
    unbounded = extractor.scale_mapping(actor.module[0].module[0](td["lazy", "augmented"]).chunk(2, -1)[1])
    assert 0.2 < (unbounded < extractor.scale_lb).float().mean() < 0.8  # both branches are tested
    assert_same(run_fused(loss, td.clone()), run(loss, td.clone()))


def test_fused_gradients_with_other_keys():
    loss = make_loss()
    keys = {"observation": "state", "augmented": ("ordered", "augmented"), "reward": "r", "terminated": "term"}
    loss.set_keys(**keys)
    td = make_batch(keys=keys).select(*loss.in_keys)
    assert_same(run_fused(loss, td.clone()), run(loss, td.clone()))


def test_fused_gradients_overwrite_and_updater_fused_option():
    loss = make_loss()
    td = make_batch()
    _, once = run_fused(loss, td)
    fused = FusedGradients(loss)
    for _ in range(2):  # .grad is overwritten, not accumulated
        torch.manual_seed(1)
        fused(td)
    for key, p in loss.named_parameters():
        assert torch.equal(p.grad, once[key]), key
    assert BPQLUpdater(loss).uses_fused and BPQLUpdater(loss, fused=True).uses_fused
    for fused in (True, False):  # the logged losses carry no graph either way
        assert not any(v.requires_grad for v in BPQLUpdater(loss, fused=fused).step(td.clone()).values())
    replaced = BPQLUpdater(loss)  # a loss_module replaced after building is back-propagated by autograd
    replaced.loss_module = other = make_loss(seed=5)
    before = [p.detach().clone() for p in loss.parameters()]
    replaced.step(td.clone())
    assert all(p.grad is not None for p in other.parameters())  # autograd's, on the new loss
    assert all(torch.equal(p, q) for p, q in zip(loss.parameters(), before))  # the old loss got no gradient
    off = BPQLUpdater(loss, fused=False)
    assert not off.uses_fused and off.fused_reason == "fused=False"
    with pytest.raises(ValueError, match="fused must be 'auto', True or False, got 'yes'"):
        BPQLUpdater(loss, fused="yes")
    with pytest.raises(TypeError, match="compile must be a bool, got 'yes'"):
        BPQLUpdater(loss, compile="yes")
    with pytest.raises(
        ValueError, match="compile=True compiles the fused gradients, which this loss cannot use: fused=False"
    ):
        BPQLUpdater(loss, fused=False, compile=True)


def _tanh_critic():
    return TensorDictModule(
        MLP(in_features=S + A, out_features=1, num_cells=HIDDEN, activation_class=nn.Tanh),
        in_keys=["observation", "action"],
        out_keys=["state_action_value"],
    )


def test_outside_the_fused_gradients_auto_falls_back_to_autograd_and_true_says_why():
    tanh_actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN, activation=nn.Tanh)
    relu_actor, relu_critic = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    frozen = make_loss()
    frozen.actor_network_params.get(("module", "0", "module", "0", "0", "weight")).requires_grad_(False)
    cases = (
        (BPQLLoss(tanh_actor, relu_critic), "the actor is not a ReLU MLP followed by a NormalParamExtractor"),
        (BPQLLoss(relu_actor, _tanh_critic()), "critic: layer 1 is Tanh"),
        (BPQLLoss(relu_actor, relu_critic, loss_function="smooth_l1"), "loss_function='smooth_l1'"),
        (frozen, "the actor's trainable parameters are not exactly"),
    )
    for bad, reason in cases:
        bad.make_value_estimator(gamma=GAMMA)
        updater = BPQLUpdater(bad)
        assert not updater.uses_fused and re.search(reason, updater.fused_reason), updater.fused_reason
        with pytest.raises(ValueError, match="fused=True but " + re.escape(reason)):
            BPQLUpdater(bad, fused=True)
        with pytest.raises(ValueError, match="the fused gradients cannot be computed: " + re.escape(reason)):
            FusedGradients(bad)
        before = [p.detach().clone() for p in bad.parameters() if p.requires_grad]
        out = updater.step(make_batch())  # the loss's autograd path
        assert all(torch.isfinite(v) for v in out.values())
        assert all(not torch.equal(p, q) for p, q in zip([p for p in bad.parameters() if p.requires_grad], before))


def test_updater_fused_equals_autograd_over_steps_and_soft_update():
    fused = make_loss()
    autograd = copy.deepcopy(fused)
    updaters = [
        BPQLUpdater(loss, torch.optim.SGD(loss.parameters(), lr=0.05), fused=f)
        for loss, f in ((fused, True), (autograd, False))
    ]
    for step in range(3):
        before = fused.target_qvalue_network_params.clone()
        for updater in updaters:
            torch.manual_seed(step)
            updater.step(make_batch(step))
        online, target = fused.qvalue_network_params, fused.target_qvalue_network_params
        for key in online.keys(True, True):  # θ̄ ← 0.995 θ̄ + 0.005 θ, with θ after the step
            want = before.get(key) + (1 - 0.995) * (online.get(key).detach() - before.get(key))
            torch.testing.assert_close(target.get(key), want, rtol=0, atol=1e-7)
            assert not torch.equal(target.get(key), online.get(key).detach())
    for (k1, p1), (k2, p2) in zip(fused.named_parameters(), autograd.named_parameters()):
        assert k1 == k2
        torch.testing.assert_close(p1, p2, rtol=1e-4, atol=1e-6)
    targets = [loss.target_qvalue_network_params.to_dict() for loss in (fused, autograd)]
    torch.testing.assert_close(*targets, rtol=1e-4, atol=1e-6)
    # the updater's foreach target update is its SoftUpdate's step()
    updater = updaters[0]
    assert isinstance(updater.target_updater, SoftUpdate) and updater.target_updater.eps == 0.995
    saved = fused.target_qvalue_network_params.clone()
    updater.target_updater.step()
    via_soft_update = fused.target_qvalue_network_params.clone()
    fused.target_qvalue_network_params.update_(saved)
    updater.update_targets()
    assert (fused.target_qvalue_network_params == via_soft_update).all()


def test_updater_state_dict_round_trip():
    loss = make_loss()
    updater = BPQLUpdater(loss)
    for seed in range(2):
        updater.step(make_batch(seed))
    clone = copy.deepcopy(loss)
    restored = BPQLUpdater(clone)
    clone.load_state_dict(loss.state_dict())
    restored.load_state_dict(copy.deepcopy(updater.state_dict()))  # (as a checkpoint file holds it)
    for u in (updater, restored):
        torch.manual_seed(7)
        u.step(make_batch(9))
    for (k, p), (_, q) in zip(loss.named_parameters(), clone.named_parameters()):
        assert torch.equal(p, q), k


def test_a_deep_copy_reads_its_own_loss_tensors():
    """The fused path's and the target update's cached tensors are not carried into a deep copy:
    the copy computes on, and writes the gradients and targets of, its own loss."""
    loss = make_loss()
    updater = BPQLUpdater(loss)
    updater.step(make_batch(0))  # fill the caches
    copied = copy.deepcopy({"loss": loss, "updater": updater})
    clone, clone_updater = copied["loss"], copied["updater"]
    before = [p.detach().clone() for p in loss.parameters()]
    targets = clone.target_qvalue_network_params.clone()
    loss.zero_grad(set_to_none=True)
    clone_updater.step(make_batch(1))
    assert all(p.grad is not None for p in clone.parameters())
    assert all(p.grad is None for p in loss.parameters()) and all(
        torch.equal(p, q) for p, q in zip(loss.parameters(), before)
    )
    assert (clone.target_qvalue_network_params != targets).any()


@pytest.mark.parametrize("fused", [True, False])
def test_nothing_is_created_on_the_default_device(fused):
    """With torch's default device set to ``meta``, a tensor created without a device would land
    there and fail to mix with the CPU parameters: building the updater and stepping it (bounded
    actions, a tuned temperature) must create everything on the parameters' device."""
    loss = make_loss(spec=BOUNDS)
    td = make_batch()
    reference = copy.deepcopy(loss)
    with torch.device("meta"):
        updater = BPQLUpdater(loss, fused=fused)
        assert updater.uses_fused is fused
        assert (
            all(t.device.type == "cpu" for t in (updater._fused.plan.center, updater._fused.plan.half_range))
            if fused
            else True
        )
        torch.manual_seed(1)
        out = updater.step(tdm := td.clone())
    assert all(v.device.type == "cpu" for v in out.values()) and tdm["td_error"].device.type == "cpu"
    ref_updater = BPQLUpdater(reference, fused=fused)
    torch.manual_seed(1)
    want = ref_updater.step(td.clone())
    assert_same((out, {}), (want, {}))
    for (k, p), (_, q) in zip(loss.named_parameters(), reference.named_parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7, msg=k)


def test_a_batch_on_another_device_is_a_clear_error():
    loss = make_loss()
    updater = BPQLUpdater(loss)
    with pytest.raises(ValueError, match=r"the batch is on meta, the loss's parameters on cpu: move it there first"):
        updater.step(make_batch().to("meta"))


def test_compiled_fused_gradients_equal_the_eager_ones():
    """``torch.compile`` of the fused computation (three critics, a bounded action, a binding scale
    bound: every branch) gives the eager fused numbers; the noise is drawn outside the graph."""
    torch.manual_seed(0)
    actor, critic = make_bpql_modules(S, AUG, BOUNDS, hidden=HIDDEN)
    actor.module[0].module[1].scale_lb = 0.52
    loss = make((actor, critic), num_qvalue_nets=3)
    td = make_batch(3)
    eager = run_fused(loss, td.clone())
    compiled = FusedGradients(loss, compile=True)
    assert compiled.compiled
    assert_same(eager, run_fused(loss, td.clone(), fused=compiled))
    assert B == 32  # (the shared batch size the other tests use)
