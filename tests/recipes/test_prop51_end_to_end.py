"""Proposition 5.1 end to end: a lazy-BPQL run under random delays bounded by ``o_max`` is
bit-identical to the run under the constant delay ``o_max``.

For the lazy agent the re-timed stream is the same, element for element, under every delay
sequence bounded by ``o_max`` (``tests/transforms/test_lazy.py``). The recipes' envs draw their
delays from private generators (``RandomDelay(generator="fork")``) so that the actions' random
stream does not depend on the delay model either; a whole training run is then the same: the
tiny ``recipes/lazy_bpql.py`` run under ``delay.kind=uniform`` and ``delay.kind=constant``
(same ``o_max``, same seed) gives the same summary (frames, stored frames, updates, replay-buffer
checksum, evaluation returns), the same logged losses and evaluations, and the same
checkpointed replay buffer, entry for entry, in the synchronous collection mode
(``collector.mode=sync``) with one collection worker (the training env in the learner's process) and
with two (``ParallelEnv`` workers). To show the comparison can fail, a uniform run with a smaller bound or another seed gives a different summary. The same holds with action
delays: ``LazyActuation`` applies every action ``a_max`` steps after it was sent whatever its delay
(``tests/transforms/test_lazy_actuation.py``), so a run under uniform observation and action delays
is bit-identical to the run under constant ones.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from lazy_torchrl import RandomDelay
from lazy_torchrl.envs import make_env, make_parallel_env
from tests import _launcher
from tests.recipes.test_recipes import ROOT, TINY

#: the runs are shared by the tests (``tiny_run``): one xdist worker runs them all
pytestmark = pytest.mark.xdist_group("prop51")

#: TINY (three evaluations and three checkpoints in 600 frames) without the keys every run here
#: sets itself; a small replay capacity (above the 600 frames) keeps the checkpointed buffer small
_SET_HERE = ("collector.num_workers=", "delay.o_max=", "collector.total_frames=")
BASE = [o for o in TINY if not o.startswith(_SET_HERE)] + [
    "collector.total_frames=600",
    "optim.buffer_size=2000",
    "collector.mode=sync",  # the arrangements named above: the env in this process, or in ParallelEnv workers
]
#: logged series that measure wall-clock speed, not the run
_TIMINGS = {"updates_per_s.csv", "frames_per_s.csv"}


def _run(run_dir: Path, kind: str, o_max: int, seed: int, workers: int, action_kind: str = "none") -> dict:
    overrides = [
        f"delay.kind={kind}",
        f"delay.o_max={o_max}",
        f"seed={seed}",
        f"collector.num_workers={workers}",
        f"action_delay.kind={action_kind}",
        "action_delay.a_max=2",
    ]
    cmd = [sys.executable, str(ROOT / "recipes" / "lazy_bpql.py"), *BASE, *overrides, f"hydra.run.dir={run_dir}"]
    out = _launcher.run(cmd, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    config = summary.pop("config")
    assert (config["delay"]["kind"], config["delay"]["o_max"], config["seed"]) == (kind, o_max, seed)
    assert config["collector"]["num_workers"] == workers
    summary.pop("wall_time_s")
    # everything else the run wrote about itself: evaluations, logged losses, the replay buffer
    files = {"eval.csv": (run_dir / "eval.csv").read_bytes()}
    (logs,) = (run_dir / "logs").iterdir()  # the CSV logger's folder, named after the run (its delay too)
    actions = "" if action_kind == "none" else f"_act{action_kind}2"
    assert logs.name == f"lazy_bpql_InvertedPendulum-v5_{kind}{o_max}{actions}_s{seed}"
    for path in sorted(logs.rglob("*.csv")):
        if path.name not in _TIMINGS:
            files[str(path.relative_to(logs))] = path.read_bytes()
    assert any("loss_actor" in f for f in files) and any("loss_qvalue" in f for f in files), sorted(files)
    # the replay buffer of the final checkpoint (at 600 frames): its stored frames, which are all
    # that a checkpoint holds
    saved = torch.load(run_dir / "checkpoint" / "buffer.pt", weights_only=True)
    stored = saved["len"]
    buffer = TensorDict(saved["rows"], batch_size=[stored])
    assert stored > 0 and buffer.shape == (stored,)
    return {"summary": summary, "files": files, "buffer": buffer}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """``tiny_run(kind, o_max, seed, workers, action_kind)``: the tiny lazy-BPQL run's outputs (each run once)."""
    cache = {}

    def get(kind: str, o_max: int = 3, seed: int = 0, workers: int = 1, action_kind: str = "none") -> dict:
        key = (kind, o_max, seed, workers, action_kind)
        if key not in cache:
            cache[key] = _run(
                tmp_path_factory.mktemp(f"{kind}_o{o_max}_s{seed}_w{workers}_{action_kind}") / "run", *key
            )
        return cache[key]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_uniform_run_is_bit_identical_to_constant_run(tiny_run, workers):
    _assert_bit_identical(tiny_run("uniform", workers=workers), tiny_run("constant", workers=workers))


