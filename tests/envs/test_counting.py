"""``StepCountingEnv``: the deterministic counter the delay tests are built on.

Its observation is the step index ``n`` within the episode (as float, repeated ``obs_dim`` times),
the reward of step ``n`` is ``n + 1`` (so the state ``s_{n+1}`` comes with reward ``n + 1``), and the
episode ends after ``max_steps`` steps with ``terminated`` (or ``truncated`` if asked). Batched
counters are independent and honour partial resets.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from lazy_torchrl.envs import StepCountingEnv


def test_observation_reward_and_termination():
    env = StepCountingEnv(max_steps=4)
    td = env.rollout(10)  # stops at the end of the episode
    assert td.batch_size == (4,)
    assert td["observation"].squeeze(-1).tolist() == [0.0, 1.0, 2.0, 3.0]
    assert td["next", "observation"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert td["next", "reward"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 4.0]
    assert td["next", "terminated"].squeeze(-1).tolist() == [False, False, False, True]
    assert td["next", "done"].squeeze(-1).tolist() == [False, False, False, True]
    assert not td["next", "truncated"].any()
    assert td["observation"].dtype == torch.float32


def test_auto_reset_restarts_the_count():
    env = StepCountingEnv(max_steps=3)
    td = env.rollout(8, break_when_any_done=False)
    assert td["observation"].squeeze(-1).tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert td["next", "reward"].squeeze(-1).tolist() == [1, 2, 3, 1, 2, 3, 1, 2]
    assert td["next", "terminated"].squeeze(-1).tolist() == [False, False, True] * 2 + [False, False]


def test_truncate_option():
    env = StepCountingEnv(max_steps=2, truncate=True)
    td = env.rollout(2)
    assert td["next", "truncated"].squeeze(-1).tolist() == [False, True]
    assert td["next", "done"].squeeze(-1).tolist() == [False, True]
    assert not td["next", "terminated"].any()


def test_obs_dim_and_action_dim():
    env = StepCountingEnv(max_steps=5, obs_dim=3, action_dim=2)
    assert env.action_spec.shape == (2,)
    td = env.rollout(3)
    assert td["next", "observation"].tolist() == [[1.0] * 3, [2.0] * 3, [3.0] * 3]
    assert td["action"].shape == (3, 2)


def test_action_is_ignored():
    a = StepCountingEnv(max_steps=5).rollout(4)
    b = StepCountingEnv(max_steps=5).rollout(4, lambda td: td.set("action", torch.ones(1)))
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])


def test_batched_and_partial_reset():
    env = StepCountingEnv(max_steps=10, batch_size=[3])
    td = env.reset()
    assert td["observation"].shape == (3, 1)
    for _ in range(2):
        td = env.rand_step(td)
        td = td["next"].clone()
    assert td["observation"].squeeze(-1).tolist() == [2.0, 2.0, 2.0]
    # TorchRL keeps the input's values on the rows not reset: pass the current tensordict
    out = env.reset(td.set("_reset", torch.tensor([[True], [False], [True]])))
    assert out["observation"].squeeze(-1).tolist() == [0.0, 2.0, 0.0]
    td = env.rand_step(out.set("action", env.action_spec.rand()))
    assert td["next", "observation"].squeeze(-1).tolist() == [1.0, 3.0, 1.0]
    assert td["next", "reward"].squeeze(-1).tolist() == [1.0, 3.0, 1.0]


def test_batched_rollout_shape():
    env = StepCountingEnv(max_steps=2, batch_size=[4])
    td = env.rollout(5, break_when_any_done=False)
    assert td.batch_size == (4, 5)
    assert td["observation"][..., 0].tolist() == [[0, 1, 0, 1, 0]] * 4


@pytest.mark.parametrize("kwargs", [dict(), dict(batch_size=[2]), dict(obs_dim=2, action_dim=3, truncate=True)])
def test_check_env_specs(kwargs):
    check_env_specs(StepCountingEnv(max_steps=5, **kwargs))


@pytest.mark.parametrize("name", ["max_steps", "obs_dim", "action_dim"])
@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_bad_arguments(name, value):
    with pytest.raises(ValueError, match=name):
        StepCountingEnv(**{name: value})
