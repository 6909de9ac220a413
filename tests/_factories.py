"""Module-level env factories for the tests that spawn worker processes.

TorchRL 0.14's ``ParallelEnv`` and multi-process collectors start workers with ``spawn``: the env
factories they receive must be importable module-level functions (or ``functools.partial`` of
them), and every transform must be built inside the factory, since one transform instance cannot
serve two envs. Delay models are described by plain arguments (a trace list or an ``o_max``) so
that the factories pickle cheaply.
"""

from __future__ import annotations

import torch
from torchrl.envs import Compose, GymEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import step_mdp

from lazy_torchrl import (
    LazyActuation,
    LazyRetiming,
    RandomActionDelay,
    RandomDelay,
    TraceDelay,
    UniformDelay,
)
from lazy_torchrl.envs import RETIMERS, StepCountingEnv

__all__ = [
    "RETIMERS",
    "actuated_counting_env",
    "counting_env",
    "delayed_counting_env",
    "delayed_pendulum_env",
    "make_delay",
    "make_transforms",
    "pendulum_env",
]

#: re-timer classes by name (their names are also their default output prefixes)

#: a fixed delay trace used across the batched tests (o_max = 3); the n-th state of every
#: episode gets TRACE[n % len(TRACE)]
TRACE = (2, 1, 2, 3, 1, 0, 3)


def make_delay(trace=None, o_max: int = 3):
    """A ``TraceDelay(trace)`` if a trace is given, else ``UniformDelay(o_max)``."""
    if trace is not None:
        return TraceDelay(list(trace) if not torch.is_tensor(trace) else trace)
    return UniformDelay(o_max)


def make_transforms(
    retimers=("lazy",),
    trace=None,
    o_max: int = 3,
    retimer_o_max=None,
    generator_seed=None,
    keep_inbox: bool = False,
    inbox: bool = True,
):
    """``Compose(RandomDelay(delay), *re-timers)`` built fresh.

    Args:
        retimers: names from :data:`RETIMERS`; several re-timers may read the same inbox (all but
            the last get ``del_keys=False`` so that the inbox reaches the next one).
        trace / o_max: the delay model (see :func:`make_delay`).
        retimer_o_max: the re-timers' ``o_max`` (None: the delay's).
        generator_seed: seed of a private ``torch.Generator`` for :class:`RandomDelay`.
        keep_inbox: keep the ``("delay", ...)`` inbox keys in the output (``del_keys=False`` on the
            last re-timer too); by default the last re-timer consumes them, as users run it.
        inbox: ``RandomDelay``'s ``inbox`` (False: the re-timers read its packets directly).
    """
    if isinstance(retimers, str):
        retimers = (retimers,)
    gen = None if generator_seed is None else torch.Generator().manual_seed(generator_seed)
    delay = make_delay(trace, o_max)
    last = len(retimers) - 1
    return Compose(
        RandomDelay(delay, generator=gen, inbox=inbox),
        *[RETIMERS[r](o_max=retimer_o_max, del_keys=not (keep_inbox or i < last)) for i, r in enumerate(retimers)],
    )


def counting_env(max_steps: int = 1000, obs_dim: int = 1, batch_size=()):
    """A bare :class:`StepCountingEnv`."""
    return StepCountingEnv(max_steps=max_steps, obs_dim=obs_dim, batch_size=batch_size)


def delayed_counting_env(
    max_steps: int = 1000,
    retimers=("lazy",),
    trace=None,
    o_max: int = 3,
    retimer_o_max=None,
    step_counter: bool = False,
    batch_size=(),
    keep_inbox: bool = False,
    inbox: bool = True,
):
    """``StepCountingEnv`` with ``RandomDelay`` and re-timers (optionally a ``StepCounter`` first)."""
    env = StepCountingEnv(max_steps=max_steps, batch_size=batch_size)
    t = make_transforms(
        retimers, trace=trace, o_max=o_max, retimer_o_max=retimer_o_max, keep_inbox=keep_inbox, inbox=inbox
    )
    if step_counter:
        t = Compose(StepCounter(), *t.transforms)
    return TransformedEnv(env, t)


def actuated_counting_env(actuator: str, trace=None, max_steps: int = 1000, o_max=None):
    """``StepCountingEnv(echo_action=True)`` with ``RandomActionDelay`` (``actuator="newest"``) or
    ``LazyActuation`` (``"lazy"``) over ``make_delay(trace)`` (``a_max`` 3 without a trace); with
    ``o_max`` also ``RandomDelay(UniformDelay(o_max))`` and the lazy agent on the pending actions."""
    actuators = {"newest": RandomActionDelay, "lazy": LazyActuation}
    transforms = [actuators[actuator](make_delay(trace, 3))]
    if o_max is not None:
        transforms += [RandomDelay(UniformDelay(o_max)), LazyRetiming(pending_key=("actuator", "pending"))]
    return TransformedEnv(StepCountingEnv(max_steps=max_steps, echo_action=True), Compose(*transforms))


def pendulum_env():
    """A bare ``GymEnv("InvertedPendulum-v5")``."""
    return GymEnv("InvertedPendulum-v5")


def delayed_pendulum_env(retimers=("lazy",), o_max: int = 3, trace=None, keep_inbox: bool = False):
    """InvertedPendulum-v5 with ``StepCounter``, ``RandomDelay`` and re-timers, built in the worker."""
    t = make_transforms(retimers, trace=trace, o_max=o_max, keep_inbox=keep_inbox)
    return TransformedEnv(GymEnv("InvertedPendulum-v5"), Compose(StepCounter(), *t.transforms))


def step_manually(env, td, steps, policy, stack_dim=0):
    """Step ``env`` ``steps`` times from ``td`` (not modified) with ``policy``.

    Returns the step outputs stacked along ``stack_dim`` and the tensordict for the next step.
    """
    out = []
    td = td.clone()
    for _ in range(steps):
        td = env.step(policy(td))
        out.append(td.clone())
        td = step_mdp(td, keep_other=True)
    return torch.stack(out, stack_dim), td
