"""Plain-Python reference re-timers and small helpers shared by the re-timer tests.

The reference functions are written from the definitions in docs/concepts.md (sections "Time and
indexing" and "Re-timing"), with loops and lists, independently of the package code:

* lazy: at step ``t >= o`` the agent uses ``s_{t-o}``;
* ordered: ``tau(s_0) = o_0``, ``tau(s_n) = max(n + o_n, tau(s_{n-1}) + 1)``; the agent keeps
  using ``s_m`` until ``s_{m+1}`` has arrived (:func:`ordered_schedule` simulates that rule step
  by step, :func:`ordered_tau` evaluates the closed formula; the tests check they agree);
* unordered (``order="arrival"``): every arrived state used once, one per step, in arrival order
  (same-step arrivals oldest first), the last one held while none waits;
* unordered_latest (``order="latest"``): the most recently arrived state (ties: the newest
  generation), held until another arrives;
* newest: the newest-generated state that has arrived so far; its reward is the sum of the packet
  rewards of the states it newly covers (0 when it keeps its state).

Each schedule is a list, one :class:`Used` per step ``t = 0 .. horizon`` of one episode.
:func:`expected_stream` turns schedules into the per-frame values a ``rollout`` of
``StepCountingEnv`` (observation of ``s_n`` = ``n``, packet reward of ``s_n`` = ``n``) must show,
across auto-resets, where the trace restarts at every episode.

The second half holds test fixtures, not references: a step-encoding policy, a transform that
scrambles the undelayed observation, one that loses packets, an env builder, and the checks that
``test_lazy.py``, ``test_ordered.py`` and ``test_unordered.py`` each run on their re-timer
(reference comparison over random traces, privileged observation, batched vs unbatched,
``del_keys``).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import check_env_specs, step_mdp

from lazy_torchrl import RandomDelay, TraceDelay
from lazy_torchrl.envs import StepCountingEnv
from tests._factories import TRACE as _FACTORY_TRACE

__all__ = [
    "OUTPUT_KEYS",
    "PREFIX",
    "TRACE",
    "DropPackets",
    "ScrambleObservation",
    "StepPolicy",
    "Used",
    "assert_matches_reference",
    "batched_equals_unbatched",
    "del_keys_behaviour",
    "delayed_env",
    "episode_delays",
    "expected_stream",
    "latest_schedule",
    "lazy_schedule",
    "newest_schedule",
    "ordered_schedule",
    "ordered_tau",
    "random_reference_check",
    "schedule",
    "scrambled_equals_plain",
    "step_of_runtime_error",
    "steps_view",
    "unordered_schedule",
]


#: the paper's Appendix E delays of s_0 .. s_6 (o_max = 3)
TRACE = list(_FACTORY_TRACE)


def steps_view(td, key):
    """Values at steps 0..N of an N-frame rollout of one episode: roots then the last "next"."""
    return torch.cat([td[key], td["next", key][-1:]], 0)


@dataclass(frozen=True)
class Used:
    """What an agent uses at one step: the generation index (None if nothing yet) and flags."""

    used: int | None
    age: int
    fresh: bool

    @property
    def valid(self) -> bool:
        return self.used is not None


def episode_delays(trace, length: int) -> list[int]:
    """Delays of ``s_0 .. s_length`` of one episode: ``trace[n % len(trace)]``."""
    trace = list(trace)
    return [int(trace[n % len(trace)]) for n in range(length + 1)]


def _arrivals_at(delays: list[int], t: int) -> list[int]:
    """Generations arriving exactly at step ``t`` (only states already generated, ``n <= t``)."""
    return [n for n in range(min(t, len(delays) - 1) + 1) if n + delays[n] == t]


def lazy_schedule(delays: list[int], o: int) -> list[Used]:
    """The lazy agent: ``s_{t-o}`` from ``t = o`` on (its age is always ``o``); never "fresh"."""
    out = []
    for t in range(len(delays)):
        out.append(Used(t - o, o, False) if t >= o else Used(None, 0, False))
    return out


def ordered_schedule(delays: list[int]) -> list[Used]:
    """The ordered agent, simulated: keep ``s_m`` until ``s_{m+1}`` has arrived, one new state a step."""
    out = []
    arrived: set[int] = set()
    m = None
    for t in range(len(delays)):
        arrived.update(_arrivals_at(delays, t))
        nxt = 0 if m is None else m + 1
        fresh = nxt in arrived
        if fresh:
            m = nxt
        out.append(Used(m, 0 if m is None else t - m, fresh))
    return out


def ordered_tau(delays: list[int]) -> list[int]:
    """``tau(s_n) = max(n + o_n, tau(s_{n-1}) + 1)``, the step at which ``s_n`` is first used."""
    taus: list[int] = []
    for n, o in enumerate(delays):
        tau = n + o
        if taus:
            tau = max(tau, taus[-1] + 1)
        taus.append(tau)
    return taus


def unordered_schedule(delays: list[int]) -> list[Used]:
    """The paper's unordered agent: a queue of arrived states, one taken per step, else hold."""
    out = []
    queue: list[int] = []
    m = None
    for t in range(len(delays)):
        queue += sorted(_arrivals_at(delays, t))  # same-step arrivals: oldest generation first
        fresh = bool(queue)
        if fresh:
            m = queue.pop(0)
        out.append(Used(m, 0 if m is None else t - m, fresh))
    return out


