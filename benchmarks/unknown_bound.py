"""Unknown delay bound and lost states: lazy-BPQL on InvertedPendulum-v5 under a heavy-tailed delay.

The delay is truncated geometric on ``0 ... 30`` with ``p`` chosen so that 99% of the delays are
at most 10 (``p = 0.3418``): the true bound is 30, but a bound of 10 misses only 1% of the states.
Three agents, each trained with ``recipes/lazy_bpql.py`` for every seed:

* ``true``: the true bound, ``o_max = 30`` (every state used 30 steps late, none missing);
* ``auto``: ``delay.agent_o_max=auto lazy.o_cap=30 lazy.on_missing=hold``: the bound estimated once, from a
  ``lazy.warmup``-step (1000) calibration of the delays (the 0.99-quantile plus 1, i.e. about 11), which
  every env of the run uses; later states held;
* ``o10_hold``: ``delay.agent_o_max=10 lazy.on_missing=hold``: a bound of 10, later states held.

For each run it reports the final evaluation return and the *mean effective delay*: the mean age
``t - n`` of the state ``s_n`` the agent used, over the steps where it used one (a held state keeps
ageing while it is held). The delays do not depend on the actions, so the effective delay is
measured on the same delay model, agent settings and seed with ``StepCountingEnv`` (observation
= step index, so the used state's age is exact), for ``--delay-steps`` steps,
rather than on the training envs (whose states do not reveal their step). Skips runs whose
``summary.json`` exists (an interrupted benchmark continues), then writes into ``--out``:
``results.csv`` (one row per run) and ``results.md`` (mean ± std over seeds).

    python benchmarks/unknown_bound.py                                 # 3 agents x seeds 0, 1 at 30k frames
    python benchmarks/unknown_bound.py --frames 100000 --seeds 0 1 2 --out runs/unknown_bound_100k
    python benchmarks/unknown_bound.py --frames 1200 collector.init_random_frames=200 optim.update_after=100   # a smoke run
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the true bound, and the bound that 99% of the delays respect
O_MAX, O_99 = 30, 10

#: agent name -> its overrides: the bound it is told (delay.agent_o_max) and its lazy group (recipes/config/lazy_bpql.yaml)
AGENTS = {
    "true": [f"delay.agent_o_max={O_MAX}"],
    "auto": ["delay.agent_o_max=auto", f"lazy.o_cap={O_MAX}", "lazy.on_missing=hold"],
    "o10_hold": [f"delay.agent_o_max={O_99}", "lazy.on_missing=hold"],
}


def geometric_p(o_max: int = O_MAX, bound: int = O_99, mass: float = 0.99) -> float:
    """The ``p`` of ``TruncatedGeometricDelay(o_max, p)`` with ``P(delay <= bound) = mass`` (bisection)."""
    from lazy_torchrl import TruncatedGeometricDelay

    lo, hi = 1e-6, 1.0 - 1e-9
    for _ in range(100):
        mid = (lo + hi) / 2
        if float(TruncatedGeometricDelay(o_max, mid).pmf()[: bound + 1].sum()) < mass:
            lo = mid
        else:
            hi = mid
    return round(hi, 4)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agents", nargs="+", default=list(AGENTS), choices=list(AGENTS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--frames", type=int, default=30_000, help="collector.total_frames of every run")
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--delay-steps", type=int, default=20_000, help="steps over which the effective delay is measured")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "unknown_bound")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run, e.g. collector.num_workers=1")
    return p.parse_args(argv)


def delay_overrides(p: float) -> list[str]:
    return ["env=inverted_pendulum", "delay.kind=geometric", f"delay.o_max={O_MAX}", f"delay.p={p}"]


def run_one(args, agent: str, seed: int, p: float) -> dict:
    """One recipe run (or its stored summary)."""
    folder = args.out / "runs" / f"{agent}_s{seed}"
    summary_path = folder / "summary.json"
    if summary_path.exists():
        return json.loads(summary_path.read_text())
    resume = ["resume=true"] if (folder / "checkpoint").exists() else []
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "lazy_bpql.py"),
        *delay_overrides(p),
        *AGENTS[agent],
        f"seed={seed}",
        f"collector.total_frames={args.frames}",
        f"eval.every={args.eval_every}",
        f"eval.episodes={args.eval_episodes}",
        "progress=false",
        f"logger.exp_name=unknown_bound_{agent}_s{seed}",
        f"hydra.run.dir={folder}",
        *resume,
        *args.overrides,
    ]
    print(f"[{time.strftime('%H:%M:%S')}] {agent} seed={seed} (load {os.getloadavg()[0]:.1f})", flush=True)
    log = folder.parent / f"{folder.name}.log"
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise RuntimeError(f"{agent} seed={seed} failed (exit {rc}); see {log}")
    summary = json.loads(summary_path.read_text())
    print(
        f"    final eval return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f}, "
        f"{summary['wall_time_s']:.0f} s",
        flush=True,
    )
    return summary


def effective_delay(agent: str, seed: int, p: float, steps: int, warmup: int = 1000) -> dict:
    """The mean age of the used state, the fraction of used states that were substituted, and the
    bound in force, over ``steps`` steps on ``StepCountingEnv``; the ``auto`` agent uses its run's
    bound (the recipe's calibration of ``warmup`` steps with the run's seed)."""
    import torch
    from omegaconf import OmegaConf
    from torchrl.envs import Compose, TransformedEnv

    from lazy_torchrl import LazyRetiming, RandomDelay, TruncatedGeometricDelay
    from lazy_torchrl.envs import StepCountingEnv, calibrate_bound, lazy_kwargs_of

    base = OmegaConf.load(ROOT / "recipes" / "config" / "lazy_bpql.yaml")
    cfg = OmegaConf.merge(base, OmegaConf.from_dotlist(AGENTS[agent] + [f"lazy.warmup={warmup}"]))
    kwargs = lazy_kwargs_of(cfg)
    if cfg.delay.agent_o_max == "auto":  # the run's own estimate: the recipe's calibration, same seed
        delay = {"kind": "geometric", "o_max": O_MAX, "p": p}
        kwargs["estimate"] = calibrate_bound(delay, kwargs, seed=seed)
    lazy = LazyRetiming(cfg.delay.agent_o_max, **kwargs)
    env = TransformedEnv(
        StepCountingEnv(max_steps=1000), Compose(RandomDelay(TruncatedGeometricDelay(O_MAX, p), generator="fork"), lazy)
    )
    torch.manual_seed(seed)

    def zero(td):
        return td.set("action", torch.zeros(1))

    td = env.rollout(steps, zero, break_when_any_done=False)
    valid = td["next", "lazy", "valid"].squeeze(-1)
    age = (td["next", "observation"] - td["next", "lazy", "observation"]).squeeze(-1)[valid]
    missing = (
        td["next", "lazy", "missing"].squeeze(-1)[valid].double().mean()
        if ("next", "lazy", "missing") in td.keys(True)
        else 0.0
    )
    return {
        "mean_effective_delay": float(age.mean()),
        "missing_fraction": float(missing),
        "bound": int(lazy.bounds.item()),
    }


def mean_std(values):
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def main(argv=None):
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    p = geometric_p()
    rows = []
    for agent in args.agents:
        for seed in args.seeds:
            summary = run_one(args, agent, seed, p)
            rows.append(
                {
                    "agent": agent,
                    "seed": seed,
                    "final_eval_return": summary["final_eval_return"],
                    "frames": summary["frames"],
                    "wall_time_s": summary["wall_time_s"],
                    **effective_delay(agent, seed, p, args.delay_steps),
                }
            )
    with open(args.out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        f"# Lazy-BPQL, InvertedPendulum-v5, truncated geometric delays (o_max {O_MAX}, p = {p}: "
        f"99% of the delays <= {O_99}), {args.frames} frames, seeds {args.seeds}",
        "",
        "| agent | bound used | final return (mean ± std) | mean effective delay | states substituted |",
        "| --- | --- | --- | --- | --- |",
    ]
    for agent in args.agents:
        mine = [r for r in rows if r["agent"] == agent]
        ret, std = mean_std([r["final_eval_return"] for r in mine])
        delay, _ = mean_std([r["mean_effective_delay"] for r in mine])
        missing, _ = mean_std([r["missing_fraction"] for r in mine])
        bounds = sorted({r["bound"] for r in mine})
        lines.append(
            f"| {agent} | {', '.join(map(str, bounds))} | {ret:.1f} ± {std:.1f} | {delay:.2f} | {100 * missing:.2f}% |"
        )
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
