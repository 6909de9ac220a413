"""Training-loop frames/s of the collection modes and of the ways to use the cores, side by side.

``recipes/lazy_bpql.py``'s pieces on a MuJoCo task with uniform observation delays up to ``o_max``
(lazy agent), UTD 1. By default the modes: ``sync`` against ``overlap`` (and ``async``), one
learner thread, 2 collection envs (``sync``: ``ParallelEnv`` workers; ``overlap``/``async``:
stepped in turn in the collector's own process). ``--arrangements`` times instead the ways to
spread one run over the machine's cores (:data:`ARRANGEMENTS`): the mode, the learner's torch
threads, the collection envs, and whether ``sync`` steps them in ``ParallelEnv`` workers or in
turn in the learner's process (a ``SerialEnv``).

The variants run in alternation in one process, ``--reps`` rounds, so a slow phase of the shared
machine hits each alike; medians are reported with the ratio to the first. A run's rate is its env
frames per second over the batches that made updates (after the random warm-up and
``update_after``), each batch timed from the end of the last one to the end of its updates
(collect or wait, store, update).

Usage::

    python benchmarks/collector_modes.py                    # table, 256-256 networks, batch 256
    python benchmarks/collector_modes.py --hidden 16 --batch 32 --json   # the tests' tiny networks
    python benchmarks/collector_modes.py --arrangements --task HalfCheetah-v5   # the cores' arrangements
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys

import torch

TASK = "InvertedPendulum-v5"
MODES = ("sync", "overlap", "async")

#: the arrangements ``--arrangements`` times: name -> (mode, learner threads, collection envs, ParallelEnv workers)
ARRANGEMENTS = {
    "sync, 2 ParallelEnv workers, 1 thread": ("sync", 1, 2, True),
    "sync, 2 ParallelEnv workers, 2 threads": ("sync", 2, 2, True),
    "sync, 1 env in the learner's process": ("sync", 1, 1, False),
    "sync, SerialEnv(2) in the learner's process": ("sync", 1, 2, False),
    "overlap, 2 envs in the collector's process": ("overlap", 1, 2, False),
    "overlap, 1 env in the collector's process": ("overlap", 1, 1, False),
    "overlap, 2 envs, 2 learner threads": ("overlap", 2, 2, False),
}


def one_run(
    mode: str,
    *,
    frames: int,
    frames_per_batch: int,
    warmup: int,
    hidden,
    batch: int,
    o_max: int,
    seed: int,
    task: str = TASK,
    envs: int = 2,
    workers: bool = True,
):
    """One training run in ``mode`` with ``envs`` collection envs (``sync``: in ``ParallelEnv`` workers
    if ``workers``, else stepped in turn in this process); its steady frames/s and update count."""
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env, make_parallel_env, make_serial_env
    from lazy_torchrl.trainers import TrainerConfig

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from training_loop import train_once

    delay = {"kind": "uniform", "o_max": o_max}
    torch.manual_seed(seed)
    if mode == "sync":
        threads = torch.get_num_threads()
        if workers:
            train_env = make_parallel_env(envs, task, {}, delay, "lazy", num_threads=threads)
        else:
            train_env = make_serial_env(envs, task, {}, delay, "lazy")
    else:
        train_env = functools.partial(make_serial_env, envs, task, {}, delay, "lazy")
    eval_env = make_env(task, {}, delay, "lazy")
    agent = make_sac_agent(eval_env, hidden=tuple(hidden))
    rb = make_replay_buffer(agent.buffer_keys, 1_000_000, batch, env=eval_env)
    collector = make_collector(
        train_env,
        agent.policy,
        rb,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        init_random_frames=warmup,
        mode=mode,
    )
    cfg = TrainerConfig(
        total_frames=frames,
        frames_per_batch=frames_per_batch,
        update_after=warmup,
        eval_every=frames,
        eval_episodes=1,
        eval_max_steps=10,
        checkpoint_every=0,
        seed=seed,
        mode=mode,
        sync_every=50,
    )
    trainer, summary = train_once(cfg, collector=collector, replay_buffer=rb, agent=agent, eval_env=eval_env)
    eval_env.close()
    steady = [(new, s) for new, n, s in trainer.batch_times if n > 0]
    return sum(f for f, _ in steady) / sum(s for _, s in steady), summary["updates"]


def _alternate(variants: dict, reps: int, kwargs: dict) -> tuple[dict, dict, dict]:
    """``reps`` rounds of every variant (name -> (mode, learner threads, envs, workers)) in turn:
    the frames/s samples, update counts and load averages."""
    threads = torch.get_num_threads()
    try:
        load_before = os.getloadavg()
        samples = {name: [] for name in variants}
        updates = {}
        for _ in range(reps):
            for name, (mode, learner_threads, envs, workers) in variants.items():
                torch.set_num_threads(learner_threads)
                rate, updates[name] = one_run(mode, envs=envs, workers=workers, **kwargs)
                samples[name].append(rate)
        load_after = os.getloadavg()
    finally:
        torch.set_num_threads(threads)
    return samples, updates, {"loadavg_before": load_before, "loadavg_after": load_after}


def run(reps: int = 3, *, modes=("sync", "overlap"), **kwargs) -> dict:
    """Median frames/s of each mode over ``reps`` alternating rounds, and each mode's ratio to ``sync``."""
    unknown = set(modes) - set(MODES)
    if unknown or "sync" not in modes:
        raise ValueError(f"modes must include 'sync' and be among {MODES}, got modes={modes!r}")
    samples, updates, load = _alternate({m: (m, 1, 2, True) for m in modes}, reps, kwargs)
    speed = {m: statistics.median(v) for m, v in samples.items()}
    return {
        "frames_per_s": speed,
        "ratio_vs_sync": {m: v / speed["sync"] for m, v in speed.items()},
        "samples": samples,
        "updates": updates,
        **load,
        "config": {**kwargs, "reps": reps, "cpu_count": os.cpu_count()},
    }