def latest_schedule(delays: list[int]) -> list[Used]:
    """``order="latest"``: switch to the newest of the states arriving now, else hold."""
    out = []
    m = None
    for t in range(len(delays)):
        arriving = _arrivals_at(delays, t)
        if arriving:
            m = max(arriving)
        out.append(Used(m, 0 if m is None else t - m, bool(arriving)))
    return out


def newest_schedule(delays: list[int]) -> list[Used]:
    """rlrd's agent: the newest-generated state among all that have arrived so far."""
    out = []
    arrived: set[int] = set()
    m = None
    for t in range(len(delays)):
        arrived.update(_arrivals_at(delays, t))
        fresh = bool(arrived) and (m is None or max(arrived) > m)
        if fresh:
            m = max(arrived)
        out.append(Used(m, 0 if m is None else t - m, fresh))
    return out


SCHEDULES = {
    "ordered": ordered_schedule,
    "unordered": unordered_schedule,
    "unordered_latest": latest_schedule,
    "newest": newest_schedule,
}

#: the output prefix of each kind (both unordered orders write under "unordered")
PREFIX = {
    "lazy": "lazy",
    "ordered": "ordered",
    "unordered": "unordered",
    "unordered_latest": "unordered",
    "newest": "newest",
}


def schedule(kind: str, delays: list[int], o: int) -> list[Used]:
    if kind == "lazy":
        return lazy_schedule(delays, o)
    return SCHEDULES[kind](delays)


def slots_of(kind: str, o: int) -> int:
    """Action slots of the augmented vector: ``o`` (lazy, ordered, newest) or ``2 o`` (unordered)."""
    return 2 * o if PREFIX[kind] == "unordered" else o


def _augmented(
    kind: str, u: Used, t: int, o: int, actions: list[list[float]], obs_dim: int, act_dim: int
) -> list[float]:
    """The augmented vector at step ``t`` of an episode whose step-``j`` action is ``actions[j]``."""
    slots = slots_of(kind, o)
    dim = obs_dim + slots * act_dim + (0 if kind == "lazy" else 1)
    if not u.valid:
        return [0.0] * dim
    vec = [float(u.used)] * obs_dim
    for i in range(slots):
        j = t - slots + i  # slot i holds a_j, oldest first
        keep = j >= 0 if kind == "lazy" else j >= u.used
        vec += list(actions[j]) if keep else [0.0] * act_dim
    if kind != "lazy":
        vec.append(float(u.age))
    assert len(vec) == dim
    return vec


