"""``ForwardModel`` and ``ModelRolloutPolicy``: the rollout applies exactly the stored actions, in
order, from the re-timed state (all three streams, ages 0 to full slots, on a counting env with a
recorded delay trace); the vectorised per-row-age rollout equals a per-row loop; a model trained
on InvertedPendulum data predicts k steps ahead far better than before; statistics and
checkpoints; bad inputs."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from lazy_torchrl import LazyRetiming, NewestRetiming, OrderedRetiming, TraceDelay, UnorderedRetiming
from lazy_torchrl.modules import ForwardModel, ModelRolloutPolicy
from tests.transforms._reference import TRACE, StepPolicy, delayed_env

RETIMER = {"lazy": LazyRetiming, "ordered": OrderedRetiming, "unordered": UnorderedRetiming, "newest": NewestRetiming}


class CountingModel(ForwardModel):
    """The counting env's true dynamics ``s' = s + 1``, recording every (state, action) it is given."""

    def __init__(self, state_dim=1, action_dim=1):
        super().__init__(state_dim, action_dim, hidden=(2,))
        self.calls = []

    def step(self, state, action):
        self.calls.append((state.clone(), action.clone()))
        return state + 1


def _echo_actor():
    """An actor whose action is the state it was given (|A| = |S| = 1)."""
    return TensorDictModule(lambda s: s.clone(), in_keys=["observation"], out_keys=["action"])


@pytest.mark.parametrize(
    "kind, trace, o_max",
    [
        ("lazy", TRACE, None),
        ("ordered", TRACE, None),
        ("unordered", TRACE, None),
        ("newest", TRACE, None),
        ("ordered", [0], 2),
    ],
)
def test_rollout_applies_exactly_the_stored_actions_in_order(kind, trace, o_max):
    env = delayed_env(RETIMER[kind](), TraceDelay(list(trace), o_max=o_max))
    steps = StepPolicy(1)  # frame k applies action (k + 1) / 100: every action is distinct
    td = env.rollout(14, steps)
    model = CountingModel()
    aug_dim = env.observation_spec[kind, "augmented"].shape[-1]
    policy = ModelRolloutPolicy.from_stream(model, _echo_actor(), kind, aug_dim)
    slots = policy.num_slots
    ages = set()
    for t in range(td.shape[0]):
        if not td[kind, "valid"][t]:
            continue
        age = slots if kind == "lazy" else int(td[kind, "age"][t])
        ages.add(age)
        model.calls.clear()
        out = policy(TensorDict({(kind, "augmented"): td[kind, "augmented"][t]}, []))
        # exactly `age` model steps, through a_{t-age}, ..., a_{t-1}, from s_{t-age} = t - age
        used = torch.stack([a for _, a in model.calls]) if model.calls else torch.zeros(0, 1)
        assert torch.equal(used, torch.tensor([steps.actions[j] for j in range(t - age, t)]).reshape(-1, 1)), (t, age)
        assert [s.item() for s, _ in model.calls] == list(range(t - age, t))
        # the actor saw the predicted current state, which the counting dynamics make exact
        assert out["action"].item() == t == td["observation"][t].item()
    expected_slots = {"lazy": 3, "ordered": 3 if o_max is None else 2, "unordered": 6, "newest": 3}[kind]
    assert slots == expected_slots
    if kind == "lazy":
        assert ages == {3}  # full slots
    elif trace == [0]:
        assert ages == {0}  # no delay: no action applied
    elif kind == "ordered":
        assert ages == {2, 3}  # partly used and full slots
    elif kind == "newest":
        assert ages == {0, 1, 2, 3}  # s_5 with delay 0 at t = 5, then held
    else:
        assert {1, 4, 5} <= ages  # s_4 at t = 5 (age 1) and held states beyond o_max (s_3 at 7, 8)

    # the whole rollout at once (vectorised over frames of different ages) gives the same actions
    model.calls.clear()
    out = policy(td.select((kind, "augmented")).clone())
    valid = td[kind, "valid"].squeeze(-1)
    assert torch.equal(out["action"][valid], td["observation"][valid])
    assert len(model.calls) <= slots


def test_vectorised_per_row_ages_equal_a_per_row_loop():
    torch.manual_seed(0)
    model = ForwardModel(3, 2, hidden=(16,))
    state, actions = torch.randn(2, 7, 3), torch.randn(2, 7, 5, 2)
    age = torch.randint(0, 6, (2, 7))
    age[0, 0], age[0, 1] = 0, 5
    with torch.no_grad():
        got = model.rollout(state, actions, age.unsqueeze(-1))
        for i in range(2):
            for j in range(7):
                s = state[i, j]
                for a in actions[i, j, 5 - age[i, j] :]:
                    s = model(s, a)
                torch.testing.assert_close(got[i, j], s, rtol=0, atol=1e-6)
        assert torch.equal(model.rollout(state, actions), model.rollout(state, actions, torch.full((2, 7), 5)))
        assert torch.equal(model.rollout(state, actions, torch.zeros(2, 7, dtype=torch.long)), state)
        assert torch.equal(model.rollout(state, actions[..., :0, :]), state)  # o_max = 0


def _pendulum_data(seed, frames):
    env = TransformedEnv(GymEnv("InvertedPendulum-v5"), DoubleToFloat())
    env.set_seed(seed)
    torch.manual_seed(seed)
    return env.rollout(frames, break_when_any_done=False)  # uniform random actions


def _k_step_error(model, td, k):
    done = td["next", "done"].squeeze(-1)
    starts = torch.tensor([t for t in range(td.shape[0] - k) if not done[t : t + k].any()])
    actions = torch.stack([td["action"][starts + i] for i in range(k)], -2)
    true = td["next", "observation"][starts + k - 1]
    with torch.no_grad():
        pred = model.rollout(td["observation"][starts], actions)
    return float((pred - true).pow(2).sum(-1).mean()), float((td["observation"][starts] - true).pow(2).sum(-1).mean())


def test_k_step_prediction_error_shrinks_with_training(one_thread):
    train, test = _pendulum_data(0, 1500), _pendulum_data(1, 500)
    torch.manual_seed(0)
    model = ForwardModel(4, 1, hidden=(64, 64))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = {k: _k_step_error(model, test, k)[0] for k in (1, 3)}
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        b = torch.randint(0, train.shape[0], (64,), generator=gen)
        loss = model.loss(train["observation"][b], train["action"][b], train["next", "observation"][b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    for k in (1, 3):
        after, persistence = _k_step_error(model, test, k)
        assert after < 0.05 * before[k], (k, after, before[k])
        assert after < 0.05 * persistence, (k, after, persistence)  # far better than "nothing moves"
    assert int(model.count) == 300 * 64


def test_running_statistics_equal_the_data_statistics_and_checkpoint():
    torch.manual_seed(0)
    model = ForwardModel(3, 2, hidden=(8,))
    s, a, s2 = torch.randn(50, 3) * 4 + 1, torch.rand(50, 2), torch.randn(50, 3)
    for chunk in (slice(0, 7), slice(7, 30), slice(30, 50)):
        model.update_statistics(s[chunk], a[chunk], s2[chunk])
    x, d = torch.cat([s, a], -1), s2 - s
    torch.testing.assert_close(model.in_loc, x.mean(0))
    torch.testing.assert_close(model.in_scale, x.std(0, unbiased=False))
    torch.testing.assert_close(model.out_scale, d.std(0, unbiased=False))
    constant = ForwardModel(1, 1, hidden=(4,))
    constant.update_statistics(torch.ones(5, 1), torch.zeros(5, 1), torch.ones(5, 1))
    assert constant.in_scale.tolist() == [1.0, 1.0] and constant.out_scale.tolist() == [1.0]  # not scaled
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    other = ForwardModel(3, 2, hidden=(8,))
    other.load_state_dict(torch.load(buf, weights_only=True))
    with torch.no_grad():
        assert torch.equal(other(s, a), model(s, a))
    assert int(other.count) == 50
    raw = ForwardModel(3, 2, hidden=(8,), normalize=False)
    raw.loss(s, a, s2)
    assert int(raw.count) == 0


def test_bad_inputs_raise_value_errors_naming_the_argument():
    model = ForwardModel(2, 1, hidden=(4,))
    actor = _echo_actor()
    cases = [
        (lambda: ForwardModel(0, 1), "state_dim"),
        (lambda: ForwardModel(2, True), "action_dim"),
        (lambda: ForwardModel(2, 1, hidden=[]), "hidden"),
        (lambda: model.rollout(torch.zeros(3, 5), torch.zeros(3, 2, 1)), "state"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(3, 2, 4)), "actions"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(4, 2, 1)), "actions"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(3, 2, 1), torch.tensor([0, 1, 3])), "age"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(3, 2, 1), torch.tensor([0, -1, 1])), "age"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(3, 2, 1), torch.ones(3)), "age"),
        (lambda: model.rollout(torch.zeros(3, 2), torch.zeros(3, 2, 1), torch.ones(2, dtype=torch.long)), "age"),
        (lambda: model.loss(torch.zeros(3, 2), torch.zeros(3, 1), torch.zeros(3, 3)), "next_state"),
        (lambda: ModelRolloutPolicy(torch.nn.Linear(2, 2), actor, in_key="x", num_slots=1, has_age=False), "model"),
        (lambda: ModelRolloutPolicy(model, actor, in_key="x", num_slots=-1, has_age=False), "num_slots"),
        (lambda: ModelRolloutPolicy.from_stream(model, actor, "eager", 5), "retiming"),
        (lambda: ModelRolloutPolicy.from_stream(model, actor, "ordered", 2), "augmented_dim"),  # < |S| + 1
        (lambda: ModelRolloutPolicy.from_stream(model, actor, "lazy", 2.0), "augmented_dim"),
    ]
    two_keys = TensorDictModule(lambda a, b: a, in_keys=["observation", "x"], out_keys=["action"])
    cases.append((lambda: ModelRolloutPolicy(model, two_keys, in_key="x", num_slots=1, has_age=False), "actor"))
    for fn, name in cases:
        with pytest.raises(ValueError, match=name):
            fn()
    policy = ModelRolloutPolicy.from_stream(model, actor, "ordered", 6)  # 2 + 3 slots + age
    assert policy.num_slots == 3
    with pytest.raises(ValueError, match="ordered"):
        policy(TensorDict({("ordered", "augmented"): torch.zeros(4, 7)}, [4]))
    with pytest.raises(ValueError, match="missing"):
        policy(TensorDict({"observation": torch.zeros(4, 2)}, [4]))
