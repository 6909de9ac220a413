"""How old the used state is on each re-timed stream: age statistics under random delays.

One rollout of a Gymnasium task with uniform random actions, all five re-timers reading one
inbox (``RandomDelay(UniformDelay(o_max), generator="fork")``), and per stream: the mean, std and
largest age of the used state over valid steps, the fraction of valid steps at age ``o_max``, the
fraction of steps that take a new state (``fresh``), and whether the age ever decreases within an
episode. It explains the baselines' results: the ordered stream sits at age ``o_max`` (the lazy
agent's delay), the unordered one (arrival order) is a little fresher on average but spread out
and going back in time, the newest one is fresh but skips states.

The uninformed unordered agent (``UnorderedRetiming(informed=False)``) uses the informed one's
states, checked equal, and reports the age it believes, ``t - (k - 1)`` for its ``k``-th state; its
row adds how often that belief is wrong (``wrong``: the fraction of valid steps whose believed age
is not the true one, the informed stream's) and by how much (``error``: the mean absolute
difference, in steps, which is also how far its action window is shifted).

    python benchmarks/stream_ages.py                                   # HalfCheetah-v5, o_max 10, 5000 steps
    python benchmarks/stream_ages.py --env InvertedPendulum-v5 --o-max 5 --steps 2000
    python benchmarks/stream_ages.py --csv ages.csv                    # also a row per stream in ages.csv
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch


def measure(env_name: str = "HalfCheetah-v5", o_max: int = 10, steps: int = 5000, seed: int = 0) -> dict:
    """Age statistics per stream (``lazy`` has a constant age ``o_max`` and is left out)."""
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv

    from lazy_torchrl import NewestRetiming, OrderedRetiming, RandomDelay, UniformDelay, UnorderedRetiming

    streams = {
        "ordered": OrderedRetiming(del_keys=False),
        "unordered": UnorderedRetiming(del_keys=False),
        "unordered (latest)": UnorderedRetiming(order="latest", out_prefix="latest", del_keys=False),
        "unordered (uninformed)": UnorderedRetiming(informed=False, out_prefix="uninformed", del_keys=False),
        "newest": NewestRetiming(),
    }
    prefixes = {
        "ordered": "ordered",
        "unordered": "unordered",
        "unordered (latest)": "latest",
        "unordered (uninformed)": "uninformed",
        "newest": "newest",
    }
    torch.manual_seed(seed)
    env = TransformedEnv(
        GymEnv(env_name),
        Compose(DoubleToFloat(), RandomDelay(UniformDelay(o_max), generator="fork"), *streams.values()),
    )
    env.set_seed(seed)
    td = env.rollout(steps, break_when_any_done=False)
    same_episode = ~td["next", "done"].squeeze(-1)[:-1]  # step k -> k + 1 within one episode
    out = {}
    for name, p in prefixes.items():
        valid = td[p, "valid"].squeeze(-1)
        age = td[p, "age"].squeeze(-1)
        a = age[valid].double()
        both = same_episode & valid[:-1] & valid[1:]
        out[name] = dict(
            mean=float(a.mean()),
            std=float(a.std()),
            max=int(a.max()),
            at_o_max=float((a == o_max).double().mean()),
            fresh=float(td[p, "fresh"].squeeze(-1)[valid].double().mean()),
            decreases=bool(((age[1:] < age[:-1]) & both).any()),
        )
    valid = td["unordered", "valid"].squeeze(-1)
    if not torch.equal(valid, td["uninformed", "valid"].squeeze(-1)) or not torch.equal(
        td["unordered", "observation"][valid], td["uninformed", "observation"][valid]
    ):
        raise RuntimeError("the uninformed unordered stream used other states than the informed one")
    true_age, believed = td["unordered", "age"].squeeze(-1)[valid], td["uninformed", "age"].squeeze(-1)[valid]
    out["unordered (uninformed)"].update(
        wrong=float((believed != true_age).double().mean()),
        error=float((believed - true_age).abs().double().mean()),
    )
    env.close()
    return out


#: the CSV's columns after the run's settings; ``wrong`` and ``error`` are the uninformed stream's alone
FIELDS = ("mean", "std", "max", "at_o_max", "fresh", "decreases", "wrong", "error")


def write_csv(path: Path, stats: dict, **settings) -> None:
    """Append a row per stream of ``stats`` (:func:`measure`) to ``path``, after ``settings``' columns."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow([*settings, "stream", *FIELDS])
        for name, s in stats.items():
            w.writerow([*settings.values(), name, *(s.get(k, "") for k in FIELDS)])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--o-max", type=int, default=10)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--csv", type=Path, help="append a row per stream to this CSV (header written when new)")
    args = p.parse_args(argv)
    stats = measure(args.env, args.o_max, args.steps, args.seed)
    if args.csv:
        write_csv(args.csv, stats, env=args.env, o_max=args.o_max, steps=args.steps, seed=args.seed)
    print(f"{args.env}, uniform delays 0..{args.o_max}, {args.steps} random-action steps, seed {args.seed}")
    print(
        "| stream | mean age | std | max | at o_max | fresh | age decreases |\n| --- | --- | --- | --- | --- | --- | --- |"
    )
    for name, s in stats.items():
        print(
            f"| {name} | {s['mean']:.2f} | {s['std']:.2f} | {s['max']} | {s['at_o_max']:.3f} | {s['fresh']:.3f} | {'yes' if s['decreases'] else 'no'} |"
        )
    u = stats["unordered (uninformed)"]
    print(
        f"uninformed unordered agent: the believed age is wrong on {u['wrong']:.3f} of valid steps, "
        f"by {u['error']:.2f} steps on average (the ages above are the believed ones)"
    )
    return stats


if __name__ == "__main__":
    main()
