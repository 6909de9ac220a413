"""``recipes/evaluate.py`` on tiny finished runs: prints and writes the returns, reproducibly; clear
errors; ``video=true`` records the first episode where MuJoCo renders headless (the real branch,
skipped where it cannot), and says why and still evaluates where it cannot (simulated)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import recipe_utils  # noqa: F401  (registers the config schema the recipe configs list first)
from lazy_torchrl.trainers import playback
from tests import _launcher
from tests.recipes.test_recipes import shared_run

ROOT = Path(__file__).resolve().parents[2]

#: every test here runs recipes (subprocesses). The finished runs it evaluates are ``test_recipes``' tiny runs
#: (:func:`~tests.recipes.test_recipes.shared_run`), read in that recipe's xdist group, where it is trained;
#: evaluate.py is started as a command where a test is about the command (its exit code, messages, Hydra's
#: outputs), else run in this process (``evaluate_in_process``)
pytestmark = pytest.mark.slow


def _group(name: str):
    """The xdist group of ``test_recipes``' run ``name``: its worker has trained it."""
    return pytest.mark.xdist_group(f"recipe_{name}")


#: the tests of lazy-BPQL's run (``run``), and of the delayed-SAC run trained here (``trained``)
LAZY = _group("lazy_bpql")

#: a run of a few seconds: one collection worker, tiny networks, one evaluation at the end (the runs that
#: ``test_recipes`` does not train: delayed-SAC on the unordered stream; benchmarks/test_model_cost.py's)
TINY = [
    "collector.total_frames=600",
    "collector.frames_per_batch=100",
    "collector.num_workers=1",
    "collector.init_random_frames=200",
    "optim.batch_size=32",
    "optim.update_after=100",
    "network.hidden=[16]",
    "eval.every=600",
    "eval.episodes=1",
    "eval.max_steps=40",
    "checkpoint.every=0",
    "delay.o_max=3",
    "threads=1",  # one learner thread (conftest's one-thread rule), not threads: auto's 2
    "progress=false",
]

#: name -> (script, overrides)
RUNS = {
    "lazy_bpql": ("lazy_bpql.py", []),
    "sac_normal": ("sac.py", ["variant=normal"]),
    "sac_delay_free": ("sac.py", ["variant=delay_free"]),
    "delayed_sac": ("delayed_sac.py", ["retiming=unordered"]),
    "dcac": ("dcac.py", []),
    "lazy_bpql_action_delay": ("lazy_bpql.py", ["action_delay.kind=uniform", "action_delay.a_max=2"]),
}


