"""rlrd's delayed ``done`` on a counting env (observation = step index): after the env terminates its
terminal state is sent again at every step, reward 0, until the re-timed stream shows it; the episode
ends then. Without it the episode ends at the env's termination."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import ConstantDelay, NewestRetiming, OrderedRetiming, RandomDelay, TraceDelay
from lazy_torchrl.envs import StepCountingEnv, make_env
from lazy_torchrl.transforms import DelayedDone, HoldTerminal

MAX_STEPS = 4  # the env terminates at its 4th step (s_4 is terminal)


def _env(delay, retimer=NewestRetiming, delayed=True, prefix="newest"):
    transforms = [RandomDelay(delay), retimer(with_reward=True)]
    if delayed:
        transforms = [HoldTerminal(), *transforms, DelayedDone(prefix)]
    return TransformedEnv(StepCountingEnv(max_steps=MAX_STEPS), Compose(*transforms))


@pytest.mark.parametrize("d", [0, 1, 3])
def test_a_constant_delay_ends_the_episode_d_steps_after_the_env(d):
    td = _env(ConstantDelay(d)).rollout(20)
    steps = td.shape[0]
    assert steps == MAX_STEPS + d
    used = td["next", "newest", "observation"].squeeze(-1).tolist()
    assert used[-1] == MAX_STEPS and MAX_STEPS not in used[:-1]  # it ends where the stream shows s_4
    assert td["next", "done"].squeeze(-1).tolist() == [False] * (steps - 1) + [True]
    assert td["next", "terminated"].squeeze(-1).tolist() == [False] * (steps - 1) + [True]
    # the env's own states after its termination: s_4 again, reward 0
    assert td["next", "observation"].squeeze(-1).tolist()[MAX_STEPS - 1 :] == [MAX_STEPS] * (d + 1)
    assert td["next", "reward"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 4.0] + [0.0] * d
    # the stream's rewards still add up to the episode's return
    assert td["next", "newest", "reward"].sum().item() == pytest.approx(sum(range(1, MAX_STEPS + 1)))


def test_without_it_the_episode_ends_at_the_env_termination():
    td = _env(ConstantDelay(3), delayed=False).rollout(20)
    assert td.shape[0] == MAX_STEPS
    assert td["next", "newest", "observation"][-1].item() == MAX_STEPS - 3  # the terminal state never used


def test_random_delays_end_where_the_stream_first_shows_the_terminal_state():
    # s_0..s_4 delays 2, 1, 2, 3, 3, then the resent copies of s_4 delays 3, 1 -> the first copy arrives at 6
    td = _env(TraceDelay([2, 1, 2, 3, 3, 3, 1, 0, 0])).rollout(20)
    used = td["next", "newest", "observation"].squeeze(-1).tolist()
    assert used.index(MAX_STEPS) == len(used) - 1
    assert td["next", "done"].squeeze(-1).sum().item() == 1


def test_the_ordered_stream_ends_at_its_terminal_state_too():
    td = _env(ConstantDelay(2), OrderedRetiming, prefix="ordered").rollout(20)
    assert td.shape[0] == MAX_STEPS + 2 and td["next", "ordered", "observation"][-1].item() == MAX_STEPS


def test_the_hold_is_cleared_at_reset():
    env = _env(ConstantDelay(1))
    first = env.rollout(20)
    second = env.rollout(20)
    assert first.shape == second.shape == torch.Size([MAX_STEPS + 1])
    assert second["next", "observation"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 4.0, 4.0]


def test_batched_rows_hold_and_end_on_their_own():
    env = TransformedEnv(
        StepCountingEnv(max_steps=MAX_STEPS, batch_size=(2,)),
        Compose(HoldTerminal(), RandomDelay(ConstantDelay(2)), NewestRetiming(with_reward=True), DelayedDone("newest")),
    )
    td = env.rollout(20, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done[:, MAX_STEPS + 1].all() and not done[:, : MAX_STEPS + 1].any()


def test_make_env_builds_it_and_checks_what_it_needs():
    env = make_env(
        "InvertedPendulum-v5",
        delay={"kind": "uniform", "o_max": 3},
        retiming="newest",
        with_reward=True,
        delayed_done=True,
    )
    names = [type(t).__name__ for t in env.transform]
    assert (
        names.index("HoldTerminal")
        < names.index("RandomDelay")
        < names.index("NewestRetiming")
        < names.index("DelayedDone")
    )
    with pytest.raises(ValueError, match="delayed_done needs"):
        make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, retiming="newest", delayed_done=True)
    with pytest.raises(ValueError, match="delayed_done needs"):
        make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 3}, with_reward=True, delayed_done=True)
    env = TransformedEnv(
        StepCountingEnv(), Compose(RandomDelay(ConstantDelay(1)), NewestRetiming(), DelayedDone("newest"))
    )
    with pytest.raises(ValueError, match=r"\('newest', 'terminated'\)"):
        _ = env.observation_spec


def test_rlrd_action_delay_applies_actions_one_or_two_steps_late():
    env = make_env(
        "InvertedPendulum-v5",
        delay={"kind": "uniform", "o_max": 3},
        retiming="newest",
        with_reward=True,
        sent_action_delay={"kind": "uniform", "a_min": 1, "a_max": 2},
    )
    names = [type(t).__name__ for t in (*env.base_env.transform, *env.transform)]
    assert "RandomActionDelay" in names and "LazyActuation" not in names
    # the augmented state: |S| = 4, (o_max + a_max) = 5 action slots of |A| = 1, the age and the action age
    assert env.observation_spec["newest", "augmented"].shape == torch.Size([4 + 5 + 2])
    with pytest.raises(ValueError, match="sent_action_delay needs"):
        make_env(
            "InvertedPendulum-v5",
            delay={"kind": "uniform", "o_max": 3},
            sent_action_delay={"kind": "uniform", "a_max": 2},
        )


def test_the_stream_records_the_actions_sent_not_those_applied():
    """Under a constant observation delay the last `age` action slots are those of the same stream without
    the action delay (told the same 5 slots): the actions the agent sent; the states differ (applied later).
    The delayed stream keeps `age + β` slots: the sent actions after the one that produced its state."""

    def rollout(action_delay, agent_o_max):
        env = make_env(
            "InvertedPendulum-v5",
            delay={"kind": "constant", "o_max": 3, "agent_o_max": agent_o_max},
            retiming="newest",
            with_reward=True,
            sent_action_delay=action_delay,
        )
        env.set_seed(0)
        torch.manual_seed(0)
        return env.rollout(6, lambda td: td.set("action", (td["step_count"].float() + 1) / 10))

    delayed = rollout({"kind": "constant", "a_max": 2}, None)
    plain = rollout(None, 5)
    assert torch.equal(delayed["action"], plain["action"])
    age = plain["next", "newest", "age"].squeeze(-1)
    keep = torch.arange(5) >= 5 - age.unsqueeze(-1)  # the last `age` of the 5 slots
    aug, plain_aug = delayed["next", "newest", "augmented"], plain["next", "newest", "augmented"]
    assert torch.equal(aug[:, 4:9] * keep, plain_aug[:, 4:9])
    # and the last age + β slots are the actions sent at frames t - 4 ... t (zeros before the first)
    total = age + delayed["next", "newest", "actuator", "age"].squeeze(-1)
    sent = torch.cat([torch.zeros(4), delayed["action"].squeeze(-1)])
    want = torch.stack([sent[t : t + 5] for t in range(6)]) * (torch.arange(5) >= 5 - total.unsqueeze(-1))
    assert torch.equal(aug[:, 4:9], want) and (total > age).any()
    assert not torch.equal(delayed["next", "observation"], plain["next", "observation"])
