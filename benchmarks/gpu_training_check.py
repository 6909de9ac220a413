"""The learner on a CUDA device: BPQL updates/s (eager, compiled), K-seed scaling, and a short HalfCheetah run.

For whenever a GPU is available; it runs in well under five minutes on one GPU:

1. **Updates/s of one seed.** :class:`~lazy_torchrl.objectives.BPQLUpdater` at the recipe's sizes
   (HalfCheetah: ``|S| = 17``, ``|A| = 6``, ``o_max = 5``, 256-256 ReLU MLPs, batch 256) on the
   device, eager and ``compile=True``, on a fixed batch on the device (sampling not timed), timed
   between ``torch.cuda.synchronize()`` calls in alternation, medians of ``--reps``. The goal on an
   H100: at least 2,000 updates/s of one seed.
2. **K-seed scaling.** :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater` with ``K`` seeds
   (``--seeds``, default 1 3 8), each on its own batch: updates of every seed per second, and the
   ratio of ``K`` seeds' update rate to ``K`` single-seed updaters stepped one after another.
3. **End to end.** ``recipes/lazy_bpql.py env=halfcheetah device=cuda`` for ``--frames``
   (default 20,000) frames in a temporary folder: its frames/s over the whole run and its final
   evaluation return (from ``summary.json``).

Without a CUDA device the script says so and exits with status 0 (``--device cpu`` runs the same
steps on the CPU at tiny sizes: the script's own dry run, which the tests use).

Usage::

    python benchmarks/gpu_training_check.py                 # the GPU check
    python benchmarks/gpu_training_check.py --json          # one JSON object
    python benchmarks/gpu_training_check.py --device cpu --hidden 16 --batch 32 --updates 5 --frames 600
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from update_speed import ACTION_DIM, O_MAX, OBS_DIM, alternate, make_batch  # noqa: E402

#: the goal of one seed's updates per second on an H100
GOAL_UPDATES_PER_S = 2000


def _loss(hidden, device, seed: int):
    from lazy_torchrl.modules import make_bpql_modules
    from lazy_torchrl.objectives import BPQLLoss

    torch.manual_seed(seed)
    aug = OBS_DIM + O_MAX * ACTION_DIM
    loss = BPQLLoss(*make_bpql_modules(OBS_DIM, aug, ACTION_DIM, hidden=tuple(hidden))).to(device)
    loss.make_value_estimator(gamma=0.99)
    return loss


def _timed(fns: dict, device, *, reps: int, updates: int) -> dict:
    """Median seconds per call of each zero-argument function, timed in alternation (:func:`update_speed.alternate`)."""
    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else None
    samples = alternate(fns, reps=reps, updates=updates, sync=sync)
    return {name: 1.0 / statistics.median(rates) for name, rates in samples.items()}


def update_rates(device, *, hidden, batch: int, reps: int, updates: int, variants=("eager", "compiled")) -> dict:
    """Part 1: one seed's updates/s, eager and compiled (``variants``: those of the two to time)."""
    from lazy_torchrl.objectives import BPQLUpdater

    data = make_batch(batch).to(device)
    fns = {}
    for name, compile in (("eager", False), ("compiled", True)):
        if name not in variants:
            continue
        updater = BPQLUpdater(_loss(hidden, device, 0), compile=compile)
        fns[name] = (lambda u: lambda: u.step(data))(updater)
    t = _timed(fns, device, reps=reps, updates=updates)
    return {name: round(1.0 / s, 1) for name, s in t.items()}


def seed_scaling(device, *, hidden, batch: int, seeds, reps: int, updates: int) -> dict:
    """Part 2: ``K`` seeds stacked against ``K`` single updaters one after another, for each ``K``."""
    from lazy_torchrl.objectives import BPQLUpdater, MultiSeedBPQLUpdater

    out = {}
    for k in seeds:
        batches = [make_batch(batch).to(device) for _ in range(k)]
        stacked = MultiSeedBPQLUpdater([_loss(hidden, device, s) for s in range(k)])
        singles = [BPQLUpdater(_loss(hidden, device, s)) for s in range(k)]

        def step_singles(singles=singles, batches=batches):
            for u, b in zip(singles, batches):
                u.step(b)

        t = _timed(
            {"stacked": (lambda u, b: lambda: u.step(b))(stacked, batches), "singles": step_singles},
            device,
            reps=reps,
            updates=updates,
        )
        out[k] = {
            "stacked_updates_of_every_seed_per_s": round(1.0 / t["stacked"], 1),
            "singles_updates_of_every_seed_per_s": round(1.0 / t["singles"], 1),
            "ratio": round(t["singles"] / t["stacked"], 2),
        }
    return out


