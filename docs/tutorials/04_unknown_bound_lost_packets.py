"""
An unknown bound and lost packets
=================================

The lazy agent needs the maximum delay ``o_max``: the paper's stated limitation. On a real network
the bound is not known beforehand and some packets never arrive. :class:`~lazy_torchrl.transforms.LazyRetiming`
handles both: ``on_missing="hold"`` (or ``"predict"``) substitutes a state that is not there when it
is due, and ``o_max="auto"`` estimates the bound from the delays it sees.
:class:`~lazy_torchrl.delays.LossyDelay` loses packets on purpose, for tests and benchmarks. The
details are in :doc:`/unknown_bound`.
"""

# %%
# A lost packet is an error by default
# ------------------------------------
#
# :class:`~lazy_torchrl.envs.StepCountingEnv`'s observation is its step index, so the used state
# says which state the agent got. A :class:`~lazy_torchrl.delays.TraceDelay` replays given delays;
# ``lost`` marks packets that never arrive (here ``s_2``). At step 4 the lazy agent (``o_max = 2``)
# needs ``s_2``: by default that is a ``RuntimeError``, never a silent zero.
import torch
from torchrl.envs import Compose, GymEnv, TransformedEnv

from lazy_torchrl import LazyRetiming, LossyDelay, RandomDelay, TraceDelay, TruncatedGeometricDelay
from lazy_torchrl.envs import StepCountingEnv

trace = TraceDelay([1, 0, 0, 2, 1], lost=[False, False, True, False, False])
env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(trace), LazyRetiming()))
try:
    env.rollout(6)
except RuntimeError as err:
    print("RuntimeError:", str(err).splitlines()[0])

# %%
# Holding the last state
# ----------------------
#
# ``on_missing="hold"`` uses the state of the step before again and flags it in
# ``("lazy", "missing")``: ``s_1`` is used twice, at steps 3 and 4. ``"predict"`` would instead roll
# a forward model one step from it (e.g. :class:`~lazy_torchrl.modules.ForwardModel`).
env = TransformedEnv(StepCountingEnv(), Compose(RandomDelay(trace), LazyRetiming(on_missing="hold")))
td = env.rollout(8)
print("used:   ", td["lazy", "observation"].squeeze(-1).int().tolist())
print("missing:", td["lazy", "missing"].squeeze(-1).tolist())

# %%
# An estimated bound
# ------------------
#
# A network whose delays are mostly short, with a long tail: a truncated geometric delay up to 30
# steps (99% of the delays at most 10), and 1% of the packets lost. With the bound known, the lazy
# agent would wait 30 steps for every state. ``LazyRetiming("auto", o_cap=30, warmup=500)`` counts
# the delays of the first 500 steps, then freezes its bound at the 0.99-quantile of the delays seen
# plus a margin of 1 (a Kaplan–Meier estimate: packets not arrived yet are censored, not dropped).
# Until then it uses ``o_cap``. The states later than the bound, and the lost ones, are held.
torch.manual_seed(0)
delay = LossyDelay(TruncatedGeometricDelay(30, p=0.34), p_loss=0.01)
lazy = LazyRetiming("auto", o_cap=30, warmup=500, on_missing="hold")
env = TransformedEnv(GymEnv("HalfCheetah-v5"), Compose(RandomDelay(delay), lazy))
env.set_seed(0)
print("before the warm-up:", lazy.estimate, lazy.bounds.tolist())
env.rollout(500, break_when_any_done=False)  # the warm-up: random actions
print("estimate:", lazy.estimate, "; the current episode's bound:", lazy.bounds.tolist())

# %%
# Each episode keeps the bound in force when it starts (so every episode is a constant-delay MDP and
# Proposition 5.1 holds within it): the episode of the warm-up still uses 30; the next one, after a
# reset, uses the estimate. Its states become usable from step ``ô`` on (later if its first states
# are missing: there is nothing to hold yet). The augmented vector keeps its size,
# ``|S| + o_cap·|A|``: the specs are fixed before any delay is seen, and the first ``o_cap − ô``
# action slots are zeros.
td = env.rollout(500, break_when_any_done=False)
print("bound now:", lazy.bounds.tolist())
print("valid from step", int(td["lazy", "valid"].squeeze(-1).int().argmax()))
print("augmented:", td["lazy", "augmented"].shape)  # [500, 17 + 30 x 6]
print(f"missing: {td['lazy', 'missing'].float().mean():.1%} of the steps (lost, or later than the bound)")

# %%
# The recipes estimate the bound once, in a calibration rollout, and give every env the result
# (``LazyRetiming("auto", o_cap=..., estimate=ô)`` starts frozen), so that the collection workers
# and the evaluation env use the same bound: ``python recipes/lazy_bpql.py delay.agent_o_max=auto``
# (:func:`~lazy_torchrl.envs.calibrate_bound`).
