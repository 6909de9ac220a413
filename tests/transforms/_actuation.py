"""Plain-Python references of the actuators and helpers shared by the action-delay tests.

The references are written from the definitions (``lazy_torchrl/transforms/action_delay.py``),
with loops and lists, independently of the package code:

* newest (``RandomActionDelay``): at step ``t`` the env applies ``a_m`` with
  ``m = max{m <= t : m + d_m <= t, d_m <= a_max}``, zeros if there is none;
* lazy (``LazyActuation``): at step ``t >= a_max`` the env applies ``a_{t-a_max}``, zeros before.

Each schedule is a list, one entry per step ``t`` of one episode: the index of the applied action
in the episode, or ``None`` for the no-op. :func:`expected_applied` turns a schedule into the
per-frame applied actions of a ``rollout`` of ``StepCountingEnv(echo_action=True)`` across
auto-resets (every episode restarts the trace), given the actions sent at every frame.
"""

from __future__ import annotations

import torch
from torchrl.envs import Compose, TransformedEnv

from lazy_torchrl.envs import StepCountingEnv

__all__ = ["actuated_env", "episode_delays", "expected_applied", "lazy_schedule", "newest_schedule"]


def episode_delays(trace, length: int) -> list[int]:
    """The delays of the actions ``a_0 .. a_{length-1}`` of one episode (the trace cycles)."""
    return [trace[n % len(trace)] for n in range(length)]


def newest_schedule(delays: list[int], a_max: int) -> list[int | None]:
    """The newest-sent action that has arrived by each step (an action later than ``a_max`` never does)."""
    out = []
    for t in range(len(delays)):
        arrived = [m for m in range(t + 1) if delays[m] <= a_max and m + delays[m] <= t]
        out.append(max(arrived) if arrived else None)
    return out


def lazy_schedule(length: int, a_max: int) -> list[int | None]:
    """``a_{t-a_max}`` at every step ``t >= a_max``."""
    return [t - a_max if t >= a_max else None for t in range(length)]


def expected_applied(schedule_of, max_steps: int, frames: int, sent) -> torch.Tensor:
    """``[frames, |A|]``: the action applied at every frame of an unbatched rollout.

    ``schedule_of(length)`` gives the schedule of an episode of ``length`` steps; ``sent[k]`` is the
    action sent at frame ``k`` (a list). Episodes are ``max_steps`` frames long.
    """
    dim = len(sent[0])
    out = []
    for k in range(frames):
        start = (k // max_steps) * max_steps
        m = schedule_of(max_steps)[k - start]
        out.append([0.0] * dim if m is None else sent[start + m])
    return torch.tensor(out, dtype=torch.float32)


def actuated_env(actuator, max_steps: int = 1000, *, action_dim: int = 1, obs_dim: int = 1, batch_size=(), after=()):
    """``StepCountingEnv(echo_action=True)`` + ``Compose(actuator, *after)``."""
    base = StepCountingEnv(
        max_steps=max_steps, obs_dim=obs_dim, action_dim=action_dim, batch_size=batch_size, echo_action=True
    )
    return TransformedEnv(base, Compose(actuator, *after))
