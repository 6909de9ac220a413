"""Loggers (``logger.backend=csv|tensorboard|wandb|mlflow|none``): the run's name, where each
backend writes, the config logged as hyperparameters, the W&B project reaching W&B, and a clear
error naming the extra when an optional backend's package is missing."""

from __future__ import annotations

import importlib.util
import json
import sys
import typing
from pathlib import Path

import pytest

import lazy_torchrl.trainers.loggers as logging_mod
import recipe_utils  # noqa: F401  (registers the config schema the recipe configs list first)
from lazy_torchrl.trainers import LOGGER_BACKENDS, close_logger, hparams, log_hparams, make_logger, run_name
from tests import _launcher

ROOT = Path(__file__).resolve().parents[2]

CONFIG = {
    "delay": {"kind": "uniform", "o_max": 5, "probs": None},
    "network": {"hidden": [256, 256]},
    "loss": {"fixed_alpha": False, "alpha_init": 0.2},
    "seed": 0,
}
NAME = "lazy_bpql_InvertedPendulum-v5_uniform5_s0"


# -- the run's name ---------------------------------------------------------------------------
def test_run_name_has_algorithm_task_delay_and_seed():
    assert run_name("lazy_bpql", "InvertedPendulum-v5", {"kind": "uniform", "o_max": 5}, 0) == NAME
    assert run_name("lazy_bpql", "HalfCheetah-v5", {"kind": "constant", "o_max": 10}, 4) == (
        "lazy_bpql_HalfCheetah-v5_constant10_s4"
    )
    assert run_name("sac_delay_free", "Hopper-v5", None, 1) == "sac_delay_free_Hopper-v5_nodelay_s1"


@pytest.mark.parametrize("algorithm", ["", None])
def test_run_name_rejects_a_missing_algorithm(algorithm):
    with pytest.raises(ValueError, match="algorithm"):
        run_name(algorithm, "Hopper-v5", None, 0)


@pytest.mark.parametrize(
    "recipe, overrides, expected",
    [
        ("lazy_bpql", [], NAME),
        (
            "lazy_bpql",
            ["preset=constant_delay", "delay.o_max=3", "seed=2"],
            "lazy_bpql_InvertedPendulum-v5_constant3_s2",
        ),
        ("sac", ["variant=normal", "env=hopper"], "sac_normal_Hopper-v5_uniform5_s0"),
        ("delayed_sac", ["retiming=unordered"], "delayed_sac_unordered_InvertedPendulum-v5_uniform5_s0"),
        ("dcac", [], "dcac_newest_InvertedPendulum-v5_uniform5_s0"),
    ],
)
def test_recipe_configs_name_their_runs(recipe, overrides, expected):
    """Every recipe config has an ``algorithm``; ``logger.exp_name`` is null (named by ``run_name``)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose(config_name=recipe, overrides=overrides)
    assert cfg.logger.exp_name is None
    assert cfg.logger.backend == "csv" and cfg.logger.project == "lazy_torchrl"
    delay = OmegaConf.to_container(cfg.delay, resolve=True)
    assert run_name(cfg.algorithm, cfg.env.name, delay, cfg.seed) == expected


# -- backends ---------------------------------------------------------------------------------
def test_backends():
    assert LOGGER_BACKENDS == ("csv", "tensorboard", "wandb", "mlflow", "none")


@pytest.mark.parametrize("backend", ["CSV", "tb", "", "trackio"])
def test_unknown_backend_is_a_value_error(tmp_path, backend):
    with pytest.raises(ValueError, match=r"logger.backend"):
        make_logger(backend, tmp_path, NAME)


@pytest.mark.parametrize("exp_name", ["", None])
def test_missing_exp_name_is_a_value_error(tmp_path, exp_name):
    with pytest.raises(ValueError, match=r"logger.exp_name"):
        make_logger("csv", tmp_path, exp_name)


def test_none_backend_logs_nothing(tmp_path):
    logger = make_logger("none", tmp_path, NAME)
    assert logger is None
    log_hparams(logger, CONFIG)  # no-ops
    close_logger(logger)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("backend, extra", [("tensorboard", "tensorboard"), ("wandb", "wandb"), ("mlflow", "mlflow")])
def test_missing_optional_package_names_its_extra(tmp_path, monkeypatch, backend, extra):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == backend else real(name, *a))
    with pytest.raises(ImportError, match=rf"lazy_torchrl\[{extra}\]"):
        make_logger(backend, tmp_path, NAME)
    assert not (tmp_path / "logs").exists()


def test_optional_backends_have_their_extras():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for backend, (module, extra) in logging_mod._OPTIONAL.items():
        assert any(req.startswith(module) for req in extras[extra]), (backend, extras[extra])
    assert any(req.startswith("tensorboard") for req in extras["test"])  # tested in CI


# -- hyperparameters --------------------------------------------------------------------------
def test_hparams_are_flat_scalars():
    flat = hparams(CONFIG)
    assert flat == {
        "delay.kind": "uniform",
        "delay.o_max": 5,
        "delay.probs": "null",
        "network.hidden": "[256, 256]",
        "loss.fixed_alpha": False,
        "loss.alpha_init": 0.2,
        "seed": 0,
    }
    assert all(isinstance(v, (bool, int, float, str)) for v in flat.values())


def test_csv_logger_writes_scalars_and_the_config_under_the_run_name(tmp_path):
    logger = make_logger("csv", tmp_path, NAME, project="ignored")
    logger.log_scalar("eval/return_mean", 12.5, step=1000)
    log_hparams(logger, CONFIG)
    close_logger(logger)
    folder = tmp_path / "logs" / NAME
    assert (folder / "scalars" / "eval" / "return_mean.csv").read_text() == "1000,12.5\n"
    lines = (folder / "texts" / "hparams0.txt").read_text().splitlines()
    assert "delay.kind: uniform" in lines and "network.hidden: [256, 256]" in lines and "seed: 0" in lines
    assert len(lines) == len(hparams(CONFIG))


def test_tensorboard_logger_writes_scalars_and_hparams(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    logger = make_logger("tensorboard", tmp_path, NAME)
    logger.log_scalar("loss_actor", -1.5, step=7)
    log_hparams(logger, CONFIG)
    close_logger(logger)
    folder = tmp_path / "logs" / NAME
    events = EventAccumulator(str(folder))
    events.Reload()
    (scalar,) = events.Scalars("loss_actor")
    assert (scalar.step, scalar.value) == (7, -1.5)
    # add_hparams writes its session into a sub-folder of the run's
    (sub,) = [p for p in folder.iterdir() if p.is_dir()]
    hp = EventAccumulator(str(sub))
    hp.Reload()
    content = hp.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    session = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    assert session.hparams["delay.kind"].string_value == "uniform"
    assert session.hparams["delay.o_max"].number_value == 5
    assert session.hparams["network.hidden"].string_value == "[256, 256]"


# -- W&B ----------------------------------------------------------------------------------------
class _FakeWandbLogger:
    """Records what ``make_logger`` hands TorchRL's ``WandbLogger``."""

    calls: typing.ClassVar[list[dict]] = []

    def __init__(self, **kwargs):
        type(self).calls.append(kwargs)


