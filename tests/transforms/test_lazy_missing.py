"""``LazyRetiming(on_missing=...)``: states that did not arrive in time (lost, or later than ``o_max``).

* exact streams on ``StepCountingEnv`` (observation = step index) against a plain-Python reference
  written from the definition: at ``t >= o`` the agent needs ``s_{t-o}``; if it arrived (not lost,
  delay ``<= o``) it is used, else ``"hold"`` uses the state used at ``t - 1`` and ``"predict"``
  ``f(u_{t-1}, a_{t-o-1})``; with no state used yet in the episode nothing is valid;
* ``"error"`` (the default) raises, naming the rows; a bound below the delay's is a
  ``ValueError`` only then;
* batched equals unbatched, a partial reset, ``check_env_specs``, ``clone`` / ``state_dict`` /
  pickling, ``LossyDelay`` end to end, a ``ForwardModel``, ``ParallelEnv`` workers (slow), and a
  replay storage that stores the (not rebuildable) stream as it is.
"""

from __future__ import annotations

import functools
import pickle
import random

import pytest
import torch
from torch import nn
from torchrl.envs import Compose, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import (
    LOST,
    ConstantDelay,
    ForwardModel,
    LazyRetiming,
    LossyDelay,
    RandomDelay,
    TraceDelay,
    UniformDelay,
)
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import step_manually

from ._lazy_reference import KEYS, ShiftModel, reference
from ._reference import StepPolicy, delayed_env, step_of_runtime_error


def run(trace, lost, o, max_steps, frames, mode, *, act_dim=1, delay_o_max=None):
    model = ShiftModel() if mode == "predict" else None
    delay = TraceDelay(trace, o_max=delay_o_max, lost=lost)
    env = delayed_env(LazyRetiming(o, on_missing=mode, forward_model=model), delay, max_steps, action_dim=act_dim)
    policy = StepPolicy(act_dim)
    td = env.rollout(frames, policy, break_when_any_done=False)
    return td, policy.actions


def assert_reference(td, trace, lost, o, max_steps, actions, mode):
    exp = reference(trace, lost, o, max_steps, td.batch_size[0], actions, mode)
    for part, root in (("root", ()), ("next", ("next",))):
        for key in KEYS:
            got = td[root + ("lazy", key)]
            want = torch.tensor(exp[part][key], dtype=got.dtype)
            assert torch.equal(got, want), (part, key, got.squeeze(-1).tolist(), want.squeeze(-1).tolist())


# -- exact sequences ------------------------------------------------------------------------------
def test_hold_uses_the_last_state_while_packets_are_missing():
    # delays of s_0..s_5: 1, 0, (lost), 3 (later than o = 2: missing), 1, 0
    trace, lost = [1, 0, 0, 3, 1, 0], [False, False, True, False, False, False]
    td, _ = run(trace, lost, 2, 20, 8, "hold")
    obs = torch.cat([td["lazy", "observation"], td["next", "lazy", "observation"][-1:]]).squeeze(-1)
    missing = torch.cat([td["lazy", "missing"], td["next", "lazy", "missing"][-1:]]).squeeze(-1)
    # steps 0..8 use: -, -, s0, s1, (s2 lost: s1), (s3 late: s1), s4, s5, s6 (trace restarts: s6 has delay 1)
    assert obs.tolist() == [0, 0, 0, 1, 1, 1, 4, 5, 6]
    assert missing.tolist() == [False, False, False, False, True, True, False, False, False]
    assert td["lazy", "missing"].dtype == torch.bool and td["lazy", "missing"].shape == (8, 1)


def test_predict_rolls_the_model_through_the_actions_since_the_last_state():
    trace, lost = [0, 0, 0, 0, 0, 0], [False, False, True, True, False, False]
    td, actions = run(trace, lost, 1, 20, 7, "predict")
    obs = td["next", "lazy", "observation"].squeeze(-1)
    # steps 1..7 use s0, s1, f(s1, a1), f(f(s1, a1), a2), s4, s5, s6; f(s, a) = s + 100 a, a_j = (j + 1) / 100
    a = [torch.tensor(x[0], dtype=torch.float32) for x in actions]
    want = [0.0, 1.0, float(1 + 100 * a[1]), float(1 + 100 * a[1] + 100 * a[2]), 4.0, 5.0, 6.0]
    assert obs.tolist() == pytest.approx(want, abs=0) and obs[2] == pytest.approx(3.0, abs=1e-5)
    assert td["next", "lazy", "missing"].squeeze(-1).tolist() == [False, False, True, True, False, False, False]


