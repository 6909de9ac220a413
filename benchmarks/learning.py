"""Learning benchmark: the paper's comparisons as named grids of runs, each a sweep of ``recipes/train.py``.

A grid is a few *blocks*; a block is one Hydra multirun of ``recipes/train.py`` over algorithms ×
tasks × ``o_max`` × seeds at one frame budget (the delay-free runs are a block of their own: one run
serves every ``o_max``). Every block runs with ``resume=auto`` into ``<out>/frames_<budget>/``, where
each run's folder is ``<algorithm>/<task>/<delay>/s<seed>`` (``recipes/config/common.yaml``): a
relaunched grid skips its finished runs and continues its killed ones, and grids share the runs they
have in common (the delay-free runs, the sanity grid's lazy-BPQL runs in the ``o_max`` sensitivity).
Then ``benchmarks/report.py`` reports every run under ``<out>``, into ``<out>/report``.

The runs collect in the recipes' default mode, overlap (``collector.mode: null``: the next batch collected
in a process of its own during the updates, one batch behind the synchronous mode, bit-exact resume), the
learner on ``threads: auto``'s 2 threads; the committed results of ``benchmarks/results/`` ran in the
synchronous mode, which ``collector.mode=sync`` (an extra override, below) gives every run again. The jobs
of ``--pack-seeds`` run synchronously whatever the grid (several seeds in one process run only in sync: a
null ``collector.mode`` resolves to ``sync`` with ``seeds``), so they are the seed sweep's runs with
``collector.mode=sync``.

The launcher is Hydra's (``docs/sweeps.md``): ``local`` (the default) runs one run at a time, each
using both cores of this machine (the collector's process and the learner's 2 threads);
``joblib`` runs ``--jobs`` at a time on this machine; ``ray`` submits every run as a Ray task (a
cluster: ``RAY_ADDRESS``); ``slurm`` submits them with submitit.

    python benchmarks/learning.py --list                                 # the grids, their blocks and run counts
    python benchmarks/learning.py sanity                                 # InvertedPendulum, o_max 10, every algorithm, 3 seeds, 30k frames
    python benchmarks/learning.py halfcheetah_o5 --launcher joblib --jobs 2 collector.num_workers=1 threads=1
    python benchmarks/learning.py sanity collector.mode=sync             # the committed results' mode
    RAY_ADDRESS=<head>:6379 python benchmarks/learning.py paper --launcher ray
    python benchmarks/learning.py paper --launcher slurm hydra.launcher.partition=<partition> hydra.launcher.timeout_min=4320
    python benchmarks/learning.py sanity --dry-run                       # print the sweep commands only
    python benchmarks/learning.py sanity --pack-seeds                    # lazy-BPQL's seeds of each job in one process

Extra arguments are Hydra overrides given to every run (``collector.num_workers=1``, ``collector.mode=sync``,
``device=cuda``) or to the launcher (``hydra.launcher.*``).

``--pack-seeds`` trains the seeds of the lazy-BPQL runs (``lazy_bpql``, ``bpql_constant``) of each job
in one process (the recipe's ``seeds=[...]``, in the synchronous mode: their updates stacked, each seed in
the folder the seed sweep gives it, each equal to its own run with ``collector.mode=sync`` up to float
rounding); the other algorithms sweep the seed.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "recipes" / "train.py"

#: every delayed algorithm of recipes/config/algo (each stream of the baselines included)
DELAYED = (
    "lazy_bpql",
    "bpql_constant",
    "sac_normal",
    "sac_lazy_augmented",
    "delayed_sac_ordered",
    "delayed_sac_unordered",
    "dcac_newest",
    "dcac_ordered",
    "dcac_unordered",
    "dcac_rlrd",
)
#: the paper's Table 1 algorithms with lazy-augmented SAC (Table 5)
PAPER = ("lazy_bpql", "bpql_constant", "sac_normal", "sac_lazy_augmented", "delayed_sac_ordered", "dcac_newest")
TASKS = ("inverted_pendulum", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")
SEEDS3 = (0, 1, 2)
SEEDS5 = (0, 1, 2, 3, 4)
#: the locomotion grid's tasks and its evaluation protocol (every 10k frames, 10 episodes)
LOCOMOTION = ("hopper", "walker2d", "ant")
_LOCO = ("eval.every=10000", "eval.episodes=10")
#: the o_max sensitivity runs' folders name the bound the agent is told: uniform10_agent15
TOLD = "delay_tag=${delay.kind}${delay.o_max}_agent${delay.agent_o_max}"

#: the algorithms whose seeds one process can train together (``recipes/lazy_bpql.py``'s ``seeds``)
PACKABLE = ("lazy_bpql", "bpql_constant")

#: the launchers (--launcher) as Hydra overrides; joblib's n_jobs comes from --jobs
LAUNCHERS = {
    "local": [],
    "joblib": ["hydra/launcher=joblib"],
    "ray": ["hydra/launcher=ray_tasks"],
    "slurm": ["hydra/launcher=submitit_slurm"],
}


@dataclass(frozen=True)
class Block:
    """One multirun of ``recipes/train.py``: every algorithm × task × o_max × seed, at ``frames``.

    Args:
        algos (tuple of str): ``algo=`` names (``recipes/config/algo``).
        tasks (tuple of str): ``env=`` names (``recipes/config/env``).
        o_max (tuple of int): ``delay.o_max`` values; empty for the delay-free runs.
        seeds (tuple of int): the seeds.
        frames (int): ``collector.total_frames`` of every run.
        overrides (tuple of str): more Hydra overrides of every run of the block (``preset=paper``).
        agent_o_max (tuple of int): ``delay.agent_o_max`` values (the bound the agent is told);
            empty: the true bound. Their run folders are named ``<kind><o_max>_agent<agent_o_max>``.
        folder (str): the sweep folder below ``--out``; empty: ``frames_<frames>``. A grid whose runs are
            extended (a larger ``--frames`` later) names one, so that every run continues in its folder.
        packed (bool): every job trains all ``seeds`` in one process (``seeds=[...]``, ``seed`` the first
            of them, the job's own folder that seed's; the synchronous collection mode, to which a null
            ``collector.mode`` resolves with ``seeds``), in the folders the seed sweep gives them; the
            algorithms must be :data:`PACKABLE`. Defaults to False (the seed is swept).
    """

    algos: tuple
    tasks: tuple
    o_max: tuple
    seeds: tuple
    frames: int
    overrides: tuple = ()
    agent_o_max: tuple = ()
    folder: str = ""
    packed: bool = False

    @property
    def runs(self) -> int:
        """The number of runs of the block."""
        return (
            len(self.algos)
            * len(self.tasks)
            * max(1, len(self.o_max))
            * len(self.seeds)
            * max(1, len(self.agent_o_max))
        )

    def overrides_for(self, out: Path) -> list[str]:
        """The block's multirun overrides, its sweep folder (``<out>/frames_<frames>`` or ``<out>/<folder>``) included."""

        def values(v):
            return ",".join(str(x) for x in v)

        delay = [f"delay.o_max={values(self.o_max)}"] if self.o_max else []
        if self.agent_o_max:
            delay += [f"delay.agent_o_max={values(self.agent_o_max)}", TOLD]
        return [
            f"algo={values(self.algos)}",
            f"env={values(self.tasks)}",
            *delay,
            *(
                [f"seeds=[{values(self.seeds)}]", f"seed={self.seeds[0]}"]
                if self.packed
                else [f"seed={values(self.seeds)}"]
            ),
            f"collector.total_frames={self.frames}",
            *self.overrides,
            f"hydra.sweep.dir={out / (self.folder or f'frames_{self.frames}')}",
            "resume=auto",
            "progress=false",
        ]


