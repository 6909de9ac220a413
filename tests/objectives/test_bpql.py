"""BPQLLoss against eqs. 9-10 written in plain PyTorch, its fast path against TorchRL's generic
path, which keys each network reads, gradient isolation, bootstrapping, keys and arguments."""
from __future__ import annotations

import copy
import math
import re
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP
from torchrl.objectives import SoftUpdate

from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, make_bpql_modules, make_bpql_optimizer
from lazy_torchrl.objectives._fused import FusedGradients
from tests.objectives._reference import mlp

S, A, O_MAX, B = 4, 2, 3, 32
AUG = S + O_MAX * A
HIDDEN = (16, 16)
GAMMA = 0.9
BOUNDS = Bounded(torch.tensor([-0.4, 0.0]), torch.tensor([0.4, 3.0]), (A,))


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def make_batch(seed=0, batch=(B,), terminated=None, truncated=None, keys=None):
    """A replay-buffer batch (one frame per row) with all the keys the recipe stores."""
    keys = {"observation": "observation", "augmented": ("lazy", "augmented"), "reward": "reward",
            "terminated": "terminated", "done": "done", **(keys or {})}
    g = torch.Generator().manual_seed(seed)
    shape = tuple(batch)

    def frame():
        return {keys["observation"]: torch.randn(*shape, S, generator=g),
                keys["augmented"]: torch.randn(*shape, AUG, generator=g)}

    if terminated is None:
        terminated = torch.rand(*shape, 1, generator=g) < 0.25
    if truncated is None:
        truncated = (torch.rand(*shape, 1, generator=g) < 0.25) & ~terminated
    nxt = {**frame(), keys["reward"]: torch.randn(*shape, 1, generator=g), keys["terminated"]: terminated,
           "truncated": truncated, keys["done"]: terminated | truncated}
    return TensorDict({**frame(), "action": torch.rand(*shape, A, generator=g) * 2 - 1, "next": nxt}, list(shape))


