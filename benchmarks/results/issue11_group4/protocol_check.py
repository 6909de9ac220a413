"""The 100k-frame protocol check (issue 11, group 4): lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0,
under the paper's protocol and the recipes' defaults, with 5,000 or 10,000 warm-up frames.

    python benchmarks/results/issue11_group4/protocol_check.py "label=<run folder>" ...

Writes ``protocol_check.csv`` (every evaluation of every run, labelled) and ``protocol_check.png``
(their curves, with two runs of the first machine: the committed 1M run's first 100k frames,
``lazy_bpql_s0_eval.csv``, and group 2's lazy-BPQL seed 0 on the defaults, from its report), and
prints each run's evaluations at 50k and 100k frames.
"""

import csv
import sys
from pathlib import Path

from lazy_torchrl.training import write_learning_curve

here = Path(__file__).parent


def read(path: Path, up_to: int = 100_000) -> list:
    rows = [[float(v) for v in r] for r in list(csv.reader(open(path)))[1:]]
    return [r for r in rows if r[0] <= up_to]


group2 = here.parent / "issue11_group2" / "report" / "evaluations.csv"
curves = {
    "first machine: preset=paper (1M run)": read(here / "lazy_bpql_s0_eval.csv"),
    "first machine: defaults (group 2)": [
        [float(r["frames"]), float(r["return_mean"]), float(r["return_std"])]
        for r in csv.DictReader(open(group2))
        if r["run"] == "frames_100000/lazy_bpql/HalfCheetah-v5/uniform5/s0"
    ],
}
for arg in sys.argv[1:]:
    label, folder = arg.rsplit("=", 1)
    curves[label] = read(Path(folder) / "eval.csv")
with open(here / "protocol_check.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["run", "frames", "eval_return_mean", "eval_return_std"])
    for label, rows in curves.items():
        w.writerows([label, int(fr), m, s] for fr, m, s in rows)
write_learning_curve(
    curves, here / "protocol_check.png", "lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0: first 100k frames"
)
for label, rows in curves.items():
    at = {int(fr): m for fr, m, _ in rows}
    print(f"{label}: 50k {at.get(50_000, float('nan')):.1f}, 100k {at.get(100_000, float('nan')):.1f}")