def _with_delay_free(block: Block) -> list[Block]:
    """``block`` and the delay-free SAC runs that normalise its scores (same tasks, seeds, budget)."""
    return [block, replace(block, algos=("sac_delay_free",), o_max=(), agent_o_max=())]


#: the named grids: the settings of benchmarks/results/, the o_max sensitivity, the paper's grid
GRIDS: dict[str, list[Block]] = {
    # InvertedPendulum-v5, uniform delays o_max 10, every algorithm and stream, 3 seeds, 30k frames
    "sanity": _with_delay_free(Block(DELAYED, ("inverted_pendulum",), (10,), SEEDS3, 30_000)),
    # HalfCheetah-v5, o_max 5: lazy-BPQL, BPQL (constant), normal, lazy-augmented and delayed SAC; 3 seeds; 100k frames
    "halfcheetah_o5": _with_delay_free(
        Block(
            ("lazy_bpql", "bpql_constant", "sac_normal", "sac_lazy_augmented", "delayed_sac_ordered"),
            ("halfcheetah",),
            (5,),
            SEEDS3,
            100_000,
        )
    ),
    # InvertedPendulum-v5, o_max 5 and 20: lazy-BPQL, BPQL (constant), delayed-SAC; 3 seeds; 30k frames
    "pendulum_o5_o20": _with_delay_free(
        Block(("lazy_bpql", "bpql_constant", "delayed_sac_ordered"), ("inverted_pendulum",), (5, 20), SEEDS3, 30_000)
    ),
    # lazy-BPQL at o_max 10 told 1x (the sanity grid's runs), 1.5x and 2x the true bound; 3 seeds; 30k frames
    "sensitivity": [
        *_with_delay_free(Block(("lazy_bpql",), ("inverted_pendulum",), (10,), SEEDS3, 30_000)),
        Block(("lazy_bpql",), ("inverted_pendulum",), (10,), SEEDS3, 30_000, agent_o_max=(15, 20)),
    ],
    # Hopper, Walker2d and Ant (-v5, the paper's 27-dim Ant state), uniform o_max 5 (Hopper also 10): lazy-BPQL and
    # delayed-SAC, BPQL under the constant delay on Hopper o_max 5 (Prop. 5.1's pair); 3 seeds; evaluated every 10k
    # frames, 10 episodes. Run at 100k frames, then extended in place (`--frames 200000`): one folder for both
    "locomotion": [
        *_with_delay_free(
            Block(("lazy_bpql", "delayed_sac_ordered"), LOCOMOTION, (5,), SEEDS3, 100_000, _LOCO, folder="locomotion")
        ),
        Block(("bpql_constant",), ("hopper",), (5,), SEEDS3, 100_000, _LOCO, folder="locomotion"),
        Block(("lazy_bpql", "delayed_sac_ordered"), ("hopper",), (10,), SEEDS3, 100_000, _LOCO, folder="locomotion"),
    ],
    # HalfCheetah-v5 lazy-BPQL at 1M frames, the paper's protocol, one seed (on a GPU: add device=cuda)
    "halfcheetah_1m": [Block(("lazy_bpql",), ("halfcheetah",), (5,), (0,), 1_000_000, ("preset=paper",))],
    # the paper's Tables 1, 3, 5 and 8: 6 tasks x o_max 5, 10, 20 x 5 seeds at 1M frames
    "paper": [
        *_with_delay_free(Block(PAPER, TASKS, (5, 10, 20), SEEDS5, 1_000_000, ("preset=paper",))),
        Block(("delayed_sac_unordered",), ("inverted_pendulum",), (10, 20), SEEDS5, 1_000_000, ("preset=paper",)),
    ],
}


