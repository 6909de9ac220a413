"""Copy the running 1M-frame run's evaluations and draw its curve so far (issue 11, group 4).

python benchmarks/results/issue11_group4/snapshot.py <run folder>
"""

import csv
import shutil
import sys
from pathlib import Path

from lazy_torchrl.training import write_learning_curve

run, here = Path(sys.argv[1]), Path(__file__).parent
shutil.copyfile(run / "eval.csv", here / "lazy_bpql_s0_eval.csv")
rows = [[float(v) for v in r] for r in list(csv.reader(open(run / "eval.csv")))[1:]]
write_learning_curve(
    rows,
    here / "lazy_bpql_s0_curve.png",
    f"lazy-BPQL, HalfCheetah-v5, o_max 5, seed 0: {int(rows[-1][0]) // 1000}k of 1M frames",
)
print(f"{len(rows)} evaluations, last at {int(rows[-1][0])} frames: {rows[-1][1]:.1f} ± {rows[-1][2]:.1f}")