def make_loss(fast=True, spec=A, seed=0, **kwargs):
    torch.manual_seed(seed)
    loss = BPQLLoss(*make_bpql_modules(S, AUG, spec, hidden=HIDDEN), fast=fast, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def twin(loss, **kwargs):
    """The same loss (same parameters and options) on the other path."""
    other = BPQLLoss(copy.deepcopy(loss.actor_network), copy.deepcopy(loss.qvalue_network),
                     fast=not loss.uses_fast_path, **kwargs)
    other.make_value_estimator(gamma=GAMMA)
    other.load_state_dict(loss.state_dict())
    return other


def run(loss, td, seed=1, fused=False):
    """Losses and the gradients of ONE backward of their sum (the updater's way), or those of the
    updater's hand-written gradients (``fused``)."""
    torch.manual_seed(seed)
    loss.zero_grad(set_to_none=True)
    if fused:
        out = FusedGradients(loss)(td)
    else:
        out = loss(td)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    grads = {k: None if p.grad is None else p.grad.clone() for k, p in loss.named_parameters()}
    return out.detach(), grads


def assert_same(first, second):
    """Two ``run`` results agree: the losses to 1e-5, the gradients to 1e-4 (relative)."""
    (out_a, grads_a), (out_b, grads_b) = first, second
    for key in out_a.keys():
        torch.testing.assert_close(out_a[key], out_b[key], rtol=1e-5, atol=1e-6)
    for key in grads_a:
        torch.testing.assert_close(grads_a[key], grads_b[key], rtol=1e-4, atol=1e-6)


# --------------------------------------------------------------- plain reference (eqs. 9-10)
def _linear_names(loss):
    return [n for n, m in loss.qvalue_network.module.named_children() if isinstance(m, nn.Linear)]


def _critics(loss, params, grad):
    """[[(W, b) per layer] per critic] in float64 from the loss's stacked [N, ...] parameters."""
    get = lambda n, leaf, i: params.get(("module", n, leaf))[i].detach().double().requires_grad_(grad)  # noqa: E731
    names = _linear_names(loss)
    return [[(get(n, "weight", i), get(n, "bias", i)) for n in names] for i in range(loss.num_qvalue_nets)]


def reference(loss, td, seed=1, low=-1.0, high=1.0):
    """Eqs. 9-10 and the temperature loss in float64, each with its own backward.

    Reads the loss's parameters (the actor, the stacked critics and their targets, log α) and
    draws the same noise: ε' for a' ~ π(·|x') first, then ε for a~ ~ π(·|x), as
    ``Normal.rsample`` does. Returns (losses, {"q"/"actor"/"alpha": gradients of that loss},
    the float64 critics).
    """
    torch.manual_seed(seed)
    eps_next = torch.empty(td.shape[0], A).normal_().double()
    eps = torch.empty(td.shape[0], A).normal_().double()
    actor_mlp = loss.actor_network.module[0].module[0]
    actor = [(m.weight.detach().double().requires_grad_(), m.bias.detach().double().requires_grad_())
             for m in actor_mlp.modules() if isinstance(m, nn.Linear)]
    critic = _critics(loss, loss.qvalue_network_params, True)
    target = _critics(loss, loss.target_qvalue_network_params, False)
    log_alpha = loss.log_alpha.detach().double().requires_grad_()
    alpha = log_alpha.detach().exp()
    low, high = torch.as_tensor(low).double(), torch.as_tensor(high).double()

    def policy(x, noise):  # a = tanh(u) rescaled to [low, high], u ~ N(loc, scale)
        loc, raw = mlp(x, actor).chunk(2, -1)
        scale = (nn.functional.softplus(raw + math.log(math.expm1(1.0 - 0.01))) + 0.01).clamp_min(1e-4)
        u = loc + scale * noise
        t = torch.tanh(u)
        log_prob = torch.distributions.Normal(loc, scale).log_prob(u) - torch.log1p(-t**2) - torch.log((high - low) / 2)
        return (high + low) / 2 + (high - low) / 2 * t, log_prob.sum(-1)

    def min_q(critics, s, a):
        return torch.stack([mlp(torch.cat([s, a], -1), c)[:, 0] for c in critics]).min(0).values

    f64 = lambda key: td.get(key).double()  # noqa: E731
    s, a, x = f64("observation"), f64("action"), f64(("lazy", "augmented"))
    s1, x1, r = f64(("next", "observation")), f64(("next", "lazy", "augmented")), f64(("next", "reward"))[:, 0]
    not_terminated = 1.0 - f64(("next", "terminated"))[:, 0]
    with torch.no_grad():  # eq. 9's target, a' ~ π(·|x')
        a1, log_prob1 = policy(x1, eps_next)
        y = r + GAMMA * not_terminated * (min_q(target, s1, a1) - alpha * log_prob1)
    loss_q = sum(((mlp(torch.cat([s, a], -1), c)[:, 0] - y) ** 2).mean() for c in critic)
    a_pi, log_prob = policy(x, eps)  # eq. 10, the critic held fixed
    fixed = [[(w.detach(), b.detach()) for w, b in c] for c in critic]
    loss_actor = (alpha * log_prob - min_q(fixed, s, a_pi)).mean()
    loss_alpha = (-log_alpha * (log_prob.detach() - A)).mean()  # target entropy -|A|
    if loss.fixed_alpha:
        loss_alpha = torch.zeros((), dtype=torch.float64)
    grads = {
        "q": torch.autograd.grad(loss_q, [p for c in critic for layer in c for p in layer]),
        "actor": torch.autograd.grad(loss_actor, [p for layer in actor for p in layer]),
        "alpha": torch.autograd.grad(loss_alpha, [log_alpha]) if loss_alpha.requires_grad else (None,),
    }
    losses = {"loss_qvalue": loss_q.item(), "loss_actor": loss_actor.item(), "loss_alpha": loss_alpha.item(),
              "entropy": -log_prob.mean().item()}
    return losses, grads, critic


def _loss_grads(loss, grads):
    """The loss's gradients in the reference's order: critics [i][layer] (w, b), actor, log α."""
    q = [grads[f"qvalue_network_params.module.{n}.{leaf}"][i]
         for i in range(loss.num_qvalue_nets) for n in _linear_names(loss) for leaf in ("weight", "bias")]
    actor = [g for k, g in grads.items() if k.startswith("actor_network_params")]
    return q, actor, grads.get("log_alpha")


# ------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("fixed_alpha", [False, True])
@pytest.mark.parametrize("bounded", [False, True])
def test_fast_equals_generic_equals_plain_reference(fixed_alpha, bounded):
    kwargs = {"fixed_alpha": fixed_alpha, "alpha_init": 0.2 if fixed_alpha else 0.7}
    fast = make_loss(spec=BOUNDS if bounded else A, **kwargs)
    generic = twin(fast, **kwargs)
    assert fast.uses_fast_path and not generic.uses_fast_path
    td = make_batch()
    low, high = (BOUNDS.space.low, BOUNDS.space.high) if bounded else (-1.0, 1.0)
    ref, ref_grads, _ = reference(fast, td, low=low, high=high)
    for loss, fused in ((fast, False), (generic, False), (fast, True)):
        out, grads = run(loss, td.clone(), fused=fused)
        for key, value in ref.items():
            assert out[key].item() == pytest.approx(value, rel=1e-5, abs=1e-5), (loss.uses_fast_path, fused, key)
        assert out["alpha"].item() == pytest.approx(0.2 if fixed_alpha else 0.7, rel=1e-6)
        q, actor, log_alpha = _loss_grads(loss, grads)
        for got, want in zip(q + actor, list(ref_grads["q"]) + list(ref_grads["actor"])):
            torch.testing.assert_close(got.double(), want, rtol=1e-4, atol=1e-5)
        if fixed_alpha:
            assert log_alpha is None and out["loss_alpha"].item() == 0.0
        else:
            assert log_alpha.item() == pytest.approx(ref_grads["alpha"][0].item(), rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("num_qvalue_nets", [1, 3])
def test_fast_equals_generic_other_critic_counts_and_batch_dims(num_qvalue_nets):
    fast = make_loss(num_qvalue_nets=num_qvalue_nets)
    generic = twin(fast, num_qvalue_nets=num_qvalue_nets)
    td = make_batch(batch=(4, 8))
    out_g, g_g = run(generic, tdg := td.clone())
    for fused in (False, True):
        out_f, g_f = run(fast, tdf := td.clone(), fused=fused)
        assert_same((out_f, g_f), (out_g, g_g))
        assert tdf["td_error"].shape == (4, 8)
        torch.testing.assert_close(tdf["td_error"], tdg["td_error"], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("hidden", [(16,), (16, 8, 4)])
def test_fused_gradients_for_other_depths(hidden):
    """Actor and critic with one or three hidden layers: the fused gradients equal the generic path's."""
    torch.manual_seed(0)
    fast = BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=hidden))
    fast.make_value_estimator(gamma=GAMMA)
    assert BPQLUpdater(fast).uses_fused
    generic = twin(fast)
    td = make_batch(4)
    (out_f, g_f), (out_g, g_g) = run(fast, td.clone(), fused=True), run(generic, td.clone())
    assert_same((out_f, g_f), (out_g, g_g))


@pytest.mark.parametrize("critic_hidden", [HIDDEN, (16,), ()])
def test_fused_gradients_with_the_action_first_and_a_custom_scale_mapping(critic_hidden):
    """A critic reading [action, observation] (with 2, 1 or no hidden layers) and a biased softplus
    of other constants: the fused gradients still equal autograd's on the generic path."""
    torch.manual_seed(0)
    actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    actor.module[0].module[1].scale_mapping = NormalParamExtractor("biased_softplus_0.5_0.05").scale_mapping
    actor.module[0].module[1].scale_lb = 0.52  # binds on some entries: their scale gets no gradient
    critic = TensorDictModule(MLP(in_features=S + A, out_features=1, num_cells=critic_hidden, activation_class=nn.ReLU),
                              in_keys=["action", "observation"], out_keys=["state_action_value"])
    fast = BPQLLoss(actor, critic)
    fast.make_value_estimator(gamma=GAMMA)
    assert BPQLUpdater(fast).uses_fused
    generic = twin(fast)
    td = make_batch(3)
    extractor = actor.module[0].module[1]
    unbounded = extractor.scale_mapping(actor.module[0].module[0](td["lazy", "augmented"]).chunk(2, -1)[1])
    assert 0.2 < (unbounded < extractor.scale_lb).float().mean() < 0.8  # both branches are tested
    (out_f, g_f), (out_g, g_g) = run(fast, td.clone(), fused=True), run(generic, td.clone())
    assert_same((out_f, g_f), (out_g, g_g))


def test_fused_gradients_overwrite_and_updater_fused_option():
    loss = make_loss()
    td = make_batch()
    _, once = run(loss, td, fused=True)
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
    # outside what the fused gradients compute: auto falls back to autograd, True says why
    tanh_actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN, activation=nn.Tanh)
    other = BPQLLoss(tanh_actor, make_bpql_modules(S, AUG, A, hidden=HIDDEN)[1])
    generic = make_loss(fast=False)
    frozen = make_loss()
    frozen.actor_network_params.get(("module", "0", "module", "0", "0", "weight")).requires_grad_(False)
    with pytest.raises(TypeError, match="compile must be a bool, got 'yes'"):
        BPQLUpdater(loss, compile="yes")
    with pytest.raises(ValueError, match="compile=True compiles the fused gradients, which this loss cannot use: fused=False"):
        BPQLUpdater(loss, fused=False, compile=True)
    for bad, reason in ((other, "the actor is not a ReLU MLP followed by a NormalParamExtractor"),
                        (generic, r"the loss is not on its fast path \(fast=False\)"),
                        (frozen, "the actor's trainable parameters are not exactly")):
        updater = BPQLUpdater(bad)
        assert not updater.uses_fused and re.search(reason, updater.fused_reason), updater.fused_reason
        with pytest.raises(ValueError, match="fused=True but " + reason):
            BPQLUpdater(bad, fused=True)
        with pytest.raises(ValueError, match="the fused gradients cannot be computed: " + reason):
            FusedGradients(bad)