def pack_seeds(block: Block) -> list[Block]:
    """``block`` split into its :data:`PACKABLE` algorithms, their seeds packed (``Block.packed``), and the others."""
    packable = tuple(a for a in block.algos if a in PACKABLE)
    if not packable or len(block.seeds) < 2:
        return [block]
    rest = tuple(a for a in block.algos if a not in PACKABLE)
    return [replace(block, algos=packable, packed=True), *([replace(block, algos=rest)] if rest else [])]


def commands(
    grid: str,
    out: Path,
    launcher: str = "local",
    jobs: int = 2,
    extra=(),
    *,
    seeds=None,
    frames=None,
    pack: bool = False,
):
    """The sweep command (argv) of each block of ``grid``; ``seeds`` and ``frames`` replace the grid's; with
    ``pack``, the lazy-BPQL runs of each job train their seeds in one process (:func:`pack_seeds`)."""
    if grid not in GRIDS:
        raise ValueError(f"grid must be one of {sorted(GRIDS)}, got grid={grid!r}")
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher must be one of {sorted(LAUNCHERS)}, got launcher={launcher!r}")
    launch = LAUNCHERS[launcher] + ([f"hydra.launcher.n_jobs={jobs}"] if launcher == "joblib" else [])
    cmds = []
    for block in GRIDS[grid]:
        block = replace(block, seeds=tuple(seeds) if seeds else block.seeds, frames=frames or block.frames)
        for part in pack_seeds(block) if pack else [block]:
            cmds.append([sys.executable, str(TRAIN), "-m", *part.overrides_for(out), *launch, *extra])
    return cmds


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("grid", nargs="?", choices=sorted(GRIDS), help="the grid to run")
    p.add_argument("--list", action="store_true", help="list the grids, their blocks and run counts, and exit")
    p.add_argument("--launcher", default="local", choices=list(LAUNCHERS), help="Hydra launcher (docs/sweeps.md)")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time with --launcher joblib")
    p.add_argument(
        "--out", type=Path, default=ROOT / "runs" / "sweeps", help="the grids' runs: <out>/frames_<budget>/..."
    )
    p.add_argument("--seeds", nargs="+", type=int, help="replace the grid's seeds")
    p.add_argument("--frames", type=int, help="replace the grid's frame budgets (collector.total_frames)")
    p.add_argument("--dry-run", action="store_true", help="print the sweep commands, run nothing")
    p.add_argument(
        "--pack-seeds",
        action="store_true",
        help="train the seeds of each lazy_bpql/bpql_constant job in one process (seeds=[...]), same folders",
    )
    p.add_argument("--no-report", action="store_true", help="do not run benchmarks/report.py afterwards")
    p.add_argument("overrides", nargs="*", help="more Hydra overrides for every run, e.g. collector.num_workers=1")
    args = p.parse_intermixed_args(argv)
    if args.grid is None and not args.list:
        p.error("a grid is required (or --list)")
    return args