def expected_stream(
    kind: str,
    trace,
    max_steps: int,
    frames: int,
    o: int,
    actions: list[list[float]],
    obs_dim: int = 1,
    terminal: bool = True,
) -> dict[str, dict[str, list]]:
    """Per-frame values of ``env.rollout(frames, break_when_any_done=False)`` on ``StepCountingEnv``.

    Frame ``k`` is step ``t = k % max_steps`` of episode ``k // max_steps``; its root holds the
    outputs at step ``t`` and its ``"next"`` those at step ``t + 1``. ``actions[k]`` is the action
    applied at frame ``k``. Returns ``{"root": {...}, "next": {...}}`` with lists of
    observation, augmented, valid, reward, terminated, and (held re-timers) age, fresh.
    """
    act_dim = len(actions[0])
    out = {
        part: {k: [] for k in ("observation", "augmented", "valid", "reward", "terminated", "age", "fresh")}
        for part in ("root", "next")
    }
    delays = episode_delays(trace, max_steps)
    sched = schedule(kind, delays, o)
    for k in range(frames):
        e, t = divmod(k, max_steps)
        ep_actions = actions[e * max_steps : (e + 1) * max_steps]
        for part, step in (("root", t), ("next", t + 1)):
            u = sched[step]
            d = out[part]
            n = u.used if u.valid else 0
            d["observation"].append([float(n)] * obs_dim)
            d["augmented"].append(_augmented(kind, u, step, o, ep_actions, obs_dim, act_dim))
            d["valid"].append([u.valid])
            if kind == "newest":  # the packet rewards (s_j carries j) of the states newly covered
                before = [v.used for v in sched[:step] if v.valid]
                first = before[-1] + 1 if before else 0
                d["reward"].append([float(sum(range(first, n + 1))) if u.fresh else 0.0])
            else:
                d["reward"].append([float(n)])
            d["terminated"].append([terminal and u.valid and u.used == max_steps])
            d["age"].append([u.age])
            d["fresh"].append([u.fresh])
    return out


# -- fixtures -------------------------------------------------------------------------------------
class StepPolicy:
    """A policy whose action encodes the frame: frame ``k`` applies ``[(k+1)/100, -(k+1)/100, ...]``.

    Row ``r`` of a batched env adds ``r / 1000`` (an unbatched env plays row ``row``). ``actions``
    keeps what was applied, as lists (unbatched: ``actions[k]``; batched: ``actions[k][r]``).
    """

    def __init__(self, act_dim: int = 1, batch: int | None = None, row: int = 0):
        self.act_dim = act_dim
        self.batch = batch
        self.row = row
        self.k = 0
        self.actions: list = []

    def value(self, k: int, r: int = 0) -> list[float]:
        base = (k + 1) / 100 + r / 1000
        return [base if i % 2 == 0 else -base for i in range(self.act_dim)]

    def __call__(self, td):
        if self.batch is None:
            a = self.value(self.k, self.row)
        else:
            a = [self.value(self.k, r) for r in range(self.batch)]
        self.actions.append(a)
        td.set("action", torch.tensor(a, dtype=torch.float32))
        self.k += 1
        return td


class ScrambleObservation(Transform):
    """Overwrites the undelayed ``"observation"`` with noise at every reset and step."""

    def __init__(self, seed: int = 0):
        super().__init__(in_keys=[], out_keys=[])
        self.gen = torch.Generator().manual_seed(seed)

    def _scramble(self, td):
        obs = td.get("observation")
        td.set("observation", 100 * torch.randn(obs.shape, generator=self.gen, dtype=obs.dtype) + 7)
        return td

    def _reset(self, tensordict, tensordict_reset):
        return self._scramble(tensordict_reset)

    def _step(self, tensordict, next_tensordict):
        return self._scramble(next_tensordict)


class DropPackets(Transform):
    """Loses packets in ``("delay", "inbox_mask")``: all of them, or the one of generation ``n``.

    Meant for ``StepCountingEnv``, whose (true) observation is the step index ``t``; the packet of
    ``s_n`` sits in slot ``t - n`` at the step it arrives.
    """

    def __init__(self, generation: int | None = None, prefix: str = "delay"):
        super().__init__(in_keys=[], out_keys=[])
        self.generation = generation
        self.prefix = prefix

    def _drop(self, td):
        key = (self.prefix, "inbox_mask")
        mask = td.get(key)
        if self.generation is None:
            td.set(key, torch.zeros_like(mask))
            return td
        t = td.get("observation")[..., 0].to(torch.int64)
        slot = (t - self.generation).unsqueeze(-1)
        hit = torch.arange(mask.shape[-1]) == slot
        td.set(key, mask & ~hit)
        return td

    def _reset(self, tensordict, tensordict_reset):
        return self._drop(tensordict_reset)

    def _step(self, tensordict, next_tensordict):
        return self._drop(next_tensordict)


# -- building and checking rollouts -----------------------------------------------------------------
def delayed_env(retimers, delay, max_steps=1000, *, obs_dim=1, action_dim=1, batch_size=(), between=()):
    """``StepCountingEnv`` + ``Compose(RandomDelay(delay), *between, *retimers)``."""
    if not isinstance(retimers, (list, tuple)):
        retimers = [retimers]
    base = StepCountingEnv(max_steps=max_steps, obs_dim=obs_dim, action_dim=action_dim, batch_size=batch_size)
    return TransformedEnv(base, Compose(RandomDelay(delay), *between, *retimers))


