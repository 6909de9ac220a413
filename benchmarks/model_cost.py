"""What delayed-SAC's forward model costs along a run: its kept policies, with the model and without.

Delayed-SAC acts on the forward model's prediction of the current state; ``true_state`` plays its
SAC actor on the undelayed state instead, at the same steps (what a perfect model would score).
For every policy a run kept (``checkpoint.keep_policies=true``: ``<run>/policies/<frames>.pt``)
this plays the same deterministic episodes both ways (``recipes/evaluate.py``'s episodes: the same
seed, so the same initial states and delays) and writes per point of the curve: the two returns,
their gap, and the model's cost ``gap / true-state return`` (blank where that return is not
positive, where a ratio means nothing). A gap that grows as the actor gets faster is the
accumulated prediction error the paper gives for delayed-SAC's results.

    python recipes/train.py algo=delayed_sac_ordered env=halfcheetah delay.o_max=5 checkpoint.keep_policies=true ...
    python benchmarks/model_cost.py --run <that run folder>                  # 10 episodes, seed 1
    python benchmarks/model_cost.py --run <run> --episodes 20 --out <folder>  # model_cost.csv, model_cost.png
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

FIELDS = [
    "frames",
    "model_return_mean",
    "model_return_std",
    "true_state_return_mean",
    "true_state_return_std",
    "gap",
    "cost",
]


def kept_policies(run: Path) -> list[Path]:
    """The run's kept policy files, oldest first; a ``ValueError`` naming the run if it kept none."""
    from lazy_torchrl.trainers.checkpoint import POLICIES

    files = sorted((run / POLICIES).glob("*.pt"))
    if not files:
        raise ValueError(
            f"run={str(run)!r} holds no {POLICIES}/<frames>.pt: train it with checkpoint.keep_policies=true"
        )
    return files


def measure(run: Path, episodes: int = 10, seed: int = 1, max_steps: int | None = None) -> list[dict]:
    """One row (:data:`FIELDS`) per kept policy of the delayed-SAC run ``run``."""
    from lazy_torchrl.trainers import load_policy
    from lazy_torchrl.trainers.playback import run_episodes

    rows = []
    for path in kept_policies(run):
        trained = load_policy(path)
        if trained.recipe != "delayed_sac":
            raise ValueError(
                f"run={str(run)!r} is a {trained.config.get('algorithm')!r} run: the model's cost needs a "
                "delayed-SAC run"
            )
        steps = int(max_steps if max_steps is not None else trained.config["eval"]["max_steps"])
        env = trained.make_env()
        model, true = (
            run_episodes(env, trained.acting_policy(env, true_state=t), episodes, steps, seed=seed)
            for t in (False, True)
        )
        env.close()
        gap = true.mean - model.mean
        rows.append(
            {
                "frames": trained.info["frames"],
                "model_return_mean": model.mean,
                "model_return_std": model.std,
                "true_state_return_mean": true.mean,
                "true_state_return_std": true.std,
                "gap": gap,
                "cost": gap / true.mean if true.mean > 0 else None,
            }
        )
        print(
            f"{rows[-1]['frames']:>9} frames: with the model {model.mean:9.1f} ± {model.std:7.1f}, "
            f"on the true state {true.mean:9.1f} ± {true.std:7.1f}"
            + (f", cost {100 * rows[-1]['cost']:.1f}%" if rows[-1]["cost"] is not None else "")
        )
    return rows


def write(rows: list[dict], out: Path, title: str) -> None:
    """``model_cost.csv`` and ``model_cost.png`` (both returns, mean ± std, against frames) in ``out``."""
    from lazy_torchrl.trainers import write_learning_curve

    out.mkdir(parents=True, exist_ok=True)
    with open(out / "model_cost.csv", "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        w.writeheader()
        w.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    curves = {
        label: [(r["frames"], r[f"{key}_return_mean"], r[f"{key}_return_std"]) for r in rows]
        for key, label in (("true_state", "SAC actor on the true state"), ("model", "with the forward model"))
    }
    write_learning_curve(curves, out / "model_cost.png", title)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a delayed-SAC run folder with kept policies")
    parser.add_argument("--episodes", type=int, default=10, help="deterministic episodes per policy and way")
    parser.add_argument("--seed", type=int, default=1, help="seed of the episodes (evaluate.py's seed)")
    parser.add_argument("--max-steps", type=int, default=None, help="step limit of an episode (default: the run's)")
    parser.add_argument("--out", type=Path, default=None, help="where model_cost.csv/.png go (default: the run folder)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got --episodes={args.episodes}")
    try:
        rows = measure(args.run, args.episodes, args.seed, args.max_steps)
    except (FileNotFoundError, ValueError) as e:
        parser.exit(2, f"model_cost.py: {e}\n")
    out = args.out or args.run
    write(
        rows,
        out,
        f"delayed-SAC, model cost: {'/'.join(args.run.parts[-4:])} ({args.episodes} episodes, seed {args.seed})",
    )
    print(f"-> {out / 'model_cost.csv'}, {out / 'model_cost.png'}")
    return rows


if __name__ == "__main__":
    main()