def test_wandb_project_reaches_the_constructor(tmp_path, monkeypatch):
    """Runs without wandb installed: the project, the run name and a stable run id reach W&B."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "wandb" else real(name, *a))
    monkeypatch.setattr(logging_mod, "WandbLogger", _FakeWandbLogger)
    _FakeWandbLogger.calls = []
    make_logger("wandb", tmp_path / "a", NAME, project="delays")
    make_logger("wandb", tmp_path / "a", NAME, project="delays")  # the same run folder: a resume
    make_logger("wandb", tmp_path / "b", NAME, project="delays")
    first, resumed, other = _FakeWandbLogger.calls
    assert first["project"] == "delays" and first["exp_name"] == NAME
    assert first["save_dir"] == str(tmp_path / "a" / "logs")
    assert resumed["id"] == first["id"] != other["id"]
    assert (tmp_path / "a" / "logs" / "wandb_run_id").read_text().strip() == first["id"]


def test_wandb_offline_run_gets_project_name_and_config(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb_home"))
    logger = make_logger("wandb", tmp_path, NAME, project="delays")
    try:
        run = logger.experiment
        assert (run.project, run.name) == ("delays", NAME)
        assert run.id == (tmp_path / "logs" / "wandb_run_id").read_text().strip()
        logger.log_scalar("eval/return_mean", 3.0, step=10)
        log_hparams(logger, CONFIG)
        assert run.config["delay"]["kind"] == "uniform" and run.config["network"]["hidden"] == [256, 256]
    finally:
        close_logger(logger)
    assert list((tmp_path / "logs" / "wandb").glob(f"offline-run-*-{run.id}")), "no offline run written"


# -- MLflow ---------------------------------------------------------------------------------------
@pytest.mark.slow  # about 10 s: MLflow sets up its SQLite store
def test_mlflow_local_store_gets_the_run_its_params_and_metrics(tmp_path):
    pytest.importorskip("mlflow")
    from mlflow import MlflowClient

    logger = make_logger("mlflow", tmp_path, NAME, project="delays")
    try:
        logger.log_scalar("eval/return_mean", 4.5, step=10)
        log_hparams(logger, CONFIG)
    finally:
        close_logger(logger)
    client = MlflowClient(f"sqlite:///{tmp_path / 'logs' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("delays")
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.run_name == NAME and run.info.status == "FINISHED"
    assert run.data.params["delay.kind"] == "uniform" and run.data.params["network.hidden"] == "[256, 256]"
    assert run.data.metrics["eval/return_mean"] == 4.5


# -- a recipe run ---------------------------------------------------------------------------------
TINY = [
    "collector.total_frames=200",
    "collector.frames_per_batch=100",
    "collector.num_workers=1",
    "collector.init_random_frames=100",
    "optim.batch_size=16",
    "optim.update_after=50",
    "network.hidden=[16]",
    "eval.every=200",
    "eval.episodes=1",
    "eval.max_steps=20",
    "checkpoint.every=0",
    "delay.o_max=2",
    "threads=1",  # one learner thread (conftest's one-thread rule), not threads: auto's 2
    "progress=false",
]


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["tensorboard", "none"])
def test_recipe_logs_under_its_run_name(tmp_path, backend):
    """``python recipes/lazy_bpql.py logger.backend=...``: the run is named, its config logged."""
    if backend == "tensorboard":
        pytest.importorskip("tensorboard")
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "lazy_bpql.py"),
        *TINY,
        f"logger.backend={backend}",
        "seed=3",
        f"hydra.run.dir={run_dir}",
    ]
    out = _launcher.run(cmd, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    name = "lazy_bpql_InvertedPendulum-v5_uniform2_s3"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["config"]["logger"]["exp_name"] == name
    assert (run_dir / "eval.csv").exists()
    if backend == "none":
        assert not (run_dir / "logs").exists()
        return
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "logs" / name))
    events.Reload()
    assert "eval/return_mean" in events.Tags()["scalars"]
    (sub,) = [p for p in (run_dir / "logs" / name).iterdir() if p.is_dir()]  # the hyperparameters
    hp = EventAccumulator(str(sub))
    hp.Reload()
    assert "_hparams_/session_start_info" in hp.PluginTagToContent("hparams")
