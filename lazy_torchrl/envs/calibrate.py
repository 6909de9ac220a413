"""The delay bound of an ``agent_o_max=auto`` run, estimated once before training.

``LazyRetiming(o_max="auto")`` estimates its bound from the delays it sees during a warm-up, per
env. In a run that is two problems: inside ``ParallelEnv`` each collection worker estimates its
own bound, and the evaluation env, which steps only during evaluations, acts with ``o_cap`` for
the many episodes its own warm-up takes (on InvertedPendulum every one of them ends before a
valid state, so an early ``auto`` run measured its untrained warm-up policy).

So the recipes estimate the bound once, from the run's delay model alone: :func:`calibrate_bound`
rolls that model for ``warmup`` steps in one episode of a :class:`~lazy_torchrl.envs.StepCountingEnv`
(the delays depend neither on the task nor on the actions, and no reset censors a delay), and
every env of the run is built with that frozen estimate (``LazyRetiming(estimate=...)``), so the
collection workers and the evaluation env use the bound the agent is trained with. The rollout is
seeded from the run's seed in a forked RNG: it leaves the run's random streams alone and a resumed
run recomputes the same estimate. It steps no task env, so no frame of the run's budget is spent.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torchrl.envs import Compose, TransformedEnv

from ..transforms import LazyRetiming, RandomDelay
from .counting import StepCountingEnv
from .factories import make_delay

__all__ = ["calibrate_bound", "with_calibrated_bound"]

#: added to the run's seed for the calibration rollout (the envs' seeds are ``seed + 1000 k`` and ``seed + 10_000 + 1000 k``)
CALIBRATION_SEED_OFFSET = 20_000


def calibrate_bound(delay: Mapping[str, Any], retiming_kwargs: Mapping[str, Any], *, seed: int) -> int:
    """The frozen estimate ``ô`` of ``LazyRetiming("auto", **retiming_kwargs)`` after ``warmup`` steps of ``delay``.

    Args:
        delay (mapping): the run's delay (:func:`~lazy_torchrl.envs.make_delay`'s keywords;
            ``agent_o_max``, if there, is ignored).
        retiming_kwargs (mapping): ``o_cap`` and optionally ``warmup``, ``quantile``, ``margin``
            of the estimate (:func:`~lazy_torchrl.envs.lazy_kwargs_of`); ``on_missing`` and
            ``estimate`` are ignored.

    Keyword Args:
        seed (int): the run's seed; the rollout uses ``seed + 20000`` in a forked RNG.

    Examples:
        >>> from lazy_torchrl.envs import calibrate_bound
        >>> calibrate_bound({"kind": "uniform", "o_max": 4}, {"o_cap": 8, "warmup": 200}, seed=0)   # 4 + margin 1
        5
    """
    keep = ("o_cap", "warmup", "quantile", "margin")
    lazy = LazyRetiming("auto", on_missing="hold", **{k: v for k, v in dict(retiming_kwargs).items() if k in keep})
    model = make_delay(**{k: v for k, v in dict(delay).items() if k != "agent_o_max"})
    env = TransformedEnv(
        StepCountingEnv(max_steps=lazy.warmup + 1), Compose(RandomDelay(model, generator="fork"), lazy)
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed) + CALIBRATION_SEED_OFFSET)
        env.rollout(lazy.warmup, lambda td: td.set("action", env.action_spec.zero()), break_when_any_done=False)
    if lazy.estimate is None:  # cannot happen: the estimate freezes at the warm-up's last step
        raise RuntimeError(f"calibrate_bound: no estimate after {lazy.warmup} calibration steps")
    return lazy.estimate


def with_calibrated_bound(delay: Mapping[str, Any] | None, retiming_kwargs: Mapping[str, Any], *, seed) -> dict:
    """``retiming_kwargs`` with ``estimate`` (:func:`calibrate_bound`) when ``delay["agent_o_max"]`` is ``"auto"``.

    Every env of a run (the collection workers, the evaluation env, ``recipes/evaluate.py``'s env)
    is built with these, so all use the one bound of the run. Otherwise ``retiming_kwargs`` unchanged.
    ``seed``: the run's seed, or a callable giving it (read only when the bound is estimated).

    Examples:
        >>> from lazy_torchrl.envs import with_calibrated_bound
        >>> with_calibrated_bound({"kind": "uniform", "o_max": 4}, {}, seed=0)
        {}
    """
    out = dict(retiming_kwargs)
    if delay is None or delay.get("agent_o_max") != "auto":
        return out
    out["estimate"] = calibrate_bound(delay, out, seed=seed() if callable(seed) else seed)
    print(
        f"delay bound estimated from {out.get('warmup', 1000)} calibration steps: {out['estimate']} "
        f"(o_cap {out.get('o_cap')}); every env of the run uses it"
    )
    return out