def end_to_end(device, *, frames: int, hidden, batch: int, timeout: int) -> dict:
    """Part 3: the lazy-BPQL recipe on HalfCheetah-v5 for ``frames`` frames on ``device``."""
    with tempfile.TemporaryDirectory() as tmp:
        warmup, per_batch = (5000, 1000) if frames >= 10000 else (frames // 3, frames // 6)
        command = [
            sys.executable,
            str(ROOT / "recipes" / "lazy_bpql.py"),
            "env=halfcheetah",
            f"device={device}",
            f"collector.total_frames={frames}",
            f"collector.init_random_frames={warmup}",
            f"collector.frames_per_batch={per_batch}",
            f"optim.update_after={min(1000, warmup)}",
            f"network.hidden=[{','.join(map(str, hidden))}]",
            f"optim.batch_size={batch}",
            f"eval.every={frames}",
            f"eval.episodes={5 if frames >= 10000 else 1}",
            "progress=false",
            f"hydra.run.dir={tmp}/run",
        ]
        start = time.perf_counter()
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - start
        if done.returncode != 0:
            raise RuntimeError(f"the recipe failed ({done.returncode}):\n{done.stderr[-3000:]}")
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    return {
        "frames": summary["frames"],
        "updates": summary["updates"],
        "wall_s": round(wall, 1),
        "frames_per_s": round(summary["frames"] / summary["wall_time_s"], 1),
        "final_eval_return": summary["final_eval_return"],
    }


def run(device="cuda", *, hidden=(256, 256), batch=256, seeds=(1, 3, 8), reps=5, updates=50, frames=20000) -> dict:
    """The three parts on ``device``; the device's name and the load average with them."""
    device = torch.device(device)
    out = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "loadavg_before": os.getloadavg(),
        "updates_per_s": update_rates(device, hidden=hidden, batch=batch, reps=reps, updates=updates),
        "seeds": seed_scaling(device, hidden=hidden, batch=batch, seeds=seeds, reps=reps, updates=updates),
        "end_to_end": end_to_end(device, frames=frames, hidden=hidden, batch=batch, timeout=240),
        "goal_updates_per_s": GOAL_UPDATES_PER_S,
    }
    out["loadavg_after"] = os.getloadavg()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 8])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--updates", type=int, default=50, help="updates per timed round")
    parser.add_argument("--frames", type=int, default=20000, help="frames of the end-to-end run")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if torch.device(args.device).type == "cuda" and not torch.cuda.is_available():
        print("no CUDA device here: nothing to check (the script is for a machine with a GPU)")
        return None
    result = run(
        args.device,
        hidden=tuple(args.hidden),
        batch=args.batch,
        seeds=tuple(args.seeds),
        reps=args.reps,
        updates=args.updates,
        frames=args.frames,
    )
    if args.json:
        print(json.dumps(result))
        return result
    print(f"device: {result['device']}; hidden {args.hidden}, batch {args.batch}")
    for name, rate in result["updates_per_s"].items():
        print(f"one seed, {name:<9}{rate:>9.1f} updates/s   (goal on an H100 >= {GOAL_UPDATES_PER_S})")
    for k, r in result["seeds"].items():
        print(
            f"{k} seeds stacked {r['stacked_updates_of_every_seed_per_s']:>8.1f} updates of every seed/s, "
            f"{k} singles {r['singles_updates_of_every_seed_per_s']:>8.1f}: {r['ratio']}x"
        )
    e = result["end_to_end"]
    print(
        f"lazy-BPQL HalfCheetah-v5, {e['frames']} frames: {e['frames_per_s']} frames/s, "
        f"final evaluation return {e['final_eval_return']:.1f} ({e['wall_s']} s with start-up)"
    )
    print("load average before {} after {}".format(result["loadavg_before"], result["loadavg_after"]))
    return result


if __name__ == "__main__":
    main()