_HELD_KEYS = ("observation", "augmented", "valid", "age", "fresh")
OUTPUT_KEYS = {
    "lazy": ("observation", "augmented", "valid"),
    "ordered": _HELD_KEYS,
    "unordered": _HELD_KEYS,
    "unordered_latest": _HELD_KEYS,
    "newest": _HELD_KEYS,
}


def assert_matches_reference(td, kind, trace, max_steps, o, actions, *, obs_dim=1, with_reward=False):
    """Compare an unbatched rollout ``td`` (``[frames]``) with :func:`expected_stream`."""
    prefix = PREFIX[kind]
    frames = td.batch_size[0]
    exp = expected_stream(kind, trace, max_steps, frames, o, actions, obs_dim=obs_dim)
    keys = OUTPUT_KEYS[kind] + (("reward", "terminated") if with_reward else ())
    for part, root in (("root", ()), ("next", ("next",))):
        for key in keys:
            got = td[root + (prefix, key)]
            want = torch.tensor(exp[part][key], dtype=got.dtype)
            if not torch.equal(got, want):
                bad = (got != want).reshape(frames, -1).any(-1).nonzero().flatten().tolist()
                raise AssertionError(
                    f"{kind} {part} {key!r} differs at frames {bad} (trace={list(trace)}, max_steps={max_steps}, o={o}):\n"
                    f"got  {got[bad].tolist()}\nwant {want[bad].tolist()}"
                )


def random_reference_check(kind: str, cls, seed: int, groups: int = 20, rows: int = 10, frames: int = 30) -> int:
    """Many random traces (``groups`` batched envs of ``rows`` rows, a 2-D trace each) vs the reference.

    Each group draws the delay bound ``o_max`` (0, 1, 2, 3 or 5), a re-timer ``o`` of ``o_max`` or
    more, an episode length (short, so that rollouts cross several resets) and a trace length
    (shorter or longer than the episode). Returns the number of traces checked.
    """
    rng = random.Random(seed)
    checked = 0
    for g in range(groups):
        o_max = [0, 1, 2, 3, 5][g % 5]
        o = o_max + rng.choice([0, 0, 1, 2])
        max_steps = rng.randint(1, 12)
        length = rng.randint(1, 20)
        act_dim = rng.choice([1, 2])
        obs_dim = rng.choice([1, 2])
        traces = [[rng.randint(0, o_max) for _ in range(length)] for _ in range(rows)]
        env = delayed_env(
            cls(o, with_reward=True),
            TraceDelay(traces, o_max=o_max),
            max_steps,
            obs_dim=obs_dim,
            action_dim=act_dim,
            batch_size=[rows],
        )
        policy = StepPolicy(act_dim, batch=rows)
        td = env.rollout(frames, policy, break_when_any_done=False)
        for r in range(rows):
            actions = [a[r] for a in policy.actions]
            assert_matches_reference(td[r], kind, traces[r], max_steps, o, actions, obs_dim=obs_dim, with_reward=True)
            checked += 1
    return checked


def scrambled_equals_plain(cls, kind: str, delay_factory, frames: int = 40, max_steps: int = 13) -> None:
    """The re-timed stream (and the actions of a policy reading it) ignore the undelayed observation."""

    def run(scramble: bool):
        torch.manual_seed(0)  # the delays come from the global RNG; the scrambler has its own
        between = [ScrambleObservation(seed=1)] if scramble else []
        env = delayed_env(cls(), delay_factory(), max_steps, obs_dim=2, action_dim=2, between=between)
        k = [0]

        def policy(td):  # reads only the re-timed augmented vector (and its own frame counter)
            aug = td.get((PREFIX[kind], "augmented"))
            a = torch.tanh(0.1 * aug.sum() + torch.tensor([0.01, -0.02]) * k[0])
            k[0] += 1
            return td.set("action", a)

        return env.rollout(frames, policy, break_when_any_done=False)

    plain, scrambled = run(False), run(True)
    assert not torch.equal(plain["observation"], scrambled["observation"])  # the scrambler bites
    assert not torch.equal(plain["next", "observation"], scrambled["next", "observation"])
    assert torch.equal(plain["action"], scrambled["action"])
    for key in OUTPUT_KEYS[kind]:
        assert torch.equal(plain[PREFIX[kind], key], scrambled[PREFIX[kind], key]), key
        assert torch.equal(plain["next", PREFIX[kind], key], scrambled["next", PREFIX[kind], key]), key
    # not vacuous: the stream does carry states
    assert plain[PREFIX[kind], "valid"].any() and plain[PREFIX[kind], "observation"].abs().sum() > 0


