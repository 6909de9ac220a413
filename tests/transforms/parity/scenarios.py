"""The parity scenarios: every delay transform on a batch of step counters, replayed exactly.

Each :class:`Scenario` is a ``Compose`` of transforms on ``ROWS = 4`` counters (observation = step
index, ``obs_dim = action_dim = 2``, episodes of ``MAX_STEPS = 8`` steps), stepped ``STEPS = 30``
times by :class:`~tests.transforms._reference.StepPolicy` (every action names its frame and row)
through the same reset schedule :data:`RESETS`: an all-row reset when every row is done, partial
``"_reset"`` masks on some rows mid-episode (after which rows end, and are reset, at different
steps) and a full ``env.reset()`` mid-rollout. The delays are fixed: a per-row
:data:`TRACE_ROWS`, or a delay model drawn from a seeded ``torch.Generator`` (or, where the
scenario is about it, torch's global RNG seeded by :func:`run`).

:func:`run` replays a scenario on :class:`~lazy_torchrl.envs.StepCountingEnv` (the recorded
env) or on :class:`~lazy_torchrl.envs.BatchedCountingEnv` on any device (the same data) and
returns every leaf of every frame, stacked ``[STEPS, ROWS, ...]``, under ``"a/b/c"`` names, with
what else the scenario records (the error a lost packet raises, an estimated bound, the next
global draws).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from lazy_torchrl import (
    CategoricalDelay,
    ConstantDelay,
    LazyActuation,
    LazyRetiming,
    LossyDelay,
    MarkovModulatedDelay,
    NewestRetiming,
    OrderedRetiming,
    RandomActionDelay,
    RandomDelay,
    TraceDelay,
    TruncatedGeometricDelay,
    UniformDelay,
    UnorderedRetiming,
)
from lazy_torchrl.envs import BatchedCountingEnv, StepCountingEnv
from tests.transforms._lazy_reference import ShiftModel
from tests.transforms._reference import StepPolicy

__all__ = [
    "ENVS",
    "MAX_STEPS",
    "RESETS",
    "ROWS",
    "SCENARIOS",
    "STEPS",
    "TRACE_ROWS",
    "Scenario",
    "flatten",
    "make_env",
    "rollout",
    "run",
]

ROWS = 4
STEPS = 30
MAX_STEPS = 8
#: after frame ``t``: a ``"_reset"`` mask (or-ed with the rows that are done), or None: a full ``env.reset()``.
#: With the done rows: all rows at 7, rows 0 and 3 at 10, row 1 at 13, row 2 at 15, rows 0 and 3 at 18,
#: every row at 20 (full) and at 28 (all done)
RESETS = {10: (True, False, False, True), 13: (False, True, False, False), 20: None}
#: one delay trace per row (bound 3); the ``n``-th state of every episode of row ``r`` gets ``TRACE_ROWS[r][n % 11]``
TRACE_ROWS = (
    (2, 1, 2, 3, 1, 0, 3, 0, 2, 3, 1),
    (0, 3, 3, 1, 2, 0, 1, 3, 2, 0, 0),
    (3, 2, 1, 0, 3, 2, 1, 0, 0, 1, 3),
    (1, 1, 0, 3, 0, 2, 2, 3, 1, 0, 2),
)
#: packets of TRACE_ROWS that never arrive (model_trace_lost)
TRACE_LOST = tuple(tuple((r + n) % 5 == 3 for n in range(11)) for r in range(ROWS))
#: the envs a scenario replays on: the recorded one and its device-placed twin
ENVS = ("counting", "batched")

_MARKOV = dict(probs=[[0.7, 0.3, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]], transition=[[0.9, 0.1], [0.3, 0.7]])
_PENDING = ("actuator", "pending")


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _trace(**kwargs) -> TraceDelay:
    return TraceDelay(list(map(list, TRACE_ROWS)), **kwargs)


def _estimate(env) -> dict:
    lazy = next(t for t in env.transform.transforms if isinstance(t, LazyRetiming))
    return {"estimate": -1 if lazy.estimate is None else lazy.estimate, "bounds": lazy.bounds.clone()}


def _global_after(env) -> dict:
    return {"global_after": torch.rand(3, dtype=torch.float64)}


@dataclass(frozen=True)
class Scenario:
    """One parity scenario: the transforms (built fresh), env options and what else to record.

    Args:
        name (str): the scenario's name (its reference is ``references/<name>.pt``).
        doc (str): what it covers.
        transforms (callable): ``() -> list`` of fresh transforms, in ``Compose`` order.
        env (dict, optional): options of the counting env beyond the common ones (``echo_action``,
            ``pixels``, ``truncate``). Defaults to none.
        seed (int, optional): ``torch.manual_seed`` right before the first reset. Defaults to 0.
        extra (callable, optional): ``env -> dict`` of values recorded after the rollout (tensors,
            ints). Defaults to none.

    Examples:
        >>> from tests.transforms.parity.scenarios import SCENARIOS
        >>> SCENARIOS["retimer_lazy"].doc
        'LazyRetiming on the fixed per-row traces'
    """

    name: str
    doc: str
    transforms: Callable[[], list]
    env: dict = field(default_factory=dict)
    seed: int = 0
    extra: Callable | None = None


def _retimer_scenarios() -> list[Scenario]:
    kinds = {
        "lazy": ("LazyRetiming", LazyRetiming, {}),
        "ordered": ("OrderedRetiming", OrderedRetiming, {}),
        "unordered_arrival": ('UnorderedRetiming(order="arrival")', UnorderedRetiming, {"order": "arrival"}),
        "unordered_latest": ('UnorderedRetiming(order="latest")', UnorderedRetiming, {"order": "latest"}),
        "newest": ("NewestRetiming", NewestRetiming, {}),
    }
    out = []
    for kind, (label, cls, kw) in kinds.items():
        for reward in (False, True):
            out.append(
                Scenario(
                    f"retimer_{kind}" + ("_reward" if reward else ""),
                    f"{label} on the fixed per-row traces" + (", with_reward=True" if reward else ""),
                    lambda cls=cls, kw=kw, reward=reward: [RandomDelay(_trace()), cls(with_reward=reward, **kw)],
                )
            )
    return out


def _all_retimers(inbox: bool, seed: int = 1) -> list:
    """RandomDelay(UniformDelay(3)) and the four re-timers on its packets (the last consumes them)."""
    return [
        RandomDelay(UniformDelay(3), generator=_gen(seed), inbox=inbox),
        LazyRetiming(with_reward=True, del_keys=False),
        OrderedRetiming(with_reward=True, del_keys=False),
        UnorderedRetiming(with_reward=True, del_keys=False),
        NewestRetiming(with_reward=True),
    ]


def _several_keys(inbox: bool) -> list:
    keys = ["observation", "pixels", "last_action"]
    return [
        RandomDelay(UniformDelay(3), in_keys=keys, generator=_gen(2), inbox=inbox),
        LazyRetiming(with_reward=True, del_keys=False),
        NewestRetiming(with_reward=True, del_keys=not inbox),
    ]


def _with_inbox(model, *retimers) -> Callable[[], list]:
    """A scenario's transforms: ``RandomDelay(model())`` and ``retimers()``, the inbox kept in the output."""
    return lambda: [RandomDelay(model(), generator=_gen(11)), *(r() for r in retimers)]


