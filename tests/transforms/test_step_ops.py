"""The per-step cost of ``RandomDelay(inbox=False)`` + a re-timer on a small batch, and what it skips.

On one env a step is a few dozen tiny torch ops, each costing about the same whatever the batch, so
their count is the step's cost (``python benchmarks/throughput.py --section goals`` times it):

* the aten ops one step of each transform dispatches stay within a budget (index arithmetic done
  once per step, no copy of a packet nobody reads), with no read of a device value;
* without the inbox, ``RandomDelay`` hands the re-timers the newest packet itself (its rings have no
  slot) and leaves out the reward and terminated flag when none of its re-timers takes them; a
  re-timer with ``with_reward=True``, also the second of two on one ``RandomDelay``, still gets them:
  the outputs equal those through the inbox keys.
"""

from __future__ import annotations

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import LazyRetiming, OrderedRetiming, RandomDelay, TraceDelay, UniformDelay
from lazy_torchrl.envs import StepCountingEnv

#: the most aten ops one step may dispatch, per transform (one env, o_max 3, the default LazyRetiming)
BUDGET = {"RandomDelay": 10, "LazyRetiming": 31}


class _Ops(TorchDispatchMode):
    """Records the name of every aten op run inside the context."""

    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops.append(func.overloadpacket.__name__)
        return func(*args, **(kwargs or {}))


def _policy(td):
    return td.set("action", torch.tanh(0.37 * td.get("observation")[..., :1] + 0.1))


def test_one_env_step_stays_within_its_op_budget():
    delay, lazy = RandomDelay(UniformDelay(3), inbox=False), LazyRetiming()
    env = TransformedEnv(StepCountingEnv(max_steps=1000), Compose(delay, lazy))
    td = env.reset()
    for _ in range(6):  # past the warm-up: every output is a used state
        td = env.step(_policy(td))["next"]
    _policy(td)
    nxt = env.base_env._step(td)
    counts = {}
    for name, t in (("RandomDelay", delay), ("LazyRetiming", lazy)):
        with _Ops() as rec:
            nxt = t._step(td, nxt)
        counts[name] = rec.ops
    assert nxt["lazy", "valid"].all()
    for name, ops in counts.items():
        assert 0 < len(ops) <= BUDGET[name], (name, len(ops), ops)
    # the only value read back is RandomDelay's position in its block of delays drawn ahead, a host counter
    assert counts["RandomDelay"].count("_local_scalar_dense") == 1
    assert "_local_scalar_dense" not in counts["LazyRetiming"]
    assert not any(op in ("nonzero", "masked_select", "item") for ops in counts.values() for op in ops)


def test_without_the_inbox_the_packets_carry_rewards_only_for_a_retimer_that_takes_them():
    trace = TraceDelay([2, 1, 2, 3, 1, 0, 3])

    def build(inbox, retimers):
        return TransformedEnv(StepCountingEnv(max_steps=9), Compose(RandomDelay(trace, inbox=inbox), *retimers()))

    def rollout(env):
        torch.manual_seed(0)
        return env.rollout(30, _policy, break_when_any_done=False)

    for retimers, rewards in (
        (lambda: [LazyRetiming()], False),
        (lambda: [LazyRetiming(del_keys=False), OrderedRetiming(with_reward=True)], True),
        (lambda: [LazyRetiming(with_reward=True)], True),
    ):
        a, env = rollout(build(True, retimers)), build(False, retimers)
        b = rollout(env)
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key
        source = env.transform[0]
        assert source.obs_hist.shape[0] == 0  # the re-timers keep the packets
        packets = source.packets()
        assert (packets["rew"] is not None, packets["term"] is not None) == (rewards, rewards)