def test_fast_path_with_another_actor_architecture():
    """An actor that is not a ReLU MLP runs as a module inside the fast path, same numbers."""
    torch.manual_seed(0)
    tanh_actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN, activation=nn.Tanh)
    _, critic = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    fast = BPQLLoss(tanh_actor, critic)
    fast.make_value_estimator(gamma=GAMMA)
    assert fast.uses_fast_path and fast._plan.actor_names is None
    generic = twin(fast)
    (out_f, g_f), (out_g, g_g) = run(fast, make_batch()), run(generic, make_batch())
    assert_same((out_f, g_f), (out_g, g_g))


def test_critic_never_reads_augmented_and_actor_never_reads_observation():
    for loss in (fast := make_loss(), twin(fast)):
        base, _ = run(loss, make_batch())
        changed = {}
        for key in [("lazy", "augmented"), "observation", ("next", "observation"), ("next", "lazy", "augmented")]:
            td = make_batch()
            td.set(key, td.get(key) + 10 * torch.randn_like(td.get(key)))
            changed[key], _ = run(loss, td)
        same = lambda k, name: changed[k][name].item() == base[name].item()  # noqa: E731
        # the critic pass and target read (s, a) and s' only: x changes the actor's terms only
        assert same(("lazy", "augmented"), "loss_qvalue") and not same(("lazy", "augmented"), "loss_actor")
        # the actor reads x only: the log-probabilities (entropy) ignore s and s'
        assert same("observation", "entropy") and same(("next", "observation"), "entropy")
        assert not same("observation", "loss_actor") and not same("observation", "loss_qvalue")
        assert same(("next", "observation"), "loss_actor") and not same(("next", "observation"), "loss_qvalue")
        # x' only enters the target through a' ~ π(·|x')
        next_x = ("next", "lazy", "augmented")
        assert same(next_x, "loss_actor") and not same(next_x, "loss_qvalue")


