"""``benchmarks/learning.py``: the named grids are sweeps of ``recipes/train.py`` whose runs are the
ones each grid names, each in a folder of its own; the launchers are Hydra overrides; a grid runs end to
end (tiny) and its report reads the runs."""

from __future__ import annotations

import csv
import importlib.util
import itertools
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import recipe_utils  # registers the config schema the recipe configs list first
from tests.sweep.test_run_folders import TINY

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("learning_benchmark", ROOT / "benchmarks" / "learning.py")
learning = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = learning  # its dataclass looks its module up there
spec.loader.exec_module(learning)

GYM_IDS = {
    "inverted_pendulum": "InvertedPendulum-v5",
    "halfcheetah": "HalfCheetah-v5",
    "hopper": "Hopper-v5",
    "walker2d": "Walker2d-v5",
    "ant": "Ant-v5",
    "humanoid": "Humanoid-v5",
}


def _runs(block) -> list[tuple]:
    """(algo, task, o_max, agent_o_max, seed) of every run of a block."""
    return list(
        itertools.product(block.algos, block.tasks, block.o_max or (None,), block.agent_o_max or (None,), block.seeds)
    )


def _job_overrides(block, out: Path, run: tuple) -> list[str]:
    """One job's overrides, as Hydra's sweeper makes them from the block's multirun overrides."""
    algo, task, o_max, agent, seed = run
    picked = {"algo": algo, "env": task, "delay.o_max": o_max, "delay.agent_o_max": agent, "seed": seed}
    overrides = []
    for o in block.overrides_for(out):
        key = o.split("=", 1)[0]
        overrides.append(o if key not in picked else f"{key}={picked[key]}")
    return [o for o in overrides if not o.startswith("hydra.")]


def _compose(overrides):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def test_the_sanity_grid_is_every_algorithm_on_inverted_pendulum_at_o_max_10_three_seeds_30k_frames():
    algos = {p.stem for p in (ROOT / "recipes" / "config" / "algo").glob("*.yaml")}
    runs = [r for b in learning.GRIDS["sanity"] for r in _runs(b)]
    assert {r[0] for r in runs} == algos and len(runs) == 3 * len(algos) == 33
    assert {(r[1], r[4]) for r in runs} == {("inverted_pendulum", s) for s in (0, 1, 2)}
    assert {r[2] for r in runs if r[0] != "sac_delay_free"} == {10} and {
        b.frames for b in learning.GRIDS["sanity"]
    } == {30_000}


@pytest.mark.parametrize("grid", sorted(learning.GRIDS))
def test_every_run_of_a_grid_is_the_run_it_names_in_a_folder_of_its_own(grid, tmp_path):
    folders = set()
    blocks = learning.GRIDS[grid]
    for block in blocks:
        combos = {r[:4] for r in _runs(block)}
        if grid == "paper":  # 580 runs: one of each algorithm is enough to check its keys
            combos = {next(c for c in sorted(combos, key=str) if c[0] == a) for a in block.algos}
        for algo, task, o_max, agent in sorted(combos, key=str):
            cfg = _compose(_job_overrides(block, tmp_path, (algo, task, o_max, agent, block.seeds[-1])))
            assert cfg.env.name == GYM_IDS[task] and cfg.collector.total_frames == block.frames
            assert cfg.seed == block.seeds[-1] and cfg.resume == "auto" and cfg.progress is False
            if algo == "sac_delay_free":
                assert cfg.variant == "delay_free"
            else:
                assert cfg.delay.o_max == o_max and cfg.delay.agent_o_max == agent
                assert cfg.delay.kind == ("constant" if algo == "bpql_constant" else "uniform")
            subdir = OmegaConf.select(cfg, "hydra.sweep.subdir")
            assert subdir.endswith(f"/s{block.seeds[-1]}")
            for seed in block.seeds:
                folder = (block.folder or block.frames, subdir.rsplit("/s", 1)[0] + f"/s{seed}")
                assert folder not in folders, f"two runs of {grid} in {folder}"
                folders.add(folder)
    if grid != "paper":
        assert len(folders) == sum(b.runs for b in blocks)


def test_the_locomotion_grid_is_the_papers_next_three_tasks_and_extends_in_place(tmp_path):
    runs = [(b, r) for b in learning.GRIDS["locomotion"] for r in _runs(b)]
    cells = {(r[0], r[1], r[2]) for _, r in runs}
    tasks = ("hopper", "walker2d", "ant")
    want = {(a, t, 5) for a in ("lazy_bpql", "delayed_sac_ordered") for t in tasks}
    want |= {("sac_delay_free", t, None) for t in tasks} | {("bpql_constant", "hopper", 5)}
    want |= {(a, "hopper", 10) for a in ("lazy_bpql", "delayed_sac_ordered")}
    assert cells == want and len(runs) == 3 * len(want) == 36
    assert {r[4] for _, r in runs} == {0, 1, 2} and {b.frames for b, _ in runs} == {100_000}
    assert all({"eval.every=10000", "eval.episodes=10"} <= set(b.overrides) for b, _ in runs)
    cfg = _compose(_job_overrides(learning.GRIDS["locomotion"][0], tmp_path, ("lazy_bpql", "ant", 5, None, 0)))
    assert cfg.env.name == "Ant-v5" and cfg.env.kwargs.include_cfrc_ext_in_observation is False  # 27-dim state
    # a larger budget later: the same sweep folder, so that each finished run continues in its own folder
    for budget in (None, 200_000):
        for cmd in learning.commands("locomotion", tmp_path, frames=budget):
            assert f"hydra.sweep.dir={tmp_path / 'locomotion'}" in cmd
            assert f"collector.total_frames={budget or 100_000}" in cmd


