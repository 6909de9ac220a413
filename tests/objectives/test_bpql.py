"""BPQLLoss against eqs. 9-10 written in plain PyTorch and against stock SACLoss, as a TorchRL loss
(one backward of the summed losses, SoftUpdate, torchrl's Trainer), which keys each network reads,
gradient isolation, bootstrapping, keys and arguments. The updater's fast path against this loss:
``test_bpql_updater.py``."""

from __future__ import annotations

import copy
import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.trainers import TargetNetUpdaterHook, Trainer

from lazy_torchrl.modules import make_bpql_modules
from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, make_bpql_optimizer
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
    keys = {
        "observation": "observation",
        "augmented": ("lazy", "augmented"),
        "reward": "reward",
        "terminated": "terminated",
        "done": "done",
        **(keys or {}),
    }
    g = torch.Generator().manual_seed(seed)
    shape = tuple(batch)

    def frame():
        return {
            keys["observation"]: torch.randn(*shape, S, generator=g),
            keys["augmented"]: torch.randn(*shape, AUG, generator=g),
        }

    if terminated is None:
        terminated = torch.rand(*shape, 1, generator=g) < 0.25
    if truncated is None:
        truncated = (torch.rand(*shape, 1, generator=g) < 0.25) & ~terminated
    nxt = {
        **frame(),
        keys["reward"]: torch.randn(*shape, 1, generator=g),
        keys["terminated"]: terminated,
        "truncated": truncated,
        keys["done"]: terminated | truncated,
    }
    return TensorDict({**frame(), "action": torch.rand(*shape, A, generator=g) * 2 - 1, "next": nxt}, list(shape))