@pytest.mark.parametrize("fast", [True, False])
def test_each_loss_reaches_only_its_own_parameters(fast):
    loss = make_loss(fast=fast)
    groups = {"loss_actor": "actor_network_params", "loss_qvalue": "qvalue_network_params", "loss_alpha": "log_alpha"}
    total = {k: torch.zeros_like(p) for k, p in loss.named_parameters()}
    for name, owner in groups.items():
        torch.manual_seed(1)
        out = loss(make_batch())
        loss.zero_grad(set_to_none=True)
        out[name].backward()
        for key, p in loss.named_parameters():
            if key.startswith(owner):
                assert p.grad is not None and p.grad.abs().sum() > 0, (name, key)
                total[key] += p.grad
            else:
                assert p.grad is None or not p.grad.any(), (name, key)
    _, together = run(loss, make_batch())  # one backward of the sum = the three separate ones
    for key, g in together.items():
        torch.testing.assert_close(g, total[key], rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("fast", [True, False])
def test_bootstrapping_stops_on_terminated_not_on_truncated(fast):
    loss = make_loss(fast=fast)
    rows = torch.arange(B)[:, None]
    terminated, truncated = rows < 8, (rows >= 8) & (rows < 16)
    td = make_batch(terminated=terminated, truncated=truncated)
    ref, _, _ = reference(loss, td)
    base, _ = run(loss, td)
    assert base["loss_qvalue"].item() == pytest.approx(ref["loss_qvalue"], rel=1e-5)
    for rows_changed, bootstrapped in ((slice(0, 8), False), (slice(8, 16), True)):
        td2 = td.clone()
        for key in [("next", "observation"), ("next", "lazy", "augmented")]:
            value = td2.get(key).clone()
            value[rows_changed] += 5.0
            td2.set(key, value)
        out, _ = run(loss, td2)
        assert (out["loss_qvalue"].item() != base["loss_qvalue"].item()) == bootstrapped
    # y = r exactly where terminated: those rows' td_error is max_i |Q_i(s, a) - r|
    out_td = td.clone()
    torch.manual_seed(1)
    loss(out_td)
    _, _, critic = reference(loss, td)
    sa = torch.cat([td["observation"], td["action"]], -1).double()
    q = torch.stack([mlp(sa, c)[:, 0] for c in critic]).detach()
    want = (q - td["next", "reward"][:, 0].double()).abs().max(0).values
    torch.testing.assert_close(out_td["td_error"][:8].double(), want[:8], rtol=1e-5, atol=1e-5)
    td_missing = td.clone()
    del td_missing["next", "terminated"]
    with pytest.raises(KeyError, match="terminated"):
        loss(td_missing)


@pytest.mark.parametrize("fast", [True, False])
def test_set_keys(fast):
    loss = make_loss(fast=fast)
    base, _ = run(loss, make_batch())
    keys = {"observation": "state", "augmented": ("ordered", "augmented"), "reward": "r", "terminated": "term",
            "done": "d"}
    loss.set_keys(**keys)
    assert {("next", "state"), ("ordered", "augmented"), ("next", "ordered", "augmented"), ("next", "r"),
            ("next", "term"), ("next", "d"), "state", "action"} == set(loss.in_keys)
    td = make_batch(keys=keys)
    out, _ = run(loss, td.select(*loss.in_keys))
    for key in base.keys():
        assert out[key].item() == pytest.approx(base[key].item(), rel=1e-6, abs=1e-7), key
    with pytest.raises(ValueError, match="not_a_key"):
        loss.set_keys(not_a_key="x")
    with pytest.raises(ValueError, match="action"):
        loss.set_keys(action="act")  # the critic does not read it
    assert loss.tensor_keys.action == "action" and ("next", "r") in loss.in_keys  # unchanged
    loss.set_keys(**{k: None for k in keys})  # back to the networks' keys
    out, _ = run(loss, make_batch())
    assert out["loss_qvalue"].item() == pytest.approx(base["loss_qvalue"].item(), rel=1e-6)


def test_in_keys_are_complete():
    loss = make_loss()
    assert ("next", "observation") in loss.in_keys and ("next", "lazy", "augmented") in loss.in_keys
    assert ("next", "truncated") not in loss.in_keys
    full, _ = run(loss, make_batch())
    selected, _ = run(loss, make_batch().select(*loss.in_keys))
    assert selected["loss_qvalue"].item() == full["loss_qvalue"].item()


def test_fixed_alpha_stays_and_has_no_loss():
    loss = make_loss(fixed_alpha=True, alpha_init=0.2)
    updater = BPQLUpdater(loss)
    assert [g["name"] for g in updater.optimizer.param_groups] == ["actor", "qvalue"]
    assert not isinstance(loss.log_alpha, nn.Parameter)
    assert loss(make_batch())["loss_alpha"].requires_grad is False
    for seed in range(3):
        out = updater.step(make_batch(seed))
        assert out["loss_alpha"].item() == 0.0
        assert out["alpha"].item() == pytest.approx(0.2, rel=1e-6)
    assert loss.log_alpha.exp().item() == pytest.approx(0.2, rel=1e-6)


def test_auto_alpha_target_entropy_and_init():
    loss = make_loss(alpha_init=0.5)
    assert loss.target_entropy.item() == -A
    updater = BPQLUpdater(loss)
    first = updater.step(make_batch())
    assert first["alpha"].item() == pytest.approx(0.5, rel=1e-6)
    assert loss.log_alpha.exp().item() != pytest.approx(0.5, rel=1e-7)
    assert make_loss(target_entropy=-1.5).target_entropy.item() == -1.5


def test_updater_fast_equals_generic_and_soft_update():
    fast = make_loss()
    generic = twin(fast)
    updaters = [BPQLUpdater(loss, torch.optim.SGD(loss.parameters(), lr=0.05)) for loss in (fast, generic)]
    for step in range(3):
        before = fast.target_qvalue_network_params.clone()
        for updater in updaters:
            torch.manual_seed(step)
            updater.step(make_batch(step))
        online, target = fast.qvalue_network_params, fast.target_qvalue_network_params
        for key in online.keys(True, True):  # θ̄ ← 0.995 θ̄ + 0.005 θ, with θ after the step
            want = before.get(key) + (1 - 0.995) * (online.get(key).detach() - before.get(key))
            torch.testing.assert_close(target.get(key), want, rtol=0, atol=1e-7)
            assert not torch.equal(target.get(key), online.get(key).detach())
    for (k1, p1), (k2, p2) in zip(fast.named_parameters(), generic.named_parameters()):
        assert k1 == k2
        torch.testing.assert_close(p1, p2, rtol=1e-4, atol=1e-6)
    targets = [loss.target_qvalue_network_params.to_dict() for loss in (fast, generic)]
    torch.testing.assert_close(*targets, rtol=1e-4, atol=1e-6)
    # the updater's foreach target update is its SoftUpdate's step()
    updater = updaters[0]
    assert isinstance(updater.target_updater, SoftUpdate) and updater.target_updater.eps == 0.995
    saved = fast.target_qvalue_network_params.clone()
    updater.target_updater.step()
    via_soft_update = fast.target_qvalue_network_params.clone()
    fast.target_qvalue_network_params.update_(saved)
    updater.update_targets()
    assert (fast.target_qvalue_network_params == via_soft_update).all()


def test_graphs_alive_together_keep_their_activations():
    """Two forward passes before one backward (and a retained graph) get the right gradients."""
    loss = make_loss()
    td1, td2 = make_batch(1), make_batch(2)
    _, g1 = run(loss, td1, seed=3)
    _, g2 = run(loss, td2, seed=4)
    torch.manual_seed(3)
    out1 = loss(td1)
    torch.manual_seed(4)
    out2 = loss(td2)
    loss.zero_grad(set_to_none=True)
    total = sum(out[k] for out in (out1, out2) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    total.backward(retain_graph=True)
    total.backward()
    for key, p in loss.named_parameters():
        torch.testing.assert_close(p.grad, 2 * (g1[key] + g2[key]), rtol=1e-5, atol=1e-6)


def test_deepcopy_trains_its_own_parameters():
    loss = make_loss()
    run(loss, make_batch())  # fill the caches first
    clone = copy.deepcopy(loss)
    (out, grads), (out_c, _) = run(loss, make_batch(3)), run(clone, make_batch(3))
    for key in out.keys():
        assert torch.equal(out[key], out_c[key])
    for key, p in clone.named_parameters():
        assert p.grad is not None and torch.equal(p.grad, grads[key]), key


def test_generic_path_for_other_networks():
    actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    from tensordict.nn import TensorDictModule

    tanh_critic = TensorDictModule(MLP(in_features=S + A, out_features=1, num_cells=HIDDEN, activation_class=nn.Tanh),
                                   in_keys=["observation", "action"], out_keys=["state_action_value"])
    loss = BPQLLoss(actor, tanh_critic)
    assert not loss.uses_fast_path and "Tanh" in loss.fast_path_reason
    out, grads = run(loss, make_batch())
    assert all(torch.isfinite(v) for v in out.values())
    with pytest.raises(ValueError, match="fast=True"):
        BPQLLoss(actor, tanh_critic, fast=True)
    smooth = BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=HIDDEN), loss_function="smooth_l1")
    assert not smooth.uses_fast_path