def test_nothing_to_hold_before_the_first_state_arrives():
    # s_0 and s_1 lost: steps 0 .. 2 (o = 0) have nothing to use, s_2 at step 2 starts the stream
    trace, lost = [0, 0, 0, 0], [True, True, False, False]
    td, _ = run(trace, lost, 0, 20, 4, "hold")
    assert td["lazy", "valid"].squeeze(-1).tolist() == [False, False, True, True]
    assert td["lazy", "missing"].squeeze(-1).tolist() == [True, True, False, False]
    assert not td["lazy", "augmented"][:2].any()


@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_matches_the_reference_on_random_lossy_traces(mode):
    rng = random.Random(0 if mode == "hold" else 1)
    for _ in range(40):
        o_delay = rng.randint(0, 4)
        o = rng.randint(0, o_delay + 2)  # also below the delay's bound: later packets are missing
        trace = [rng.randint(0, o_delay) for _ in range(rng.randint(1, 12))]
        lost = [rng.random() < 0.3 for _ in trace]
        if all(lost):
            lost[0] = False
        max_steps = rng.randint(1, 10)
        act_dim = rng.choice([1, 2])
        td, actions = run(trace, lost, o, max_steps, 25, mode, act_dim=act_dim, delay_o_max=o_delay)
        assert_reference(td, trace, lost, o, max_steps, actions, mode)


def test_no_missing_state_gives_the_plain_lazy_stream():
    trace = [2, 1, 2, 3, 1, 0, 3]
    plain = delayed_env(LazyRetiming(), TraceDelay(trace), 9).rollout(30, StepPolicy(1), break_when_any_done=False)
    hold = delayed_env(LazyRetiming(on_missing="hold"), TraceDelay(trace), 9).rollout(
        30, StepPolicy(1), break_when_any_done=False
    )
    for key in ("observation", "augmented", "valid"):
        assert torch.equal(plain["lazy", key], hold["lazy", key]) and torch.equal(
            plain["next", "lazy", key], hold["next", "lazy", key]
        )
    assert not hold["lazy", "missing"].any() and not hold["next", "lazy", "missing"].any()


def test_reward_and_terminated_of_a_substituted_state():
    env = delayed_env(
        LazyRetiming(1, on_missing="hold", with_reward=True), TraceDelay([0, 0, 0], lost=[False, True, False]), 20
    )
    td = env.rollout(4, StepPolicy(1))
    # steps 1..4 use s0, (s1 lost: s0 again, reward 0), s2, s3; the packet of s_n carries reward n
    assert td["next", "lazy", "observation"].squeeze(-1).tolist() == [0, 0, 2, 3]
    assert td["next", "lazy", "reward"].squeeze(-1).tolist() == [0, 0, 2, 3]
    assert not td["next", "lazy", "terminated"].any()


# -- errors -------------------------------------------------------------------------------------------
def test_error_is_the_default_and_names_the_rows():
    env = delayed_env(LazyRetiming(), TraceDelay([1, 1, 1], lost=[False, True, False]), 20)
    assert step_of_runtime_error(env) == 2  # s_1 is due at 1 + 1
    env = delayed_env(LazyRetiming(), LossyDelay(ConstantDelay(0), 1.0), 20, batch_size=[2])
    with pytest.raises(RuntimeError, match=r"lost packet.*batch rows \[0, 1\]"):
        env.reset()


