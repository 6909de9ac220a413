"""Snapshot a run's evaluations: copy its ``eval.csv`` and draw its learning curve so far.

For a long run that is still going (or whose folder will not be kept): the copy and the curve are
what a results folder commits. The committed curve of HalfCheetah-v5 lazy-BPQL at 1M frames came
from this script:

    python benchmarks/run_snapshot.py runs/sweeps/frames_1000000/lazy_bpql/HalfCheetah-v5/uniform5/s0

It writes ``<out>/<name>_eval.csv`` and ``<out>/<name>_curve.png`` (default: ``lazy_bpql_s0`` in
``benchmarks/results/halfcheetah_o5_1m/``) and prints the last evaluation.
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

from lazy_torchrl.trainers import write_learning_curve

OUT = Path(__file__).resolve().parent / "results" / "halfcheetah_o5_1m"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="the run folder (its eval.csv)")
    p.add_argument("--out", type=Path, default=OUT, help="where the copy and the curve go")
    p.add_argument("--name", default="lazy_bpql_s0", help="the files' prefix")
    p.add_argument("--title", default="lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0", help="the curve's title")
    p.add_argument("--total", default="1M", help="the run's budget, for the title")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.run / "eval.csv", args.out / f"{args.name}_eval.csv")
    rows = [[float(v) for v in r] for r in list(csv.reader((args.run / "eval.csv").read_text().splitlines()))[1:]]
    write_learning_curve(
        rows,
        args.out / f"{args.name}_curve.png",
        f"{args.title}: {int(rows[-1][0]) // 1000}k of {args.total} frames",
    )
    print(f"{len(rows)} evaluations, last at {int(rows[-1][0])} frames: {rows[-1][1]:.1f} ± {rows[-1][2]:.1f}")


if __name__ == "__main__":
    main()
