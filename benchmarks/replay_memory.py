"""Replay memory: bytes per stored frame and ``rb.sample()`` time, ``LazyTensorStorage`` vs ``HistoryStorage``.

For each env and ``o_max`` it collects frames with uniform random actions from the lazy stream's
env (``make_env(..., delay={"kind": "uniform", "o_max": o})``), keeps the valid ones, and fills two
``TensorDictReplayBuffer`` with BPQL's keys (``make_sac_agent(env).buffer_keys``) and capacity
equal to the number of frames kept (so that both allocate exactly what they hold):

* plain: ``LazyTensorStorage``, extended with ``batch.reshape(-1)[keep].select(*keys)``, as
  ``optim.buffer_storage=tensor`` stores;
* history: :class:`~lazy_torchrl.data.HistoryStorage`, ``extend_frames(batch, keep)``.

It checks that both return the same sample (bit for bit), prints the bytes per stored frame
(storage bytes / stored frames), the median time of ``rb.sample()`` (``--batch-size``, 256),
plain and history alternating, the update speed ``agent.step(rb.sample())`` of BPQL (256-256,
the paper's networks) from each buffer (``--rounds`` rounds of ``--updates`` updates per buffer,
the order swapped every round; the median over rounds of history / plain), and the machine's
load (``/proc/loadavg``) before and after.

With random actions Humanoid falls within ~25 steps, so that at ``o_max = 20`` most of an
episode is warm-up and every stored frame needs its own delayed states; ``--humanoid-full``
(the default) also measures Humanoid with ``terminate_when_unhealthy=False``, 1000-step episodes
as a trained agent's, which is what the memory of a 1M-frame run is made of.

    python benchmarks/replay_memory.py                  # the three configurations, ~2 minutes
    python benchmarks/replay_memory.py --frames 2000 --reps 5 --configs HalfCheetah-v5:5
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from lazy_torchrl.agents import make_sac_agent
from lazy_torchrl.data import HistoryStorage
from lazy_torchrl.envs import make_env

#: the measured configurations (env, o_max, env kwargs)
CONFIGS = ["HalfCheetah-v5:5", "HalfCheetah-v5:20", "Humanoid-v5:20"]
GOALS = {("HalfCheetah-v5", 20): 250, ("Humanoid-v5", 20): 3000}


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split(" ", 3)[:3].__str__()
    except OSError:
        return "n/a"


def plain_bytes(storage) -> int:
    return storage[: len(storage)].bytes()  # capacity = the rows stored: every byte allocated


def collect(env, frames: int, frames_per_batch: int) -> list:
    collector = Collector(env, None, frames_per_batch=frames_per_batch, total_frames=frames)
    try:
        return [b.clone() for b in collector]
    finally:
        collector.shutdown()


def update_rates(env, buffers: dict, rounds: int, updates: int) -> dict:
    """BPQL updates/s from each buffer (``rounds`` x ``updates`` each, alternating, order swapped
    every round) and the median over rounds of each buffer's rate over the first's."""
    agent = make_sac_agent(env)
    names = list(buffers)
    rates = {k: [] for k in names}
    for _ in range(3):
        for rb in buffers.values():
            agent.step(rb.sample())
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            rb = buffers[name]
            t0 = time.perf_counter()
            for _ in range(updates):
                agent.step(rb.sample())
            rates[name].append(updates / (time.perf_counter() - t0))
    ratio = statistics.median(b / a for a, b in zip(rates[names[0]], rates[names[1]])) if rounds else float("nan")
    return {"rates": {k: statistics.median(v) if v else float("nan") for k, v in rates.items()}, "ratio": ratio}


def measure(
    name: str,
    o: int,
    env_kwargs: dict,
    frames: int,
    reps: int,
    batch_size: int,
    seed: int,
    rounds: int = 0,
    updates: int = 0,
) -> dict:
    torch.manual_seed(seed)
    env = make_env(name, env_kwargs, delay={"kind": "uniform", "o_max": o})
    env.set_seed(seed)
    keys = make_sac_agent(env, hidden=(8,)).buffer_keys
    batches = collect(env, frames, min(frames, 1000))
    keeps = [b.get(("lazy", "valid")).reshape(b.shape) for b in batches]
    stored = sum(int(k.sum()) for k in keeps)
    plain = TensorDictReplayBuffer(storage=LazyTensorStorage(stored), batch_size=batch_size)
    ours = TensorDictReplayBuffer(storage=HistoryStorage.from_env(env, keys, stored), batch_size=batch_size)
    for batch, keep in zip(batches, keeps):
        plain.extend(batch.reshape(-1)[keep.reshape(-1)].select(*keys))
        ours.storage.extend_frames(batch, keep)
    env.close()
    torch.manual_seed(0)
    a = plain.sample()
    torch.manual_seed(0)
    b = ours.sample()
    same = all(
        torch.equal(a.get(k).contiguous().view(torch.uint8), b.get(k).contiguous().view(torch.uint8))
        if a.get(k).is_floating_point()
        else torch.equal(a.get(k), b.get(k))
        for k in a.keys(True, True)
    )
    times = {"plain": [], "history": []}
    for _ in range(3):  # warm-up
        plain.sample(), ours.sample()
    for _ in range(reps):
        for label, rb in (("plain", plain), ("history", ours)):
            t0 = time.perf_counter()
            rb.sample()
            times[label].append(time.perf_counter() - t0)
    episodes = sum(int(b["next", "done"].sum()) for b in batches)
    speed = update_rates(env, {"plain": plain, "history": ours}, rounds, updates)
    return {
        "env": name,
        "o_max": o,
        "env_kwargs": env_kwargs,
        "frames": sum(b.numel() for b in batches),
        "stored": stored,
        "episodes_ended": episodes,
        "same_sample": bool(same),
        "plain_bytes_per_frame": plain_bytes(plain.storage) / stored,
        "history_bytes_per_frame": ours.storage.nbytes / stored,
        "plain_sample_ms": 1e3 * statistics.median(times["plain"]),
        "history_sample_ms": 1e3 * statistics.median(times["history"]),
        "plain_updates_per_s": speed["rates"]["plain"],
        "history_updates_per_s": speed["rates"]["history"],
        "update_speed_ratio": speed["ratio"],
    }


def main(argv=None) -> list:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="+", default=CONFIGS, help="ENV:O_MAX entries")
    parser.add_argument("--frames", type=int, default=20_000, help="frames collected per configuration")
    parser.add_argument("--reps", type=int, default=200, help="timed samples per storage (alternating)")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument(
        "--rounds", type=int, default=10, help="rounds of BPQL updates per storage (0: no update timing)"
    )
    parser.add_argument("--updates", type=int, default=100, help="BPQL updates per storage and round")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--humanoid-full",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also Humanoid with terminate_when_unhealthy=False (1000-step episodes)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    configs = []
    for entry in args.configs:
        name, o = entry.rsplit(":", 1)
        configs.append((name, int(o), {}))
        if args.humanoid_full and name.startswith("Humanoid"):
            configs.append((name, int(o), {"terminate_when_unhealthy": False}))
    print(f"load average before: {loadavg()} (torch threads: 1; random actions; {args.frames} frames per row)")
    results = []
    for name, o, kwargs in configs:
        results.append(
            measure(name, o, kwargs, args.frames, args.reps, args.batch_size, args.seed, args.rounds, args.updates)
        )
    print(f"load average after:  {loadavg()}")
    print()
    print(
        "| env | o_max | episodes ended | stored frames | plain B/frame | history B/frame | ratio | goal | "
        "plain sample ms | history sample ms | same sample | plain updates/s | history updates/s | history / plain |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        label = r["env"] + ("" if not r["env_kwargs"] else " (no early termination)")
        goal = GOALS.get((r["env"], r["o_max"]), "")
        print(
            f"| {label} | {r['o_max']} | {r['episodes_ended']} | {r['stored']} | {r['plain_bytes_per_frame']:.0f} | "
            f"{r['history_bytes_per_frame']:.0f} | {r['history_bytes_per_frame'] / r['plain_bytes_per_frame']:.2f} | "
            f"{'<= ' + str(goal) if goal else ''} | {r['plain_sample_ms']:.3f} | {r['history_sample_ms']:.3f} | "
            f"{r['same_sample']} | {r['plain_updates_per_s']:.1f} | {r['history_updates_per_s']:.1f} | "
            f"{r['update_speed_ratio']:.3f} |"
        )
    print(
        f"\n(sample times: median of {args.reps} calls of rb.sample() with batch {args.batch_size}, plain and "
        f"history alternating; updates: BPQL 256-256 agent.step(rb.sample()), {args.rounds} rounds of {args.updates} "
        "per storage, order swapped each round, the ratio is the median over rounds; one torch thread)"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
