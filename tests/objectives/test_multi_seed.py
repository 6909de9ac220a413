"""MultiSeedBPQLUpdater: K seeds stacked into one update equal K single-seed BPQLUpdaters from the
same initial weights, batches and noise (parameters, targets, optimizer states, losses, priorities),
its checkpoint state in BPQLUpdater's format, and what it refuses."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from tensordict import TensorDict

from lazy_torchrl.modules import make_bpql_modules
from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, MultiSeedBPQLUpdater, NonFiniteError
from tests.objectives.test_bpql import AUG, BOUNDS, GAMMA, A, S, make_batch, make_loss

K = 3
# The stacked update computes each seed's numbers with batched products where BPQLUpdater uses plain
# ones for the actor (torch.bmm against torch.mm): most runs agree bit for bit, some differ in the last
# bit of a gradient entry (seen: 1 ulp in the actor's first layer), which a few updates carry on at
# the scale of lr * ulp. Float32 closeness, not equality, is what is asserted.
TOL = {"rtol": 1e-5, "atol": 1e-6}


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def make_seeds(k=K, **kwargs):
    """``k`` losses (seeds 0..k-1) built twice, for the single updaters and the stacked one (built, not deep
    copied: a deep copy of a loss no longer shares its parameters with its actor module)."""
    return tuple([make_loss(seed=seed, **kwargs) for seed in range(k)] for _ in range(2))


def step_both(singles, multi, t, k=K, batch=(32,), stacked_input=False):
    """Update ``t``: each single updater and the stacked one on the same batches and noise."""
    batches = [make_batch(seed=100 * t + s, batch=batch) for s in range(k)]
    outs = []
    for s in range(k):
        torch.manual_seed(1000 * t + s)
        outs.append(singles[s].step(b := batches[s].clone()))
        outs[-1].set("td_error", b["td_error"])
        multi.generators[s].manual_seed(1000 * t + s)
    given = torch.stack([b.clone() for b in batches]) if stacked_input else [b.clone() for b in batches]
    out = multi.step(given)
    priorities = given["td_error"] if stacked_input else torch.stack([b["td_error"] for b in given])
    return outs, out, priorities


def assert_losses_equal(single_losses, stacked_losses):
    for s, (a, b) in enumerate(zip(single_losses, stacked_losses)):
        assert a.state_dict().keys() == b.state_dict().keys()
        for key, value in a.state_dict().items():
            torch.testing.assert_close(
                b.state_dict()[key], value, **TOL, msg=lambda m, s=s, key=key: f"seed {s} {key}: {m}"
            )


def multi_of(losses, **kwargs):
    return MultiSeedBPQLUpdater(losses, generators=[torch.Generator() for _ in losses], **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"fixed_alpha": True}, {"spec": BOUNDS}, {"num_qvalue_nets": 1}, {"num_qvalue_nets": 3}],
    ids=["tuned", "fixed_alpha", "bounded", "one_critic", "three_critics"],
)
def test_each_seed_equals_its_single_seed_updater(kwargs):
    singles, stacked = make_seeds(**kwargs)
    single_updaters = [BPQLUpdater(loss) for loss in singles]
    multi = multi_of(stacked)
    for t in range(6):
        outs, out, priorities = step_both(single_updaters, multi, t, stacked_input=t % 2 == 1)
        assert out.batch_size == (K,)
        for s in range(K):
            for name in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy", "alpha"):
                torch.testing.assert_close(out[name][s], outs[s][name], **TOL)
            torch.testing.assert_close(priorities[s], outs[s]["td_error"], **TOL)
    assert_losses_equal(singles, stacked)  # parameters, targets, temperature
    for s in range(K):  # the optimizer state, in BPQLUpdater's format
        mine, theirs = multi.seed_state_dict(s), single_updaters[s].state_dict()
        assert mine["optimizer"]["param_groups"] == theirs["optimizer"]["param_groups"]
        assert mine["optimizer"]["state"].keys() == theirs["optimizer"]["state"].keys()
        for i, state in theirs["optimizer"]["state"].items():
            assert state.keys() == mine["optimizer"]["state"][i].keys()
            for name, value in state.items():
                torch.testing.assert_close(mine["optimizer"]["state"][i][name], value, **TOL)
    assert multi.updates == 6


@pytest.mark.parametrize("hidden", [(16,), (16, 8, 4)])
def test_other_depths_and_two_dimensional_batches(hidden):
    def make(seed):
        torch.manual_seed(seed)
        loss = BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=hidden))
        loss.make_value_estimator(gamma=GAMMA)
        return loss

    singles, stacked = tuple([make(seed) for seed in range(2)] for _ in range(2))
    single_updaters = [BPQLUpdater(loss) for loss in singles]
    multi = multi_of(stacked)
    for t in range(3):
        step_both(single_updaters, multi, t, k=2, batch=(4, 8))
    assert_losses_equal(singles, stacked)


def test_the_losses_modules_follow_the_stacks():
    """Each seed's loss (and the actor built with it) reads its entry of the stacks: no copies."""
    singles, stacked = make_seeds()
    actors = [loss.actor_network for loss in stacked]
    multi = multi_of(stacked)
    single_updaters = [BPQLUpdater(loss) for loss in singles]
    for t in range(2):
        step_both(single_updaters, multi, t)
    td = make_batch(seed=7)
    for s in range(K):
        torch.manual_seed(0)
        ours = actors[s](td.clone())["action"]
        torch.manual_seed(0)
        theirs = singles[s].actor_network(td.clone())["action"]
        torch.testing.assert_close(ours, theirs, **TOL)
        weight = next(iter(stacked[s].actor_network_params.values(True, True)))
        assert (
            weight.untyped_storage().data_ptr()
            == multi.optimizer.param_groups[0]["params"][0].untyped_storage().data_ptr()
        )