_COMPOSITE = dict(echo_action=True, pixels=(2, 2))

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        # -- RandomDelay ---------------------------------------------------------------------------
        Scenario(
            "delay_one_key_inbox",
            "RandomDelay(UniformDelay(3)) alone: the inbox of one key",
            lambda: [RandomDelay(UniformDelay(3), generator=_gen(1))],
        ),
        Scenario(
            "delay_one_key_inbox_retimers",
            "RandomDelay(UniformDelay(3), inbox=True) read by lazy, ordered, unordered and newest (with_reward)",
            lambda: _all_retimers(inbox=True),
        ),
        Scenario(
            "delay_one_key_no_inbox",
            "the same with inbox=False: the re-timers read the packets directly",
            lambda: _all_retimers(inbox=False),
        ),
        Scenario(
            "delay_several_keys_inbox",
            "one packet of float32 [2], uint8 [2, 2] and float32 [2] keys, inbox=True, lazy and newest",
            lambda: _several_keys(inbox=True),
            env=_COMPOSITE,
        ),
        Scenario(
            "delay_several_keys_no_inbox",
            "the same with inbox=False",
            lambda: _several_keys(inbox=False),
            env=_COMPOSITE,
        ),
        # -- re-timers -------------------------------------------------------------------------------
        *_retimer_scenarios(),
        Scenario(
            "env_truncated",
            "episodes ending truncated (terminated stays False): lazy and ordered with_reward",
            lambda: [
                RandomDelay(_trace()),
                LazyRetiming(with_reward=True, del_keys=False),
                OrderedRetiming(with_reward=True),
            ],
            env={"truncate": True},
        ),
        Scenario(
            "lazy_o_max_above",
            "LazyRetiming(o_max=5) over delays bounded by 3",
            lambda: [RandomDelay(_trace()), LazyRetiming(5, with_reward=True)],
        ),
        Scenario(
            "lazy_o_max_below_hold",
            'LazyRetiming(o_max=1, on_missing="hold") over delays bounded by 3 (later packets are missing)',
            lambda: [RandomDelay(_trace()), LazyRetiming(1, on_missing="hold", with_reward=True)],
        ),
        Scenario(
            "lazy_actions",
            "LazyRetiming(augmented=False, action_history=True, with_reward=True)",
            lambda: [RandomDelay(_trace()), LazyRetiming(augmented=False, action_history=True, with_reward=True)],
        ),
        Scenario(
            "lazy_auto",
            'LazyRetiming("auto", o_cap=5, warmup=6, on_missing="hold") over UniformDelay(2): the estimate freezes mid-rollout',
            lambda: [
                RandomDelay(UniformDelay(2), generator=_gen(3)),
                LazyRetiming("auto", o_cap=5, warmup=6, on_missing="hold", with_reward=True),
            ],
            extra=_estimate,
        ),
        Scenario(
            "lazy_auto_estimate",
            'LazyRetiming("auto", o_cap=4, estimate=2, on_missing="hold") over the traces (bound 3)',
            lambda: [RandomDelay(_trace()), LazyRetiming("auto", o_cap=4, estimate=2, on_missing="hold")],
            extra=_estimate,
        ),
        Scenario(
            "lazy_lossy_error",
            'LazyRetiming (on_missing="error") over LossyDelay(UniformDelay(2), 0.04): the lost packet error',
            lambda: [RandomDelay(LossyDelay(UniformDelay(2), 0.04), generator=_gen(21)), LazyRetiming()],
        ),
        Scenario(
            "ordered_lossy_error",
            "OrderedRetiming over LossyDelay(UniformDelay(2), 0.04): the lost packet error",
            lambda: [RandomDelay(LossyDelay(UniformDelay(2), 0.04), generator=_gen(21)), OrderedRetiming()],
        ),
        Scenario(
            "lazy_lossy_hold",
            'LazyRetiming(on_missing="hold") over LossyDelay(UniformDelay(2), 0.15)',
            lambda: [
                RandomDelay(LossyDelay(UniformDelay(2), 0.15), generator=_gen(22)),
                LazyRetiming(on_missing="hold", with_reward=True),
            ],
        ),
        Scenario(
            "lazy_lossy_predict",
            'LazyRetiming(on_missing="predict", forward_model=f(s, a) = s + 100 a_0) over LossyDelay(UniformDelay(2), 0.15)',
            lambda: [
                RandomDelay(LossyDelay(UniformDelay(2), 0.15), generator=_gen(22)),
                LazyRetiming(on_missing="predict", forward_model=ShiftModel(), with_reward=True),
            ],
        ),
        # -- action delays ---------------------------------------------------------------------------
        Scenario(
            "action_newest_uniform",
            "RandomActionDelay(UniformDelay(2)): the applied action in last_action",
            lambda: [RandomActionDelay(UniformDelay(2), generator=_gen(4))],
            env={"echo_action": True},
        ),
        Scenario(
            "action_newest_trace",
            "RandomActionDelay over the fixed per-row traces",
            lambda: [RandomActionDelay(_trace())],
            env={"echo_action": True},
        ),
        Scenario(
            "action_lazy",
            "LazyActuation(UniformDelay(2)), RandomDelay(UniformDelay(2)) of observation and last_action, "
            'LazyRetiming(pending_key=("actuator", "pending")) and LazyRetiming(4) (the total delay)',
            lambda: [
                LazyActuation(UniformDelay(2), generator=_gen(5)),
                RandomDelay(UniformDelay(2), in_keys=["observation", "last_action"], generator=_gen(6)),
                LazyRetiming(pending_key=_PENDING, with_reward=True, del_keys=False),
                LazyRetiming(4, out_prefix="total", with_reward=True),
            ],
            env={"echo_action": True},
        ),
        # -- delay models (the inbox kept: it shows the draws) ----------------------------------------
        Scenario(
            "model_constant",
            "ConstantDelay(2), lazy and newest",
            _with_inbox(
                lambda: ConstantDelay(2),
                lambda: LazyRetiming(del_keys=False),
                lambda: NewestRetiming(with_reward=True, del_keys=False),
            ),
        ),
        Scenario(
            "model_uniform_global",
            "UniformDelay(3) drawn from torch's global RNG (generator=None), and the next global draws",
            lambda: [RandomDelay(UniformDelay(3)), LazyRetiming(del_keys=False)],
            seed=7,
            extra=_global_after,
        ),
        Scenario(
            "model_uniform_fork",
            'UniformDelay(3) with generator="fork", and the next global draws (one draw per full reset)',
            lambda: [RandomDelay(UniformDelay(3), generator="fork"), LazyRetiming(del_keys=False)],
            seed=7,
            extra=_global_after,
        ),
        Scenario(
            "model_categorical",
            "CategoricalDelay([0.5, 0.2, 0.2, 0.1]), lazy and newest",
            _with_inbox(
                lambda: CategoricalDelay([0.5, 0.2, 0.2, 0.1]),
                lambda: LazyRetiming(del_keys=False),
                lambda: NewestRetiming(with_reward=True, del_keys=False),
            ),
        ),
        Scenario(
            "model_geometric",
            "TruncatedGeometricDelay(3, 0.4), lazy and newest",
            _with_inbox(
                lambda: TruncatedGeometricDelay(3, 0.4),
                lambda: LazyRetiming(del_keys=False),
                lambda: NewestRetiming(with_reward=True, del_keys=False),
            ),
        ),
        Scenario(
            "model_markov",
            "MarkovModulatedDelay (two regimes, its state kept across resets), lazy and newest",
            _with_inbox(
                lambda: MarkovModulatedDelay(**_MARKOV),
                lambda: LazyRetiming(del_keys=False),
                lambda: NewestRetiming(with_reward=True, del_keys=False),
            ),
        ),
        Scenario(
            "model_lossy_markov",
            'LossyDelay(MarkovModulatedDelay, 0.1), LazyRetiming(on_missing="hold")',
            _with_inbox(
                lambda: LossyDelay(MarkovModulatedDelay(**_MARKOV), 0.1),
                lambda: LazyRetiming(on_missing="hold", with_reward=True, del_keys=False),
            ),
        ),
        Scenario(
            "model_trace_lost",
            'TraceDelay(TRACE_ROWS, lost=TRACE_LOST), LazyRetiming(on_missing="hold")',
            _with_inbox(
                lambda: _trace(lost=[list(r) for r in TRACE_LOST]),
                lambda: LazyRetiming(on_missing="hold", with_reward=True, del_keys=False),
            ),
        ),
    ]
}


