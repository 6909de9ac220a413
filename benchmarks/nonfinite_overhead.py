"""What the updaters' non-finite check costs: BPQL update steps/s with ``on_nonfinite="error"``
(the default: the losses and every gradient checked before the optimizer step) against
``on_nonfinite="ignore"`` (no check), side by side in one process.

At HalfCheetah sizes (``|S| = 17``, ``|A| = 6``, ``o_max = 5``, 256-256 ReLU MLPs, batch 256), on
the same fixed batch, for the updater's two paths: ``fused`` (the hand-written gradients, what a
recipe runs) and ``autograd`` (``BPQLUpdater(fused=False)``). The check is one ``sum`` per tensor
(3 losses, 13 gradients), stacked, and one ``isfinite().all()``: one host sync on a GPU, nothing
extra on the CPU. The two settings run in alternation (``reps`` rounds of ``updates`` updates
each, the order flipped every round) so that slow phases of a shared machine hit both alike;
the overhead is the median over rounds of ``1 − rate(check) / rate(no check)`` of the same round.
The load average is recorded before and after: other work on the machine makes it noisier.

Usage::

    python benchmarks/nonfinite_overhead.py              # table
    python benchmarks/nonfinite_overhead.py --json       # one JSON object
    python benchmarks/nonfinite_overhead.py --reps 15 --updates 100
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import warnings

import torch

OBS_DIM, ACTION_DIM, O_MAX, BATCH, HIDDEN = 17, 6, 5, 256, (256, 256)
PATHS = ("fused", "autograd")
SETTINGS = ("error", "ignore")  # with the check, without it


def make_batch(batch: int = BATCH, obs_dim: int = OBS_DIM, action_dim: int = ACTION_DIM, o_max: int = O_MAX):
    """A random batch with the keys the BPQL recipe stores (1 frame per row)."""
    from tensordict import TensorDict

    aug_dim = obs_dim + o_max * action_dim

    def frame():
        return {"observation": torch.randn(batch, obs_dim), ("lazy", "augmented"): torch.randn(batch, aug_dim)}

    flags = {k: torch.zeros(batch, 1, dtype=torch.bool) for k in ("terminated", "truncated", "done")}
    nxt = {**frame(), **flags, "reward": torch.randn(batch, 1)}
    return TensorDict({**frame(), "action": torch.rand(batch, action_dim) * 2 - 1, "next": nxt}, [batch])


def _updater(path: str, on_nonfinite: str, obs_dim: int, aug_dim: int, action_dim: int, hidden: tuple):
    from lazy_torchrl.objectives import BPQLLoss, BPQLUpdater, make_bpql_modules

    torch.manual_seed(0)  # the same networks for both settings
    loss = BPQLLoss(*make_bpql_modules(obs_dim, aug_dim, action_dim, hidden=hidden))
    loss.make_value_estimator(gamma=0.99)
    return BPQLUpdater(loss, fused=path == "fused", on_nonfinite=on_nonfinite)


def run(
    reps: int = 11,
    threads: int = 1,
    *,
    updates: int = 50,
    batch: int = BATCH,
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    o_max: int = O_MAX,
    hidden: tuple = HIDDEN,
    paths: tuple = PATHS,
) -> dict:
    """Median update steps/s of each path with and without the check, and the check's overhead.

    Returns ``{"updates_per_s": {path: {"error": ..., "ignore": ...}}, "overhead": {path: fraction},
    "samples", "loadavg_before", "loadavg_after", "threads", "config"}``. Restores torch's thread
    count and RNG state afterwards.
    """
    if reps < 1 or updates < 1:
        raise ValueError(f"reps and updates must be >= 1, got reps={reps}, updates={updates}")
    if not paths or set(paths) - set(PATHS):
        raise ValueError(f"paths must be among {PATHS}, got paths={paths!r}")
    previous_threads, rng_state = torch.get_num_threads(), torch.get_rng_state()
    torch.set_num_threads(threads)
    try:
        load_before = os.getloadavg()
        torch.manual_seed(0)
        aug_dim = obs_dim + o_max * action_dim
        data = make_batch(batch, obs_dim, action_dim, o_max)
        samples = {path: {s: [] for s in SETTINGS} for path in paths}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for path in paths:
                updaters = {s: _updater(path, s, obs_dim, aug_dim, action_dim, tuple(hidden)) for s in SETTINGS}
                for u in updaters.values():  # warm-up: caches, reused buffers, optimizer state
                    for _ in range(5):
                        u.step(data)
                for rep in range(reps):
                    for s in SETTINGS if rep % 2 == 0 else SETTINGS[::-1]:
                        step = updaters[s].step
                        t0 = time.perf_counter()
                        for _ in range(updates):
                            step(data)
                        samples[path][s].append(updates / (time.perf_counter() - t0))
        load_after = os.getloadavg()
    finally:
        torch.set_num_threads(previous_threads)
        torch.set_rng_state(rng_state)
    speed = {p: {s: statistics.median(v) for s, v in samples[p].items()} for p in paths}
    overhead = {p: statistics.median(1 - on / off for on, off in zip(samples[p]["error"], samples[p]["ignore"]))
                for p in paths}
    return {
        "updates_per_s": speed,
        "overhead": overhead,
        "samples": samples,
        "loadavg_before": load_before,
        "loadavg_after": load_after,
        "threads": threads,
        "config": {"obs_dim": obs_dim, "action_dim": action_dim, "o_max": o_max, "batch": batch,
                   "hidden": list(hidden), "updates": updates, "reps": reps, "cpu_count": os.cpu_count()},
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=11)
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=BATCH)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = run(args.reps, args.threads, updates=args.updates, batch=args.batch)
    if args.json:
        print(json.dumps(result))
        return
    print(f"BPQL update steps/s with and without the non-finite check, batch {args.batch}, |S|={OBS_DIM} "
          f"|A|={ACTION_DIM} o_max={O_MAX}, {args.threads} thread(s), median of {args.reps} x {args.updates} updates")
    print(f"{'path':<10}{'check (error)':>15}{'no check (ignore)':>19}{'overhead':>10}")
    for path, rates in result["updates_per_s"].items():
        print(f"{path:<10}{rates['error']:>15.1f}{rates['ignore']:>19.1f}{100 * result['overhead'][path]:>9.2f}%")
    print("load average (1, 5, 15 min) before: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_before"]),
          " after: {:.2f} {:.2f} {:.2f}".format(*result["loadavg_after"]), f" on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