def describe() -> str:
    lines = []
    for name, blocks in GRIDS.items():
        lines.append(f"{name}: {sum(b.runs for b in blocks)} runs")
        for b in blocks:
            o = f"o_max {'/'.join(map(str, b.o_max))}" if b.o_max else "no delay"
            told = f" (told o_max {'/'.join(map(str, b.agent_o_max))})" if b.agent_o_max else ""
            lines.append(
                f"  {b.runs:4d} = {', '.join(b.algos)} x {', '.join(b.tasks)} x {o}{told} x seeds "
                f"{'/'.join(map(str, b.seeds))}, {b.frames} frames {' '.join(b.overrides)}".rstrip()
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.list:
        print(describe())
        return 0
    cmds = commands(
        args.grid,
        args.out,
        args.launcher,
        args.jobs,
        args.overrides,
        seeds=args.seeds,
        frames=args.frames,
        pack=args.pack_seeds,
    )
    failed = []
    for cmd in cmds:
        print(shlex.join(cmd), flush=True)
        if args.dry_run:
            continue
        start = time.perf_counter()
        rc = subprocess.run(cmd, cwd=ROOT).returncode
        print(f"  exit {rc} after {time.perf_counter() - start:.0f} s", flush=True)
        if rc:
            failed.append(cmd)
    if not args.dry_run and not args.no_report:
        report = [
            sys.executable,
            str(ROOT / "benchmarks" / "report.py"),
            "--runs",
            str(args.out),
            "--out",
            str(args.out / "report"),
        ]
        print(shlex.join(report), flush=True)
        subprocess.run(report, cwd=ROOT, check=True)
    if failed:
        print(
            f"{len(failed)} of {len(cmds)} sweeps had failed runs (their logs: <run folder>/train.log); "
            "relaunch the same command to retry them (finished runs are skipped)",
            file=sys.stderr,
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
