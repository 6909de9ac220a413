"""Env factories shared by the recipes and their tests.

:func:`make_delay` builds a delay model from config values; :func:`make_env` builds one delayed
env (``GymEnv`` → ``DoubleToFloat`` → ``RandomDelay`` → re-timer → ``RewardSum`` →
``StepCounter``); :func:`make_parallel_env` runs ``num_workers`` of them in a ``ParallelEnv``
with the transforms inside the workers. The factories are module-level functions so that
``ParallelEnv``'s spawned workers can import them.

With ``delayed_done=True`` (rlrd's semantics, :mod:`lazy_torchrl.transforms.delayed_done`) a
``HoldTerminal`` follows ``DoubleToFloat`` and a ``DelayedDone`` the re-timer: the episode ends when
the agent's stream shows the terminal state. With ``sent_action_delay=`` (a re-timer other than
the lazy one: DC/AC in rlrd's setting) a ``RandomActionDelay`` follows ``DoubleToFloat`` (the
actuator applies the newest arrived action, as rlrd's does), in an inner ``TransformedEnv`` so that
the re-timer records the actions sent, and the re-timer keeps ``o_max + a_max`` action slots
(rlrd's action buffer covers both delays). The actuator writes the action age ``β`` of every state
(:data:`ACTION_AGE_KEY`), which ``RandomDelay`` delays with the state (one packet), so that the
re-timer's used state carries both its delays, as rlrd's observation does: its augmented vector is
``[s_m, slots (the last age + β kept), age, β]`` and ``(retiming, *ACTION_AGE_KEY)`` is ``β``.

With an action delay (``action_delay=``, the lazy agent only) the env is ``GymEnv`` →
``DoubleToFloat`` → ``LazyActuation`` → ``RandomDelay`` → ``LazyRetiming(pending_key=...)`` (the
agent's ``("lazy", ...)``: ``x_t = [s_{t-o}, a_{t-o-a}, ..., a_{t-1}]``) → ``LazyRetiming(o + a)``
under :data:`TOTAL_PREFIX` (the stream of the constant total delay, over the applied actions,
that lazy-BPQL learns from) → ``RewardSum`` → ``StepCounter`` (``docs/action_delays.md``).

Delays never come from the RNG stream the actions come from: every env's ``RandomDelay`` draws
them from a private generator (``generator="fork"``), seeded at each full reset with one draw from
its process's torch RNG, which the trainer seeds from ``seed`` (``ParallelEnv.set_seed`` in every
worker, ``torch.manual_seed`` in the learner, whose process holds the evaluation env and, with
one worker, the training env). The global stream therefore sees one draw per episode whatever
the delay model, and a lazy-BPQL run under any delay bounded by ``o_max`` is bit-identical to the
run under the constant delay ``o_max`` (Prop. 5.1; ``tests/recipes/test_prop51_end_to_end.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvCreator,
    GymEnv,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)

from .. import delays as D
from ..transforms import (
    DelayedDone,
    HoldTerminal,
    LazyActuation,
    LazyRetiming,
    NewestRetiming,
    OrderedRetiming,
    RandomActionDelay,
    RandomDelay,
    UnorderedRetiming,
)

__all__ = [
    "ACTION_AGE_KEY",
    "APPLIED_ACTION_KEY",
    "DELAY_KINDS",
    "PENDING_KEY",
    "RETIMERS",
    "TOTAL_PREFIX",
    "action_delay_of",
    "lazy_kwargs_of",
    "make_action_delay",
    "make_delay",
    "make_env",
    "make_parallel_env",
    "make_serial_env",
]

#: the re-timers by config name (``None``: no delay at all, the delay-free MDP)
RETIMERS = {"lazy": LazyRetiming, "ordered": OrderedRetiming, "unordered": UnorderedRetiming, "newest": NewestRetiming}

#: the delay models by config name
DELAY_KINDS = ("constant", "uniform", "categorical", "geometric", "trace", "markov")

#: under action delays, the prefix of the lazy stream of the total delay ``o_max + a_max`` over the
#: applied actions (the frames lazy-BPQL learns from)
TOTAL_PREFIX = "total"
#: the action the env applies at a frame's step (``LazyActuation``'s, at the frame's root)
APPLIED_ACTION_KEY = ("actuator", "action")
#: the actions sent and not applied yet (``LazyActuation``'s), in the lazy agent's augmented state
PENDING_KEY = ("actuator", "pending")
#: under ``sent_action_delay``, the action age ``β`` of each state (``RandomActionDelay(age_key=...)``),
#: delayed with it; the re-timer writes the used state's under its prefix, ``(retiming, *ACTION_AGE_KEY)``
ACTION_AGE_KEY = ("actuator", "age")


def make_delay(
    kind: str, o_max: int, *, o_min: int = 0, probs=None, p: float = 0.5, sequence=None, transition=None
) -> D.DelayDistribution:
    """A delay model from config values.

    Args:
        kind (str): one of :data:`DELAY_KINDS`.
        o_max (int): the maximum delay (the constant delay for ``"constant"``; ignored by
            ``"categorical"``, ``"trace"`` and ``"markov"``, whose data define it, except that
            it must then agree with them).

    Keyword Args:
        o_min (int): smallest delay of ``"uniform"``.
        probs: pmf of ``"categorical"``; ``[K, o_max + 1]`` regime pmfs of ``"markov"``.
        p (float): success probability of ``"geometric"``.
        sequence: the recorded delays of ``"trace"``.
        transition: ``[K, K]`` regime transition matrix of ``"markov"``.

    Examples:
        >>> from lazy_torchrl.envs import make_delay
        >>> make_delay("uniform", 5)
        UniformDelay(o_max=5, o_min=0)
        >>> make_delay("trace", 3, sequence=[2, 1, 2, 3]).o_max
        3
    """
    if kind == "constant":
        model = D.ConstantDelay(o_max)
    elif kind == "uniform":
        model = D.UniformDelay(o_max, o_min=o_min)
    elif kind == "categorical":
        model = D.CategoricalDelay(_required("probs", probs, kind))
    elif kind == "geometric":
        model = D.TruncatedGeometricDelay(o_max, p=p)
    elif kind == "trace":
        model = D.TraceDelay(_required("sequence", sequence, kind), o_max=o_max)
    elif kind == "markov":
        model = D.MarkovModulatedDelay(_required("probs", probs, kind), _required("transition", transition, kind))
    else:
        raise ValueError(f"delay.kind must be one of {DELAY_KINDS}, got kind={kind!r}.")
    if kind in ("categorical", "markov") and model.o_max != o_max:
        raise ValueError(f"o_max={o_max} disagrees with the {kind} delay's o_max={model.o_max} (len(probs) - 1).")
    return model


def _required(name, value, kind):
    if value is None:
        raise ValueError(f"delay.{name} is required for delay.kind={kind!r}.")
    return list(value) if not isinstance(value, (list, tuple)) else value


def action_delay_of(config: Mapping) -> dict | None:
    """A run config's ``action_delay`` as :func:`make_env`'s ``action_delay``: ``None`` when the
    config has none or its ``kind`` is ``"none"`` (no action delay).

    Examples:
        >>> from lazy_torchrl.envs import action_delay_of
        >>> action_delay_of({"action_delay": {"kind": "none", "a_max": 3}}) is None
        True
        >>> action_delay_of({"action_delay": {"kind": "uniform", "a_max": 3}})
        {'kind': 'uniform', 'a_max': 3}
    """
    value = config.get("action_delay")
    if value is None or value.get("kind", "none") == "none":
        return None
    return dict(value)


def lazy_kwargs_of(config: Mapping) -> dict:
    """A run config's ``lazy`` group (the lazy recipe's ``LazyRetiming`` settings) as keyword arguments
    of the re-timer (:func:`make_env`'s ``retiming_kwargs``).

    ``lazy.on_missing`` (``error`` or ``hold``: ``predict`` needs a forward model, which a config
    cannot give; ``null``: ``hold`` when the bound is estimated, else ``error``; an explicit ``error``
    under an estimated bound is passed on) and, when the bound is estimated (``delay.agent_o_max: auto``), ``o_cap``,
    ``warmup``, ``quantile`` and ``margin``. The bound itself (``o_max``) comes from
    ``delay.agent_o_max`` through :func:`make_env`. A config without a ``lazy`` group gives ``{}``
    (the defaults).

    Args:
        config (mapping): the run's config (a plain dict, e.g. ``summary.json``'s ``"config"``).

    Raises:
        ValueError: ``lazy.on_missing`` is neither ``error`` nor ``hold``.

    Examples:
        >>> from lazy_torchrl.envs import lazy_kwargs_of
        >>> lazy = {"on_missing": "hold", "o_cap": 30, "warmup": 1000, "quantile": 0.99, "margin": 1}
        >>> lazy_kwargs_of({"lazy": lazy, "delay": {"agent_o_max": None}})
        {'on_missing': 'hold'}
        >>> lazy_kwargs_of({"lazy": lazy, "delay": {"agent_o_max": "auto"}})["o_cap"], lazy_kwargs_of({})
        (30, {})
        >>> lazy_kwargs_of({"lazy": {**lazy, "on_missing": None}, "delay": {"agent_o_max": "auto"}})["on_missing"]
        'hold'
        >>> lazy_kwargs_of({"lazy": {**lazy, "on_missing": "error"}, "delay": {"agent_o_max": "auto"}})["on_missing"]
        'error'
    """
    group = config.get("lazy")
    if group is None:
        return {}
    delay = config.get("delay") or {}
    auto = delay.get("agent_o_max", None) == "auto"
    on_missing = group.get("on_missing", None)
    if on_missing is None:  # an estimated bound survives the tail beyond it (held states, counted); a known one errs
        on_missing = "hold" if auto else "error"
    if on_missing not in ("error", "hold"):
        raise ValueError(
            f"lazy.on_missing must be error or hold (or null: hold with delay.agent_o_max=auto, else error; predict "
            f"needs a forward model: build the env in Python), got lazy.on_missing={on_missing!r}"
        )
    out = {} if on_missing == "error" and not auto else {"on_missing": on_missing}
    if auto:
        out.update(
            o_cap=group.get("o_cap"),
            warmup=group.get("warmup"),
            quantile=group.get("quantile"),
            margin=group.get("margin"),
        )
    return out


def make_action_delay(kind: str, a_max: int, *, a_min: int = 0, **kwargs) -> D.DelayDistribution:
    """An action delay model from config values: :func:`make_delay` with ``a_max`` (and ``a_min``)
    for ``o_max`` (and ``o_min``).

    Examples:
        >>> from lazy_torchrl.envs import make_action_delay
        >>> make_action_delay("uniform", 3)
        UniformDelay(o_max=3, o_min=0)
    """
    if kind not in DELAY_KINDS:
        raise ValueError(f"action_delay.kind must be none or one of {DELAY_KINDS}, got kind={kind!r}.")
    return make_delay(kind, a_max, o_min=a_min, **kwargs)


def make_env(
    env_name: str,
    env_kwargs: Mapping[str, Any] | None = None,
    delay: Mapping[str, Any] | None = None,
    retiming: str | None = "lazy",
    *,
    with_reward: bool = False,
    delay_generator="fork",
    retiming_kwargs: Mapping[str, Any] | None = None,
    action_delay: Mapping[str, Any] | None = None,
    sent_action_delay: Mapping[str, Any] | None = None,
    delayed_done: bool = False,
    informed: bool | None = None,
) -> TransformedEnv:
    """One delayed Gymnasium env.

    Args:
        env_name (str): a Gymnasium id, e.g. ``"InvertedPendulum-v5"``.
        env_kwargs (mapping, optional): keyword arguments of ``gymnasium.make``.
        delay (mapping, optional): keyword arguments of :func:`make_delay` (``kind``, ``o_max``, ...),
            and optionally ``agent_o_max``: the re-timer's ``o_max``, the bound the agent is told
            (``None`` or absent: the delay's; larger: a more conservative agent); ``None`` builds
            the delay-free env (no delay transforms).
        retiming (str, optional): a key of :data:`RETIMERS`: ``"lazy"``, ``"ordered"``,
            ``"unordered"`` or ``"newest"``.

    Keyword Args:
        with_reward (bool): pass ``with_reward`` to the re-timer.
        delay_generator (torch.Generator, "fork" or None): ``RandomDelay``'s ``generator``.
            Defaults to ``"fork"``: a private generator seeded from the global RNG at every full
            reset, so that the delays leave the actions' random stream alone (``None``: draw them
            from the global RNG itself).
        retiming_kwargs (mapping, optional): more keyword arguments of the re-timer, e.g.
            ``{"o_max": "auto", "o_cap": 30, "on_missing": "hold"}`` for ``LazyRetiming``
            (:func:`lazy_kwargs_of` reads them from a run config).
        action_delay (mapping, optional): keyword arguments of :func:`make_action_delay` (``kind``,
            ``a_max``, ...): a ``LazyActuation`` (with ``delay_generator``) applies every action
            ``a_max`` steps after it was sent; ``retiming`` must be ``"lazy"``. The env then also
            writes :data:`APPLIED_ACTION_KEY`, :data:`PENDING_KEY` and the total-delay stream under
            :data:`TOTAL_PREFIX` (see the module docstring). Defaults to none.
        sent_action_delay (mapping, optional): keyword arguments of :func:`make_action_delay`: a
            ``RandomActionDelay`` (with ``delay_generator``) applies the newest arrived action, and
            the re-timer, which records the actions sent, keeps ``o_max + a_max`` action slots
            (rlrd's actuator and action buffer; a re-timer other than the lazy one). Every state
            travels with its action age ``β`` (:data:`ACTION_AGE_KEY`): the re-timer's augmented
            vector is ``[s_m, slots, age, β]`` and it writes ``(retiming, *ACTION_AGE_KEY)``.
            Defaults to none.
        delayed_done (bool): end the episode when the re-timed stream shows the terminal state
            (``HoldTerminal`` and ``DelayedDone``; needs ``with_reward=True`` and a re-timer other
            than the lazy one). Defaults to False: the env's own termination.
        informed (bool, optional): the unordered re-timer's ``informed``
            (:class:`~lazy_torchrl.UnorderedRetiming`: whether the agent knows each state's
            generation index); ``retiming="unordered"`` only. Defaults to None: the re-timer's default.

    Examples:
        >>> from lazy_torchrl.envs import make_env
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 5})
        >>> td = env.rollout(3)
        >>> td["lazy", "augmented"].shape, td["observation"].dtype
        (torch.Size([3, 9]), torch.float32)
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 5}, action_delay={"kind": "uniform", "a_max": 3})
        >>> td = env.rollout(3)
        >>> td["lazy", "augmented"].shape, td["total", "augmented"].shape   # |S| + (o_max + a_max) |A|
        (torch.Size([3, 12]), torch.Size([3, 12]))
        >>> told = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 5, "agent_o_max": 10})
        >>> told.observation_spec["lazy", "augmented"].shape  # uses s_{t-10}: |S| + 10 |A|
        torch.Size([14])
        >>> rlrd = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 5}, retiming="newest", with_reward=True,
        ...                 sent_action_delay={"kind": "uniform", "a_min": 1, "a_max": 2}, delayed_done=True)
        >>> rlrd.observation_spec["newest", "augmented"].shape  # |S| + (o_max + a_max) |A| + the age and β
        torch.Size([13])
    """
    if not isinstance(delayed_done, bool):
        raise TypeError(f"delayed_done must be a bool, got delayed_done={delayed_done!r}")
    if delayed_done and (delay is None or retiming == "lazy" or not with_reward):
        raise ValueError(
            "delayed_done needs an observation delay, a re-timer other than the lazy one and with_reward=True "
            f"(its terminated flag), got delay={delay!r}, retiming={retiming!r}, with_reward={with_reward!r}"
        )
    if sent_action_delay is not None and (delay is None or retiming == "lazy" or action_delay is not None):
        raise ValueError(
            "sent_action_delay needs an observation delay and a re-timer other than the lazy one (the lazy agent's "
            f"action delay is action_delay), got delay={delay!r}, retiming={retiming!r}, action_delay={action_delay!r}"
        )
    if action_delay is not None:
        if delay is None or retiming != "lazy":
            raise ValueError(
                f"action_delay needs an observation delay and the lazy re-timer (delay={delay!r}, retiming={retiming!r}); "
                "a delay-free env with action delays is delay={'kind': 'constant', 'o_max': 0}."
            )
        if retiming_kwargs:
            raise ValueError(
                f"action_delay: the lazy agent under action delays needs the known bound o_max and no on_missing policy "
                f"(its total-delay stream is o_max + a_max), got retiming_kwargs={dict(retiming_kwargs)!r}."
            )
    if informed is not None:
        if retiming != "unordered":
            raise ValueError(
                f"informed is the unordered re-timer's, got informed={informed!r} with retiming={retiming!r}"
            )
        retiming_kwargs = {**dict(retiming_kwargs or {}), "informed": informed}
    base = GymEnv(env_name, **dict(env_kwargs or {}))
    transforms = [DoubleToFloat()]
    if delay is not None:
        if retiming not in RETIMERS:
            raise ValueError(f"retiming must be one of {sorted(RETIMERS)}, got retiming={retiming!r}.")
        delay = dict(delay)
        agent_o_max = delay.pop("agent_o_max", None)
        model = make_delay(**delay)
        told = _agent_o_max(agent_o_max, model.o_max, retiming, dict(retiming_kwargs or {}))
        if delayed_done:
            transforms.append(HoldTerminal())
        if action_delay is None:
            state_keys, extra = ["observation"], {}
            if sent_action_delay is not None:  # rlrd's actuator: the newest arrived action; the slots cover both delays
                actuator = RandomActionDelay(
                    make_action_delay(**dict(sent_action_delay)), generator=delay_generator, age_key=ACTION_AGE_KEY
                )
                told = {"o_max": told.get("o_max", model.o_max) + actuator.a_max}
                # in an env of its own below the re-timer, which then records the sent actions (as rlrd's
                # buffer holds them), not the applied ones the actuator writes into its own step's copy
                base = TransformedEnv(base, Compose(*transforms, actuator))
                transforms = []
                # each state's action age travels with it (rlrd's observation carries both delays)
                state_keys, extra = ["observation", ACTION_AGE_KEY], {"action_age_key": ACTION_AGE_KEY}
            transforms += [
                RandomDelay(model, state_keys, generator=delay_generator, inbox=False),
                RETIMERS[retiming](with_reward=with_reward, **told, **extra, **dict(retiming_kwargs or {})),
            ]
            if delayed_done:
                transforms.append(DelayedDone(retiming))
        else:
            actuation = LazyActuation(make_action_delay(**dict(action_delay)), generator=delay_generator)
            o = told.get("o_max", model.o_max)
            transforms += [
                actuation,
                RandomDelay(model, generator=delay_generator, inbox=False),
                LazyRetiming(o, with_reward=with_reward, del_keys=False, pending_key=PENDING_KEY),
                LazyRetiming(o + actuation.a_max, out_prefix=TOTAL_PREFIX, with_reward=with_reward),
            ]
    transforms += [RewardSum(), StepCounter()]
    # an inner env (the action delay) stays one: TorchRL would otherwise merge it into this one's Compose
    return TransformedEnv(base, Compose(*transforms), auto_unwrap=not isinstance(base, TransformedEnv))


def _agent_o_max(value, o_max: int, retiming: str, retiming_kwargs: dict) -> dict:
    """The re-timer's ``o_max`` keyword (none: the delay's bound), checked against the delay model's bound.

    ``value`` is ``delay.agent_o_max``: ``None``, an int (at least the delay's ``o_max``, or any
    with an ``on_missing`` policy of the lazy re-timer) or ``"auto"`` (the lazy re-timer only).
    """
    if value is None:
        return {}
    if value == "auto":
        if retiming != "lazy":
            raise ValueError(
                f"agent_o_max='auto' (an estimated bound) is for the lazy re-timer only, got retiming={retiming!r}"
            )
        return {"o_max": "auto"}
    handles_missing = retiming_kwargs.get("on_missing", "error") != "error"
    if isinstance(value, bool) or not isinstance(value, int) or value < (0 if handles_missing else o_max):
        raise ValueError(
            f"agent_o_max={value!r} (the bound the agent is told, its re-timer's o_max) must be an int >= the "
            f"delay's o_max={o_max} (any int >= 0 with an on_missing policy), or 'auto': a smaller one would need "
            "states that have not arrived"
        )
    return {"o_max": value}


def make_parallel_env(
    num_workers: int, env_name: str, env_kwargs=None, delay=None, retiming="lazy", *, num_threads: int = 1, **kwargs
):
    """``num_workers`` :func:`make_env` envs in a ``ParallelEnv`` (transforms inside the workers).

    With ``num_workers=1`` the env runs in this process (no worker to talk to). ``num_threads`` is
    this process's torch thread count, which ``ParallelEnv`` would otherwise change. Other keyword
    arguments (``with_reward``, ``delay_generator``, ``retiming_kwargs``) go to :func:`make_env`; every worker builds the
    same factory, and ``ParallelEnv.set_seed`` (which seeds each worker's torch RNG) makes their
    delays differ.
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be a positive int, got num_workers={num_workers!r}.")
    factory = partial(
        make_env, env_name, dict(env_kwargs or {}), None if delay is None else dict(delay), retiming, **kwargs
    )
    if num_workers == 1:
        return factory()
    return ParallelEnv(num_workers, EnvCreator(factory), mp_start_method="spawn", num_threads=num_threads)


def make_serial_env(num_workers: int, env_name: str, env_kwargs=None, delay=None, retiming="lazy", **kwargs):
    """``num_workers`` :func:`make_env` envs stepped in turn in one process (a ``SerialEnv``; one
    env: that env), the env of an asynchronous collector's own process
    (``make_collector(functools.partial(make_serial_env, ...), ..., asynchronous=True)``).

    Examples:
        >>> from lazy_torchrl.envs import make_serial_env
        >>> make_serial_env(2, "InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}).batch_size
        torch.Size([2])
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be a positive int, got num_workers={num_workers!r}.")
    factory = partial(
        make_env, env_name, dict(env_kwargs or {}), None if delay is None else dict(delay), retiming, **kwargs
    )
    return factory() if num_workers == 1 else SerialEnv(num_workers, factory)
