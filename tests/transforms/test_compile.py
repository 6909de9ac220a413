"""The step kernels compile: ``torch.compile(fullgraph=True)``, one graph, no recompiles, equal to eager.

Each transform's step is host glue (reading and writing the tensordict, drawing the delays) around
a kernel of torch ops on its state (``RandomDelay._step_kernel``, ``Retiming._step_kernel``). Here
the kernels of ``RandomDelay`` and a re-timer are replaced by their compiled versions (with
``strict=False``: faults flagged on the device) and stepped 1000 times through partial resets
beside an eager twin: the outputs are equal at every step, dynamo compiles each kernel once
(``error_on_recompile``). How a compiled step's time grows with the ring's length is measured by
``python benchmarks/throughput.py --section ring`` (timings live in the benchmarks, not in tests).
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl import LazyRetiming, NewestRetiming, OrderedRetiming, RandomDelay, UniformDelay, UnorderedRetiming
from lazy_torchrl.envs import BatchedCountingEnv

pytestmark = pytest.mark.slow  # compiling takes tens of seconds on a shared CPU

ROWS = 16
RETIMERS = {
    "lazy": lambda: LazyRetiming(strict=False),
    "ordered": lambda: OrderedRetiming(with_reward=True, strict=False),
    "unordered": lambda: UnorderedRetiming(strict=False),
    "newest": lambda: NewestRetiming(with_reward=True, strict=False),
}


def _env(retimer, o=3, rows=ROWS, obs_dim=3, inbox=False):
    lengths = [7 + (i % 5) for i in range(rows)]  # rows end, and are reset, at different steps
    base = BatchedCountingEnv(max_steps=lengths, obs_dim=obs_dim, action_dim=2)
    delay = RandomDelay(UniformDelay(o), generator=torch.Generator().manual_seed(1), inbox=inbox)
    return TransformedEnv(base, Compose(delay, RETIMERS[retimer]() if isinstance(retimer, str) else retimer))


def _compile(env):
    for t in env.transform:
        t._step_kernel = torch.compile(t._step_kernel, fullgraph=True)


def _steps(env, steps):
    """Step ``env`` ``steps`` times (actions naming the step), resetting the done rows."""
    td = env.reset()
    out = []
    for t in range(steps):
        td.set("action", torch.full((env.batch_size[0], 2), t / steps))
        td = env.step(td)
        out.append(td["next"].exclude("observation", "reward", "done", "terminated", "truncated"))
        td = td["next"]
        done = td["done"]
        if done.any():
            td = env.reset(td.set("_reset", done.clone())).exclude("_reset")
    return out


@pytest.mark.parametrize("retimer", list(RETIMERS))
@pytest.mark.parametrize("inbox", [False, True])
def test_compiled_kernels_equal_eager_with_no_recompile(retimer, inbox):
    torch._dynamo.reset()
    eager, compiled = _env(retimer, inbox=inbox), _env(retimer, inbox=inbox)
    _compile(compiled)
    with torch._dynamo.config.patch(error_on_recompile=True):
        a, b = _steps(eager, 1000), _steps(compiled, 1000)
    for t, (x, y) in enumerate(zip(a, b)):
        for key in x.keys(True, True):
            assert torch.equal(x[key], y[key]), (retimer, t, key)
    assert any(y[(retimer, "valid")].all() for y in b)
    for transform in compiled.transform:
        transform.check()  # nothing lost: the deferred flags are clear
