"""``make_env(sent_action_delay=...)``: rlrd's actuator, whose states carry their action age.

* the wiring: ``RandomActionDelay(age_key=ACTION_AGE_KEY)`` in the inner env, ``RandomDelay`` of the
  state with its action age, the re-timer's ``action_age_key``; ``check_env_specs``;
* the re-timer's ``(retiming, *ACTION_AGE_KEY)`` is the action age the actuator wrote with the used
  state, its augmented vector ``[s_m, slots, age, β]`` keeps the last ``age + β`` sent actions;
* without ``sent_action_delay`` none of it is built (no action-age key anywhere).
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from lazy_torchrl import RandomActionDelay, RandomDelay
from lazy_torchrl.envs import ACTION_AGE_KEY, make_env

pytest.importorskip("mujoco")

O_MAX, A_MAX = 3, 2


def rlrd_env(retiming="newest", **kwargs):
    return make_env(
        "InvertedPendulum-v5",
        delay={"kind": "uniform", "o_max": O_MAX},
        retiming=retiming,
        with_reward=True,
        sent_action_delay={"kind": "uniform", "a_min": 1, "a_max": A_MAX},
        **kwargs,
    )


@pytest.mark.parametrize("retiming", ["newest", "ordered"])
def test_the_wiring_and_the_specs(retiming):
    env = rlrd_env(retiming)
    actuator = next(t for t in env.base_env.transform if isinstance(t, RandomActionDelay))
    delay = next(t for t in env.transform if isinstance(t, RandomDelay))
    assert actuator.age_key == ACTION_AGE_KEY and delay.in_keys == ["observation", ACTION_AGE_KEY]
    assert env.transform[1].action_age_key == ACTION_AGE_KEY
    check_env_specs(env)
    specs = env.observation_spec
    assert specs[(retiming, *ACTION_AGE_KEY)].dtype == torch.int64
    assert specs[retiming, "augmented"].shape == (4 + (O_MAX + A_MAX) + 2,)  # [s, slots, age, β]


def test_the_used_state_carries_the_action_age_written_with_it():
    env = rlrd_env()
    env.set_seed(3)
    torch.manual_seed(3)

    def policy(td):  # a_t = (t + 1) / 100: every recorded action names its frame
        return td.set("action", (td["step_count"].float() + 1) / 100)

    td = env.rollout(60, policy)  # one episode (the rollout stops at its end)
    valid = td["newest", "valid"].squeeze(-1)
    age = td["newest", "age"].squeeze(-1)
    beta = td[("newest", *ACTION_AGE_KEY)].squeeze(-1)
    root = td[ACTION_AGE_KEY].squeeze(-1)  # the actuator's action age of s_t, at frame t (1 at the reset)
    frames = torch.arange(td.shape[0])
    assert valid.sum() > 10 and root[0] == 1 and set(root.tolist()) <= {1, 2}
    assert torch.equal(beta[valid], root[(frames - age)[valid]])  # s_m is used at frame t = m + age
    total = age + beta
    aug = td["newest", "augmented"]
    slots = O_MAX + A_MAX
    assert torch.equal(aug[:, -2:].long(), torch.stack([age, beta], -1))
    sent = torch.cat([torch.zeros(slots), td["action"].squeeze(-1)])  # sent[k + slots] = a_k
    for t in range(td.shape[0]):  # the last age + β slots: a_{t - age - β} ... a_{t-1}
        want = sent[t : t + slots] * (torch.arange(slots) >= slots - total[t])
        assert torch.equal(aug[t, 4 : 4 + slots], want * valid[t]), t
    assert (total > age)[valid].all()  # a_min = 1: every state is at least one action behind


def test_without_a_sent_action_delay_nothing_of_it_is_built():
    env = make_env(
        "InvertedPendulum-v5", delay={"kind": "uniform", "o_max": O_MAX}, retiming="newest", with_reward=True
    )
    assert not any("actuator" in (k if isinstance(k, tuple) else (k,)) for k in env.observation_spec.keys(True, True))
    assert env.observation_spec["newest", "augmented"].shape == (4 + O_MAX + 1,)
    assert next(t for t in env.transform if isinstance(t, RandomDelay)).in_keys == ["observation"]