def test_state_dict_round_trip_continues_the_same_run():
    singles, stacked = make_seeds()
    multi = multi_of(stacked)
    single_updaters = [BPQLUpdater(loss) for loss in singles]
    for t in range(3):
        step_both(single_updaters, multi, t)
    saved = copy.deepcopy(multi.state_dict())
    nets = [copy.deepcopy({k: v.clone() for k, v in loss.state_dict().items()}) for loss in stacked]
    # a fresh process: other initial weights, the checkpoint loaded (networks first, then the updater)
    fresh = [make_loss(seed=50 + s) for s in range(K)]
    resumed = multi_of(fresh)
    for loss, state in zip(fresh, nets):
        loss.load_state_dict(state)
    resumed.load_state_dict(saved)
    for t in range(3, 6):
        step_both(single_updaters, resumed, t)
    assert_losses_equal(singles, fresh)
    # and a single-seed BPQLUpdater loads one seed's state: the format is the same
    BPQLUpdater(make_loss()).load_state_dict(resumed.seed_state_dict(1))


def test_seeds_at_different_adam_steps_are_refused():
    _, stacked = make_seeds(2)
    multi = multi_of(stacked)
    states = multi.state_dict()
    ahead = make_loss()
    updater = BPQLUpdater(ahead)
    torch.manual_seed(0)
    updater.step(make_batch())
    states["seeds"][1] = updater.state_dict()
    with pytest.raises(ValueError, match="different steps"):
        multi.load_state_dict(states)


def test_a_nonfinite_seed_is_named_and_nothing_is_stepped():
    _, stacked = make_seeds()
    multi = multi_of(stacked)
    before = [copy.deepcopy(loss.state_dict()) for loss in stacked]
    batches = [make_batch(seed=s) for s in range(K)]
    batches[1]["next", "reward"][0] = float("nan")
    with pytest.raises(NonFiniteError, match=r"seeds \[1\]"):
        multi.step(batches)
    for loss, state in zip(stacked, before):
        for key, value in loss.state_dict().items():
            assert torch.equal(value, state[key])
    assert not multi.optimizer.state  # Adam never stepped
    ignoring = multi_of([make_loss(seed=9 + s) for s in range(K)], on_nonfinite="ignore")
    assert not torch.isfinite(ignoring.step(batches)["loss_qvalue"][1])


def test_global_generator_by_default():
    _, stacked = make_seeds(2)
    multi = MultiSeedBPQLUpdater(stacked)
    assert multi.generators is None
    torch.manual_seed(0)
    out = multi.step([make_batch(seed=s) for s in range(2)])
    assert out.batch_size == (2,) and torch.isfinite(out["loss_actor"]).all()


def test_what_it_refuses():
    singles, _ = make_seeds(2)
    with pytest.raises(TypeError, match="non-empty sequence"):
        MultiSeedBPQLUpdater(singles[0])
    with pytest.raises(TypeError, match="non-empty sequence"):
        MultiSeedBPQLUpdater([])
    with pytest.raises(ValueError, match="distinct"):
        MultiSeedBPQLUpdater([singles[0], singles[0]])
    with pytest.raises(ValueError, match="on_nonfinite must be 'error' or 'ignore'"):
        MultiSeedBPQLUpdater(singles, on_nonfinite="skip")
    with pytest.raises(ValueError, match="generators must be 2"):
        MultiSeedBPQLUpdater(singles, generators=[torch.Generator()])
    with pytest.raises(ValueError, match="eps must be"):
        MultiSeedBPQLUpdater(singles, eps=2.0)
    with pytest.raises(ValueError, match="lr must be"):
        MultiSeedBPQLUpdater(singles, critic_lr=0.0)
    other_gamma = make_loss(seed=1)
    other_gamma.make_value_estimator(gamma=0.5)
    with pytest.raises(ValueError, match=r"losses\[1\] differs from losses\[0\] in gamma"):
        MultiSeedBPQLUpdater([make_loss(), other_gamma])
    with pytest.raises(ValueError, match="differs from losses"):
        MultiSeedBPQLUpdater([make_loss(), make_loss(spec=BOUNDS)])
    with pytest.raises(ValueError, match=r"losses\[1\]: the stacked update needs the hand-written gradients"):
        MultiSeedBPQLUpdater([make_loss(), make_loss(loss_function="smooth_l1")])
    torch.manual_seed(0)
    wider = BPQLLoss(*make_bpql_modules(S, AUG, A, hidden=(16, 32)))
    wider.make_value_estimator(gamma=GAMMA)
    with pytest.raises(ValueError, match="other shapes"):
        MultiSeedBPQLUpdater([make_loss(), wider])
    shared = make_loss(seed=3)
    shared.actor_network_params = singles[0].actor_network_params
    with pytest.raises(ValueError, match="share parameter tensors"):
        MultiSeedBPQLUpdater([singles[0], shared])
    stacked = make_seeds(2)[1]
    multi = multi_of(stacked)
    with pytest.raises(ValueError, match="already stacked"):
        MultiSeedBPQLUpdater(stacked)
    with pytest.raises(ValueError, match="as many rows"):
        multi.step([make_batch(), make_batch(batch=(8,))])
    with pytest.raises(ValueError, match="2 tensordicts"):
        multi.step([make_batch()])
    with pytest.raises(ValueError, match="first batch dimension"):
        multi.step(TensorDict({}, [4]))
    with pytest.raises(ValueError, match="seed index"):
        multi.seed_state_dict(2)


