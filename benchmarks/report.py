"""Report of learning runs: every evaluation, delay-free normalised scores, IQM with stratified
bootstrap intervals, tables beside the paper's numbers, learning curves and the paper's comparisons.

Reads every run folder below ``--runs`` (any folder with a ``.hydra/config.yaml``: the sweeps of
``recipes/train.py`` and ``benchmarks/learning.py``, a recipe's own run folders, the older
``<alg>_<env>_o<o_max>_s<seed>`` folders); a run's identity (algorithm, task, delay kind, ``o_max``,
the bound the agent is told, seed, frame budget) comes from its saved config, never from its folder's
name. A run is *finished* when its ``summary.json`` is there; its result is its final evaluation
(the deterministic policy's mean return). Unfinished runs are listed, kept in the CSV and curves,
and left out of every table. Writes into ``--out``:

* ``evaluations.csv``: one row per evaluation of every run (tidy: algorithm, task, env version,
  delay kind, o_max, agent o_max, seed, budget, frames, return mean and std, finished, run: the run
  folder below its ``--runs`` root, led by the root's own name, so a committed report names no
  machine's paths);
* ``runs.csv``: one row per run with its final return and delay-free normalised score
  ``(R − R_random) / (R_delay_free − R_random)`` (App. B.1): ``R_random`` our own, from a uniform
  random policy on the delay-free task (delays do not change a random policy's return), computed
  once and cached in ``random_returns.json``; ``R_delay_free`` the mean final return of our
  delay-free SAC runs of the same task at the same frame budget (none: no score);
* ``aggregates.csv`` and ``report.md``: per task and ``o_max``, each algorithm's mean ± std over
  seeds (std with ddof=0) beside the paper's (1M frames, 5 seeds, ``-v2``/``-v3``); over the tasks,
  the interquartile mean of the scores (rliable's ``aggregate_iqm``) with its 95% stratified
  bootstrap interval (runs resampled within each task) and the mean ± std over seeds; the paper's
  comparisons where their runs exist: random vs constant delay (Prop. 5.1, Table 3), ordered vs
  unordered (Table 8), ``o_max`` 5/10/20 (Table 2) and the lazy agent told a larger ``o_max``;
* ``curves_<budget>_<task>_o<o_max>.png`` (mean ± std over seeds, like Figure 3) and
  ``profile_<budget>_o<o_max>.png`` (performance profiles: the fraction of runs scoring above τ,
  with 95% stratified bootstrap bands).

rliable's bootstrap and profiles (``rliable.library``) need ``arch``, whose 7.x releases do not
import with pandas ≥ 3; the interval and the profiles are computed here the way rliable defines them
(percentile intervals of a bootstrap that resamples runs with replacement within each task).

    python benchmarks/report.py --runs runs/sweeps --out runs/sweeps/report
    python benchmarks/report.py --runs runs/sweeps /work/runs/g1 --out report --reps 50000
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PAPER = HERE / "paper_results.csv"  # the paper's result tables as data

#: our algorithm -> the paper's row label (benchmarks/paper_results.csv)
PAPER_ROWS = {
    "lazy_bpql": "Lazy-BPQL",
    "bpql_constant": "BPQL (constant-delay)",
    "sac_delay_free": "Delay-free SAC",
    "sac_normal": "Normal SAC",
    "sac_lazy_augmented": "Lazy-augmented-SAC",
    "delayed_sac_ordered": "Delayed-SAC",
    "delayed_sac_unordered": "Unordered agent (delayed-SAC)",
    "dcac_newest": "DC/AC",
}
DELAY_FREE = "sac_delay_free"
CSV_FIELDS = ("algorithm", "task", "env_version", "delay_kind", "o_max", "agent_o_max", "seed", "budget")


# -- the runs -------------------------------------------------------------------------------------
@dataclass
class Run:
    """One run folder: what it is (from its saved config) and its evaluations."""

    folder: Path
    algorithm: str  # recipes/config/algo's name: bpql_constant for lazy_bpql under a constant delay
    env_id: str  # the Gymnasium id, e.g. HalfCheetah-v5
    env_kwargs: dict
    delay_kind: str | None  # None: delay-free
    o_max: int | None
    agent_o_max: int | None  # the bound the agent is told (None when delay-free)
    seed: int
    budget: int  # collector.total_frames
    evals: list = field(default_factory=list)  # (frames, mean, std)
    summary: dict | None = None
    name: str = ""  # what the CSVs and report.md call it: the folder below its --runs root (default: the folder)

    def __post_init__(self):
        self.name = self.name or str(self.folder)

    @property
    def task(self) -> str:
        return self.env_id.rsplit("-v", 1)[0]

    @property
    def env_key(self) -> tuple:
        """The task as the run built it: its Gymnasium id and keyword arguments."""
        return self.env_id, json.dumps(self.env_kwargs, sort_keys=True)

    @property
    def env_version(self) -> str:
        return "v" + self.env_id.rsplit("-v", 1)[1] if "-v" in self.env_id else ""

    @property
    def finished(self) -> bool:
        return self.summary is not None and self.summary.get("frames") == self.budget

    @property
    def final(self) -> float:
        return float(self.summary["final_eval_return"])

    @property
    def told(self) -> bool:
        """The agent is told a larger bound than the delay's (an o_max sensitivity run)."""
        return self.agent_o_max is not None and self.agent_o_max != self.o_max

    def key(self) -> tuple:
        """What makes two runs the same run."""
        return self.algorithm, self.env_key, self.delay_kind, self.o_max, self.agent_o_max, self.seed, self.budget

    @property
    def provenance(self) -> str:
        """What the run was computed on (``summary.json``'s ``"provenance"``: CPU, device, package
        versions; one part a segment of the run), or ``""`` where the summary does not record it."""
        from lazy_torchrl.trainers.provenance import provenance_text

        segments = (self.summary or {}).get("provenance") or []
        return " | ".join(
            (f"from {s['from_frames']} frames: " if s.get("from_frames") else "") + provenance_text(s) for s in segments
        )

    def row(self) -> dict:
        return dict(
            algorithm=self.algorithm,
            task=self.task,
            env_version=self.env_version,
            delay_kind=self.delay_kind or "none",
            o_max=self.o_max,
            agent_o_max=self.agent_o_max,
            seed=self.seed,
            budget=self.budget,
        )