def run_arrangements(reps: int = 3, *, arrangements=tuple(ARRANGEMENTS), **kwargs) -> dict:
    """Median frames/s of each of :data:`ARRANGEMENTS` named in ``arrangements`` over ``reps``
    alternating rounds, and each one's ratio to the first."""
    unknown = [a for a in arrangements if a not in ARRANGEMENTS]
    if unknown or not arrangements:
        raise ValueError(f"arrangements must be among {list(ARRANGEMENTS)}, got arrangements={arrangements!r}")
    samples, updates, load = _alternate({a: ARRANGEMENTS[a] for a in arrangements}, reps, kwargs)
    speed = {a: statistics.median(v) for a, v in samples.items()}
    first = speed[arrangements[0]]
    return {
        "frames_per_s": speed,
        "ratio_vs_first": {a: v / first for a, v in speed.items()},
        "samples": samples,
        "updates": updates,
        **load,
        "config": {**kwargs, "reps": reps, "cpu_count": os.cpu_count()},
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument("--frames-per-batch", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=1000, help="random frames, also update_after")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--o-max", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="+", default=["sync", "overlap"], choices=MODES)
    parser.add_argument("--arrangements", action="store_true", help="time the arrangements of the cores instead")
    parser.add_argument("--task", default=TASK, help="the gymnasium task")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    kwargs = dict(
        frames=args.frames,
        frames_per_batch=args.frames_per_batch,
        warmup=args.warmup,
        hidden=args.hidden,
        batch=args.batch,
        o_max=args.o_max,
        seed=args.seed,
        task=args.task,
    )
    if args.arrangements:
        result = run_arrangements(args.reps, **kwargs)
    else:
        result = run(args.reps, modes=tuple(args.modes), **kwargs)
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{args.task}, uniform delays <= {args.o_max}, hidden {args.hidden}, batch {args.batch}, {args.frames} frames "
        f"in batches of {args.frames_per_batch}, median of {args.reps} alternating rounds"
    )
    ratios = result["ratio_vs_first"] if args.arrangements else result["ratio_vs_sync"]
    base = "x the first" if args.arrangements else "x sync"
    width = max(len(name) for name in ratios) + 2
    for name, rate in result["frames_per_s"].items():
        print(f"{name:<{width}}{rate:>10.1f} frames/s{ratios[name]:>8.2f}{base}")
    print(
        "load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_before"]),
        " after: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_after"]),
        f" on {os.cpu_count()} CPUs (other work on the machine slows every mode)",
    )


if __name__ == "__main__":
    main()