def test_make_bpql_modules_and_optimizer():
    actor, qvalue = make_bpql_modules(S, AUG, BOUNDS, hidden=(8,), augmented_key="x", observation_key="s")
    assert actor.in_keys == ["x"] and qvalue.in_keys == ["s", "action"] and qvalue.out_keys == ["state_action_value"]
    out = actor(TensorDict({"x": torch.randn(100, AUG)}, [100]))
    assert ((out["action"] >= BOUNDS.space.low) & (out["action"] <= BOUNDS.space.high)).all()
    loss = BPQLLoss(actor, qvalue)
    opt = make_bpql_optimizer(loss, critic_lr=1e-3)
    assert [(g["name"], g["lr"]) for g in opt.param_groups] == [("actor", 3e-4), ("qvalue", 1e-3), ("alpha", 3e-4)]
    assert opt.defaults.get("fused") or opt.defaults.get("foreach")
    n_params = sum(len(g["params"]) for g in opt.param_groups)
    assert n_params == len(list(loss.parameters()))
    # the fast path's actor parameters are the optimizer's
    assert {id(p) for p in loss.actor_network.parameters()} <= {id(p) for p in opt.param_groups[0]["params"]}


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"num_qvalue_nets": 0}, ValueError, "num_qvalue_nets"),
        ({"num_qvalue_nets": 2.0}, ValueError, "num_qvalue_nets"),
        ({"loss_function": "huber"}, ValueError, "loss_function"),
        ({"alpha_init": 0.0}, ValueError, "alpha_init"),
        ({"alpha_init": float("nan")}, ValueError, "alpha_init"),
        ({"min_alpha": -1.0}, ValueError, "min_alpha"),
        ({"min_alpha": 0.5, "max_alpha": 0.1}, ValueError, "min_alpha"),
        ({"fixed_alpha": "yes"}, TypeError, "fixed_alpha"),
        ({"target_entropy": "high"}, ValueError, "target_entropy"),
        ({"fast": "always"}, ValueError, "fast"),
    ],
)
def test_bad_loss_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=(4,)), **kwargs)


