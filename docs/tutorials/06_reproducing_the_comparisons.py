"""
Reproducing the paper's comparisons
===================================

The paper compares lazy-BPQL with BPQL under a constant delay, SAC baselines, delayed-SAC and DC/AC
on MuJoCo tasks at ``o_max`` 5, 10 and 20 (Table 1), as delay-free normalised scores
``(R − R_random) / (R_delay_free − R_random)`` (Table 2). Here the comparisons are *grids* of runs
of ``recipes/train.py`` (``benchmarks/learning.py``), reported by ``benchmarks/report.py``:
tables beside the paper's numbers, interquartile means with bootstrap intervals, learning curves.
This tutorial lists the grids, runs a tiny one, reports it, and reads the committed results under
``benchmarks/results/``. The scripts live in the repository (not in the installed package): run it
from a checkout. The launchers (joblib, Ray, SLURM) are in :doc:`/sweeps`.
"""

# %%
# The grids
# ---------
#
# Each named grid is a few Hydra multiruns of ``recipes/train.py`` (algorithms × tasks × ``o_max`` ×
# seeds at one frame budget). ``--list`` shows them; ``--dry-run`` prints the sweep commands.
import csv
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt


def repository_root() -> Path:
    """The checkout holding recipes/ and benchmarks/: above this script, or the working directory."""
    here = [Path(__file__).resolve().parent] if "__file__" in globals() else []
    for folder in here + [Path.cwd()]:
        for candidate in (folder, *folder.parents):
            if (candidate / "recipes" / "train.py").is_file():
                return candidate
    raise FileNotFoundError("run this tutorial from a checkout of lazy_torchrl (recipes/train.py not found)")


ROOT = repository_root()


def run(*args: str) -> str:
    """Runs a command of the repository with this Python; returns its output (stdout)."""
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{args} failed:\n{done.stderr[-3000:]}")
    return done.stdout.replace(sys.executable, "python").replace(f"{ROOT}/", "")


print(run("benchmarks/learning.py", "--list"))

# %%
print(run("benchmarks/learning.py", "sanity", "--dry-run"))

# %%
# A tiny grid
# -----------
#
# The same kind of sweep, tiny: lazy-BPQL and delay-free SAC (the reference of the scores) on
# ``InvertedPendulum-v5`` at ``o_max`` 3, one seed, 1,000 frames, small networks, in one process
# (``collector.num_workers=1``). Each run gets its folder ``<algorithm>/<task>/<delay>/s<seed>`` below
# the sweep's folder; ``resume=auto`` would skip finished runs when the grid is launched again.
sweep = Path(tempfile.mkdtemp(prefix="sweep_"))
tiny = [
    "collector.total_frames=1000",
    "collector.frames_per_batch=250",
    "collector.num_workers=1",
    "collector.init_random_frames=250",
    "optim.update_after=250",
    "optim.batch_size=64",
    "network.hidden=[32,32]",
    "eval.every=500",
    "eval.episodes=2",
    "eval.max_steps=200",
    "checkpoint.every=0",
    "progress=false",
]
run(
    "recipes/train.py",
    "-m",
    "algo=lazy_bpql,sac_delay_free",
    "env=inverted_pendulum",
    "delay.o_max=3",
    "seed=0",
    *tiny,
    f"hydra.sweep.dir={sweep}",
    "resume=auto",
)
for summary in sorted(sweep.rglob("summary.json")):
    print(summary.parent.relative_to(sweep))

# %%
# The report
# ----------
#
# ``benchmarks/report.py`` reads every run folder below ``--runs`` (a run's identity comes from its
# saved config, never from its folder's name) and writes ``evaluations.csv``, ``runs.csv``,
# ``aggregates.csv``, ``report.md`` and the figures. ``R_random`` is our own: a uniform random policy
# on the delay-free task (5 episodes here, 20 by default).
report = sweep / "report"
run("benchmarks/report.py", "--runs", str(sweep), "--out", str(report), "--random-episodes", "5", "--reps", "1000")
text = (report / "report.md").read_text()
table = text[text.index("| algorithm") :]
print(table[: table.index("\n\n")])

# %%
# At 1,000 frames nothing has learnt yet; the point is the pipeline. The committed results are the
# same commands at real budgets.
#
# The committed results
# ---------------------
#
# ``benchmarks/results/`` holds one folder per setting, each with a ``README.md`` (the command, the
# code version, the machine, the table). ``inverted_pendulum_o10/`` is the ``sanity`` grid:
# every algorithm, 3 seeds, 30,000 frames (the paper's numbers are at 1M frames, 5 seeds, on ``-v2``
# tasks). Its ``runs.csv`` has one row per run:
results = ROOT / "benchmarks" / "results" / "inverted_pendulum_o10" / "report"
with open(results / "runs.csv") as f:
    runs = list(csv.DictReader(f))
by_algorithm: dict[str, list[float]] = {}
for r in runs:
    by_algorithm.setdefault(r["algorithm"], []).append(float(r["final_return"]))
for algorithm, returns in sorted(by_algorithm.items(), key=lambda kv: -sum(kv[1])):
    print(f"{algorithm:24s} {sum(returns) / len(returns):7.1f}  ({len(returns)} seeds: {returns})")

# %%
# and ``evaluations.csv`` every evaluation of every run, from which the learning curves come:
with open(results / "evaluations.csv") as f:
    evaluations = list(csv.DictReader(f))
fig, ax = plt.subplots(figsize=(7, 4))
for algorithm in ("lazy_bpql", "bpql_constant", "delayed_sac_ordered", "sac_normal", "sac_delay_free"):
    rows = [e for e in evaluations if e["algorithm"] == algorithm]
    frames = sorted({int(e["frames"]) for e in rows})
    mean = [
        sum(float(e["return_mean"]) for e in rows if int(e["frames"]) == n)
        / sum(1 for e in rows if int(e["frames"]) == n)
        for n in frames
    ]
    style = {"linestyle": "--", "marker": "x"} if algorithm == "bpql_constant" else {"marker": "o"}
    ax.plot(frames, mean, label=algorithm, **style)
ax.set_xlabel("frames")
ax.set_ylabel("evaluation return (mean over 3 seeds)")
ax.set_title("InvertedPendulum-v5, uniform delays, o_max = 10")
ax.legend()
fig.tight_layout()

# %%
# Lazy-BPQL under random delays and BPQL under the constant delay 10 have the same returns, seed for
# seed (their curves lie on each other): the lazy stream over random delays *is* the constant-delay
# stream (the paper's Proposition 5.1), so the runs are the same computation. Memoryless SAC on the
# delayed states does not learn. The other
# folders (``halfcheetah_o5_100k/``, ``inverted_pendulum_o5_o20/``, ...) are listed in
# ``benchmarks/results/README.md``; ``python benchmarks/learning.py paper --launcher ray`` is the
# paper's whole grid (580 runs of 1M frames).
