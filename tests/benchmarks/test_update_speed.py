"""``benchmarks/update_speed.py`` runs every variant on one batch and reports them against the
plain update (tiny networks, one timed rep: what is checked is the wiring, not the speed)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("update_speed_benchmark", ROOT / "benchmarks" / "update_speed.py")
update_speed = importlib.util.module_from_spec(spec)
spec.loader.exec_module(update_speed)


def test_every_variant_runs_and_the_thread_count_and_rng_are_restored():
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    eager = tuple(v for v in update_speed.VARIANTS if v != "bpql_compiled")  # (compiling is tested elsewhere)
    result = update_speed.run(reps=1, updates=2, batch=8, hidden=(8, 8), variants=eager)
    assert list(result["updates_per_s"]) == list(eager)
    assert all(v > 0 for v in result["updates_per_s"].values())
    assert result["ratio_vs_plain"]["plain"] == 1.0 and result["threads"] == 1
    assert torch.get_num_threads() == threads and torch.equal(torch.get_rng_state(), rng)


def test_the_timed_bpql_variants_are_the_paths_they_name():
    batch = update_speed.make_batch(8)
    obs, act = update_speed.OBS_DIM, update_speed.ACTION_DIM
    fns = update_speed._variants(batch, obs, obs + update_speed.O_MAX * act, act, (8, 8))

    def updater(fn):  # the BPQLUpdater a variant's closure steps
        return dict(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__)))["u"]

    paths = {name: updater(fn).uses_fused for name, fn in fns.items() if name.startswith("bpql")}
    compiled = {
        name: updater(fn)._fused is not None and updater(fn)._fused.compiled
        for name, fn in fns.items()
        if name.startswith("bpql")
    }
    assert paths == {
        "bpql": True,
        "bpql_autograd": False,
        "bpql_compiled": True,
        "bpql_unchecked": True,
        "bpql_autograd_unchecked": False,
    }
    assert {name for name, c in compiled.items() if c} == {"bpql_compiled"}
    checks = {name: updater(fn).on_nonfinite for name, fn in fns.items() if name.startswith("bpql")}
    assert {name for name, c in checks.items() if c == "ignore"} == set(update_speed.UNCHECKED.values())
    assert {name for name, c in checks.items() if c == "error"} == {"bpql", "bpql_autograd", "bpql_compiled"}


def test_the_unchecked_variants_let_a_nan_through_and_the_cost_is_reported():
    from lazy_torchrl.objectives import NonFiniteError

    batch = update_speed.make_batch(8)
    batch["next", "reward"][0] = float("nan")
    obs, act = update_speed.OBS_DIM, update_speed.ACTION_DIM
    fns = update_speed._variants(batch, obs, obs + update_speed.O_MAX * act, act, (8,))
    with pytest.raises(NonFiniteError):
        fns["bpql"]()
    fns["bpql_unchecked"]()  # goes through, as every update did before the check
    result = update_speed.run(reps=2, updates=1, batch=8, hidden=(8,), variants=("plain", "bpql", "bpql_unchecked"))
    assert set(result["nonfinite_check_cost"]) == {"bpql"} and result["nonfinite_check_cost"]["bpql"] < 1


@pytest.mark.parametrize("kwargs", [{"reps": 0}, {"variants": ("bpql",)}, {"variants": ("plain", "nope")}])
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        update_speed.run(**{"updates": 1, **kwargs})


def test_check_time_measures_the_nonfinite_check_against_an_update():
    c = update_speed.check_time(reps=1, calls=20)
    assert c["tensors"] == 3 + 13 and c["check_us"] > 0 and 0 < c["fraction"] < 1


def test_the_seeds_comparison_runs_and_restores_the_thread_count_and_rng():
    threads, rng = torch.get_num_threads(), torch.get_rng_state()
    result = update_speed.run_seeds(3, reps=2, updates=2, batch=8, hidden=(8, 8))
    assert set(result["updates_per_s"]) == {"singles", "stacked"}
    assert all(v > 0 for v in result["updates_per_s"].values())
    assert len(result["ratios"]) == 2 and result["ratio"] > 0
    assert result["config"]["seeds"] == 3 and result["threads"] == 1
    assert torch.get_num_threads() == threads and torch.equal(torch.get_rng_state(), rng)
    with pytest.raises(ValueError, match="seeds"):
        update_speed.run_seeds(0)


def test_the_floor_counts_the_updates_own_products_and_their_flops():
    batch = update_speed.make_batch(8)
    obs, act = update_speed.OBS_DIM, update_speed.ACTION_DIM
    aug = obs + update_speed.O_MAX * act
    fns = update_speed._variants(batch, obs, aug, act, (8, 8))
    plain_shapes = update_speed.matmul_shapes(fns["plain"])
    # the plain update: its two critics' and the actor's 3-layer MLPs forward and backward; every
    # layer's forward product takes the batch of 8 rows and a weight of that layer's shape
    forward = [(a, b) for op, (a, b) in plain_shapes if op == "aten::addmm"]
    assert {a[0] for a, _ in forward} == {8} and {b for _, b in forward} >= {(obs + act, 8), (aug, 8), (8, 8)}
    floor = update_speed.matmul_floor(fns["plain"], reps=1, calls=1)
    assert floor["products"] == len(plain_shapes) and sum(floor["shapes"].values()) == len(plain_shapes)
    flop = sum(2 * a[0] * a[1] * b[1] for _, (a, b) in plain_shapes)
    assert floor["gflop"] == pytest.approx(flop / 1e9) and floor["floor_ms"] > 0
    result = update_speed.run(reps=1, updates=2, batch=8, hidden=(8, 8), variants=("plain", "bpql"))
    assert set(result["vs_floor"]) == {"plain", "bpql"} and result["floor"]["products"] > 0
