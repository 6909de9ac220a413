"""Learning parity of two collection modes: the same runs in each, their final returns, IQMs and curves.

Each side is a report folder of :mod:`report` (``runs.csv`` and ``evaluations.csv``): typically the
committed synchronous runs of a grid and the same commands rerun with ``collector.mode=overlap``.
Rows are matched by algorithm, task, delay kind, ``o_max``, the bound the agent is told and budget;
only finished runs count. For each setting it prints, and writes as ``parity.md`` / ``parity.csv``
into ``--out``: the seeds' final returns of each side, mean ± std (ddof 0), the interquartile mean
with its 95% bootstrap interval (the seeds resampled with replacement, as :func:`report.stratified_bootstrap`
does for one task), and whether the second side's IQM lies inside the first side's interval; and
one figure per setting with both sides' mean ± std curves.

Usage::

    python benchmarks/mode_parity.py --a benchmarks/results/halfcheetah_o5_100k/report --a-label sync \\
        --b benchmarks/results/overlap_parity/halfcheetah_o5_100k --b-label overlap \\
        --algorithm lazy_bpql --out benchmarks/results/overlap_parity
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import iqm, mean_std, plot_mean_std, stratified_bootstrap

#: the columns that name one setting
SETTING = ("algorithm", "task", "env_version", "delay_kind", "o_max", "agent_o_max", "budget")


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_side(folders) -> tuple[dict, dict]:
    """The finished runs of one report folder, or of several (a side whose seeds were run in
    batches): ``{setting: {seed: final return}}`` and ``{setting: {seed: [(frames, return), ...]}}``.
    A seed of one setting in two of the folders is a ``ValueError``."""
    folders = [folders] if isinstance(folders, (str, Path)) else list(folders)
    finals, curves, where = {}, {}, {}
    for folder in map(Path, folders):
        seen = set()
        for row in _rows(folder / "runs.csv"):
            key, seed = tuple(row[k] for k in SETTING), int(row["seed"])
            if (key, seed) in where:
                raise ValueError(
                    f"folders: seed {seed} of {dict(zip(SETTING, key))} is in both {where[key, seed]} and {folder}"
                )
            seen.add((key, seed))
            if row["finished"] == "True":
                finals.setdefault(key, {})[seed] = float(row["final_return"])
        where.update(dict.fromkeys(seen, folder))
        for row in _rows(folder / "evaluations.csv"):
            key = tuple(row[k] for k in SETTING)
            curves.setdefault(key, {}).setdefault(int(row["seed"]), []).append(
                (int(row["frames"]), float(row["return_mean"]))
            )
    return finals, curves


def summary(returns: list[float], *, reps: int, seed: int = 0) -> dict:
    """Mean, std (ddof 0), IQM and its 95% bootstrap interval of one side's final returns."""
    scores = np.asarray(returns, dtype=np.float64).reshape(-1, 1)
    low, high = stratified_bootstrap(scores, lambda s: np.array([iqm(s)]), reps=reps, seed=seed)
    mean, std = mean_std(returns)
    return {"mean": mean, "std": std, "iqm": iqm(scores), "low": float(low[0]), "high": float(high[0])}


def compare(a, b, *, a_label: str, b_label: str, algorithm: str | None, out, reps: int = 10000) -> list[dict]:
    """Compare the report folders ``a`` and ``b`` (each one folder or several) setting by setting; write ``parity.csv``,
    ``parity.md`` and the curves into ``out``; return the rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (fa, ca), (fb, cb) = read_side(a), read_side(b)
    rows = []
    for key in sorted(set(fa) & set(fb)):
        setting = dict(zip(SETTING, key))
        if algorithm is not None and setting["algorithm"] != algorithm:
            continue
        seeds = sorted(set(fa[key]) & set(fb[key]))
        if not seeds:
            continue
        sa = summary([fa[key][s] for s in seeds], reps=reps)
        sb = summary([fb[key][s] for s in seeds], reps=reps)
        rows.append(
            {
                **setting,
                "seeds": " ".join(map(str, seeds)),
                f"{a_label}_returns": " ".join(f"{fa[key][s]:.1f}" for s in seeds),
                f"{b_label}_returns": " ".join(f"{fb[key][s]:.1f}" for s in seeds),
                **{f"{a_label}_{k}": round(v, 1) for k, v in sa.items()},
                **{f"{b_label}_{k}": round(v, 1) for k, v in sb.items()},
                f"{b_label}_iqm_inside_{a_label}_interval": sa["low"] <= sb["iqm"] <= sa["high"],
            }
        )
        fig, ax = plt.subplots(figsize=(7, 4))
        plot_mean_std(ax, [ca[key][s] for s in seeds], a_label)
        plot_mean_std(ax, [cb[key][s] for s in seeds], b_label)
        ax.set_xlabel("frames")
        ax.set_ylabel("evaluation return (mean ± std over seeds)")
        ax.set_title(f"{setting['algorithm']}, {setting['task']}-{setting['env_version']}, o_max={setting['o_max']}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"parity_{setting['algorithm']}_{setting['task']}_o{setting['o_max']}.png", dpi=100)
        plt.close(fig)
    if rows:
        with open(out / "parity.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    lines = [
        f"| task | o_max | frames | seeds | {a_label} | {a_label} IQM [95%] | {b_label} | {b_label} IQM [95%] | inside |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['o_max']} | {r['budget']} | {r['seeds']} | {r[f'{a_label}_returns']} | "
            f"{r[f'{a_label}_iqm']} [{r[f'{a_label}_low']}, {r[f'{a_label}_high']}] | {r[f'{b_label}_returns']} | "
            f"{r[f'{b_label}_iqm']} [{r[f'{b_label}_low']}, {r[f'{b_label}_high']}] | "
            f"{'yes' if r[f'{b_label}_iqm_inside_{a_label}_interval'] else 'no'} |"
        )
    (out / "parity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return rows


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--a", required=True, nargs="+", help="the first side's report folder(s) (runs.csv, evaluations.csv)"
    )
    parser.add_argument("--b", required=True, nargs="+", help="the second side's report folder(s)")
    parser.add_argument("--a-label", default="sync")
    parser.add_argument("--b-label", default="overlap")
    parser.add_argument("--algorithm", default=None, help="only this algorithm's settings")
    parser.add_argument("--reps", type=int, default=10000, help="bootstrap resamples")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    return compare(
        args.a,
        args.b,
        a_label=args.a_label,
        b_label=args.b_label,
        algorithm=args.algorithm,
        out=args.out,
        reps=args.reps,
    )


if __name__ == "__main__":
    main()