@pytest.mark.slow
def test_uniform_observation_and_action_delays_run_is_bit_identical_to_constant_ones(tiny_run):
    uniform = tiny_run("uniform", action_kind="uniform")
    _assert_bit_identical(uniform, tiny_run("constant", action_kind="constant"))
    assert uniform["summary"] != tiny_run("uniform")["summary"]  # the action delays did change the run


def _assert_bit_identical(uniform: dict, constant: dict) -> None:
    s = uniform["summary"]
    assert s["frames"] == 600 and 0 < s["stored_frames"] < 600 and s["updates"] > 0  # a real run
    assert uniform["summary"] == constant["summary"]  # exact: the checksum and returns are floats
    assert uniform["files"].keys() == constant["files"].keys()
    for name in uniform["files"]:
        assert uniform["files"][name] == constant["files"][name], name
    bu, bc = uniform["buffer"], constant["buffer"]
    assert bu.shape == bc.shape and set(bu.keys(True, True)) == set(bc.keys(True, True))
    for key in bu.keys(True, True):
        assert torch.equal(bu[key], bc[key]), key


@pytest.mark.slow
@pytest.mark.parametrize("other", [dict(o_max=2), dict(seed=1)], ids=["uniform_smaller_bound", "uniform_other_seed"])
def test_the_comparison_can_fail(tiny_run, other):
    """A uniform run that is not the constant run's equal (a smaller bound, another seed) differs."""
    constant = tiny_run("constant")["summary"]
    uniform = tiny_run("uniform", **other)["summary"]
    assert uniform != constant
    differ = [
        k for k in ("stored_frames", "updates", "buffer_checksum", "final_eval_return") if uniform[k] != constant[k]
    ]
    assert "buffer_checksum" in differ, differ


def _delay_transforms(env):
    return [t for t in env.transform if isinstance(t, RandomDelay)]


@pytest.mark.parametrize("factory", ["make_env", "make_parallel_env"])
def test_recipe_envs_keep_the_actions_stream_free_of_delays(factory):
    """The recipes' env factories draw delays from private generators: random actions (from the
    global RNG) are the same under uniform and constant delays while the delays differ; drawing
    delays from the global RNG (``delay_generator=None``) changes the actions."""

    def run(kind, **kw):
        if factory == "make_env":
            env = make_env("InvertedPendulum-v5", delay={"kind": kind, "o_max": 3}, retiming="ordered", **kw)
        else:  # one worker: the training env in this process, as with collector.num_workers=1
            env = make_parallel_env(
                1, "InvertedPendulum-v5", delay={"kind": kind, "o_max": 3}, retiming="ordered", **kw
            )
        (rd,) = _delay_transforms(env)
        assert rd.generator == kw.get("delay_generator", "fork")
        torch.manual_seed(0)
        env.set_seed(0)
        td = env.rollout(200, break_when_any_done=False)  # random actions, several episodes
        assert td["next", "done"].sum() >= 2, "the rollout should cross full resets"
        return td["action"], td["next", "ordered", "age"][td["next", "ordered", "valid"]]

    (a_u, age_u), (a_c, age_c) = run("uniform"), run("constant")
    assert torch.equal(a_u, a_c)
    assert set(age_c.tolist()) == {3} and len(set(age_u.tolist())) > 1  # the delays did differ
    a_global, _ = run("uniform", delay_generator=None)
    assert not torch.equal(a_global, a_c)
