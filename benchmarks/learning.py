"""Learning benchmark: the paper's comparison (Table 1, Table 2, App. C) at a chosen budget.

Runs every (algorithm, env, o_max, seed) with its recipe, one run at a time (each recipe uses
both cores: its collection workers and the learner), and skips runs whose ``summary.json``
already exists, so an interrupted benchmark continues where it stopped. Then it writes into
``--out``:

* ``results.csv``: one row per run (final evaluation return, frames, wall time);
* ``results.md``: per env and o_max, each algorithm's mean ± std over seeds beside the paper's
  number (``benchmarks/paper_results.csv``, the paper's ``-v2``/``-v3`` tasks at 1M frames), and
  delay-free normalised scores ``(R − R_random) / (R_delay_free − R_random)`` (the paper's
  Table 2), with ``R_random`` measured here (uniform random actions, no delay: delays do not
  change a random policy's return) and ``R_delay_free`` our delay-free SAC at the same budget;
* ``curves_<env>_o<o_max>.png``: the evaluation curves of every algorithm (mean over seeds).

    python benchmarks/learning.py                                   # InvertedPendulum, o_max 10, 30k frames, seed 0, all algorithms
    python benchmarks/learning.py --algorithms lazy_bpql normal_sac --o-max 5 10 20 --seeds 0 1 2
    python benchmarks/learning.py --envs halfcheetah --frames 1000000 --eval-every 10000 --out runs/paper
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
PAPER = Path(__file__).with_name("paper_results.csv")  # the paper's result tables as data

#: benchmark name -> (recipe, overrides, the paper's row label)
ALGORITHMS = {
    "delay_free_sac": ("sac.py", ["variant=delay_free"], "Delay-free SAC"),
    "lazy_bpql": ("lazy_bpql.py", [], "Lazy-BPQL"),
    "bpql_constant": ("lazy_bpql.py", ["preset=constant_delay"], "BPQL (constant-delay)"),
    "delayed_sac": ("delayed_sac.py", ["retiming=ordered"], "Delayed-SAC"),
    "delayed_sac_unordered": ("delayed_sac.py", ["retiming=unordered"], "Unordered agent (delayed-SAC)"),
    "normal_sac": ("sac.py", ["variant=normal"], "Normal SAC"),
    "lazy_augmented_sac": ("sac.py", ["variant=lazy_augmented"], "Lazy-augmented-SAC"),
    "dcac": ("dcac.py", ["dcac.retiming=newest"], "DC/AC"),  # rlrd's observation model
    "dcac_ordered": ("dcac.py", ["dcac.retiming=ordered"], "DC/AC"),
    "dcac_unordered": ("dcac.py", ["dcac.retiming=unordered"], "DC/AC"),
}

#: config env name -> (Gymnasium id, the paper's id)
ENVS = {
    "inverted_pendulum": ("InvertedPendulum-v5", "InvertedPendulum-v2"),
    "halfcheetah": ("HalfCheetah-v5", "HalfCheetah-v3"),
    "hopper": ("Hopper-v5", "Hopper-v3"),
    "walker2d": ("Walker2d-v5", "Walker2d-v3"),
    "ant": ("Ant-v5", "Ant-v3"),
    "humanoid": ("Humanoid-v5", "Humanoid-v3"),
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    p.add_argument("--envs", nargs="+", default=["inverted_pendulum"], choices=list(ENVS))
    p.add_argument("--o-max", nargs="+", type=int, default=[10], help="maximum delays (uniform delays 0..o_max)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--frames", type=int, default=30_000, help="collector.total_frames of every run")
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--random-episodes", type=int, default=20, help="episodes of the random policy for R_random")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "learning")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run, e.g. collector.num_workers=1")
    return p.parse_args(argv)


def run_dir(out: Path, alg: str, env: str, o_max: int, seed: int) -> Path:
    """A run's folder; the delay-free run does not depend on o_max (one run serves them all)."""
    o = "x" if alg == "delay_free_sac" else o_max
    return out / "runs" / f"{alg}_{env}_o{o}_s{seed}"


def run_one(args, alg: str, env: str, o_max: int, seed: int) -> dict:
    """One recipe run (or its stored summary)."""
    folder = run_dir(args.out, alg, env, o_max, seed)
    summary_path = folder / "summary.json"
    if summary_path.exists():
        return json.loads(summary_path.read_text())
    script, overrides, _ = ALGORITHMS[alg]
    resume = ["resume=true"] if (folder / "checkpoint").exists() else []  # continue a killed run
    cmd = [
        sys.executable, str(ROOT / "recipes" / script), *overrides, f"env={env}", f"delay.o_max={o_max}",
        f"seed={seed}", f"collector.total_frames={args.frames}", f"eval.every={args.eval_every}",
        f"eval.episodes={args.eval_episodes}", "progress=false", f"hydra.run.dir={folder}", *resume, *args.overrides,
    ]
    print(f"[{time.strftime('%H:%M:%S')}] {alg} {env} o_max={o_max} seed={seed} (load {os.getloadavg()[0]:.1f})", flush=True)
    log = folder.parent / f"{folder.name}.log"
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise RuntimeError(f"{alg} {env} o_max={o_max} seed={seed} failed (exit {rc}); see {log}")
    summary = json.loads(summary_path.read_text())
    print(f"    final eval return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f}, "
          f"{summary['wall_time_s']:.0f} s", flush=True)
    return summary