def test_the_sensitivity_grid_tells_lazy_bpql_1x_1_5x_and_2x_the_true_bound():
    told = {(r[2], r[3] or r[2]) for b in learning.GRIDS["sensitivity"] for r in _runs(b) if r[0] == "lazy_bpql"}
    assert told == {(10, 10), (10, 15), (10, 20)}


def test_the_launchers_are_hydra_overrides(tmp_path):
    def tail(launcher, **kw):
        (cmd,) = learning.commands("halfcheetah_1m", tmp_path, launcher, extra=["device=cuda"], **kw)
        return cmd[cmd.index(f"hydra.sweep.dir={tmp_path / 'frames_1000000'}") + 1 :]

    assert tail("local") == ["resume=auto", "progress=false", "device=cuda"]
    assert tail("joblib", jobs=3) == [
        "resume=auto",
        "progress=false",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=3",
        "device=cuda",
    ]
    assert tail("ray")[2] == "hydra/launcher=ray_tasks" and tail("slurm")[2] == "hydra/launcher=submitit_slurm"
    (cmd,) = learning.commands("halfcheetah_1m", tmp_path, seeds=[4, 5], frames=5000)
    assert (
        cmd[1:3] == [str(ROOT / "recipes" / "train.py"), "-m"]
        and "seed=4,5" in cmd
        and "collector.total_frames=5000" in cmd
    )
    with pytest.raises(ValueError, match="grid must be one of"):
        learning.commands("tiny", tmp_path)
    with pytest.raises(ValueError, match="launcher must be one of"):
        learning.commands("sanity", tmp_path, "dask")


def test_a_dry_run_prints_the_sweeps_and_runs_nothing(tmp_path, capsys):
    assert learning.main(["sanity", "--dry-run", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 2 and all(" -m algo=" in line for line in printed)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_a_tiny_grid_runs_its_sweeps_and_reports_them(tmp_path):
    # the sweep tests' tiny runs; the grid sets the budget (--frames) and o_max
    tiny = [o for o in TINY if not o.startswith(("collector.total_frames=", "delay.o_max=", "progress="))]
    assert learning.main(["sensitivity", "--seeds", "0", "--frames", "300", "--out", str(tmp_path), *tiny]) == 0
    with open(tmp_path / "report" / "runs.csv") as f:
        runs = {(r["algorithm"], r["agent_o_max"]): r for r in csv.DictReader(f)}
    assert set(runs) == {("lazy_bpql", "10"), ("lazy_bpql", "15"), ("lazy_bpql", "20"), ("sac_delay_free", "")}
    assert all(r["finished"] == "True" and r["budget"] == "300" for r in runs.values())
    assert (
        tmp_path / "frames_300" / "lazy_bpql" / "InvertedPendulum-v5" / "uniform10_agent15" / "s0" / "summary.json"
    ).exists()
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| InvertedPendulum-v5 | lazy_bpql | 10 | 20 (2x) | 1 |" in report


def test_pack_seeds_trains_the_lazy_bpql_seeds_of_each_job_in_one_process(tmp_path):
    """``--pack-seeds``: the lazy-BPQL algorithms of a block become jobs of ``seeds=[...]`` (``seed`` the first, the
    job's own folder that seed's), the others still sweep the seed; the runs go into the same folders, the packed ones
    in the synchronous mode (the swept ones in the recipes' default, overlap)."""
    plain = learning.commands("sanity", tmp_path)
    packed = learning.commands("sanity", tmp_path, pack=True)
    assert len(packed) == len(plain) + 1
    lazy, rest, delay_free = packed
    assert "algo=lazy_bpql,bpql_constant" in lazy and "seeds=[0,1,2]" in lazy and "seed=0" in lazy
    assert "algo=lazy_bpql" not in " ".join(rest) and "bpql_constant" not in " ".join(rest) and "seed=0,1,2" in rest
    assert delay_free == plain[1]
    (block,) = (b for b in learning.pack_seeds(learning.GRIDS["sanity"][0]) if b.packed)
    for algo in block.algos:
        cfg = _compose(_job_overrides(block, tmp_path, (algo, "inverted_pendulum", 10, None, 0)))
        assert list(cfg.seeds) == [0, 1, 2] and cfg.seed == 0 and cfg.algorithm == "lazy_bpql"
        assert recipe_utils.trainer_config(cfg).mode == "sync"  # several seeds in one process: the synchronous mode
    swept = _compose(
        _job_overrides(learning.GRIDS["sanity"][0], tmp_path, ("lazy_bpql", "inverted_pendulum", 10, None, 0))
    )
    assert recipe_utils.trainer_config(swept).mode == "overlap"  # the seed swept: the recipes' default
    one_seed = learning.Block(("lazy_bpql",), ("inverted_pendulum",), (10,), (0,), 1000)
    assert learning.pack_seeds(one_seed) == [one_seed]
    assert learning.main(["sanity", "--dry-run", "--pack-seeds", "--out", str(tmp_path)]) == 0