def make_env(scenario: Scenario, env: str = "counting", device=None) -> TransformedEnv:
    """The scenario's transforms on a fresh counting env.

    Args:
        scenario (Scenario): the scenario.
        env (str, optional): ``"counting"`` (:class:`~lazy_torchrl.envs.StepCountingEnv`, what the
            references were recorded on) or ``"batched"`` (:class:`~lazy_torchrl.envs.BatchedCountingEnv`).
            Defaults to ``"counting"``.
        device (torch.device or str, optional): the batched env's device. Defaults to the CPU.

    Examples:
        >>> from tests.transforms.parity.scenarios import SCENARIOS, make_env
        >>> make_env(SCENARIOS["retimer_lazy"], "batched").batch_size
        torch.Size([4])
    """
    kwargs = dict(max_steps=MAX_STEPS, obs_dim=2, action_dim=2, **scenario.env)
    if env == "counting":
        if device is not None and torch.device(device).type != "cpu":
            raise ValueError(f"StepCountingEnv runs on the CPU only, got device={device!r}.")
        base = StepCountingEnv(batch_size=[ROWS], **kwargs)
    elif env == "batched":
        base = BatchedCountingEnv(batch_size=ROWS, device=device, **kwargs)
    else:
        raise ValueError(f"env must be one of {ENVS}, got env={env!r}.")
    return TransformedEnv(base, Compose(*scenario.transforms()))