def test_a_bound_below_the_delays_is_an_error_only_without_a_policy():
    with pytest.raises(ValueError, match="o_max=1 is below the delay's o_max=3"):
        delayed_env(LazyRetiming(1), UniformDelay(3)).reset()
    env = delayed_env(LazyRetiming(1, on_missing="hold"), UniformDelay(3))
    check_env_specs(env)
    assert env.observation_spec["lazy", "augmented"].shape == (2,)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(on_missing="drop"), ValueError, "on_missing"),
        (dict(on_missing="predict"), ValueError, "forward_model"),
        (dict(forward_model=ShiftModel()), ValueError, "forward_model"),
        (dict(on_missing="predict", forward_model=3), TypeError, "forward_model"),
        (dict(o_max="automatic"), ValueError, "o_max"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        LazyRetiming(**kwargs)


def test_forward_model_of_the_wrong_size():
    env = delayed_env(
        LazyRetiming(on_missing="predict", forward_model=ForwardModel(3, 1, hidden=(4,))), UniformDelay(2), obs_dim=2
    )
    with pytest.raises(ValueError, match=r"forward_model maps \|S\|=3, \|A\|=1, but the env has \|S\|=2"):
        env.reset()


def test_forward_model_returning_the_wrong_shape():
    class Bad(nn.Module):
        def forward(self, s, a):
            return s[..., :0]

    env = delayed_env(
        LazyRetiming(0, on_missing="predict", forward_model=Bad()), TraceDelay([0, 0], lost=[False, True]), 20
    )
    with pytest.raises(RuntimeError, match="forward_model returned"):
        env.rollout(3, StepPolicy(1))


# -- with a real model and LossyDelay -----------------------------------------------------------
def test_lossy_delay_with_a_forward_model():
    torch.manual_seed(0)
    model = ForwardModel(1, 1, hidden=(8,))
    env = delayed_env(LazyRetiming(on_missing="predict", forward_model=model), LossyDelay(UniformDelay(2), 0.2), 1000)
    check_env_specs(env)
    td = env.rollout(400, StepPolicy(1))
    missing = td["next", "lazy", "missing"].squeeze(-1)
    assert 0.12 < missing.double().mean() < 0.28  # about p_loss (binomial std 0.02 over 400)
    obs, true = td["next", "lazy", "observation"].squeeze(-1), td["next", "observation"].squeeze(-1) - 2
    valid = td["next", "lazy", "valid"].squeeze(-1)
    # the arrived states are s_{t-2}; the missing ones are the model's (untrained) predictions
    assert torch.equal(obs[valid & ~missing], true[valid & ~missing])
    assert not torch.equal(obs[valid & missing], true[valid & missing])
    with torch.no_grad():  # each prediction is one model step from the state used the step before
        i = missing.nonzero().flatten()
        i = i[i > 3]
        want = model(obs[i - 1, None], td["action"][i - 2]).squeeze(-1)
    torch.testing.assert_close(obs[i], want)


# -- batches, resets, specs, state --------------------------------------------------------------------
ROWS = [[1, 0, 0, 3, 1, 0], [0, 2, 2, 0, 1, 1], [2, 2, 0, 1, 0, 2]]
LOST_ROWS = [
    [False, False, True, False, False, True],
    [True, False, False, False, True, False],
    [False, True, True, False, False, False],
]


@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_batched_equals_unbatched(mode):
    def make(batch, trace, lost):
        model = ShiftModel() if mode == "predict" else None
        return delayed_env(
            LazyRetiming(2, on_missing=mode, forward_model=model),
            TraceDelay(trace, o_max=3, lost=lost),
            7,
            action_dim=2,
            batch_size=batch,
        )

    tdb = make([3], ROWS, LOST_ROWS).rollout(20, StepPolicy(2, batch=3), break_when_any_done=False)
    for r in range(3):
        tdu = make([], ROWS[r], LOST_ROWS[r]).rollout(20, StepPolicy(2, row=r), break_when_any_done=False)
        for key in KEYS:
            for root in ((), ("next",)):
                assert torch.equal(tdb[r][root + ("lazy", key)], tdu[root + ("lazy", key)]), (r, root, key)
    check_env_specs(make([3], ROWS, LOST_ROWS))


def test_partial_reset_keeps_the_other_rows():
    def make():
        return delayed_env(
            LazyRetiming(2, on_missing="hold"), TraceDelay(ROWS, o_max=3, lost=LOST_ROWS), 100, batch_size=[3]
        )

    def policy(td):
        return td.set("action", torch.tanh(0.3 * td.get("observation")))

    env, twin = make(), make()
    td = env.reset()
    _out, td = step_manually(env, td, 5, policy, stack_dim=1)
    td.set("_reset", torch.tensor([[True], [False], [False]]))
    td = env.reset(td)
    rest, _ = step_manually(env, td, 6, policy, stack_dim=1)
    full, _ = step_manually(twin, twin.reset(), 11, policy, stack_dim=1)
    for key in KEYS:  # rows 1 and 2 continue as if nothing happened; row 0 restarts
        assert torch.equal(rest[1:]["next", "lazy", key], full[1:, 5:]["next", "lazy", key]), key
        assert torch.equal(rest[0]["next", "lazy", key], full[0, :6]["next", "lazy", key]), key


def _continue(env, td, steps=8):
    torch.manual_seed(3)
    return step_manually(env, td, steps, lambda t: t.set("action", torch.tanh(0.3 * t.get("observation"))))[0]


@pytest.mark.parametrize("how", ["pickle", "clone", "state_dict"])
def test_state_survives_pickle_clone_and_state_dict(how):
    def make():
        return delayed_env(
            LazyRetiming(2, on_missing="predict", forward_model=ShiftModel()),
            TraceDelay(ROWS, o_max=3, lost=LOST_ROWS),
            100,
            batch_size=[3],
        )

    env = make()
    _, td = step_manually(env, env.reset(), 5, lambda t: t.set("action", torch.tanh(0.3 * t.get("observation"))))
    if how == "pickle":
        copy = pickle.loads(pickle.dumps(env))
    elif how == "clone":
        copy = TransformedEnv(StepCountingEnv(max_steps=100, batch_size=[3]), env.transform.clone())
        copy.base_env.count = env.base_env.count.clone()
    else:
        copy = make()
        copy.reset()
        copy.transform.load_state_dict(env.transform.state_dict())
        copy.base_env.count = env.base_env.count.clone()
    a, b = _continue(env, td), _continue(copy, td)
    assert a["next", "lazy", "missing"].any()
    for key in KEYS:
        assert torch.equal(a["next", "lazy", key], b["next", "lazy", key]), key


# -- replay storage -----------------------------------------------------------------------------------
def test_history_storage_stores_a_substituted_stream_as_it_is():
    from torchrl.data import TensorDictReplayBuffer

    from lazy_torchrl.data import HistoryStorage

    env = delayed_env(LazyRetiming(2, on_missing="hold"), TraceDelay(ROWS[0], o_max=3, lost=LOST_ROWS[0]), 9)
    td = env.rollout(30, StepPolicy(1), break_when_any_done=False)
    keys = [
        "observation",
        "action",
        ("lazy", "augmented"),
        ("lazy", "missing"),
        ("next", "lazy", "augmented"),
        ("next", "observation"),
    ]
    ours = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, keys, 100), batch_size=8)
    assert ours.storage.streams == ()  # the lazy stream is not a fixed shift of the history: stored
    keep = td["lazy", "valid"].squeeze(-1)
    assert ours.storage.extend_frames(td, keep) == int(keep.sum())
    plain = td[keep].select(*keys)
    got = ours.storage[: len(ours)]
    for key in keys:
        assert torch.equal(got[key], plain[key]), key
    assert got["lazy", "missing"].any()


# -- ParallelEnv --------------------------------------------------------------------------------------
def _worker_env(row: int, mode: str):
    model = ShiftModel() if mode == "predict" else None
    return TransformedEnv(
        StepCountingEnv(max_steps=7),
        Compose(
            RandomDelay(TraceDelay(ROWS[row], o_max=3, lost=LOST_ROWS[row])),
            LazyRetiming(2, on_missing=mode, forward_model=model),
        ),
    )


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hold", "predict"])
def test_parallel_env_workers_equal_single_envs(mode):
    def policy(td):
        return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))

    env = ParallelEnv(2, [functools.partial(_worker_env, r, mode) for r in range(2)], mp_start_method="spawn")
    try:
        tdp = env.rollout(20, policy, break_when_any_done=False)
        check_env_specs(env)
    finally:
        env.close()
    for r in range(2):
        tdu = _worker_env(r, mode).rollout(20, policy, break_when_any_done=False)
        for key in KEYS:
            assert torch.equal(tdp[r]["next", "lazy", key], tdu["next", "lazy", key]), (r, key)
        assert tdu["next", "lazy", "missing"].any()
    assert LOST == -1