def test_per_seed_optimizers_step_only_the_active_seeds():
    """``optimizers="per_seed"``: seeds owed different numbers of updates, each stepped only when active, with
    the noise drawn by the caller from the global generator, equal their single-seed updaters; a seed's state
    loads alone (its Adam at its own step) and continues the run."""
    singles, stacked = make_seeds()
    single_updaters = [BPQLUpdater(loss) for loss in singles]
    multi = MultiSeedBPQLUpdater(stacked, optimizers="per_seed")
    assert multi.optimizer is None and len(multi.seed_optimizers) == K
    schedule = [[0, 1, 2], [0, 2], [1], [0, 1, 2], [2]]
    for t, active in enumerate(schedule):
        batches = [make_batch(seed=100 * t + s) for s in active]
        outs, noise = [], []
        for s, b in zip(active, batches):
            torch.manual_seed(1000 * t + s)
            outs.append(single_updaters[s].step(b.clone()))
            torch.manual_seed(1000 * t + s)
            noise.append(multi.draw_noise(b.shape[0]))
        given = [b.clone() for b in batches]
        out = multi.step(given, active=active, noise=torch.stack(noise))
        assert out.batch_size == (len(active),)
        for i in range(len(active)):
            for name in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy", "alpha"):
                torch.testing.assert_close(out[name][i], outs[i][name], **TOL)
    assert multi.seed_updates == [3, 3, 4]
    assert_losses_equal(singles, stacked)
    for s in range(K):
        mine, theirs = multi.seed_state_dict(s), single_updaters[s].state_dict()
        assert mine["optimizer"]["param_groups"] == theirs["optimizer"]["param_groups"]
        for i, state in theirs["optimizer"]["state"].items():
            for name, value in state.items():
                torch.testing.assert_close(mine["optimizer"]["state"][i][name], value, **TOL)
    # seed 1 of a fresh updater loads its state alone
    fresh = [make_loss(seed=50 + s) for s in range(K)]
    resumed = MultiSeedBPQLUpdater(fresh, optimizers="per_seed")
    fresh[1].load_state_dict({k: v.clone() for k, v in stacked[1].state_dict().items()})
    resumed.load_seed_state_dict(1, multi.seed_state_dict(1))
    b = make_batch(seed=7)
    torch.manual_seed(7)
    single_out = single_updaters[1].step(b.clone())
    torch.manual_seed(7)
    out = resumed.step([b.clone()], active=[1], noise=resumed.draw_noise(b.shape[0])[None])
    torch.testing.assert_close(out["loss_qvalue"][0], single_out["loss_qvalue"], **TOL)
    assert_losses_equal([singles[1]], [fresh[1]])


def test_active_seeds_are_checked():
    _, stacked = make_seeds()
    with pytest.raises(ValueError, match="optimizers='per_seed'"):
        multi_of(stacked).step([make_batch(seed=0)], active=[1])
    multi = MultiSeedBPQLUpdater(make_seeds()[1], optimizers="per_seed")
    for active in ([], [2, 1], [0, 0], [3], "0"):
        with pytest.raises(ValueError, match="active"):
            multi.step([make_batch(seed=0)], active=active)
    with pytest.raises(ValueError, match="noise must be"):
        multi.step([make_batch(seed=0)], active=[1], noise=torch.zeros(1, 3, A))
    with pytest.raises(ValueError, match="optimizers must be"):
        MultiSeedBPQLUpdater(make_seeds()[1], optimizers="one")
    with pytest.raises(ValueError, match="per_seed"):
        multi_of(make_seeds()[1]).load_seed_state_dict(0, {})