def _config(folder: Path) -> dict:
    """The run's saved config (``.hydra/config.yaml``), resolved; its one ``hydra:`` interpolation
    (``logger.dir``, the run folder) is replaced by the folder itself."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cfg = OmegaConf.load(folder / ".hydra" / "config.yaml")
    if "logger" in cfg and "dir" in cfg.logger:
        cfg.logger.dir = str(folder)
    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as e:  # an interpolation this reader cannot resolve
        raise ValueError(f"run folder {folder}: its .hydra/config.yaml does not resolve: {e}") from None


def read_run(folder) -> Run:
    """The :class:`Run` of a run folder (``.hydra/config.yaml``, ``eval.csv``, ``summary.json``)."""
    folder = Path(folder)
    c = _config(folder)
    try:
        algorithm, env, seed, budget = c["algorithm"], c["env"], int(c["seed"]), int(c["collector"]["total_frames"])
    except KeyError as e:
        raise ValueError(f"run folder {folder}: its config has no {e.args[0]!r}: not a lazy_torchrl run") from None
    delay = None if algorithm == DELAY_FREE else c["delay"]
    if delay is not None and delay.get("agent_o_max") == "auto":
        raise ValueError(
            f"run folder {folder}: an estimated bound (delay.agent_o_max=auto); benchmarks/unknown_bound.py reports such runs"
        )
    if delay is not None and algorithm == "lazy_bpql" and delay["kind"] == "constant":
        algorithm = "bpql_constant"  # BPQL under a constant delay: the lazy agent waits exactly the delay
    run = Run(
        folder=folder,
        algorithm=algorithm,
        env_id=env["name"],
        env_kwargs=dict(env.get("kwargs") or {}),
        delay_kind=None if delay is None else delay["kind"],
        o_max=None if delay is None else int(delay["o_max"]),
        agent_o_max=None if delay is None else int(delay.get("agent_o_max") or delay["o_max"]),
        seed=seed,
        budget=budget,
    )
    if (folder / "eval.csv").exists():
        with open(folder / "eval.csv") as f:
            run.evals = [
                (int(r["frames"]), float(r["eval_return_mean"]), float(r["eval_return_std"])) for r in csv.DictReader(f)
            ]
    if (folder / "summary.json").exists():
        run.summary = json.loads((folder / "summary.json").read_text())
    return run


def find_runs(roots) -> list[Run]:
    """Every run folder below ``roots``; the same run in two folders is an error."""
    runs, seen = [], {}
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            raise ValueError(f"--runs: {root} is not a folder")
        for config in sorted(root.rglob("config.yaml")):
            if config.parent.name != ".hydra":
                continue
            run = read_run(config.parent.parent)
            # a path that still means something in a committed report: <root's name>/<folder below the root>
            run.name = str(Path(root.resolve().name) / run.folder.relative_to(root))
            if run.key() in seen:
                raise ValueError(
                    f"the same run is in two folders, {seen[run.key()]} and {run.folder}: pass only one of "
                    "them in --runs"
                )
            seen[run.key()] = run.folder
            runs.append(run)
    return runs


# -- R_random: a uniform random policy on the delay-free task, cached ----------------------------
def random_return(env_id: str, env_kwargs: dict, episodes: int, seed: int, max_steps: int) -> tuple[float, float]:
    """Mean and std of the return of uniform random actions (no delay) over ``episodes`` episodes."""
    import torch

    from lazy_torchrl.envs import make_env
    from lazy_torchrl.trainers import evaluate

    torch.manual_seed(seed)
    env = make_env(env_id, env_kwargs, None, None)
    env.set_seed(seed)

    def policy(td):
        return td.set("action", env.action_spec.rand())

    try:
        return evaluate(env, policy, episodes, max_steps)
    finally:
        env.close()


def random_returns(runs, out: Path, *, episodes: int, seed: int, max_steps: int, compute=random_return) -> dict:
    """``{Run.env_key: (mean, std)}`` for every task of ``runs``, from ``out/random_returns.json``
    where it holds them for the same episodes, seed and step limit, else computed and written there."""
    path = out / "random_returns.json"
    cache = json.loads(path.read_text()) if path.exists() else {}
    result, changed = {}, False
    for run in runs:
        name = " ".join(run.env_key)
        wanted = {"episodes": episodes, "seed": seed, "max_steps": max_steps}
        entry = cache.get(name)
        if entry is None or {k: entry.get(k) for k in wanted} != wanted:
            mean, std = compute(run.env_id, run.env_kwargs, episodes, seed, max_steps)
            cache[name] = entry = {"env": run.env_id, "kwargs": run.env_kwargs, **wanted, "mean": mean, "std": std}
            changed = True
        result[run.env_key] = (float(entry["mean"]), float(entry["std"]))
    if changed:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(cache, indent=2, sort_keys=True))
    return result


# -- statistics ------------------------------------------------------------------------------------
def mean_std(values) -> tuple[float, float]:
    """Mean and population std (ddof=0) of ``values``."""
    values = [float(v) for v in values]
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def normalised(r: float, r_random: float, r_free: float | None) -> float:
    """``(r − r_random) / (r_free − r_random)``; NaN without a delay-free return or when it equals ``r_random``."""
    if r_free is None or r_free == r_random:
        return math.nan
    return (r - r_random) / (r_free - r_random)


def iqm(scores: np.ndarray) -> float:
    """rliable's interquartile mean: the mean of the middle 50% of every score (runs x tasks pooled)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=np.float64)))


