"""Warm-up and protocol check at 100k frames: lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0, under the
paper's protocol and the recipes' defaults, with 5,000 or 10,000 warm-up frames.

    python benchmarks/warmup_check.py "label=<run folder>" ...

Writes ``protocol_check.csv`` (every evaluation of every run, labelled) and ``protocol_check.png``
(their curves) into ``benchmarks/results/halfcheetah_o5_1m/`` (``--out``), with two runs of the
first machine beside the given ones: the committed 1M run's first 100k frames
(``lazy_bpql_s0_eval.csv`` there) and lazy-BPQL seed 0 on the defaults of the 100k-frame grid
(``benchmarks/results/halfcheetah_o5_100k/report/evaluations.csv``). Prints each run's
evaluations at 50k and 100k frames.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from lazy_torchrl.trainers import write_learning_curve

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "halfcheetah_o5_1m"
GRID_100K = RESULTS / "halfcheetah_o5_100k" / "report" / "evaluations.csv"


def read(path: Path, up_to: int = 100_000) -> list:
    """The evaluations ``[frames, mean, std]`` of an ``eval.csv`` up to ``up_to`` frames."""
    rows = [[float(v) for v in r] for r in list(csv.reader(path.read_text().splitlines()))[1:]]
    return [r for r in rows if r[0] <= up_to]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="*", help='"label=<run folder>", one per run to add')
    p.add_argument("--out", type=Path, default=OUT, help="where protocol_check.csv/.png go")
    args = p.parse_args(argv)
    curves = {
        "first machine: preset=paper (1M run)": read(OUT / "lazy_bpql_s0_eval.csv"),
        "first machine: defaults": [
            [float(r["frames"]), float(r["return_mean"]), float(r["return_std"])]
            for r in csv.DictReader(GRID_100K.read_text().splitlines())
            if r["run"] == "frames_100000/lazy_bpql/HalfCheetah-v5/uniform5/s0"
        ],
    }
    for arg in args.runs:
        label, folder = arg.rsplit("=", 1)
        curves[label] = read(Path(folder) / "eval.csv")
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "protocol_check.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "frames", "eval_return_mean", "eval_return_std"])
        for label, rows in curves.items():
            w.writerows([label, int(fr), m, s] for fr, m, s in rows)
    write_learning_curve(
        curves, args.out / "protocol_check.png", "lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0: first 100k frames"
    )
    for label, rows in curves.items():
        at = {int(fr): m for fr, m, _ in rows}
        print(f"{label}: 50k {at.get(50_000, float('nan')):.1f}, 100k {at.get(100_000, float('nan')):.1f}")


if __name__ == "__main__":
    main()
