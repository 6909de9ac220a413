"""Throughput: the delay transforms against the bare env, the BPQL update, the training loop.

Frames per second of ``GymEnv("HalfCheetah-v5")`` bare and wrapped in
``Compose(RandomDelay(UniformDelay(o), inbox=False), LazyRetiming())`` for o in {5, 10, 20} (the
packets passed to the re-timer directly, as the training factories build it), the same at o = 10
with the inbox keys written (``RandomDelay``'s default), each re-timer at o = 10, and the
transforms beyond the paper (held lost states, an estimated bound, ``RandomActionDelay``, lazy
actuation with the lazy agent), for a single env and for ``ParallelEnv(2)`` with the transforms
outside.
Rollouts use ``break_when_any_done=False`` (episodes reset inside the rollout) and the same
uniform random policy (``RandomPolicy``) for every variant. Variants run in
alternation (A/B/C/... then again), ``--reps`` times each, and the medians are compared, so slow
phases of a shared machine hit every variant alike. The ratio is delayed fps / bare fps of the
same batch: 1.0 means free.

The ``goals`` section measures the delay core against its goals side by side, in one run: on
``BatchedCountingEnv`` with ``B = 4096`` rows on the CPU (obs 17, act 6, ``o_max`` 10), the
microseconds per env-step that ``RandomDelay(inbox=False) + LazyRetiming`` add to the bare env,
beside those of :class:`MinimalLazyRing` (a minimal pure-torch ring buffer of the same lazy
semantics: the floor); and the frames/s ratio of ``lazy o=10`` to the bare env for a single
``GymEnv("HalfCheetah-v5")`` and for ``ParallelEnv(2)``.

Usage::

    python benchmarks/throughput.py            # all sections, human-readable table
    python benchmarks/throughput.py --section goals   # the delay core against its goals
    python benchmarks/throughput.py --section ring    # a LazyRetiming step against its ring length and the delay width
    python benchmarks/throughput.py --json     # the ratios as one JSON object
    python benchmarks/throughput.py --section single --reps 7
    python benchmarks/throughput.py --section update      # BPQL update steps/s (update_speed.py)
    python benchmarks/throughput.py --section training    # the recipe loop's steady-state frames/s

The run records the machine's load average before and after: other work running at the same
time (another benchmark, a build) makes every number slower and the ratios noisier.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

DELAYS = (5, 10, 20)
HERE = os.path.dirname(os.path.abspath(__file__))
RETIMERS = ("LazyRetiming", "OrderedRetiming", "UnorderedRetiming", "NewestRetiming")


def make_base():
    """The bare env (module-level so that ParallelEnv's spawned workers can import it)."""
    from torchrl.envs import GymEnv

    return GymEnv("HalfCheetah-v5")


def make_delayed_base():
    """The bare env with ``RandomDelay + LazyRetiming`` at ``o_max`` 10, built in a worker: the package's
    own ``ParallelEnv`` arrangement (``make_parallel_env``: the transforms inside the workers)."""
    return delayed(make_base(), 10)


def delayed(base, o: int, retimer: str = "LazyRetiming", *, inbox: bool = False, **kwargs):
    """``base`` wrapped in RandomDelay(UniformDelay(o), inbox=inbox) + the named re-timer (sharing ``base``)."""
    from torchrl.envs import Compose, TransformedEnv

    import lazy_torchrl

    return TransformedEnv(
        base,
        Compose(
            lazy_torchrl.RandomDelay(lazy_torchrl.UniformDelay(o), inbox=inbox),
            getattr(lazy_torchrl, retimer)(**kwargs),
        ),
    )


def actuated(base, o: int, a: int):
    """``base`` with lazy actuation (``a_max = a``) and the lazy agent (``o``), as ``make_env(action_delay=...)`` builds it."""
    from torchrl.envs import Compose, TransformedEnv

    from lazy_torchrl import LazyActuation, LazyRetiming, RandomDelay, UniformDelay
    from lazy_torchrl.envs import PENDING_KEY, TOTAL_PREFIX

    return TransformedEnv(
        base,
        Compose(
            LazyActuation(UniformDelay(a)),
            RandomDelay(UniformDelay(o), inbox=False),
            LazyRetiming(o, del_keys=False, pending_key=PENDING_KEY),
            LazyRetiming(o + a, out_prefix=TOTAL_PREFIX),
        ),
    )


#: the delay core's goals: B = 4096 CPU added us per env-step, x the minimal ring's; fps ratios to the bare env
GOALS = {"batched_us": 0.5, "batched_vs_minimal": 1.5, "single_ratio": 0.7, "parallel_ratio": 0.85}


def minimal_lazy_ring(o: int):
    """A :class:`MinimalLazyRing` of bound ``o`` (imported lazily: the module needs torchrl)."""
    from tensordict import TensorDict
    from torchrl.envs.transforms import Transform

    class MinimalLazyRing(Transform):
        """The lazy agent as a minimal ring buffer: the floor the delay core is measured against.

        The same semantics as ``RandomDelay(UniformDelay(o), inbox=False) + LazyRetiming()`` for
        one float key with i.i.d. delays drawn in blocks: a ring of the last ``o + 1`` states and
        their delays, a ring of the last ``o`` actions, ``s_{t-o}`` and ``[s_{t-o}, a_{t-o} ...
        a_{t-1}]`` once ``t >= o``, a lost packet flagged on the device; a Python int for the ring's
        head; no specs, no inbox, no state_dict support, no other delay model.
        """

        def __init__(self):
            super().__init__(
                in_keys=["observation"], out_keys=[("lazy", k) for k in ("observation", "augmented", "valid")]
            )
            self.o, self.w = o, o + 1

        def transform_observation_spec(self, observation_spec):
            from torchrl.data import Categorical, Unbounded

            batch, d = observation_spec.shape, observation_spec["observation"].shape[-1]
            a = self.parent.full_action_spec["action"].shape[-1]
            observation_spec[("lazy", "observation")] = Unbounded(shape=batch + (d,))
            observation_spec[("lazy", "augmented")] = Unbounded(shape=batch + (d + self.o * a,))
            observation_spec[("lazy", "valid")] = Categorical(2, shape=batch + (1,), dtype=torch.bool)
            return observation_spec

        def _reset(self, tensordict, tensordict_reset):
            obs = tensordict_reset["observation"]
            n, d = obs.shape
            reset = None if tensordict is None else tensordict.get("_reset", None)
            if getattr(self, "ring", None) is None or self.ring.shape[0] != n:
                a = self.parent.full_action_spec["action"].shape[-1]
                self.ring = torch.zeros(n, self.w, d)
                self.delays = torch.full((n, self.w), -1, dtype=torch.int64)
                self.acts = torch.zeros(n, self.o, a)
                self.steps = torch.zeros(n, dtype=torch.int64)
                self.lost = torch.zeros(n, dtype=torch.bool)
                self.head, self.block, self.pos = 0, None, 256
                reset = None
            rows = torch.ones(n, dtype=torch.bool) if reset is None else reset.reshape(n)
            for t in (self.ring, self.delays, self.acts, self.steps):
                t.masked_fill_(rows.reshape((-1,) + (1,) * (t.dim() - 1)), 0)
            slot = self.head % self.w
            self.ring[:, slot] = torch.where(rows[:, None], obs, self.ring[:, slot])
            self.delays[:, slot] = torch.where(rows, self._delay(n), self.delays[:, slot])
            return self._out(tensordict_reset)

        def _delay(self, n):
            if self.pos >= 256:
                self.block, self.pos = torch.randint(0, self.o + 1, (256, n)), 0
            self.pos += 1
            return self.block[self.pos - 1]

        def _step(self, tensordict, next_tensordict):
            n = self.steps.shape[0]
            self.head += 1
            self.steps += 1
            if self.o:
                self.acts[:, self.head % self.o] = tensordict["action"]
            slot = self.head % self.w
            self.ring[:, slot] = next_tensordict["observation"]
            self.delays[:, slot] = self._delay(n)
            return self._out(next_tensordict)

        def _out(self, td):
            n = self.steps.shape[0]
            slot = (self.head - self.o) % self.w
            valid = self.steps >= self.o
            self.lost |= valid & (self.delays[:, slot] > self.o)
            order = [(self.head + 1 + k) % self.o for k in range(self.o)]
            aug = torch.cat([self.ring[:, slot], self.acts[:, order].reshape(n, -1)], -1) * valid[:, None]
            td.set(
                "lazy",
                TensorDict(
                    {"observation": aug[:, : self.ring.shape[-1]], "augmented": aug, "valid": valid[:, None]},
                    batch_size=[n],
                ),
            )
            return td

    return MinimalLazyRing()


def goals_section(reps: int, rows: int = 4096, o: int = 10, steps: int = 100) -> dict:
    """The delay core against its goals, measured side by side (see the module docstring)."""
    from torchrl.envs import Compose, ParallelEnv, TransformedEnv

    from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
    from lazy_torchrl.envs import BatchedCountingEnv

    def batched():
        return BatchedCountingEnv(max_steps=10**9, obs_dim=17, action_dim=6, batch_size=rows)

    envs = {
        "bare": batched(),
        "core": TransformedEnv(batched(), Compose(RandomDelay(UniformDelay(o), inbox=False), LazyRetiming())),
        "minimal": TransformedEnv(batched(), minimal_lazy_ring(o)),
    }
    for name in ("core", "minimal"):  # the same outputs: the floor does the same work
        torch.manual_seed(0)
        a = envs[name].rollout(30, break_when_any_done=False)
        if name == "core":
            core_out = a["next", "lazy", "augmented"]
        elif not torch.equal(core_out, a["next", "lazy", "augmented"]):
            raise RuntimeError("MinimalLazyRing's outputs differ from RandomDelay + LazyRetiming's on the same draws")
    zero = torch.zeros(rows, 6)
    samples = {name: [] for name in envs}
    for env in envs.values():
        env.rollout(20, break_when_any_done=False)
    for _ in range(reps):
        for name, env in envs.items():
            td = env.reset()
            t0 = time.perf_counter()
            for _ in range(steps):
                td = env.step(td.set("action", zero))["next"]
            samples[name].append((time.perf_counter() - t0) / steps)
    t = {name: statistics.median(v) for name, v in samples.items()}
    core_us = (t["core"] - t["bare"]) * 1e6 / rows
    minimal_us = (t["minimal"] - t["bare"]) * 1e6 / rows
    out = {
        "batched": {
            "rows": rows,
            "o_max": o,
            "bare_us_per_env_step": round(t["bare"] * 1e6 / rows, 3),
            "core_us_added_per_env_step": round(core_us, 3),
            "minimal_us_added_per_env_step": round(minimal_us, 3),
            "core_vs_minimal": round(core_us / minimal_us, 2) if minimal_us > 0 else None,
        }
    }
    for kind in ("single", "parallel"):
        base = make_base() if kind == "single" else ParallelEnv(2, make_base)
        variants = {"bare": base, "lazy o=10": delayed(base, 10)}
        if kind == "single":  # TorchRL's floors: its wrapper alone, and the wrapper writing the lazy outputs
            variants.update({"TransformedEnv()": TransformedEnv(base), "outputs only": outputs_only(base)})
        else:  # the transforms inside the workers, as make_parallel_env builds them
            variants["lazy o=10 (inside)"] = ParallelEnv(2, make_delayed_base)
        try:
            fps = time_variants(variants, 1000 if kind == "single" else 500, reps, 1 if kind == "single" else 2)
        finally:
            if kind != "single":
                base.close()
                variants["lazy o=10 (inside)"].close()
        out[kind] = {"bare_fps": round(fps["bare"], 1), "ratio": round(fps["lazy o=10"] / fps["bare"], 3)}
        if kind == "single":
            out[kind]["wrapper_ratio"] = round(fps["TransformedEnv()"] / fps["bare"], 3)
            out[kind]["outputs_only_ratio"] = round(fps["outputs only"] / fps["bare"], 3)
        else:
            out[kind]["inside_ratio"] = round(fps["lazy o=10 (inside)"] / fps["bare"], 3)
    out["goals"] = {
        "batched_us": (out["batched"]["core_us_added_per_env_step"], GOALS["batched_us"]),
        "batched_vs_minimal": (out["batched"]["core_vs_minimal"], GOALS["batched_vs_minimal"]),
        "single_ratio": (out["single"]["ratio"], GOALS["single_ratio"]),
        "parallel_ratio": (out["parallel"]["ratio"], GOALS["parallel_ratio"]),
        "parallel_inside_ratio": (out["parallel"]["inside_ratio"], GOALS["parallel_ratio"]),
    }
    return out


def outputs_only(base, o: int = 10):
    """``base`` with a transform that does no delay work and only writes what ``LazyRetiming`` writes
    (``("lazy", "observation" | "augmented" | "valid")``, the same shapes, the same specs): the floor
    of any transform with these outputs in TorchRL's key layout."""
    from torchrl.envs import Compose, Transform, TransformedEnv

    from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay

    class OutputsOnly(Transform):
        def __init__(self, template):
            super().__init__()
            self.template = template

        def _step(self, tensordict, next_tensordict):
            return next_tensordict.set("lazy", self.template.clone())

        def _reset(self, tensordict, tensordict_reset):
            return self._step(tensordict, tensordict_reset)

        def transform_observation_spec(self, observation_spec):
            observation_spec["lazy"] = self.spec.clone()
            return observation_spec

    real = TransformedEnv(base, Compose(RandomDelay(UniformDelay(o), inbox=False), LazyRetiming()))
    template = real.reset()["lazy"].clone()
    floor = OutputsOnly(template)
    floor.spec = real.observation_spec["lazy"]
    return TransformedEnv(base, floor)


def variants(base):
    from torchrl.envs import TransformedEnv

    from lazy_torchrl import RandomActionDelay, UniformDelay

    # "TransformedEnv()" is the floor of any transform: TorchRL's wrapper with nothing inside
    out = {"bare": base, "TransformedEnv()": TransformedEnv(base)}
    for o in DELAYS:  # the packets passed directly (inbox=False), as the training factories build it
        out[f"lazy o={o}"] = delayed(base, o)
    out["lazy o=10, inbox keys"] = delayed(base, 10, inbox=True)  # RandomDelay's default: the inbox written
    for r in RETIMERS[1:]:
        out[f"{r.replace('Retiming', '').lower()} o=10"] = delayed(base, 10, r)
    # beyond the paper: held lost states, an estimated bound, random action delays, lazy actuation
    out["lazy o=10, hold"] = delayed(base, 10, on_missing="hold")
    out["lazy auto, o_cap=10"] = delayed(base, 10, o_max="auto", o_cap=10, on_missing="hold")
    out["RandomActionDelay a=3"] = TransformedEnv(base, RandomActionDelay(UniformDelay(3)))
    out["lazy o=10 + actuation a=3"] = actuated(base, 10, 3)
    return out


def time_variants(envs: dict, steps: int, reps: int, frames_per_step: int) -> dict:
    """Alternating timed rollouts with one uniform random policy; returns {name: median frames/s}."""
    from torchrl.envs.utils import RandomPolicy

    policy = RandomPolicy(envs["bare"].action_spec)
    for env in envs.values():  # warm-up: specs, caches, first reset
        env.rollout(50, policy, break_when_any_done=False)
    samples = {name: [] for name in envs}
    for _ in range(reps):
        for name, env in envs.items():
            t0 = time.perf_counter()
            env.rollout(steps, policy, break_when_any_done=False)
            samples[name].append(steps * frames_per_step / (time.perf_counter() - t0))
    return {name: statistics.median(v) for name, v in samples.items()}


def ring_section(reps: int, rows: int = 4096, obs_dim: int = 64, short: int = 4, long: int = 32, steps: int = 30):
    """A ``LazyRetiming`` step's time against its ring's length and against the delay's width, eager and
    compiled, timed in alternation (median of ``reps``).

    Three settings: the re-timer's bound and the delay's both ``short`` (ring ``short + 1`` slots, ``short + 1``
    packets in flight); the re-timer's bound ``long`` over the same delays (a ring of ``long + 1`` slots, the
    same packets in flight: flat when one slot is written per step); both ``long`` (the packets in flight
    grow too: each step checks every in-flight packet's arrival, ``O(B * (o_max + 1))`` small integers).
    """
    from torchrl.envs import Compose, TransformedEnv

    from lazy_torchrl import LazyRetiming, RandomDelay, UniformDelay
    from lazy_torchrl.envs import BatchedCountingEnv

    def build(o, d, compiled):
        base = BatchedCountingEnv(max_steps=[1000] * rows, obs_dim=obs_dim, action_dim=2)
        delay = RandomDelay(UniformDelay(d), generator=torch.Generator().manual_seed(1), inbox=False)
        env = TransformedEnv(base, Compose(delay, LazyRetiming(o, augmented=False, strict=False)))
        if compiled:
            for t in env.transform:
                t._step_kernel = torch.compile(t._step_kernel, fullgraph=True)
        td = env.reset().set("action", torch.zeros(rows, 2))
        for _ in range(2 * long + 2):  # compiles, and fills the rings
            td = env.step(td)["next"].set("action", td["action"])
        return env, td

    settings = [(short, short), (long, short), (long, long)]
    envs = {(o, d, c): build(o, d, c) for c in (False, True) for o, d in settings}
    times = {k: [] for k in envs}
    for _ in range(reps):
        for k, (env, td) in envs.items():
            start = time.perf_counter()
            for _ in range(steps):
                td = env.step(td)["next"].set("action", td["action"])
            times[k].append((time.perf_counter() - start) / steps)
            envs[k] = (env, td)
    med = {k: statistics.median(v) for k, v in times.items()}
    out = {"rows": rows, "obs_dim": obs_dim, "settings": []}
    for o, d in settings:
        out["settings"].append(
            {
                "ring_slots": o + 1,
                "in_flight": d + 1,
                "eager_ms": round(1e3 * med[(o, d, False)], 3),
                "compiled_ms": round(1e3 * med[(o, d, True)], 3),
            }
        )
    return out


def env_section(kind: str, reps: int) -> dict:
    from torchrl.envs import ParallelEnv

    if kind == "single":
        base, steps, fps_step = make_base(), 1000, 1
    else:
        base, steps, fps_step = ParallelEnv(2, make_base), 500, 2
    try:
        fps = time_variants(variants(base), steps, reps, fps_step)
    finally:
        if kind != "single":
            base.close()
    bare = fps["bare"]
    return {
        name: {
            "fps": round(v, 1),
            "ratio": round(v / bare, 3),
            "us_per_frame_added": round((1 / v - 1 / bare) * 1e6, 1),
        }
        for name, v in fps.items()
    }


def training_section(frames: int = 12_000, warmup: int = 2000) -> dict:
    """Steady-state training frames/s of the lazy-BPQL recipe's loop at UTD 1 (default config).

    Runs the recipe's factories and :class:`OffPolicyTrainer` on InvertedPendulum-v5 (uniform
    delays, o_max 5, 2 ParallelEnv workers, 256-256 networks, batch 256) and reports the median
    over the collection batches after ``warmup`` frames (each batch: collect 1000 frames, store
    the valid ones, one update per stored frame). No evaluation inside the timed batches.
    """

    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env, make_parallel_env
    from lazy_torchrl.trainers import TrainerConfig

    delay = {"kind": "uniform", "o_max": 5}
    train_env = make_parallel_env(2, "InvertedPendulum-v5", {}, delay, "lazy", num_threads=torch.get_num_threads())
    eval_env = make_env("InvertedPendulum-v5", {}, delay, "lazy")
    agent = make_sac_agent(eval_env)
    cfg = TrainerConfig(
        total_frames=frames,
        frames_per_batch=1000,
        update_after=1000,
        eval_every=frames,
        eval_episodes=1,
        eval_max_steps=10,
        checkpoint_every=0,
    )
    rb = make_replay_buffer(agent.buffer_keys, 1_000_000, 256, env=eval_env)
    collector = make_collector(
        train_env, agent.policy, rb, frames_per_batch=1000, total_frames=frames, init_random_frames=warmup
    )
    sys.path.insert(0, HERE)
    from training_loop import train_once

    trainer, _ = train_once(cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env)
    steady = [(n, u, s) for n, u, s in trainer.batch_times[warmup // 1000 :] if u > 0]
    fps = statistics.median(n / s for n, u, s in steady)
    ups = statistics.median(u / s for n, u, s in steady)
    return {
        "frames_per_s": round(fps, 1),
        "updates_per_s": round(ups, 1),
        "batches": len(steady),
        "updates_per_frame": round(sum(u for _, u, _ in steady) / sum(n for n, _, _ in steady), 3),
    }


def update_section(reps: int) -> dict:
    """Update steps/s of ``BPQLUpdater`` vs a plain-PyTorch update and stock SACLoss (update_speed.py)."""
    sys.path.insert(0, HERE)
    import update_speed

    return update_speed.run(reps=reps)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--section", choices=["goals", "ring", "single", "parallel", "update", "training", "all"], default="all"
    )
    parser.add_argument("--reps", type=int, default=7, help="timed rollouts per variant (median taken)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in this process")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    args = parser.parse_args(argv)
    if args.reps < 5:
        parser.error(f"--reps must be >= 5 for a meaningful median, got {args.reps}")
    torch.set_num_threads(args.threads)
    results = {"machine": {"cpus": os.cpu_count(), "torch_threads": args.threads, "loadavg_before": os.getloadavg()}}
    sections = ["goals", "single", "parallel", "update", "training"] if args.section == "all" else [args.section]
    for s in sections:
        if s == "goals":
            results[s] = goals_section(args.reps)
        elif s == "ring":
            results[s] = ring_section(args.reps)
        elif s == "update":
            results[s] = update_section(args.reps)
        elif s == "training":
            results[s] = training_section()
        else:
            results[s] = env_section(s, args.reps)
    results["machine"]["loadavg_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(results))
        return results
    print(
        f"# throughput, {args.reps} alternating reps per variant, median; load average before "
        f"{results['machine']['loadavg_before']}, after {results['machine']['loadavg_after']}"
    )
    for s in sections:
        if s == "ring":
            r = results[s]
            print(
                f"\n## a LazyRetiming step against its ring's length (B = {r['rows']}, |S| = {r['obs_dim']}), ms per step"
            )
            print(f"{'ring slots':>11}{'in flight':>11}{'eager':>9}{'compiled':>10}")
            for row in r["settings"]:
                print(f"{row['ring_slots']:>11}{row['in_flight']:>11}{row['eager_ms']:>9}{row['compiled_ms']:>10}")
            continue
        if s == "goals":
            r = results[s]
            b = r["batched"]
            print(
                f"\n## the delay core against its goals (other work may be running on this machine: "
                f"load average above)\nB = {b['rows']} on the CPU, o_max {b['o_max']}: bare env "
                f"{b['bare_us_per_env_step']} us/env-step; added by RandomDelay + LazyRetiming "
                f"{b['core_us_added_per_env_step']} us, by the minimal ring {b['minimal_us_added_per_env_step']} us"
            )
            for name, (got, goal) in r["goals"].items():
                better = got is not None and (got <= goal if name.startswith("batched") else got >= goal)
                sign = "<=" if name.startswith("batched") else ">="
                print(f"{name:<22}{got!s:>8}  goal {sign} {goal}  {'met' if better else 'NOT met'}")
            one = r["single"]
            print(
                f"single env, TorchRL's floors: its wrapper alone {one['wrapper_ratio']}, the wrapper writing the "
                f"lazy outputs and doing nothing else {one['outputs_only_ratio']}"
            )
            print(
                "ParallelEnv(2): parallel_ratio with the transforms outside the workers (on both rows in this "
                "process), parallel_inside_ratio inside them, as make_parallel_env builds them"
            )
            continue
        if s == "update":
            r = results[s]
            print("\n## update steps/s (HalfCheetah sizes, batch 256, one thread)")
            for name, v in r["updates_per_s"].items():
                print(f"{name:<18}{v:>10.1f}/s  x{r['ratio_vs_plain'][name]:.2f} vs plain")
            continue
        if s == "training":
            r = results[s]
            print(
                f"\n## lazy-BPQL training loop (InvertedPendulum-v5, 2 workers, UTD 1): {r['frames_per_s']:.1f} frames/s, "
                f"{r['updates_per_s']:.1f} updates/s, {r['updates_per_frame']} updates per frame ({r['batches']} batches)"
            )
            continue
        print(f"\n## {s} env ({'1 env' if s == 'single' else 'ParallelEnv(2), transforms outside'})")
        print(f"{'variant':<28}{'frames/s':>10}{'ratio':>8}{'us/frame added':>16}")
        for name, r in results[s].items():
            print(f"{name:<28}{r['fps']:>10.0f}{r['ratio']:>8.2f}{r['us_per_frame_added']:>16.1f}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