def step_of_runtime_error(env, max_steps: int = 30):
    """Reset then step ``env`` until it raises ``RuntimeError``; the step index (0 = reset) or None."""
    try:
        td = env.reset()
    except RuntimeError:
        return 0
    for t in range(1, max_steps + 1):
        td.set("action", torch.zeros(env.action_spec.shape))
        try:
            td = env.step(td)
        except RuntimeError as err:
            assert "lost packet" in str(err), str(err)  # noqa: PT017 (a helper returning the step)
            return t
        td = step_mdp(td)
    return None


def batched_equals_unbatched(cls, kind: str, frames: int = 24, max_steps: int = 9) -> None:
    """``StepCountingEnv(batch_size=[3])`` gives, row by row, the unbatched streams.

    First with one 1-D trace shared by the rows, then with a 2-D trace (one row each); row ``r``
    of the batched policy plays the actions the unbatched policy ``StepPolicy(row=r)`` plays.
    """
    trace = [2, 1, 2, 3, 1, 0, 3]
    rows2d = [[2, 1, 2, 3, 1, 0, 3], [0, 0, 3, 3, 1, 2, 0], [3, 2, 1, 0, 3, 2, 1]]
    keys = [(PREFIX[kind], k) for k in OUTPUT_KEYS[kind]] + [("delay", "inbox"), ("delay", "inbox_mask")]
    for batched_delay, row_delay in (
        (lambda: TraceDelay(trace), lambda r: TraceDelay(trace)),
        (lambda: TraceDelay(rows2d), lambda r: TraceDelay(rows2d[r], o_max=3)),
    ):
        env = delayed_env(
            cls(with_reward=True, del_keys=False), batched_delay(), max_steps, obs_dim=2, action_dim=2, batch_size=[3]
        )
        tdb = env.rollout(frames, StepPolicy(2, batch=3), break_when_any_done=False)
        assert tdb.batch_size == (3, frames)
        for r in range(3):
            env1 = delayed_env(cls(with_reward=True, del_keys=False), row_delay(r), max_steps, obs_dim=2, action_dim=2)
            tdu = env1.rollout(frames, StepPolicy(2, row=r), break_when_any_done=False)
            assert torch.equal(tdb[r]["action"], tdu["action"])
            for key in keys + [(PREFIX[kind], "reward"), (PREFIX[kind], "terminated")]:
                for root in ((), ("next",)):
                    assert torch.equal(tdb[r][root + key], tdu[root + key]), (r, root + key)


def del_keys_behaviour(cls, kind: str) -> None:
    """By default a re-timer removes the inbox keys it consumed (outputs and specs); with
    ``del_keys=False`` it keeps them, and a second re-timer can read the same inbox. The re-timed
    outputs are the same either way."""

    def run(retimers):
        env = delayed_env(retimers, TraceDelay([2, 1, 2, 3, 1, 0, 3]), 6)
        check_env_specs(env)
        return env, env.rollout(14, StepPolicy(1), break_when_any_done=False)

    env, td = run([cls()])
    assert "delay" not in td.keys() and "delay" not in td["next"].keys()
    assert "delay" not in env.observation_spec.keys()
    env_k, td_k = run([cls(del_keys=False)])
    assert ("delay", "inbox_mask") in td_k["next"].keys(True) and ("delay", "inbox") in env_k.observation_spec.keys(
        True
    )
    # a second re-timer after one that keeps the inbox
    _, td_2 = run([cls(del_keys=False, out_prefix="first"), cls()])
    for key in OUTPUT_KEYS[kind]:
        for root in ((), ("next",)):
            assert torch.equal(td[root + (PREFIX[kind], key)], td_k[root + (PREFIX[kind], key)]), key
            assert torch.equal(td[root + (PREFIX[kind], key)], td_2[root + (PREFIX[kind], key)]), key
            assert torch.equal(td[root + (PREFIX[kind], key)], td_2[root + ("first", key)]), key