def random_return(env: str, episodes: int, seed: int = 0) -> float:
    """Mean return of uniform random actions (no delay)."""
    import torch

    from lazy_torchrl.training import evaluate, make_env

    torch.manual_seed(seed)
    e = make_env(ENVS[env][0], None, None)
    e.set_seed(seed)

    def policy(td):
        return td.set("action", e.action_spec.rand())

    mean, _ = evaluate(e, policy, episodes, 1000)
    e.close()
    return mean


def paper_rows() -> dict:
    """(paper env, o_max or 'x', label) -> (mean, std) from the paper's tables."""
    rows = {}
    with open(PAPER) as f:
        for r in csv.DictReader(f):
            rows.setdefault((r["environment"], r["o_max"], r["algorithm"]), (float(r["mean_return"]), float(r["std_return"])))
    return rows


def mean_std(values):
    return statistics.fmean(values), (statistics.pstdev(values) if len(values) > 1 else 0.0)


def normalized(r, r_random, r_free):
    """The delay-free normalised score, rounded to 2 decimals (no negative zero)."""
    if r_free is None or r_free == r_random:
        return float("nan")
    return round((r - r_random) / (r_free - r_random), 2) + 0.0


def write_curves(args, env: str, o_max: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for alg in args.algorithms:
        curves = []
        for seed in args.seeds:
            path = run_dir(args.out, alg, env, o_max, seed) / "eval.csv"
            if path.exists():
                with open(path) as f:
                    curves.append([(int(r["frames"]), float(r["eval_return_mean"])) for r in csv.DictReader(f)])
        if curves:
            n = min(len(c) for c in curves)
            frames = [curves[0][i][0] for i in range(n)]
            means = [statistics.fmean(c[i][1] for c in curves) for i in range(n)]
            ax.plot(frames, means, marker="o", label=alg)
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return")
    ax.set_title(f"{ENVS[env][0]}, uniform delays, o_max={o_max}, seeds {args.seeds}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = args.out / f"curves_{env}_o{o_max}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None):
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"learning benchmark: {args.algorithms} x {args.envs} x o_max {args.o_max} x seeds {args.seeds}, "
          f"{args.frames} frames; runs one at a time; load at start {os.getloadavg()[0]:.1f} "
          f"(other processes on this machine share its {os.cpu_count()} cores)", flush=True)
    results = []
    for env in args.envs:
        for o_max in args.o_max:
            for alg in args.algorithms:
                for seed in args.seeds:
                    s = run_one(args, alg, env, o_max, seed)
                    results.append(dict(algorithm=alg, env=env, o_max=o_max, seed=seed, frames=s["frames"],
                                        final_eval_return=s["final_eval_return"],
                                        final_eval_return_std=s["final_eval_return_std"], wall_time_s=s["wall_time_s"]))
    with open(args.out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(results[0]))
        w.writeheader()
        w.writerows(results)

    paper = paper_rows()
    lines = [f"# Learning benchmark: {args.frames} frames per run, uniform random delays, seeds {args.seeds}", ""]
    for env in args.envs:
        gym_id, paper_id = ENVS[env]
        r_random = random_return(env, args.random_episodes)
        p_random = paper.get((paper_id, "x", "Random policy"), (float("nan"),))[0]
        p_free = paper.get((paper_id, "x", "Delay-free SAC"), (None,))[0]
        for o_max in args.o_max:
            by_alg = {a: [r["final_eval_return"] for r in results if (r["algorithm"], r["env"], r["o_max"]) == (a, env, o_max)]
                      for a in args.algorithms}
            free = mean_std(by_alg["delay_free_sac"])[0] if by_alg.get("delay_free_sac") else None
            lines += [f"## {gym_id}, o_max = {o_max} (R_random here = {r_random:.1f}; paper {paper_id}: {p_random})", "",
                      f"| run | paper's row | ours: return (mean ± std over {len(args.seeds)} seed{'s' * (len(args.seeds) > 1)}) | paper (1M frames, 5 seeds) | ours: normalised | paper: normalised |",
                      "| --- | --- | --- | --- | --- | --- |"]
            for alg, values in by_alg.items():
                m, s = mean_std(values)
                label = ALGORITHMS[alg][2]
                p = paper.get((paper_id, "x" if alg == "delay_free_sac" else str(o_max), label))
                if p is None and alg == "delayed_sac":  # App. C.3 lists the ordered agent separately
                    p = paper.get((paper_id, str(o_max), "Ordered agent (delayed-SAC)"))
                paper_txt = f"{p[0]:.1f} ± {p[1]:.0f}" if p else "–"
                paper_norm = f"{normalized(p[0], p_random, p_free):.2f}" if p and p_free is not None else "–"
                lines.append(f"| {alg} | {label} | {m:.1f} ± {s:.1f} | {paper_txt} | {normalized(m, r_random, free):.2f} | {paper_norm} |")
            lines.append("")
            lines.append(f"![curves]({write_curves(args, env, o_max).name})")
            lines.append("")
    (args.out / "results.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