def stratified_bootstrap(scores: np.ndarray, statistic, *, reps: int, seed: int = 0, size: float = 0.95):
    """The percentile interval of ``statistic`` under a bootstrap that resamples the runs (rows) of
    ``scores`` ``[runs, tasks]`` with replacement within each task (column), as rliable's
    ``StratifiedBootstrap`` does; ``statistic`` maps a ``[runs, tasks]`` array to a 1-D array."""
    scores = np.asarray(scores, dtype=np.float64)
    rng = np.random.default_rng(seed)
    n, m = scores.shape
    columns = np.arange(m)[None, :]
    draws = np.stack([statistic(scores[rng.integers(0, n, size=(n, m)), columns]) for _ in range(reps)])
    alpha = (1 - size) / 2
    return np.quantile(draws, alpha, axis=0), np.quantile(draws, 1 - alpha, axis=0)


def profile(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The performance profile (rliable's score distribution): the fraction of runs with score > τ."""
    return (np.asarray(scores, dtype=np.float64).reshape(-1, 1) > taus[None, :]).mean(axis=0)


def score_matrix(by_task: dict) -> tuple[np.ndarray, str]:
    """``[seeds, tasks]`` scores from ``{task: {seed: score}}``: the seeds every task has (a stratified
    bootstrap needs as many runs in each task); a note names the runs left out, if any."""
    common = sorted(set.intersection(*(set(s) for s in by_task.values())))
    left = sum(len(s) - len(common) for s in by_task.values())
    note = f"{left} run(s) left out: seeds common to every task only ({common})" if left else ""
    return np.array([[by_task[t][s] for t in sorted(by_task)] for s in common], dtype=np.float64), note


# -- the paper's numbers ---------------------------------------------------------------------------
def paper_rows() -> dict:
    """``(task, o_max or "x", label) -> (mean, std)`` from the paper's return tables (first table listing it)."""
    rows = {}
    with open(PAPER) as f:
        for r in csv.DictReader(f):
            if not r["mean_return"]:  # a score table's row (Tables 2, 4, 7)
                continue
            task = r["environment"].rsplit("-v", 1)[0]
            rows.setdefault((task, r["o_max"], r["algorithm"]), (float(r["mean_return"]), float(r["std_return"])))
    return rows


def paper_listed_scores() -> dict:
    """``(task, o_max, label) -> score`` as the paper's score tables print them (Tables 2, 4 and 7,
    first table listing it): its own rounding of its own returns, which a score recomputed from
    Table 1 (``paper_score``) can miss by 0.01 or more."""
    scores = {}
    with open(PAPER) as f:
        for r in csv.DictReader(f):
            if r.get("score"):
                task = r["environment"].rsplit("-v", 1)[0]
                scores.setdefault((task, r["o_max"], r["algorithm"]), float(r["score"]))
    return scores


def paper_listed_score(task: str, o_max, algorithm: str) -> float:
    """The paper's printed score of ``algorithm`` on ``task`` at ``o_max``; NaN where no score table
    lists it (normal SAC, the unordered agent, delay-free SAC)."""
    label = PAPER_ROWS.get(algorithm)
    return paper_listed_scores().get((task, str(o_max), label), math.nan) if label else math.nan


def paper_env(task: str) -> str:
    with open(PAPER) as f:
        for r in csv.DictReader(f):
            if r["environment"].rsplit("-v", 1)[0] == task:
                return r["environment"]
    return "–"


def paper_result(paper: dict, task: str, o_max, algorithm: str):
    label = PAPER_ROWS.get(algorithm)
    if label is None:
        return None
    found = paper.get((task, "x" if algorithm == DELAY_FREE else str(o_max), label))
    if found is None and algorithm == "delayed_sac_ordered":  # Table 8's name for it
        found = paper.get((task, str(o_max), "Ordered agent (delayed-SAC)"))
    return found


def paper_score(paper: dict, task: str, o_max, algorithm: str) -> float:
    p = paper_result(paper, task, o_max, algorithm)
    r_random, r_free = paper.get((task, "x", "Random policy")), paper.get((task, "x", "Delay-free SAC"))
    if p is None or r_random is None or r_free is None:
        return math.nan
    return normalised(p[0], r_random[0], r_free[0])


# -- the report --------------------------------------------------------------------------------------
def _fmt(value: float, digits: int = 1) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _pm(values, digits: int = 1) -> str:
    values = [v for v in values if not math.isnan(v)]
    if not values:
        return "–"
    m, s = mean_std(values)
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def _versions() -> str:
    from lazy_torchrl.trainers.provenance import provenance, provenance_text

    return provenance_text(provenance())


def provenance_lines(runs: list) -> list[str]:
    """One markdown bullet per provenance of the finished ``runs`` (``Run.provenance``), with its run
    count: a seeded run is bit-identical only on the same machine and software
    (``lazy_torchrl.trainers.provenance``)."""
    counts = Counter(r.provenance for r in runs if r.finished)
    return [
        f"- {record or 'not recorded (summaries written before the runs kept it)'}: {n} run{'s' * (n != 1)}"
        for record, n in sorted(counts.items())
    ]


@dataclass
class Results:
    """The finished runs with their scores, grouped for the tables."""

    runs: list  # every Run
    r_random: dict  # Run.env_key -> (mean, std)
    scores: dict = field(default_factory=dict)  # run folder -> score
    r_free: dict = field(default_factory=dict)  # (budget, Run.env_key) -> mean final return of delay-free SAC

    def __post_init__(self):
        free = {}
        for run in self.finished():
            if run.algorithm == DELAY_FREE:
                free.setdefault((run.budget, run.env_key), []).append(run.final)
        self.r_free = {k: statistics.fmean(v) for k, v in free.items()}
        for run in self.finished():
            self.scores[run.folder] = normalised(
                run.final, self.r_random[run.env_key][0], self.r_free.get((run.budget, run.env_key))
            )

    def finished(self) -> list:
        return [r for r in self.runs if r.finished]

    def group(self, budget, env_key=None, o_max=None, algorithm=None, *, told=False) -> list:
        """Finished runs of one budget (and task, o_max, algorithm); delay-free runs match every o_max;
        ``told``: the runs whose agent is told a larger o_max (else those told the true bound)."""
        out = []
        for r in self.finished():
            if r.budget != budget or (env_key is not None and r.env_key != env_key):
                continue
            if algorithm is not None and r.algorithm != algorithm:
                continue
            if r.algorithm == DELAY_FREE and told:
                continue
            if r.algorithm != DELAY_FREE and ((o_max is not None and r.o_max != o_max) or r.told != told):
                continue
            out.append(r)
        return out


def aggregate(results: Results, budget: int, o_max: int, algorithm: str, *, reps: int, seed: int = 0) -> dict | None:
    """IQM [95% CI] and mean ± std over seeds of an algorithm's scores over the tasks of ``budget`` (at ``o_max``)."""
    by_task = {}
    for run in results.group(budget, o_max=o_max, algorithm=algorithm):
        score = results.scores[run.folder]
        if not math.isnan(score):
            by_task.setdefault(run.env_key, {})[run.seed] = score
    if not by_task:
        return None
    scores, note = score_matrix(by_task)
    if scores.size == 0:
        return None
    lo, hi = stratified_bootstrap(scores, lambda x: np.array([iqm(x)]), reps=reps, seed=seed)
    per_seed = scores.mean(axis=1)  # each seed's mean over the tasks
    mean, std = mean_std(per_seed)
    return dict(
        budget=budget,
        o_max=o_max,
        algorithm=algorithm,
        tasks=len(by_task),
        seeds=scores.shape[0],
        iqm=iqm(scores),
        iqm_low=float(lo[0]),
        iqm_high=float(hi[0]),
        mean=mean,
        std=std,
        note=note,
        scores=scores,
    )


def plot_mean_std(ax, curves: list, label: str) -> bool:
    """Draw on ``ax`` the mean ± std over seeds of ``curves`` (one ``[(frames, return), ...]`` per seed)
    at the frames every seed has reached, labelled ``label (n seeds)``; False (nothing drawn) if none."""
    frames = sorted(set.intersection(*({e[0] for e in c} for c in curves)))
    if not frames:
        return False
    values = np.array([[{e[0]: e[1] for e in c}[f] for f in frames] for c in curves])
    m, s = values.mean(axis=0), values.std(axis=0)
    ax.plot(frames, m, marker="o", markersize=3, label=f"{label} ({len(curves)} seed{'s' * (len(curves) > 1)})")
    ax.fill_between(frames, m - s, m + s, alpha=0.2)
    return True


def _curves(results: Results, budget: int, env_key: tuple, o_max: int, path: Path) -> bool:
    """Each algorithm's mean ± std (over seeds) evaluation return against frames, at the frames every
    seed has reached; every run (finished or not) counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_alg = {}
    for r in results.runs:
        if (
            r.budget == budget
            and r.env_key == env_key
            and (r.algorithm == DELAY_FREE or (r.o_max == o_max and not r.told))
            and r.evals
        ):
            by_alg.setdefault(r.algorithm, []).append(r.evals)
    if not by_alg:
        return False
    fig, ax = plt.subplots(figsize=(7, 4))
    for alg, curves in sorted(by_alg.items()):
        plot_mean_std(ax, curves, alg)
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return (mean ± std over seeds)")
    ax.set_title(f"{env_key[0]}, o_max={o_max}, {budget} frames")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _profiles(aggregates: list, path: Path, title: str, *, reps: int, seed: int) -> None:
    """Performance profiles of the aggregates' scores with 95% stratified bootstrap bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    top = max(1.2, max(float(a["scores"].max()) for a in aggregates) + 0.05)
    taus = np.linspace(min(0.0, min(float(a["scores"].min()) for a in aggregates)), top, 81)
    fig, ax = plt.subplots(figsize=(7, 4))
    for a in aggregates:
        lo, hi = stratified_bootstrap(a["scores"], lambda x: profile(x, taus), reps=min(reps, 2000), seed=seed)
        ax.plot(taus, profile(a["scores"], taus), label=f"{a['algorithm']} ({a['seeds']} x {a['tasks']})")
        ax.fill_between(taus, lo, hi, alpha=0.15)
    ax.set_xlabel("delay-free normalised score τ")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _label(env_key: tuple) -> str:
    """The task's name in the tables: its Gymnasium id, with its keyword arguments when it has some."""
    env_id, kwargs = env_key
    return env_id if kwargs == "{}" else f"{env_id} {kwargs}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + " --- |" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]


def report(
    runs: list, r_random: dict, out: Path, *, reps: int = 10_000, seed: int = 0, random_episodes: int = 0
) -> list[str]:
    """Write the CSVs, plots and ``report.md`` of ``runs`` into ``out``; return the markdown lines."""
    out.mkdir(parents=True, exist_ok=True)
    results = Results(runs, r_random)
    paper = paper_rows()

    with open(out / "evaluations.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[*CSV_FIELDS, "frames", "return_mean", "return_std", "finished", "run"])
        w.writeheader()
        for r in runs:
            for frames, m, s in r.evals:
                w.writerow(
                    {
                        **r.row(),
                        "frames": frames,
                        "return_mean": m,
                        "return_std": s,
                        "finished": r.finished,
                        "run": r.name,
                    }
                )
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(
            f, fieldnames=[*CSV_FIELDS, "finished", "frames", "final_return", "score", "run", "provenance"]
        )
        w.writeheader()
        for r in runs:
            w.writerow(
                {
                    **r.row(),
                    "finished": r.finished,
                    "frames": r.evals[-1][0] if r.evals else 0,
                    "final_return": r.final if r.finished else "",
                    "score": results.scores.get(r.folder, ""),
                    "run": r.name,
                    "provenance": r.provenance,
                }
            )

    finished = results.finished()
    lines = [
        "# Learning report",
        "",
        f"{len(runs)} runs read, {len(finished)} finished (their final evaluation is their result); "
        f"this report's environment: {_versions()}. Our tasks are Gymnasium's MuJoCo `-v5` tasks "
        "(`recipes/config/env`); the paper's numbers are its `-v2`/`-v3` tasks under mujoco-py, at 1M frames, "
        "mean ± std over 5 seeds. Ours: mean ± std over seeds (ddof=0) at the budget named. Scores: "
        "(R − R_random) / (R_delay_free − R_random), with our R_random (uniform random actions, delay-free: delays do "
        f"not change a random policy's return; {random_episodes} episodes) and our delay-free SAC at the same budget.",
        "",
    ]
    computed_on = provenance_lines(runs)
    if computed_on:
        lines += [
            "What the finished runs were computed on (their `summary.json`; `runs.csv` names each run's):",
            "",
            *computed_on,
            "",
        ]
    unfinished = [r for r in runs if not r.finished]
    if unfinished:
        lines += [
            "Unfinished (left out of the tables): "
            + ", ".join(f"`{r.name}` ({r.evals[-1][0] if r.evals else 0} of {r.budget} frames)" for r in unfinished),
            "",
        ]
    aggregate_rows = []
    for budget in sorted({r.budget for r in finished}):
        lines += [f"## {budget:,} frames per run", ""]
        o_values = sorted({r.o_max for r in results.group(budget) if r.o_max is not None})
        for env_key in sorted({r.env_key for r in results.group(budget)}):
            task = env_key[0].rsplit("-v", 1)[0]
            rr, free = r_random[env_key][0], results.r_free.get((budget, env_key))
            p_random = paper.get((task, "x", "Random policy"))
            for o_max in o_values:
                group = results.group(budget, env_key, o_max)
                if not [r for r in group if r.algorithm != DELAY_FREE]:
                    continue
                lines += [
                    f"### {_label(env_key)}, o_max = {o_max}",
                    "",
                    f"R_random: ours {rr:.1f}, paper's {paper_env(task)} {_fmt(p_random[0] if p_random else None)}; "
                    f"R_delay_free: ours {_fmt(free)} ({budget:,} frames), paper's "
                    f"{_fmt((paper.get((task, 'x', 'Delay-free SAC')) or (None,))[0])} (1M frames).",
                    "",
                ]
                rows = []
                for alg in sorted({r.algorithm for r in group}, key=lambda a: (a == DELAY_FREE, a)):
                    mine = [r for r in group if r.algorithm == alg]
                    p = paper_result(paper, task, o_max, alg)
                    delay = "none" if alg == DELAY_FREE else "/".join(sorted({r.delay_kind for r in mine}))
                    rows.append(
                        [
                            alg,
                            PAPER_ROWS.get(alg, "–"),
                            delay,
                            str(len(mine)),
                            _pm([r.final for r in mine]),
                            f"{p[0]:.1f} ± {p[1]:.0f}" if p else "–",
                            _pm([results.scores[r.folder] for r in mine], 2),
                            _fmt(paper_score(paper, task, o_max, alg), 2),
                            _fmt(paper_listed_score(task, o_max, alg), 2),
                        ]
                    )
                lines += _table(
                    [
                        "algorithm",
                        "paper's row",
                        "delay",
                        "seeds",
                        f"ours: return ({budget:,} frames)",
                        "paper: return (1M, 5 seeds)",
                        "ours: score",
                        "paper: score from its Table 1",
                        "paper: score (Tables 2, 4)",
                    ],
                    rows,
                )
                name = f"curves_{budget}_{task}_o{o_max}.png"
                if _curves(results, budget, env_key, o_max, out / name):
                    lines += [f"![{env_key[0]}, o_max {o_max}]({name})", ""]
        # aggregates over the tasks, per o_max
        for o_max in o_values:
            aggs = [
                a
                for a in (
                    aggregate(results, budget, o_max, alg, reps=reps, seed=seed)
                    for alg in sorted({r.algorithm for r in results.group(budget, o_max=o_max)})
                )
                if a is not None
            ]
            if not aggs:
                continue
            aggregate_rows += aggs
            lines += [
                f"### Over the tasks, o_max = {o_max}: scores",
                "",
                f"IQM: rliable's interquartile mean of every run's score, with its 95% stratified bootstrap interval "
                f"({reps} resamples of the runs within each task); mean ± std: over seeds of each seed's mean over the tasks.",
                "",
            ]
            lines += _table(
                ["algorithm", "tasks", "seeds", "IQM [95% CI]", "mean ± std", "note"],
                [
                    [
                        a["algorithm"],
                        str(a["tasks"]),
                        str(a["seeds"]),
                        f"{a['iqm']:.2f} [{a['iqm_low']:.2f}, {a['iqm_high']:.2f}]",
                        f"{a['mean']:.2f} ± {a['std']:.2f}",
                        a["note"] or "",
                    ]
                    for a in aggs
                ],
            )
            name = f"profile_{budget}_o{o_max}.png"
            _profiles(aggs, out / name, f"performance profiles, o_max={o_max}, {budget} frames", reps=reps, seed=seed)
            lines += [f"![performance profiles, o_max {o_max}]({name})", ""]
        lines += _comparisons(results, paper, budget)
    with open(out / "aggregates.csv", "w", newline="") as f:
        fields = ["budget", "o_max", "algorithm", "tasks", "seeds", "iqm", "iqm_low", "iqm_high", "mean", "std", "note"]
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows({k: a[k] for k in fields} for a in aggregate_rows)
    (out / "report.md").write_text("\n".join(lines))
    return lines


def _pair_table(results: Results, paper: dict, budget: int, title: str, a: str, b: str) -> list[str]:
    """Two algorithms side by side on every task and o_max where both have finished runs."""
    rows = []
    for env_key in sorted({r.env_key for r in results.group(budget)}):
        task = env_key[0].rsplit("-v", 1)[0]
        for o_max in sorted({r.o_max for r in results.group(budget, env_key) if r.o_max is not None}):
            ra, rb = results.group(budget, env_key, o_max, a), results.group(budget, env_key, o_max, b)
            if not (ra and rb):
                continue
            pa, pb = paper_result(paper, task, o_max, a), paper_result(paper, task, o_max, b)
            diff = statistics.fmean(r.final for r in ra) - statistics.fmean(r.final for r in rb)
            rows.append(
                [
                    _label(env_key),
                    str(o_max),
                    f"{_pm([r.final for r in ra])} ({len(ra)})",
                    f"{_pm([r.final for r in rb])} ({len(rb)})",
                    f"{diff:+.1f}",
                    _pm([results.scores[r.folder] for r in ra], 2),
                    _pm([results.scores[r.folder] for r in rb], 2),
                    f"{pa[0]:.1f} / {pb[0]:.1f}" if pa and pb else "–",
                ]
            )
    if not rows:
        return []
    return [
        f"### {title}",
        "",
        *_table(
            [
                "task",
                "o_max",
                f"{a}: return (seeds)",
                f"{b}: return (seeds)",
                "difference",
                f"{a}: score",
                f"{b}: score",
                "paper (1M): returns",
            ],
            rows,
        ),
    ]


def _comparisons(results: Results, paper: dict, budget: int) -> list[str]:
    lines = _pair_table(
        results, paper, budget, "Random vs constant delay (Prop. 5.1, Table 3)", "lazy_bpql", "bpql_constant"
    )
    lines += _pair_table(
        results, paper, budget, "Ordered vs unordered agent (Table 8)", "delayed_sac_ordered", "delayed_sac_unordered"
    )
    # o_max 5/10/20 (Table 2): an algorithm's score on a task at each o_max it ran
    rows = []
    for env_key in sorted({r.env_key for r in results.group(budget)}):
        task = env_key[0].rsplit("-v", 1)[0]
        for alg in sorted({r.algorithm for r in results.group(budget, env_key)} - {DELAY_FREE}):
            o_values = sorted({r.o_max for r in results.group(budget, env_key, algorithm=alg)})
            if len(o_values) > 1:
                rows.append(
                    [
                        _label(env_key),
                        alg,
                        ", ".join(
                            f"{o}: {_pm([results.scores[r.folder] for r in results.group(budget, env_key, o, alg)], 2)} "
                            f"(paper {_fmt(paper_listed_score(task, o, alg), 2)})"
                            for o in o_values
                        ),
                    ]
                )
    if rows:
        lines += ["### Scores by o_max (Table 2)", "", *_table(["task", "algorithm", "o_max: score (paper's)"], rows)]
    # the agent told a larger o_max than the true bound, beside the same agent told the true bound
    rows = []
    for env_key in sorted({r.env_key for r in results.group(budget, told=True)}):
        for o_max in sorted({r.o_max for r in results.group(budget, env_key, told=True)}):
            for alg in sorted({r.algorithm for r in results.group(budget, env_key, o_max, told=True)}):
                runs = results.group(budget, env_key, o_max, alg) + results.group(
                    budget, env_key, o_max, alg, told=True
                )
                for told in sorted({r.agent_o_max for r in runs}):
                    mine = [r for r in runs if r.agent_o_max == told]
                    rows.append(
                        [
                            _label(env_key),
                            alg,
                            str(o_max),
                            f"{told} ({told / o_max:g}x)",
                            str(len(mine)),
                            _pm([r.final for r in mine]),
                            _pm([results.scores[r.folder] for r in mine], 2),
                        ]
                    )
    if rows:
        lines += [
            "### The agent told a larger o_max than the true bound",
            "",
            *_table(["task", "algorithm", "true o_max", "told o_max", "seeds", "return", "score"], rows),
        ]
    return lines


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--runs", nargs="+", type=Path, required=True, help="folders holding run folders (searched recursively)"
    )
    p.add_argument("--out", type=Path, required=True, help="where the report goes (and random_returns.json, the cache)")
    p.add_argument("--random-episodes", type=int, default=20, help="episodes of the random policy for R_random")
    p.add_argument("--random-max-steps", type=int, default=1000, help="step limit of a random-policy episode")
    p.add_argument(
        "--reps", type=int, default=10_000, help="bootstrap resamples of the IQM intervals (profiles: at most 2000)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random policy and of the bootstrap")
    return p.parse_args(argv)


def main(argv=None) -> list[str]:
    args = parse_args(argv)
    runs = find_runs(args.runs)
    if not runs:
        raise SystemExit(f"report.py: no run folder (.hydra/config.yaml) below {[str(r) for r in args.runs]}")
    r_random = random_returns(
        runs, args.out, episodes=args.random_episodes, seed=args.seed, max_steps=args.random_max_steps
    )
    lines = report(runs, r_random, args.out, reps=args.reps, seed=args.seed, random_episodes=args.random_episodes)
    print("\n".join(lines))
    print(f"-> {args.out / 'report.md'}")
    return lines


if __name__ == "__main__":
    main()
