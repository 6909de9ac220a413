"""DC/AC under action delays (rlrd's setting): the total delay ``age + β`` of each state.

* on a counting env with a ``RandomActionDelay(age_key=...)`` below ``RandomDelay`` and the newest
  (ordered) re-timer, whose packets also carry the applied action that produced each state:
  :func:`multistep_length` of ``age + β`` equals, for every window, the number of rewards that no
  window action produced (read off that applied action), while the age alone stops early;
* :func:`resample_trajectory` with the action age column replaces exactly the window's actions in
  the kept ``age + β`` slots and keeps the state and both delay columns;
* ``DCACLoss(action_age=...)``: its in-keys, the ``L`` it reports, its errors;
  ``AgeOneHot(columns=2)`` and ``make_dcac_modules(action_age=True)``; ``make_dcac_agent`` on the
  stream finds the action age; the plain stream keeps the loss without it.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import NewestRetiming, OrderedRetiming, RandomActionDelay, RandomDelay, TraceDelay
from lazy_torchrl.agents import make_dcac_agent
from lazy_torchrl.envs import StepCountingEnv
from lazy_torchrl.modules import AgeOneHot, make_dcac_modules
from lazy_torchrl.objectives import DCACLoss, multistep_length, resample_trajectory

AGE = ("actuator", "age")
OBS_TRACE, ACT_TRACE = (2, 1, 2, 3, 1, 0, 3), (1, 2, 1, 1, 2, 2)  # bounds 3 and 2: 5 slots
SLOTS = 5


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No target network updater")
        yield


def stream(kind="newest", steps=40, obs_trace=OBS_TRACE, act_trace=ACT_TRACE):
    """A rollout of ``StepCountingEnv(echo_action=True)`` under both delays, seen by a re-timer on
    ``o_max + a_max`` slots that records the sent actions ``a_t = (t + 1) / 100``. The packets carry the
    state, the applied action that produced it (``last_action``) and its action age."""
    inner = TransformedEnv(StepCountingEnv(echo_action=True), RandomActionDelay(TraceDelay(act_trace), age_key=AGE))
    retimer = {"newest": NewestRetiming, "ordered": OrderedRetiming}[kind]
    outer = Compose(
        RandomDelay(TraceDelay(obs_trace), in_keys=["observation", "last_action", AGE]),
        retimer(max(obs_trace) + max(act_trace), with_reward=True, action_age_key=AGE),
    )
    env = TransformedEnv(inner, outer, auto_unwrap=False)
    return env.rollout(steps, lambda td: td.set("action", (td["observation"][..., :1] + 1) / 100))


def windows(td, k, prefix):
    """Every window of ``k`` frames from a valid frame: start, x_0, next x, next age, next β, the send
    step of the action that produced each next state (-1: the episode's no-op)."""
    valid = td[prefix, "valid"].squeeze(-1)
    nxt = td["next", prefix]
    out = []
    for t0 in range(td.shape[0] - k + 1):
        if valid[t0]:
            sent_at = (nxt["last_action"][t0 : t0 + k, 0] * 100).round().long() - 1
            out.append(
                (
                    t0,
                    td[prefix, "augmented"][t0],
                    nxt["augmented"][t0 : t0 + k],
                    nxt["age"][t0 : t0 + k].squeeze(-1),
                    nxt[AGE][t0 : t0 + k].squeeze(-1),
                    sent_at,
                )
            )
    return out


@pytest.mark.parametrize("kind", ["newest", "ordered"])
def test_the_total_delay_gives_the_rewards_no_resampled_action_produced(kind):
    td = stream(kind)
    found, short = set(), 0
    for t0, _, _, age, beta, sent_at in windows(td, SLOTS, kind):
        # x_j is free of the resampled actions a_{t0}, a_{t0+1}, ... iff the action that produced it was sent before t0
        want = next((j for j in range(1, SLOTS + 1) if sent_at[j - 1] >= t0), SLOTS + 1) - 1
        length = int(multistep_length((age + beta).unsqueeze(0))[0])
        assert length == want, (t0, age.tolist(), beta.tolist(), sent_at.tolist())
        # the total delay is the index of that action in x_j's buffer: j - 1 - (sent_at - t0)
        assert (age + beta).tolist() == [j - 1 - int(s) + t0 for j, s in zip(range(1, SLOTS + 1), sent_at)]
        short += int(multistep_length(age.unsqueeze(0))[0]) < length
        found.add(length)
    assert len(found) > 1 or kind == "ordered"
    assert short > 0  # the age alone stops early: it takes states no window action produced for ones one did


def test_multistep_length_of_total_delays_hand_computed():
    age = torch.tensor([[3, 3, 3, 3, 3], [0, 1, 2, 1, 2], [0, 0, 1, 2, 3], [2, 2, 2, 2, 2]])
    beta = torch.tensor([[2, 2, 2, 2, 2], [1, 1, 1, 2, 1], [1, 2, 1, 1, 1], [1, 1, 1, 1, 2]])
    # totals: [5 5 5 5 5] -> none below j: 5; [1 2 3 3 3] -> j = 4: 3; [1 2 2 3 4] -> j = 3: 2; [3 3 3 3 4] -> j = 4: 3
    assert multistep_length(age + beta).tolist() == [5, 3, 2, 3]
    assert multistep_length(age).tolist() == [3, 0, 0, 2]  # the age alone (read as if there were no action delay)
    term = torch.zeros_like(age, dtype=torch.bool)
    term[0, 1] = True
    assert multistep_length(age + beta, term).tolist() == [2, 3, 2, 3]


def test_resample_replaces_the_window_actions_in_the_kept_slots():
    td = stream("newest")
    calls = []

    def actor(x):  # the i-th call returns 0.5 + 0.01 (i + 1) in every row
        calls.append(x.clone())
        return torch.full((x.shape[0], 1), 0.5 + 0.01 * len(calls)), torch.zeros(x.shape[0])

    checked = 0
    for t0, x0, x_next, age, beta, _ in windows(td, SLOTS, "newest"):
        calls.clear()
        total = age + beta
        states, _, _ = resample_trajectory(
            actor, x0[None], x_next[None], total[None], num_slots=SLOTS, action_dim=1, delay_columns=2
        )
        state = x0.shape[-1] - SLOTS - 2  # [s (counter, last_action), 5 slots, age, β]
        for j in range(1, SLOTS + 1):
            rebuilt, stored = states[0, j], x_next[j - 1]
            assert torch.equal(rebuilt[:state], stored[:state]) and torch.equal(rebuilt[-2:], stored[-2:])
            assert rebuilt[-2:].tolist() == [float(age[j - 1]), float(beta[j - 1])]
            for s in range(SLOTS):
                step = t0 + j - SLOTS + s  # slot s of x_j holds a_step (newest last) if within its total delay
                value = rebuilt[state + s].item()
                if s < SLOTS - total[j - 1]:
                    assert value == 0.0  # not kept: zero, untouched
                elif step >= t0:
                    assert value == pytest.approx(0.5 + 0.01 * (step - t0 + 1))  # resampled
                    checked += 1
                else:
                    assert value == pytest.approx((step + 1) / 100)  # a real action from before the window
    assert checked > 0


def test_the_loss_reads_the_action_age_and_uses_the_total_delay():
    td = stream("newest", steps=60)
    frames = [w[0] for w in windows(td, SLOTS, "newest")]
    batch = torch.stack([td[t0 : t0 + SLOTS] for t0 in frames])  # [B, K] windows
    aug_dim = td["newest", "augmented"].shape[-1]
    torch.manual_seed(0)
    actor, value = make_dcac_modules(
        aug_dim, 1, SLOTS, hidden=(8,), augmented_key=("newest", "augmented"), action_age=True
    )
    loss = DCACLoss(actor, value, num_slots=SLOTS)
    keys = {k: ("newest", k) for k in ("augmented", "age", "reward", "fresh")}
    loss.set_keys(**keys, action_age=("newest", *AGE))
    assert ("next", "newest", "actuator", "age") in loss.in_keys
    out = loss(batch)
    total = batch["next", "newest", "age"] + batch["next", "newest", "actuator", "age"]
    length = multistep_length(total, batch["next", "terminated"])
    assert out["multistep_len"].item() == pytest.approx(length.float().mean().item())
    assert all(torch.isfinite(out[k]) for k in ("loss_actor", "loss_value"))
    with pytest.raises(KeyError, match="action age"):
        loss(batch.exclude(("next", "newest", "actuator", "age")))
    loss.set_keys(action_age=None)  # back to the default: no action delay
    assert not any("actuator" in k for k in loss.in_keys)


def test_age_one_hot_of_two_columns_and_the_modules():
    enc = AgeOneHot(2, columns=2)
    x = torch.tensor([[0.5, 1.0, 0.0], [0.25, 9.0, 2.0]])  # [s, age, β]; larger ages clamped
    assert enc(x).tolist() == [[0.5, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0], [0.25, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]]
    assert torch.equal(AgeOneHot(2, columns=1)(x), AgeOneHot(2)(x)) and repr(AgeOneHot(2)) == "AgeOneHot(max_age=2)"
    D = 3 + SLOTS + 2
    _actor, value = make_dcac_modules(D, 1, SLOTS, hidden=(8,), action_age=True)
    assert value.module[0].columns == 2 and value.module[1][0].in_features == 3 + SLOTS + 2 * (SLOTS + 1)
    _, raw = make_dcac_modules(D, 1, SLOTS, hidden=(8,), action_age=True, age_one_hot=False)
    assert raw.module[0][0].in_features == D
    with pytest.raises(ValueError, match="columns"):
        AgeOneHot(2, columns=3)
    with pytest.raises(TypeError, match="action_age"):
        make_dcac_modules(D, 1, SLOTS, action_age=1)
    with pytest.raises(ValueError, match=r"aug_dim must be an integer >= num_slots \* \|A\| \+ 3"):
        make_dcac_modules(SLOTS + 2, 1, SLOTS, action_age=True)
    with pytest.raises(ValueError, match="delay_columns"):
        resample_trajectory(
            lambda x: x, torch.zeros(1, D), torch.zeros(1, 2, D), torch.zeros(1, 2, dtype=torch.long),
            num_slots=SLOTS, action_dim=1, delay_columns=0,
        )  # fmt: skip


def test_make_dcac_agent_finds_the_action_age():
    inner = TransformedEnv(StepCountingEnv(), RandomActionDelay(TraceDelay(list(ACT_TRACE)), age_key=AGE))
    outer = Compose(
        RandomDelay(TraceDelay(list(OBS_TRACE)), in_keys=["observation", AGE]),
        NewestRetiming(SLOTS, with_reward=True, action_age_key=AGE),
    )
    env = TransformedEnv(inner, outer, auto_unwrap=False)
    agent = make_dcac_agent(env, retiming="newest", hidden=(8,))
    assert agent.slice_len == SLOTS and agent.loss.tensor_keys.action_age == ("newest", "actuator", "age")
    assert agent.loss.num_slots == SLOTS and agent.policy.module[0].module[0].columns == 2
    td = env.rollout(30, agent.policy)  # the policy acts on [s, 5 slots, age, β]
    assert td["action"].shape == (30, 1)
    # without an action delay the agent is unchanged: one delay column, no action-age key
    plain = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(TraceDelay(list(OBS_TRACE))), NewestRetiming(with_reward=True))
    )
    agent = make_dcac_agent(plain, retiming="newest", hidden=(8,))
    assert agent.loss.tensor_keys.action_age is None and agent.loss.num_slots == 3


def test_windows_batch_through_the_updater():
    from lazy_torchrl.objectives import DCACUpdater

    td = stream("ordered", steps=50)
    frames = [w[0] for w in windows(td, SLOTS, "ordered")]
    batch = torch.stack([td[t0 : t0 + SLOTS] for t0 in frames])
    aug_dim = td["ordered", "augmented"].shape[-1]
    torch.manual_seed(0)
    loss = DCACLoss(*make_dcac_modules(aug_dim, 1, SLOTS, hidden=(8,), action_age=True), num_slots=SLOTS)
    loss.set_keys(action_age=("ordered", *AGE))
    before = [p.clone() for p in loss.parameters()]
    out = DCACUpdater(loss).step(batch)
    assert isinstance(out, TensorDict) and torch.isfinite(out["loss_value"])
    assert any(not torch.equal(a, b) for a, b in zip(before, loss.parameters()))
