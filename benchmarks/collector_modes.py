"""Training-loop frames/s of the collection modes side by side: ``sync`` against ``overlap`` (and ``async``).

``recipes/lazy_bpql.py``'s pieces on InvertedPendulum-v5 with uniform observation delays up to
``o_max`` (lazy agent), UTD 1, one learner thread, 2 collection envs (``sync``: ``ParallelEnv``
workers; ``overlap``/``async``: stepped in turn in the collector's own process). The modes run in
alternation in one process, ``--reps`` rounds, so a slow phase of the shared machine hits each
alike; medians are reported with the overlap/sync ratio. A run's rate is its env frames per second
over the batches that made updates (after the random warm-up and ``update_after``), each batch
timed from the end of the last one to the end of its updates (collect or wait, store, update).

Usage::

    python benchmarks/collector_modes.py                    # table, 256-256 networks, batch 256
    python benchmarks/collector_modes.py --hidden 16 --batch 32 --json   # the tests' tiny networks
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import tempfile

import torch

TASK = "InvertedPendulum-v5"
MODES = ("sync", "overlap", "async")


def one_run(mode: str, *, frames: int, frames_per_batch: int, warmup: int, hidden, batch: int, o_max: int, seed: int):
    """One training run in ``mode``; its steady frames/s and update count."""
    from lazy_torchrl.agents import make_sac_agent
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.envs import make_env, make_parallel_env, make_serial_env
    from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig

    delay = {"kind": "uniform", "o_max": o_max}
    torch.manual_seed(seed)
    train_env = (
        make_parallel_env(2, TASK, {}, delay, "lazy", num_threads=1)
        if mode == "sync"
        else functools.partial(make_serial_env, 2, TASK, {}, delay, "lazy")
    )
    eval_env = make_env(TASK, {}, delay, "lazy")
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
    with tempfile.TemporaryDirectory() as tmp:
        trainer = OffPolicyTrainer(
            cfg,
            collector=collector,
            replay_buffer=rb,
            updater=agent,
            policy=agent.policy,
            eval_env=eval_env,
            run_dir=tmp,
            progress=False,
        )
        summary = trainer.train()
        eval_env.close()
    steady = [(new, s) for new, n, s in trainer.batch_times if n > 0]
    return sum(f for f, _ in steady) / sum(s for _, s in steady), summary["updates"]


def run(reps: int = 3, *, modes=("sync", "overlap"), **kwargs) -> dict:
    """Median frames/s of each mode over ``reps`` alternating rounds, and each mode's ratio to ``sync``."""
    unknown = set(modes) - set(MODES)
    if unknown or "sync" not in modes:
        raise ValueError(f"modes must include 'sync' and be among {MODES}, got modes={modes!r}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        load_before = os.getloadavg()
        samples = {m: [] for m in modes}
        updates = {}
        for _ in range(reps):
            for mode in modes:
                rate, updates[mode] = one_run(mode, **kwargs)
                samples[mode].append(rate)
        load_after = os.getloadavg()
    finally:
        torch.set_num_threads(threads)
    speed = {m: statistics.median(v) for m, v in samples.items()}
    return {
        "frames_per_s": speed,
        "ratio_vs_sync": {m: v / speed["sync"] for m, v in speed.items()},
        "samples": samples,
        "updates": updates,
        "loadavg_before": load_before,
        "loadavg_after": load_after,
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
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = run(
        args.reps,
        modes=tuple(args.modes),
        frames=args.frames,
        frames_per_batch=args.frames_per_batch,
        warmup=args.warmup,
        hidden=args.hidden,
        batch=args.batch,
        o_max=args.o_max,
        seed=args.seed,
    )
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{TASK}, uniform delays <= {args.o_max}, hidden {args.hidden}, batch {args.batch}, {args.frames} frames "
        f"in batches of {args.frames_per_batch}, median of {args.reps} alternating rounds"
    )
    for mode, rate in result["frames_per_s"].items():
        print(f"{mode:<10}{rate:>10.1f} frames/s{result['ratio_vs_sync'][mode]:>8.2f}x sync")
    print(
        "load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_before"]),
        " after: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_after"]),
        f" on {os.cpu_count()} CPUs (other work on the machine slows every mode)",
    )


if __name__ == "__main__":
    main()
