"""DC/AC (``lazy_torchrl.objectives.dcac``): the multi-step length and the resampling on a delayed
counting env, the losses against a plain-PyTorch reference on the same parameters and noise,
gradient isolation, terminated vs truncated bootstrapping, keys and arguments."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor
from torch import nn
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import NewestRetiming, OrderedRetiming, RandomDelay, TraceDelay, UnorderedRetiming
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.modules import AgeOneHot, make_dcac_modules
from lazy_torchrl.objectives import DCACLoss, DCACUpdater, multistep_length, resample_trajectory
from tests.objectives._reference import mlp

S, A, SLOTS, B, K = 3, 2, 4, 24, 4
D = S + SLOTS * A + 1
GAMMA = 0.9


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


# ------------------------------------------------------------------------ counting-env streams
def stream(trace, steps=30, kind="ordered"):
    """A rollout of the counting env (s_n = n, packet reward of s_n = n) seen by a re-timer.

    The behaviour policy writes ``a_t = -(t + 1) / 100`` so that every recorded action names its step.
    """
    retimer = {"ordered": OrderedRetiming, "unordered": UnorderedRetiming, "newest": NewestRetiming}[kind](
        with_reward=True
    )
    env = TransformedEnv(StepCountingEnv(max_steps=1000), Compose(RandomDelay(TraceDelay(list(trace))), retimer))

    def policy(td):
        return td.set("action", -(td["observation"][..., :1] + 1) / 100)

    return env.rollout(steps, policy)


def windows(td, k, prefix="ordered"):
    """Every window of ``k`` frames starting at a valid frame: (start step, x_0, next aug, next age, next m)."""
    valid = td[prefix, "valid"].squeeze(-1)
    out = []
    for t0 in range(td.shape[0] - k + 1):
        if valid[t0]:
            nxt = td["next", prefix]
            out.append(
                (
                    t0,
                    td[prefix, "augmented"][t0],
                    nxt["augmented"][t0 : t0 + k],
                    nxt["age"][t0 : t0 + k].squeeze(-1),
                    nxt["observation"][t0 : t0 + k, 0].long(),
                )
            )
    return out


TRACES = {
    "appendix": ((2, 1, 2, 3, 1, 0, 3), 3),  # (trace, o_max)
    "undelayed_start": ((0, 0, 0, 1, 3, 2, 0, 1, 2, 3, 3, 0), 3),
    "wide": ((4, 0, 1, 4, 2, 3, 0, 0, 4, 1, 2), 4),
}


@pytest.mark.parametrize("kind", ["ordered", "unordered", "newest"])
@pytest.mark.parametrize("name", sorted(TRACES))
def test_multistep_length_counts_the_rewards_no_resampled_action_produced(name, kind):
    trace, o_max = TRACES[name]
    k = 2 * o_max if kind == "unordered" else o_max
    td = stream(trace, steps=28, kind=kind)
    seen = set()
    for t0, _, _, age, m in windows(td, k, kind):
        length = int(multistep_length(age.unsqueeze(0))[0])
        # the state used at window step j (step t0 + j) is s_{m_j}, produced by a_{m_j - 1}: it is
        # free of the resampled actions a_{t0}, a_{t0+1}, ... iff m_j - 1 < t0
        produced_by = m - 1
        expected = next((j for j in range(1, k + 1) if produced_by[j - 1] >= t0), k + 1) - 1
        assert length == expected, (t0, age.tolist(), m.tolist())
        seen.add(length)
    # ordered: the age never decreases and reaches o_max, then every window keeps o_max rewards;
    # an undelayed start gives L = 0 (x_1 of age 0: the undelayed a_0 shaped the next reward)
    expected_lengths = {
        "ordered": {"appendix": {3}, "undelayed_start": {0, 1, 3}, "wide": {4}},
        "unordered": {"appendix": {1, 2, 3}, "undelayed_start": {0, 1, 2}, "wide": {1, 2, 3}},
        "newest": {"appendix": {0, 1, 2, 3}, "undelayed_start": {0, 1, 2}, "wide": {0, 1, 2, 3}},
    }
    assert seen == expected_lengths[kind][name]


def test_multistep_length_examples_and_termination():
    age = torch.tensor([[4, 4, 4, 4], [1, 1, 4, 4], [2, 2, 2, 4], [0, 4, 4, 4], [4, 4, 4, 4], [4, 4, 4, 4]])
    term = torch.zeros_like(age, dtype=torch.bool)
    term[4, 3] = True  # terminated last frame: all four rewards kept (bootstrap is then zero)
    term[5, 1] = True  # (cannot happen in a window of one episode) capped after the termination
    assert multistep_length(age).tolist() == [4, 1, 2, 0, 4, 4]
    assert multistep_length(age.unsqueeze(-1), term.unsqueeze(-1)).tolist() == [4, 1, 2, 0, 4, 2]
    mask = torch.ones_like(term)
    mask[0, 2:] = False  # a window cut at the end of its episode after 2 frames
    mask[1, 1:] = False
    assert multistep_length(age, term, mask).tolist() == [2, 1, 2, 0, 4, 2]


@pytest.mark.parametrize("name", ["appendix", "wide"])
def test_resample_replaces_exactly_the_window_actions_still_in_each_buffer(name):
    trace, o_max = TRACES[name]
    td = stream(trace, steps=26)
    slots, k = o_max, o_max
    calls = []

    def actor(x):  # the i-th call returns 0.5 + 0.01 (i + 1) in every row
        calls.append(x.clone())
        return torch.full((x.shape[0], 1), 0.5 + 0.01 * len(calls)), torch.zeros(x.shape[0])

    for t0, x0, x_next, age, _ in windows(td, k):
        calls.clear()
        states, actions, _ = resample_trajectory(
            actor, x0[None], x_next[None], age[None], num_slots=slots, action_dim=1
        )
        assert torch.equal(states[0, 0], x0) and actions.shape == (1, k, 1)
        for i in range(k):  # the actor saw exactly the rebuilt states x~_0 ... x~_{K-1}
            assert torch.equal(calls[i][0], states[0, i])
        for j in range(1, k + 1):
            rebuilt, stored = states[0, j], x_next[j - 1]
            assert torch.equal(rebuilt[:1], stored[:1]) and rebuilt[-1] == stored[-1] == age[j - 1]  # state, age kept
            for s in range(slots):
                step = t0 + j - slots + s  # slot s of x_j holds a_step (newest last) if within its age
                value = rebuilt[1 + s].item()
                if s < slots - age[j - 1]:
                    assert value == 0.0  # before the used state: zero padding, untouched
                elif step >= t0:
                    assert value == pytest.approx(0.5 + 0.01 * (step - t0 + 1))  # resampled
                else:
                    assert value == pytest.approx(-(step + 1) / 100)  # a real action from before the window


def test_resample_horizon_and_gradients_flow_through_the_buffers():
    x0 = torch.zeros(1, 1 + 2 + 1)
    x_next = torch.zeros(1, 3, 4)
    age = torch.full((1, 3), 2)
    w = torch.tensor(1.5, requires_grad=True)
    states, actions, logp = resample_trajectory(
        lambda x: (w * (x[:, 1:2] + x[:, 2:3] + 1), torch.zeros(1)),
        x0,
        x_next,
        age,
        num_slots=2,
        action_dim=1,
        horizon=2,
    )
    assert states.shape == (1, 3, 4) and actions.shape == (1, 2, 1) and logp.shape == (1, 2)
    # a~_0 = w, a~_1 = w (w + 1): the second action depends on the first through x~_1's buffer
    assert actions.squeeze().tolist() == [1.5, 1.5 * 2.5]
    (grad,) = torch.autograd.grad(actions[0, 1, 0], w)
    assert grad.item() == pytest.approx(2 * 1.5 + 1)


# ---------------------------------------------------------------------- losses vs a reference
def make_loss(seed=0, **kwargs):
    torch.manual_seed(seed)
    kwargs.setdefault("gamma", GAMMA)
    return DCACLoss(*make_dcac_modules(D, A, SLOTS, hidden=(16, 16)), num_slots=SLOTS, **kwargs)


def make_data(seed=0, batch=B, k=K):
    g = torch.Generator().manual_seed(seed)
    age = torch.randint(0, SLOTS + 1, (batch, k), generator=g)
    if batch >= 3:  # one full window, one window with L = 0, one terminated full window
        age[0] = SLOTS
        age[1, 0] = 0
        age[2] = SLOTS

    def aug(ages):
        return torch.cat([torch.randn(batch, k, S + SLOTS * A, generator=g), ages.unsqueeze(-1).float()], -1)

    terminated = torch.zeros(batch, k, 1, dtype=torch.bool)
    if batch >= 6:
        terminated[2, -1] = True
        terminated[3:6, -1] = torch.rand(3, 1, generator=g) < 0.5
    mask = torch.ones(batch, k, dtype=torch.bool)
    if batch >= 9:  # windows cut at the end of their episode after 1, 2 and 3 frames
        for row, kept in ((6, 1), (7, 2), (8, 3)):
            mask[row, kept:] = False
            age[row] = SLOTS
    return TensorDict(
        {
            ("collector", "mask"): mask,
            ("ordered", "augmented"): aug(torch.randint(0, SLOTS + 1, (batch, k), generator=g)),
            "observation": torch.randn(batch, k, S, generator=g),
            "next": {
                ("ordered", "augmented"): aug(age),
                ("ordered", "age"): age.unsqueeze(-1),
                ("ordered", "reward"): torch.randn(batch, k, 1, generator=g),
                ("ordered", "fresh"): torch.rand(batch, k, 1, generator=g) < 0.8,
                "terminated": terminated,
                "truncated": torch.rand(batch, k, 1, generator=g) < 0.2,
                "observation": torch.randn(batch, k, S, generator=g),
            },
        },
        [batch, k],
    )


def linears(module, params):
    """The (weight, bias) tensors of the Linear layers of ``module`` under ``params``, in order."""
    with params.to_module(module):
        return [(m.weight, m.bias) for m in module.modules() if isinstance(m, nn.Linear)]


def one_hot_age(x):
    age = x[..., -1].round().clamp(0, SLOTS).long()
    return torch.cat([x[..., :-1], nn.functional.one_hot(age, SLOTS + 1).float()], -1)


def reference(loss, td, seed, *, alpha, w, scale):
    """The DC/AC losses written out per window in plain PyTorch (same parameters, same noise)."""
    actor = linears(loss.actor_network, loss.actor_network_params)
    critics = [linears(loss.value_network, loss.value_network_params[k]) for k in range(2)]
    targets = [linears(loss.value_network, loss.target_value_network_params[k]) for k in range(2)]
    extract = NormalParamExtractor()
    batch, k = td.shape
    x_all, nxt = td["ordered", "augmented"], td["next"]
    ages = nxt["ordered", "age"].squeeze(-1).tolist()
    terms = nxt["terminated"].squeeze(-1).tolist()
    masks = td["collector", "mask"].tolist()
    rewards = (nxt["ordered", "reward"] * nxt["ordered", "fresh"]).squeeze(-1)
    lengths = []
    for b in range(batch):
        n = k
        for j in range(1, k + 1):
            if ages[b][j - 1] < j:
                n = j - 1
                break
        for i in range(n):
            if terms[b][i]:
                n = i + 1
                break
        n = min(n, next((i for i in range(k) if not masks[b][i]), k))
        lengths.append(n)
    horizon = max(max(lengths), 1)
    torch.manual_seed(seed)
    noise = [torch.randn(batch, A) for _ in range(horizon)]
    value_terms, actor_terms = [[], []], []
    for b in range(batch):
        n, x, acts, logps = lengths[b], x_all[b, 0], [], []
        states = [x]
        for i in range(horizon):
            loc, sd = extract(mlp(one_hot_age(x), actor))
            u = loc + sd * noise[i][b]
            a = torch.tanh(u)
            logps.append((torch.distributions.Normal(loc, sd).log_prob(u) - torch.log1p(-(a**2))).sum())
            acts.append(a)
            x = nxt["ordered", "augmented"][b, i].clone()
            replaced = min(i + 1, ages[b][i])
            for r in range(replaced):  # slot SLOTS-1-r holds a~_{i-r}
                s = SLOTS - 1 - r
                x = torch.cat([x[: S + s * A], acts[i - r], x[S + (s + 1) * A :]])
            states.append(x)
        if n == 0:
            continue
        boot = states[n]
        alive = 0.0 if terms[b][n - 1] else 1.0
        ent = sum(GAMMA**i * logps[i] for i in range(n))
        ret = sum(GAMMA**i * rewards[b, i] for i in range(n))
        with torch.no_grad():
            v_bar = min(mlp(one_hot_age(boot.detach()), t)[0] for t in targets)
            target = scale * ret - alpha * ent.detach() + GAMMA**n * alive * v_bar
        for c in range(2):
            value_terms[c].append((mlp(one_hot_age(x_all[b, 0]), critics[c])[0] - target) ** 2)
        v = torch.minimum(*[mlp(one_hot_age(boot), [(wt.detach(), bs.detach()) for wt, bs in c])[0] for c in critics])
        actor_terms.append(-alpha * ent + GAMMA**n * alive * v)
    count = len(actor_terms)
    loss_value = (1 - w) * sum(sum(t) / count for t in value_terms)
    loss_actor = -w * sum(actor_terms) / count
    return loss_value, loss_actor, sum(lengths) / batch


@pytest.mark.parametrize("alpha, w, scale", [(0.2, 0.2, 1.0), (1.0, 0.5, 5.0)])
def test_losses_and_actor_gradient_equal_the_plain_reference(alpha, w, scale):
    loss = make_loss(alpha_init=alpha, actor_weight=w, reward_scale=scale)
    with torch.no_grad():  # targets differ from the online critics
        for p in loss.target_value_network_params.values(True, True):
            p.add_(0.05 * torch.randn_like(p))
    td = make_data()
    torch.manual_seed(7)
    out = loss(td)
    ref_value, ref_actor, ref_len = reference(loss, td, 7, alpha=alpha, w=w, scale=scale)
    torch.testing.assert_close(out["loss_value"], ref_value.reshape(()), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out["loss_actor"], ref_actor.reshape(()), rtol=1e-4, atol=1e-5)
    assert out["multistep_len"].item() == pytest.approx(ref_len)
    leaves = [loss.actor_network_params.get(k) for k in loss.actor_network_params.keys(True, True)]
    for got, want in zip(torch.autograd.grad(out["loss_actor"], leaves), torch.autograd.grad(ref_actor, leaves)):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    assert out["alpha"].item() == pytest.approx(alpha)


def test_terminated_stops_bootstrapping_truncated_does_not():
    w = 0.2
    loss = make_loss(alpha_init=1e-9, actor_weight=w)  # (entropy terms negligible)
    with torch.no_grad():  # the critics and their targets say V = 10 everywhere
        for params in (loss.value_network_params, loss.target_value_network_params):
            for k in range(2):
                layers = linears(loss.value_network, params[k])
                for weight, bias in layers:
                    weight.zero_()
                    bias.zero_()
                layers[-1][1].fill_(10.0)
    td = make_data(batch=1)
    td["next", "ordered", "age"][:] = SLOTS  # the window keeps all K rewards
    td["next", "ordered", "reward"][:] = 0.0
    td["next", "terminated"][:] = False
    td["next", "truncated"][0, -1] = True  # truncated: G = gamma^K * 10
    alive = loss(td)
    assert alive["multistep_len"].item() == K
    assert alive["loss_value"].item() == pytest.approx((1 - w) * 2 * (10 - GAMMA**K * 10) ** 2, rel=1e-5)
    assert alive["loss_actor"].item() == pytest.approx(-w * GAMMA**K * 10, rel=1e-5)
    td["next", "terminated"][0, -1] = True  # terminated: G = 0
    cut = loss(td)
    assert cut["loss_value"].item() == pytest.approx((1 - w) * 2 * 100.0, rel=1e-5)
    assert abs(cut["loss_actor"].item()) < 1e-6


def test_windows_with_no_usable_reward_are_left_out():
    loss = make_loss()
    td = make_data()
    assert multistep_length(td["next", "ordered", "age"])[1] == 0
    torch.manual_seed(3)
    out = loss(td)
    changed = td.clone()
    changed["ordered", "augmented"][1] += 5.0  # x_0 of the L = 0 window
    changed["next", "ordered", "reward"][1] += 5.0
    changed["next", "ordered", "reward"][7, 2:] += 5.0  # frames after the end of a cut window
    changed["next", "ordered", "augmented"][7, 2:] += 5.0
    torch.manual_seed(3)
    again = loss(changed)
    for key in ("loss_value", "loss_actor"):
        torch.testing.assert_close(out[key], again[key])
    assert multistep_length(td["next", "ordered", "age"], mask=td["collector", "mask"])[6:9].tolist() == [1, 2, 3]
    all_empty = td.clone()
    all_empty["next", "ordered", "age"][:] = 0
    zero = loss(all_empty)
    assert zero["loss_value"].item() == 0.0 and zero["loss_actor"].item() == 0.0 and zero["multistep_len"].item() == 0.0


def test_undelayed_observation_is_never_read():
    loss = make_loss(fixed_alpha=False)
    td = make_data()
    assert not any("observation" in (k if isinstance(k, tuple) else (k,)) for k in loss.in_keys)
    torch.manual_seed(5)
    out = loss(td)
    td["observation"] += 100.0
    td["next", "observation"] = torch.randn_like(td["next", "observation"]) * 100
    torch.manual_seed(5)
    again = loss(td)
    for key in out.keys():
        torch.testing.assert_close(out[key], again[key])


@pytest.mark.parametrize("fixed", [True, False])
def test_each_loss_reaches_only_its_own_parameters(fixed):
    loss = make_loss(fixed_alpha=fixed)
    out = loss(make_data())
    groups = {
        "actor": [loss.actor_network_params.get(k) for k in loss.actor_network_params.keys(True, True)],
        "value": [loss.value_network_params.get(k) for k in loss.value_network_params.keys(True, True)],
        "alpha": [loss.log_alpha] if not fixed else [],
    }
    owner = {"loss_actor": "actor", "loss_value": "value", "loss_alpha": "alpha"}
    assert ("loss_alpha" in out.keys()) == (not fixed)
    for name in [k for k in out.keys() if k.startswith("loss_")]:
        for group, params in groups.items():
            if not params:
                continue
            grads = torch.autograd.grad(out[name], params, retain_graph=True, allow_unused=True)
            reached = any(g is not None and g.abs().sum() > 0 for g in grads)
            assert reached == (group == owner[name]), (name, group)
    for p in loss.target_value_network_params.values(True, True):
        assert not p.requires_grad


def test_temperature_loss_and_target_entropy():
    loss = make_loss(fixed_alpha=False, alpha_init=0.5, target_entropy="auto")
    assert loss.target_entropy.item() == -A
    torch.manual_seed(0)
    out = loss(make_data())
    expected = -math.log(0.5) * (-out["entropy"] + (-A))
    torch.testing.assert_close(out["loss_alpha"], expected, rtol=1e-5, atol=1e-6)
    assert make_loss(fixed_alpha=False, target_entropy=-0.5).target_entropy.item() == -0.5
    assert sorted(make_loss().out_keys) == ["alpha", "entropy", "loss_actor", "loss_value", "multistep_len"]


def test_updater_steps_every_network_and_the_targets():
    loss = make_loss(fixed_alpha=False)
    updater = DCACUpdater(loss, eps=0.5)
    before = loss.state_dict()
    before = {k: v.clone() for k, v in before.items()}
    logs = updater.step(make_data())
    after = loss.state_dict()
    for prefix in ("actor_network_params", "value_network_params", "target_value_network_params", "log_alpha"):
        assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith(prefix)), prefix
    assert all(not v.requires_grad for v in logs.values())
    with torch.no_grad():  # eps = 0.5: target = (old target + new online) / 2
        k = next(k for k in after if k.startswith("target_value_network_params"))
        online = k.replace("target_", "", 1)
        torch.testing.assert_close(after[k], 0.5 * before[k] + 0.5 * after[online])


def test_set_keys_and_in_keys():
    loss = make_loss()
    assert set(loss.in_keys) == {
        ("ordered", "augmented"),
        ("next", "ordered", "augmented"),
        ("next", "ordered", "age"),
        ("next", "ordered", "reward"),
        ("next", "ordered", "fresh"),
        ("next", "terminated"),
    }
    td = make_data()
    torch.manual_seed(0)
    out = loss(td)
    renamed = TensorDict(
        {
            ("u", "aug"): td["ordered", "augmented"],
            "next": {
                ("u", "aug"): td["next", "ordered", "augmented"],
                ("u", "a"): td["next", "ordered", "age"],
                ("u", "r"): td["next", "ordered", "reward"],
                ("u", "f"): td["next", "ordered", "fresh"],
                "term": td["next", "terminated"],
            },
            "m": td["collector", "mask"],
        },
        td.shape,
    )
    loss.set_keys(
        augmented=("u", "aug"), age=("u", "a"), reward=("u", "r"), fresh=("u", "f"), terminated="term", mask="m"
    )
    assert ("next", "u", "r") in loss.in_keys and ("next", "term") in loss.in_keys
    torch.manual_seed(0)
    again = loss(renamed)
    torch.testing.assert_close(out["loss_value"], again["loss_value"])
    loss.make_value_estimator(gamma=0.5)
    assert loss.gamma.item() == 0.5


def test_age_one_hot_and_modules():
    enc = AgeOneHot(2)
    assert enc(torch.tensor([[1.0, 7.0]])).tolist() == [[1.0, 0.0, 0.0, 1.0]]  # clamped to max_age
    _actor, value = make_dcac_modules(D, A, SLOTS, hidden=(8,), age_one_hot=False)
    assert len(value.module) == 1 and value.module[0][0].in_features == D
    _actor, value = make_dcac_modules(D, A, SLOTS, hidden=(8,))
    assert isinstance(value.module[0], AgeOneHot) and value.module[1][0].in_features == D - 1 + SLOTS + 1


def test_bad_inputs():
    actor, value = make_dcac_modules(D, A, SLOTS, hidden=(8,))
    with pytest.raises(TypeError, match="actor_network"):
        DCACLoss(value, value, num_slots=SLOTS)
    with pytest.raises(TypeError, match="value_network"):
        DCACLoss(actor, nn.Linear(2, 2), num_slots=SLOTS)
    for kwargs, match in [
        ({"num_slots": 0}, "num_slots"),
        ({"num_slots": SLOTS, "gamma": 1.5}, "gamma"),
        ({"num_slots": SLOTS, "alpha_init": 0.0}, "alpha_init"),
        ({"num_slots": SLOTS, "actor_weight": 1.0}, "actor_weight"),
        ({"num_slots": SLOTS, "reward_scale": -1.0}, "reward_scale"),
        ({"num_slots": SLOTS, "num_value_nets": 0}, "num_value_nets"),
        ({"num_slots": SLOTS, "target_entropy": "x"}, "target_entropy"),
    ]:
        with pytest.raises(ValueError, match=match):
            DCACLoss(actor, value, **kwargs)
    with pytest.raises(TypeError, match="fixed_alpha"):
        DCACLoss(actor, value, num_slots=SLOTS, fixed_alpha=1)
    loss = make_loss()
    with pytest.raises(ValueError, match="batch, time"):
        loss(make_data()[:, 0])
    with pytest.raises(KeyError, match="fresh"):
        loss(make_data().exclude(("next", "ordered", "fresh")))
    with pytest.raises(ValueError, match="value_type"):
        loss.make_value_estimator("td0")
    with pytest.raises(ValueError, match="gamma"):
        loss.make_value_estimator(gamma=2.0)
    with pytest.raises(TypeError, match="next_age"):
        multistep_length(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="next_age"):
        multistep_length(torch.zeros(2, 3, 2, dtype=torch.long))
    with pytest.raises(TypeError, match="mask"):
        multistep_length(torch.zeros(2, 3, dtype=torch.long), mask=torch.ones(2, 3))
    with pytest.raises(ValueError, match="horizon"):
        resample_trajectory(
            lambda x: x,
            torch.zeros(1, D),
            torch.zeros(1, 2, D),
            torch.zeros(1, 2, dtype=torch.long),
            num_slots=SLOTS,
            action_dim=A,
            horizon=3,
        )
    with pytest.raises(ValueError, match="aug_dim"):
        make_dcac_modules(SLOTS * A + 1, A, SLOTS)
    with pytest.raises(ValueError, match="hidden"):
        make_dcac_modules(D, A, SLOTS, hidden=[])
    with pytest.raises(ValueError, match="action_spec"):
        make_dcac_modules(D, 0, SLOTS)
    with pytest.raises(ValueError, match="max_age"):
        AgeOneHot(-1)
    with pytest.raises(TypeError, match="loss_module"):
        DCACUpdater(object())
    with pytest.raises(ValueError, match="eps"):
        DCACUpdater(loss, eps=2.0)