def make_loss(spec=A, seed=0, **kwargs):
    torch.manual_seed(seed)
    loss = BPQLLoss(*make_bpql_modules(S, AUG, spec, hidden=HIDDEN), **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def run(loss, td, seed=1):
    """Losses and the gradients of ONE backward of their sum (the updater's way)."""
    torch.manual_seed(seed)
    loss.zero_grad(set_to_none=True)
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
    actor = [
        (m.weight.detach().double().requires_grad_(), m.bias.detach().double().requires_grad_())
        for m in actor_mlp.modules()
        if isinstance(m, nn.Linear)
    ]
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
        log_prob = (
            torch.distributions.Normal(loc, scale).log_prob(u) - torch.log1p(-(t**2)) - torch.log((high - low) / 2)
        )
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
    losses = {
        "loss_qvalue": loss_q.item(),
        "loss_actor": loss_actor.item(),
        "loss_alpha": loss_alpha.item(),
        "entropy": -log_prob.mean().item(),
    }
    return losses, grads, critic


def _loss_grads(loss, grads):
    """The loss's gradients in the reference's order: critics [i][layer] (w, b), actor, log α."""
    q = [
        grads[f"qvalue_network_params.module.{n}.{leaf}"][i]
        for i in range(loss.num_qvalue_nets)
        for n in _linear_names(loss)
        for leaf in ("weight", "bias")
    ]
    actor = [g for k, g in grads.items() if k.startswith("actor_network_params")]
    return q, actor, grads.get("log_alpha")


# ------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("fixed_alpha", [False, True])
@pytest.mark.parametrize("bounded", [False, True])
def test_loss_equals_plain_reference(fixed_alpha, bounded):
    kwargs = {"fixed_alpha": fixed_alpha, "alpha_init": 0.2 if fixed_alpha else 0.7}
    loss = make_loss(spec=BOUNDS if bounded else A, **kwargs)
    td = make_batch()
    low, high = (BOUNDS.space.low, BOUNDS.space.high) if bounded else (-1.0, 1.0)
    ref, ref_grads, _ = reference(loss, td, low=low, high=high)
    out, grads = run(loss, td.clone())
    for key, value in ref.items():
        assert out[key].item() == pytest.approx(value, rel=1e-5, abs=1e-5), key
    assert out["alpha"].item() == pytest.approx(0.2 if fixed_alpha else 0.7, rel=1e-6)
    q, actor, log_alpha = _loss_grads(loss, grads)
    for got, want in zip(q + actor, list(ref_grads["q"]) + list(ref_grads["actor"])):
        torch.testing.assert_close(got.double(), want, rtol=1e-4, atol=1e-5)
    if fixed_alpha:
        assert log_alpha is None and out["loss_alpha"].item() == 0.0
    else:
        assert log_alpha.item() == pytest.approx(ref_grads["alpha"][0].item(), rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("bounded", [False, True])
def test_loss_equals_stock_sacloss(bounded):
    """Stock ``SACLoss(loss_function="l2")`` with the same parameters and noise: the same losses,
    gradients and ``td_error`` (docs/concepts.md, section "TorchRL facts")."""
    loss = make_loss(spec=BOUNDS if bounded else A, alpha_init=0.7)
    sac = SACLoss(loss.actor_network, loss.qvalue_network, num_qvalue_nets=2, loss_function="l2", alpha_init=0.7)
    sac.make_value_estimator(gamma=GAMMA)
    sac.load_state_dict(loss.state_dict())
    td = make_batch()
    ours, ours_td = run(loss, tdo := td.clone()), tdo
    (out, grads), theirs_td = run(sac, tds := td.clone()), tds
    assert_same(ours, (out.select(*ours[0].keys()), grads))
    torch.testing.assert_close(ours_td["td_error"], theirs_td["td_error"], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("num_qvalue_nets", [1, 3])
def test_other_critic_counts_and_batch_dims(num_qvalue_nets):
    """One or three critics against the reference; a [4, 8] batch is its 32 rows flattened."""
    loss = make_loss(num_qvalue_nets=num_qvalue_nets)
    ref, _, _ = reference(loss, make_batch())
    out, _grads = run(loss, make_batch())
    for key, value in ref.items():
        assert out[key].item() == pytest.approx(value, rel=1e-5, abs=1e-5), key
    td = make_batch(batch=(4, 8))
    (out_2d, grads_2d), flat = run(loss, td2 := td.clone()), td.reshape(-1)
    assert_same((out_2d, grads_2d), run(loss, flat))
    assert td2["td_error"].shape == (4, 8)
    torch.testing.assert_close(td2["td_error"].reshape(-1), flat["td_error"])


def test_trains_as_a_torchrl_loss_with_soft_update():
    """What a TorchRL user does: sum the loss_* entries, one backward (every network gets its
    gradient), an optimizer step, ``SoftUpdate.step()``."""
    loss = make_loss()
    target_updater = SoftUpdate(loss, eps=0.9)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before = {k: p.detach().clone() for k, p in loss.named_parameters()}
    targets = loss.target_qvalue_network_params.clone()
    out = loss(make_batch())
    sum(value for key, value in out.items() if key.startswith("loss_")).backward()
    for owner in ("actor_network_params", "qvalue_network_params", "log_alpha"):
        grads = [p.grad for k, p in loss.named_parameters() if k.startswith(owner)]
        assert grads and all(g is not None and g.abs().sum() > 0 for g in grads), owner
    optimizer.step()
    target_updater.step()
    assert all(not torch.equal(p, before[k]) for k, p in loss.named_parameters())
    online = loss.qvalue_network_params
    for key in online.keys(True, True):  # θ̄ ← 0.9 θ̄ + 0.1 θ, θ after the step
        want = targets.get(key) + 0.1 * (online.get(key).detach() - targets.get(key))
        torch.testing.assert_close(loss.target_qvalue_network_params.get(key), want)


class _Batches:
    """A collector stand-in for torchrl's Trainer: yields stored batches."""

    init_random_frames = 0

    def __init__(self, batches):
        self.batches = batches

    def __iter__(self):
        return iter(self.batches)

    def update_policy_weights_(self, *args, **kwargs):
        pass

    def shutdown(self):
        pass


@pytest.mark.filterwarnings("ignore::FutureWarning")  # the Trainer's own deprecation of its 'optimizer' stage
def test_trains_in_torchrl_trainer_with_target_net_updater_hook():
    loss = make_loss()
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    before = {k: p.detach().clone() for k, p in loss.named_parameters()}
    targets = loss.target_qvalue_network_params.clone()
    trainer = Trainer(
        collector=_Batches([make_batch(i) for i in range(3)]),
        total_frames=3 * B,
        frame_skip=1,
        optim_steps_per_batch=2,
        loss_module=loss,
        optimizer=optimizer,
        progress_bar=False,
        clip_grad_norm=False,
    )
    TargetNetUpdaterHook(SoftUpdate(loss, eps=0.995)).register(trainer, "target_net_updater")
    trainer.train()
    assert trainer._optim_count == 6
    assert all(not torch.equal(p, before[k]) for k, p in loss.named_parameters())
    assert (loss.target_qvalue_network_params != targets).any()


def test_critic_never_reads_augmented_and_actor_never_reads_observation():
    loss = make_loss()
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


def test_each_loss_reaches_only_its_own_parameters():
    loss = make_loss()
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


def test_the_methods_are_the_forward_terms():
    """``qvalue_loss``, ``actor_loss`` and ``alpha_loss`` called in forward's order give its entries."""
    loss = make_loss()
    td = make_batch()
    torch.manual_seed(1)
    out = loss(td.clone())
    torch.manual_seed(1)
    loss_q, value_meta = loss.qvalue_loss(td)
    loss_actor, actor_meta = loss.actor_loss(td)
    assert torch.equal(loss_q, out["loss_qvalue"]) and torch.equal(loss_actor, out["loss_actor"])
    assert torch.equal(loss.alpha_loss(actor_meta["log_prob"]), out["loss_alpha"])
    assert torch.equal(-actor_meta["log_prob"].mean(), out["entropy"])
    assert value_meta["td_error"].shape == (B,) and not actor_meta["log_prob"].requires_grad


def test_bootstrapping_stops_on_terminated_not_on_truncated():
    loss = make_loss()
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


def test_set_keys():
    loss = make_loss()
    base, _ = run(loss, make_batch())
    keys = {
        "observation": "state",
        "augmented": ("ordered", "augmented"),
        "reward": "r",
        "terminated": "term",
        "done": "d",
    }
    loss.set_keys(**keys)
    assert {
        ("next", "state"),
        ("ordered", "augmented"),
        ("next", "ordered", "augmented"),
        ("next", "r"),
        ("next", "term"),
        ("next", "d"),
        "state",
        "action",
    } == set(loss.in_keys)
    td = make_batch(keys=keys)
    out, _ = run(loss, td.select(*loss.in_keys))
    for key in base.keys():
        assert out[key].item() == pytest.approx(base[key].item(), rel=1e-6, abs=1e-7), key
    with pytest.raises(ValueError, match="not_a_key"):
        loss.set_keys(not_a_key="x")
    with pytest.raises(ValueError, match="action"):
        loss.set_keys(action="act")  # the critic does not read it
    assert loss.tensor_keys.action == "action" and ("next", "r") in loss.in_keys  # unchanged
    loss.set_keys(**dict.fromkeys(keys))  # back to the networks' keys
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


def test_graphs_alive_together():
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
    run(loss, make_batch())  # fill the caches first (the detached critics of the actor loss)
    clone = copy.deepcopy(loss)
    (out, grads), (out_c, _) = run(loss, make_batch(3)), run(clone, make_batch(3))
    for key in out.keys():
        assert torch.equal(out[key], out_c[key])
    for key, p in clone.named_parameters():
        assert p.grad is not None and torch.equal(p.grad, grads[key]), key
    with torch.no_grad():  # the copy's actor loss reads the copy's critics, not the original's
        for p in clone.qvalue_network_params.values(True, True):
            p.add_(0.5)
    changed, _ = run(clone, make_batch(3))
    assert changed["loss_actor"].item() != out["loss_actor"].item()


def test_other_networks_and_loss_functions():
    actor, _ = make_bpql_modules(S, AUG, A, hidden=HIDDEN)
    tanh_critic = TensorDictModule(
        MLP(in_features=S + A, out_features=1, num_cells=HIDDEN, activation_class=nn.Tanh),
        in_keys=["observation", "action"],
        out_keys=["state_action_value"],
    )
    for loss in (
        BPQLLoss(actor, tanh_critic),
        BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=HIDDEN), loss_function="smooth_l1"),
    ):
        out, grads = run(loss, make_batch())
        assert all(torch.isfinite(v) for v in out.values())
        assert all(g is not None for g in grads.values())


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
    # the actor module's parameters are the optimizer's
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
    no_action = TensorDictModule(nn.Linear(S, 1), in_keys=["observation"], out_keys=["state_action_value"])
    with pytest.raises(ValueError, match="action"):
        BPQLLoss(actor, no_action)
    loss = BPQLLoss(actor, qvalue)
    with pytest.raises(ValueError, match="gamma"):
        loss.make_value_estimator(gamma=1.5)
    from torchrl.objectives import ValueEstimators

    with pytest.raises(ValueError, match="value_type"):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9)
    with pytest.raises(ValueError, match="eps"):
        BPQLUpdater(loss, eps=1.5)
    with pytest.raises(TypeError, match="loss_module"):
        BPQLUpdater(object())
    with pytest.raises(ValueError, match="critic_lr"):
        make_bpql_optimizer(loss, critic_lr=-1.0)
    bad_modules = [
        ((0, AUG, A, (4,)), "obs_dim"),
        ((S, -2, A, (4,)), "aug_dim"),
        ((S, AUG, 0, (4,)), "action_spec"),
        ((S, AUG, A, ()), "hidden"),
        ((S, AUG, A, (8, 0)), "hidden"),
    ]
    for (obs_dim, aug_dim, action_spec, hidden), match in bad_modules:
        with pytest.raises(ValueError, match=match):
            make_bpql_modules(obs_dim, aug_dim, action_spec, hidden=hidden)
