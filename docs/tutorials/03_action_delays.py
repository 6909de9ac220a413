"""
Action delays: RandomActionDelay and LazyActuation
==================================================

The paper delays observations only; on a real network the commands travel too. The agent *sends*
``a_t`` at step ``t``, the action *arrives* at the actuator at ``t + d_t``, and the env *applies*
``u_t``. Two actuators: :class:`~lazy_torchrl.transforms.RandomActionDelay` applies the newest-sent
action that has arrived, and :class:`~lazy_torchrl.transforms.LazyActuation` applies every action
exactly ``a_max`` steps after it was sent, which turns random action delays into a constant one, as
the lazy agent does for observations. The derivations are in :doc:`/action_delays`.
"""

# %%
# Seeing the applied actions
# --------------------------
#
# :class:`~lazy_torchrl.envs.StepCountingEnv` with ``echo_action=True`` shows the action it applied
# at the step that produced each observation (``"last_action"``). The policy sends ``t + 1`` as its
# action at step ``t``, so every number below says which step's action reached the env, and 0 is a
# no-op.
import torch
from torchrl.envs import Compose, GymEnv, TransformedEnv

from lazy_torchrl import LazyActuation, LazyRetiming, RandomActionDelay, RandomDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv

torch.manual_seed(0)


def send_step_index(td):
    """The action sent at step t is t + 1 (the env's observation is its step index)."""
    return td.set("action", td["observation"] + 1)


base = StepCountingEnv(max_steps=100, echo_action=True)
env = TransformedEnv(base, RandomActionDelay(UniformDelay(3)))
td = env.rollout(12, send_step_index)
print("sent:   ", td["action"].squeeze(-1).int().tolist())
print("applied:", td["next", "last_action"].squeeze(-1).int().tolist())

# %%
# ``RandomActionDelay`` holds the newest action that has arrived: the applied action lags by a
# varying number of steps, sometimes repeats (nothing newer arrived) and skips actions (an older
# action arriving after a newer one is discarded). Before the first arrival it applies zeros.
#
# The lazy actuator
# -----------------
#
# ``LazyActuation(UniformDelay(3))`` draws the same kind of delays and buffers the actions that
# arrive early: at every step ``t >= 3`` it applies ``u_t = a_{t-3}``, whatever the delays were.
# It writes the applied action under ``("actuator", "action")`` and the actions sent and not applied
# yet under ``("actuator", "pending")``, oldest first.
env = TransformedEnv(StepCountingEnv(max_steps=100, echo_action=True), LazyActuation(UniformDelay(3)))
td = env.rollout(12, send_step_index)
print("sent:   ", td["action"].squeeze(-1).int().tolist())
print("applied:", td["next", "last_action"].squeeze(-1).int().tolist())
print("u_t:    ", td["actuator", "action"].squeeze(-1).int().tolist())
print("pending at t = 8:", td["actuator", "pending"][8].squeeze(-1).int().tolist())

# %%
# Both directions delayed
# -----------------------
#
# On ``HalfCheetah-v5`` (17 state and 6 action dimensions, no early termination), with random
# observation delays up to ``o = 5`` (``RandomDelay`` + ``LazyRetiming``) and random action
# delays up to ``A = 3`` (``LazyActuation``), the env is a constant total delay ``D = o + A = 8``. The
# agent's re-timer appends the pending actions (``pending_key``), which gives it the augmented state
# of the total delay, ``x_t = [s_{t-5}, a_{t-8}, …, a_{t-1}]``; a second re-timer,
# ``LazyRetiming(8, out_prefix="total")``, writes the stream BPQL learns from: the lazy state of the
# constant delay 8 over the *applied* actions. A re-timer after ``LazyActuation`` in the same
# ``Compose`` records the applied action (the inverse transforms run before the forward ones).
env = TransformedEnv(
    GymEnv("HalfCheetah-v5"),
    Compose(
        LazyActuation(UniformDelay(3)),  # actions: random delays <= 3, applied at 3
        RandomDelay(UniformDelay(5)),  # states: random delays <= 5
        LazyRetiming(pending_key=("actuator", "pending"), del_keys=False),  # the agent: x_t
        LazyRetiming(8, out_prefix="total"),  # what BPQL learns from: the total delay 5 + 3
    ),
)
env.set_seed(0)
td = env.rollout(20, break_when_any_done=False)  # random actions
print(td["lazy", "augmented"].shape)  # [20, 65]: s_{t-5} (17) + a_{t-8}, ..., a_{t-1} (8 x 6)
print(td["total", "augmented"].shape)  # [20, 65]: s_{t-8} (17) + u_{t-8}, ..., u_{t-1} (8 x 6)
print(td["lazy", "valid"].squeeze(-1).int().tolist())  # from t = 5: the agent acts
print(td["total", "valid"].squeeze(-1).int().tolist())  # from t = 8: the learner stores

# %%
# The agent at step ``t`` and the learner at step ``t + 3`` read the same vector: the policy is
# queried on ``x_t``, and the learner sees it ``A = 3`` steps later, when the action is applied, so it
# learns on exactly the inputs it acts on.
t = 10
print(torch.equal(td["lazy", "augmented"][t], td["total", "augmented"][t + 3]))

# %%
# The package's env factory builds this pipeline from plain keyword values:
# ``make_env(..., action_delay={"kind": "uniform", "a_max": 3})``
# (:func:`~lazy_torchrl.envs.make_env`), and ``python recipes/lazy_bpql.py action_delay.kind=uniform
# action_delay.a_max=3`` trains lazy-BPQL on it.