def test_bad_arguments_elsewhere():
    actor, qvalue = make_bpql_modules(S, AUG, A, hidden=(4,))
    with pytest.raises(TypeError, match="actor_network"):
        BPQLLoss(qvalue, qvalue)
    with pytest.raises(TypeError, match="qvalue_network"):
        BPQLLoss(actor, nn.Linear(3, 1))
    from tensordict.nn import TensorDictModule

    no_action = TensorDictModule(nn.Linear(S, 1), in_keys=["observation"], out_keys=["state_action_value"])
    with pytest.raises(ValueError, match="action"):
        BPQLLoss(actor, no_action)
    loss = BPQLLoss(actor, qvalue)
    with pytest.raises(ValueError, match="gamma"):
        loss.make_value_estimator(gamma=1.5)
    with pytest.raises(ValueError, match="value_type"):
        from torchrl.objectives import ValueEstimators

        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9)
    with pytest.raises(ValueError, match="eps"):
        BPQLUpdater(loss, eps=1.5)
    with pytest.raises(TypeError, match="loss_module"):
        BPQLUpdater(object())
    with pytest.raises(ValueError, match="critic_lr"):
        make_bpql_optimizer(loss, critic_lr=-1.0)
    bad_modules = [((0, AUG, A, (4,)), "obs_dim"), ((S, -2, A, (4,)), "aug_dim"), ((S, AUG, 0, (4,)), "action_spec"),
                   ((S, AUG, A, ()), "hidden"), ((S, AUG, A, (8, 0)), "hidden")]
    for (obs_dim, aug_dim, action_spec, hidden), match in bad_modules:
        with pytest.raises(ValueError, match=match):
            make_bpql_modules(obs_dim, aug_dim, action_spec, hidden=hidden)



def test_compiled_fused_gradients_equal_the_eager_ones():
    """``torch.compile`` of the fused computation (three critics, a bounded action, a binding scale
    bound: every branch) gives the eager fused numbers; the noise is drawn outside the graph."""
    torch.manual_seed(0)
    actor, critic = make_bpql_modules(S, AUG, BOUNDS, hidden=HIDDEN)
    actor.module[0].module[1].scale_lb = 0.52
    loss = BPQLLoss(actor, critic, num_qvalue_nets=3)
    loss.make_value_estimator(gamma=GAMMA)
    td = make_batch(3)
    torch.manual_seed(1)
    eager = FusedGradients(loss)(td.clone()), {k: p.grad.clone() for k, p in loss.named_parameters()}
    compiled = FusedGradients(loss, compile=True)
    assert compiled.compiled
    torch.manual_seed(1)
    assert_same(eager, (compiled(td.clone()), {k: p.grad.clone() for k, p in loss.named_parameters()}))