def rollout(env, steps: int = STEPS, resets: dict = RESETS) -> tuple[list, dict | None]:
    """Step ``env`` ``steps`` times with :class:`StepPolicy`, resetting as :data:`RESETS` says.

    Args:
        env: the env (freshly built: its first reset starts here).
        steps (int, optional): the frames. Defaults to :data:`STEPS`.
        resets (dict, optional): the schedule. Defaults to :data:`RESETS`.

    Returns:
        The frames (each a step's output, ``"next"`` included) and, if a ``RuntimeError`` stopped
        the rollout, ``{"frame": index of the step (or of the reset after that many frames),
        "phase": "step" or "reset", "type": its class name, "message": its message}``.

    Examples:
        >>> from tests.transforms.parity.scenarios import SCENARIOS, make_env, rollout
        >>> frames, error = rollout(make_env(SCENARIOS["lazy_lossy_error"]))
        >>> error["type"], len(frames) == error["frame"]
        ('RuntimeError', True)
    """
    policy = StepPolicy(act_dim=env.action_spec.shape[-1], batch=ROWS)
    frames, phase = [], "reset"
    try:
        td = env.reset()
        for t in range(steps):
            phase = "step"
            td = env.step(policy(td))
            frames.append(td.clone())
            td = step_mdp(td, keep_other=True)
            phase = "reset"
            if t in resets and resets[t] is None:
                td = env.reset()
                continue
            mask = td.get("done").clone()
            if t in resets:
                mask |= torch.tensor(resets[t], device=mask.device).reshape(mask.shape)
            if mask.all() and mask.device.type != "cpu":
                # on an accelerator a "_reset" mask is a partial reset even when it sets every row (no
                # value is read back): the reset that restarts every row is one without a mask
                td = env.reset()
            elif mask.any():
                td.set("_reset", mask)
                td = env.reset(td).exclude("_reset")
    except RuntimeError as err:
        return frames, {"frame": len(frames), "phase": phase, "type": type(err).__name__, "message": str(err)}
    return frames, None