def train(name: str, run_dir: Path, *extra: str) -> Path:
    """Train the tiny run ``name`` of :data:`RUNS` into ``run_dir``; ``extra``: more overrides (the last of a key wins)."""
    script, overrides = RUNS[name]
    command = [sys.executable, str(ROOT / "recipes" / script), *TINY, *overrides, *extra, f"hydra.run.dir={run_dir}"]
    out = _launcher.run(command, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return run_dir


def evaluate(*args: str, cwd: Path = ROOT, check: bool = True) -> subprocess.CompletedProcess:
    command = [sys.executable, str(ROOT / "recipes" / "evaluate.py"), *args]
    out = _launcher.run(command, cwd=cwd, timeout=300)
    if check:
        assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A finished tiny lazy-BPQL run (``test_recipes``')."""
    return shared_run("lazy_bpql", tmp_path_factory)[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``trained(name)``: the folder of a finished tiny run, trained once for the tests that only evaluate it
    (``evaluate.py`` writes ``evaluate.json`` there, or at its ``out=``): ``test_recipes``' run of that
    recipe, or for ``delayed_sac`` the :data:`RUNS` one (unordered stream)."""
    runs = {}

    def get(name: str) -> Path:
        if name not in runs:
            if name == "delayed_sac":
                runs[name] = train(name, tmp_path_factory.mktemp(name) / "run")
            else:
                runs[name] = shared_run(name, tmp_path_factory)[0]
        return runs[name]

    return get


@pytest.fixture(scope="module")
def plain(run) -> dict:
    """evaluate.py's result on it, without a video: 3 episodes, seed 0."""
    out = evaluate(f"run={run}", "episodes=3")
    return {"stdout": out.stdout, **json.loads((run / "evaluate.json").read_text())}


@LAZY
def test_prints_and_writes_the_returns(run, plain):
    assert plain["episodes"] == len(plain["returns"]) == len(plain["lengths"]) == 3
    assert plain["algorithm"] == "lazy_bpql" and plain["env"] == "InvertedPendulum-v5"
    assert plain["delay"]["kind"] == "uniform" and plain["delay"]["o_max"] == 3
    assert plain["frames"] == 600 and plain["max_steps"] == 50  # the run's eval.max_steps
    returns = torch.tensor(plain["returns"], dtype=torch.float64)
    assert plain["return_mean"] == pytest.approx(float(returns.mean()))
    assert plain["return_std"] == pytest.approx(float(returns.std(unbiased=False)))
    assert plain["video"] is None and plain["video_note"] is None
    for i, (ret, steps) in enumerate(zip(plain["returns"], plain["lengths"])):
        assert f"episode {i}: return {ret:.1f} ({steps} steps)" in plain["stdout"]
    assert f"return {plain['return_mean']:.1f} ± {plain['return_std']:.1f} over 3 episodes" in plain["stdout"]
    assert (run / ".hydra" / "overrides.yaml").read_text().count("collector.total_frames=600") == 1  # the run's, kept


@LAZY
def test_same_seed_same_returns_and_out_path(run, plain, tmp_path):
    out = tmp_path / "sub" / "again.json"
    evaluate(f"run={run}", "episodes=3", f"out={out}", cwd=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]  # nothing of Hydra's (outputs/, .hydra/, a log)
    again = json.loads(out.read_text())
    assert again["returns"] == plain["returns"] and again["lengths"] == plain["lengths"]
    evaluate(f"run={run / 'policy.pt'}", "episodes=2", "max_steps=5", f"out={out}")
    short = json.loads(out.read_text())
    assert short["max_steps"] == 5 and all(n <= 5 for n in short["lengths"]) and short["episodes"] == 2


def test_missing_or_wrong_run_is_a_clear_error(tmp_path):
    out = evaluate(check=False)
    assert out.returncode != 0 and "run=<run folder> is required" in out.stderr
    assert "Traceback" not in out.stderr
    out = evaluate(f"run={tmp_path}", check=False)
    assert out.returncode != 0 and f"{tmp_path / 'policy.pt'} not found" in out.stderr
    (tmp_path / "policy.pt").write_bytes(b"not a zip")
    out = evaluate(f"run={tmp_path}", check=False)
    assert out.returncode != 0 and "does not load" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=LAZY if name == "delayed_sac" else _group(name))
        for name in ["sac_normal", "sac_delay_free", "delayed_sac", "dcac", "lazy_bpql_action_delay"]
    ],
)
def test_every_recipe_evaluates(name, trained, capsys):
    run_dir = trained(name)
    printed = evaluate_in_process(capsys, f"run={run_dir}", "episodes=2")
    result = json.loads((run_dir / "evaluate.json").read_text())
    assert result["episodes"] == 2 and "return " in printed
    assert (result["delay"] is None) == (name == "sac_delay_free")
    assert result["action_delay"] == (
        {"kind": "uniform", "a_max": 2, "a_min": 0, "probs": None, "p": 0.5, "sequence": None, "transition": None}
        if name == "lazy_bpql_action_delay"
        else None
    )


@LAZY
def test_true_state_of_a_delayed_sac_run(trained, run, tmp_path, capsys):
    """``true_state=true`` plays the episodes with delayed-SAC's actor on the undelayed state and says so
    (which actions it takes: tests/trainers/test_playback.py); another recipe's run is refused with a
    one-line message."""
    run_dir = trained("delayed_sac")
    modelled = evaluate_in_process(capsys, f"run={run_dir}", "episodes=2", f"out={tmp_path / 'modelled.json'}")
    oracle = evaluate_in_process(
        capsys, f"run={run_dir}", "episodes=2", "true_state=true", f"out={tmp_path / 'oracle.json'}"
    )
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("modelled.json", "oracle.json"))
    assert (a["true_state"], b["true_state"]) == (False, True)
    assert "(its SAC actor on the true state, no forward model)" in oracle and "true state" not in modelled
    assert b["episodes"] == a["episodes"] == 2 and b["delay"] == a["delay"]
    out = evaluate(f"run={run_dir}", "true_state=no", check=False)
    assert out.returncode != 0 and "true_state must be true or false, got true_state='no'" in out.stderr
    out = evaluate(f"run={run}", "true_state=true", check=False)  # lazy-BPQL's
    assert out.returncode != 0 and "true_state=true needs a delayed-SAC run, got 'lazy_bpql'" in out.stderr
    assert "Traceback" not in out.stderr