def flatten(td) -> dict[str, torch.Tensor]:
    """Every leaf of ``td`` under its key joined by ``"/"`` (``("next", "lazy", "valid")`` -> ``"next/lazy/valid"``).

    Args:
        td (TensorDictBase): the data.

    Examples:
        >>> from tensordict import TensorDict
        >>> import torch
        >>> sorted(flatten(TensorDict(a=torch.zeros(1), b={"c": torch.ones(1)})))
        ['a', 'b/c']
    """
    return {"/".join((k,) if isinstance(k, str) else k): v for k, v in td.items(True, True)}


def run(scenario: Scenario, env: str = "counting", device=None) -> dict:
    """Replay a scenario: its outputs and what else it records.

    Args:
        scenario (Scenario): the scenario.
        env (str, optional): the env to replay it on (see :func:`make_env`). Defaults to ``"counting"``.
        device (torch.device or str, optional): the batched env's device. Defaults to the CPU.

    Returns:
        ``{"keys": {name: tensor [frames, ROWS, ...]}, "meta": {"error": ..., **extra}}`` (see
        :func:`rollout` for the error, None without one).

    Examples:
        >>> from tests.transforms.parity.scenarios import SCENARIOS, run
        >>> out = run(SCENARIOS["retimer_lazy"])
        >>> out["keys"]["lazy/observation"].shape, out["meta"]["error"]
        (torch.Size([30, 4, 2]), None)
    """
    e = make_env(scenario, env, device)
    torch.manual_seed(scenario.seed)
    frames, error = rollout(e)
    keys = flatten(torch.stack(frames, 0)) if frames else {}
    meta = {"error": error}
    if scenario.extra is not None:
        meta.update(scenario.extra(e))
    return {"keys": keys, "meta": meta}