# -- video ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def can_render() -> str:
    backend, why = playback.find_render_backend()
    if backend is None:
        pytest.skip(f"the real video branch needs MuJoCo's headless rendering: {why}")
    return backend


@LAZY
def test_video_records_the_first_episode(run, plain, can_render, tmp_path):
    out = tmp_path / "video.json"
    res = evaluate(f"run={run}", "episodes=3", "video=true", "video_format=pt", "video_size=[64,48]", f"out={out}")
    result = json.loads(out.read_text())
    assert result["returns"] == plain["returns"] and result["lengths"] == plain["lengths"]  # a video changes nothing
    video_path = tmp_path / "logs" / "evaluate" / "videos" / "episode_0.pt"
    assert result["video"] == str(video_path) and str(video_path) in res.stdout
    video = torch.load(video_path)
    assert video.dtype == torch.uint8 and video.shape == (1, plain["lengths"][0] + 1, 3, 48, 64)
    assert video.float().std() > 0, "the frames are blank"


@LAZY
def test_video_mp4_or_why_not(run, plain, can_render, tmp_path):
    out = tmp_path / "video.json"
    res = evaluate(f"run={run}", "episodes=1", "video=true", "video_size=[64,48]", f"out={out}")
    result = json.loads(out.read_text())
    assert result["returns"] == plain["returns"][:1]
    missing = playback.mp4_encoder_missing()
    if missing is None:
        assert result["video"].endswith("episode_0.mp4") and Path(result["video"]).stat().st_size > 0
    else:  # this machine: no torchcodec: the frames are kept as a .pt tensor, and the message says why
        assert "torchcodec" in result["video_note"] and "pip install" in result["video_note"]
        assert result["video_note"] in res.stdout and result["video"].endswith("episode_0.pt")


def _script():
    spec = importlib.util.spec_from_file_location("evaluate_recipe", ROOT / "recipes" / "evaluate.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def _config(*overrides: str):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base="1.3"):
        return compose("evaluate", overrides=list(overrides))


def _evaluate_in_process(*overrides: str) -> None:
    """``recipes/evaluate.py``'s ``main`` in this process (so that a test can monkeypatch, and no interpreter
    starts), on its composed config."""
    _script().main.__wrapped__(_config(*overrides))  # the function under @hydra.main


def evaluate_in_process(capsys, *overrides: str) -> str:
    """What ``recipes/evaluate.py``'s ``main`` prints, run in this process (:func:`_evaluate_in_process`): the
    tests of its results; those of the command line itself (exit codes, messages, Hydra's outputs) start it."""
    capsys.readouterr()
    _evaluate_in_process(*overrides)
    return capsys.readouterr().out


def test_video_choices(monkeypatch):
    """Simulated: a backend without the mp4 encoder falls back to .pt frames; a bad video_format is an error."""
    script = _script()
    monkeypatch.setattr(playback, "find_render_backend", lambda **kw: ("egl", ""))
    monkeypatch.setattr(playback, "mp4_encoder_missing", lambda: "no torchcodec (simulated)")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    video_format, note = script._video_setup(_config("video=true"))
    assert video_format == "pt" and "no torchcodec (simulated)" in note and "video_format=pt" in note
    assert script.os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setattr(playback, "mp4_encoder_missing", lambda: None)
    assert script._video_setup(_config("video=true")) == ("mp4", None)
    assert script._video_setup(_config("video=true", "video_format=memmap")) == ("memmap", None)
    with pytest.raises(SystemExit, match="video_format must be mp4, pt or memmap"):
        script._video_setup(_config("video=true", "video_format=gif"))


@LAZY
def test_video_where_mujoco_cannot_render(run, plain, tmp_path, monkeypatch, capsys, one_thread):
    """Simulated: no headless backend. One line says why; the episodes are played all the same."""
    why = "MuJoCo cannot render headless here (simulated): install EGL or OSMesa"
    monkeypatch.setattr(playback, "find_render_backend", lambda **kw: (None, why))
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    out = tmp_path / "novideo.json"
    _evaluate_in_process(f"run={run}", "episodes=3", "video=true", f"out={out}")
    printed = capsys.readouterr().out
    assert f"video: not recorded: {why}\n" in printed
    result = json.loads(out.read_text())
    assert result["video"] is None and result["video_note"] == f"video: not recorded: {why}"
    assert result["returns"] == plain["returns"] and result["lengths"] == plain["lengths"]
    assert not (tmp_path / "logs").exists()
