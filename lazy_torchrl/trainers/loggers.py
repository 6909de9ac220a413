"""Loggers: a TorchRL logger writing into the run folder, the run's name, its hyperparameters.

``logger.backend`` picks one of TorchRL's loggers (:mod:`torchrl.record.loggers`):

* ``csv`` (the default; no extra package): ``<run>/logs/<name>/scalars/<key>.csv``, and the
  hyperparameters as text in ``<run>/logs/<name>/texts/hparams0.txt``;
* ``tensorboard`` (``pip install "lazy_torchrl[tensorboard]"``): event files in ``<run>/logs/<name>``;
* ``wandb`` (``pip install "lazy_torchrl[wandb]"``): a W&B run named ``<name>`` in the project
  ``logger.project`` (``WANDB_MODE=offline`` logs without an account, into ``<run>/logs/wandb``);
  a resumed run continues the same W&B run (its id is kept in ``<run>/logs/wandb_run_id``);
* ``mlflow`` (``pip install "lazy_torchrl[mlflow]"``): a run named ``<name>`` in the MLflow
  experiment ``logger.project``, stored in ``<run>/logs/mlflow.db`` (SQLite; MLflow 3.10 and
  later no longer take a plain folder as tracking store) with artifacts in ``<run>/logs/mlartifacts``;
* ``none``: no logger (``eval.csv``, ``summary.json`` and the learning curve are still written).

``<name>`` is ``logger.exp_name``, by default :func:`run_name`'s
``<algorithm>_<task>_<delay kind><o_max>_s<seed>``, e.g. ``lazy_bpql_InvertedPendulum-v5_uniform5_s0``.

A run resumed from its checkpoint logs again the steps between the checkpoint and the kill;
:func:`rewind_logger` (which the trainer calls when it resumes) first cuts the logger's output back
to the checkpoint's step, where the backend allows it (see there).
"""

from __future__ import annotations

import importlib.util
import uuid
from collections.abc import Mapping
from pathlib import Path

from torchrl.record.loggers import CSVLogger, Logger, MLFlowLogger, TensorboardLogger, WandbLogger

from .checkpoint import write_atomic

__all__ = ["LOGGER_BACKENDS", "close_logger", "hparams", "log_hparams", "make_logger", "rewind_logger", "run_name"]

#: the backends :func:`make_logger` builds (``logger.backend`` of the recipes); ``"none"`` logs nothing
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "mlflow", "none")

#: backend -> (the module it imports, the pyproject extra that installs it)
_OPTIONAL = {"tensorboard": ("tensorboard", "tensorboard"), "wandb": ("wandb", "wandb"), "mlflow": ("mlflow", "mlflow")}


def run_name(
    algorithm: str, task: str, delay: Mapping | None, seed: int, *, action_delay: Mapping | None = None
) -> str:
    """The name of a run: ``<algorithm>_<task>_<delay kind><o_max>_s<seed>``
    (``..._<delay kind><o_max>_act<kind><a_max>_s<seed>`` with an action delay).

    The one place where runs get their default name (``logger.exp_name: null`` in the recipes'
    configs): the logger's experiment / run name and the folder of its files under ``<run>/logs``.

    Args:
        algorithm (str): the recipe's algorithm (the config's ``algorithm`` key, e.g. ``lazy_bpql``,
            ``sac_normal``, ``dcac_newest``).
        task (str): the Gymnasium id (``env.name``).
        delay (mapping or None): the delay config (``kind``, ``o_max``, and ``agent_o_max`` when
            the agent is told a larger bound: ``_agent<agent_o_max>`` is appended); ``None`` for an
            undelayed env (named ``nodelay``).
        seed (int): the run's seed.

    Keyword Args:
        action_delay (mapping or None): the action delay config (``kind`` and ``a_max``), if any.

    Examples:
        >>> from lazy_torchrl.trainers import run_name
        >>> run_name("lazy_bpql", "InvertedPendulum-v5", {"kind": "uniform", "o_max": 5}, 0)
        'lazy_bpql_InvertedPendulum-v5_uniform5_s0'
        >>> run_name("sac_delay_free", "Hopper-v5", None, 3)
        'sac_delay_free_Hopper-v5_nodelay_s3'
        >>> run_name("lazy_bpql", "InvertedPendulum-v5", {"kind": "uniform", "o_max": 5}, 0, action_delay={"kind": "uniform", "a_max": 3})
        'lazy_bpql_InvertedPendulum-v5_uniform5_actuniform3_s0'
        >>> run_name("lazy_bpql", "Hopper-v5", {"kind": "uniform", "o_max": 10, "agent_o_max": 20}, 0)
        'lazy_bpql_Hopper-v5_uniform10_agent20_s0'
    """
    if not isinstance(algorithm, str) or not algorithm:
        raise ValueError(f"algorithm must be a non-empty string, got algorithm={algorithm!r}")
    tag = "nodelay" if delay is None else f"{delay['kind']}{delay['o_max']}"
    if delay is not None and delay.get("agent_o_max") not in (None, delay["o_max"]):
        tag += f"_agent{delay['agent_o_max']}"
    if action_delay is not None:
        tag += f"_act{action_delay['kind']}{action_delay['a_max']}"
    return f"{algorithm}_{task}_{tag}_s{int(seed)}"


def _require(backend: str) -> None:
    """Raise an ``ImportError`` naming the extra to install when ``backend``'s package is missing."""
    if backend not in _OPTIONAL:
        return
    module, extra = _OPTIONAL[backend]
    if importlib.util.find_spec(module) is None:
        raise ImportError(
            f"logger.backend={backend} needs the {module!r} package, which is not installed: "
            f'pip install "lazy_torchrl[{extra}]" (from a clone: pip install -e ".[{extra}]")'
        )


def _wandb_run_id(log_dir: Path) -> str:
    """The W&B run id of this run folder: made once, kept in ``wandb_run_id``, so a resume continues the run."""
    path = log_dir / "wandb_run_id"
    if path.exists():
        return path.read_text().strip()
    run_id = uuid.uuid4().hex[:16]
    write_atomic(path, run_id + "\n")
    return run_id


def make_logger(
    backend: str, run_dir, exp_name: str, *, project: str = "lazy_torchrl", config: Mapping | None = None
) -> Logger | None:
    """A TorchRL logger whose files go under ``run_dir/logs``, or ``None`` for ``backend="none"``.

    Args:
        backend (str): ``"csv"``, ``"tensorboard"``, ``"wandb"``, ``"mlflow"`` or ``"none"``
            (:data:`LOGGER_BACKENDS`). The optional ones need their extra
            (``pip install "lazy_torchrl[tensorboard]"``, ``[wandb]``, ``[mlflow]``); without it
            this raises an ``ImportError`` that names it.
        run_dir (path): the run folder; the logger writes into ``run_dir/logs``.
        exp_name (str): the run's name (:func:`run_name`): the CSV / TensorBoard folder under
            ``run_dir/logs``, the W&B run name, the MLflow run name.

    Keyword Args:
        project (str): the W&B project and the MLflow experiment (unused by ``csv`` and
            ``tensorboard``). Defaults to ``"lazy_torchrl"``.
        config (mapping, optional): the run's resolved config, logged as its hyperparameters
            (:func:`log_hparams`); the logger is closed again if that fails. Defaults to None: none logged.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers import make_logger
        >>> run_dir = tempfile.mkdtemp()
        >>> logger = make_logger("csv", run_dir, "demo_run")
        >>> logger.log_scalar("x", 1.0, step=0)
        >>> (Path(run_dir) / "logs" / "demo_run" / "scalars" / "x.csv").read_text()
        '0,1.0\\n'
        >>> logger = make_logger("csv", run_dir, "demo_config", config={"seed": 0})
        >>> (Path(run_dir) / "logs" / "demo_config" / "texts" / "hparams0.txt").read_text()
        'seed: 0'
        >>> make_logger("none", run_dir, "demo_run") is None
        True
    """
    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"logger.backend must be one of {LOGGER_BACKENDS}, got backend={backend!r}")
    if not isinstance(exp_name, str) or not exp_name:
        raise ValueError(f"logger.exp_name must be a non-empty string, got exp_name={exp_name!r}")
    if backend == "none":
        return None
    logger = _open_logger(backend, run_dir, exp_name, project)
    if config is not None:
        try:
            log_hparams(logger, config)
        except BaseException:
            close_logger(logger)
            raise
    return logger


def _open_logger(backend: str, run_dir, exp_name: str, project: str) -> Logger:
    _require(backend)
    log_dir = Path(run_dir) / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    if backend == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(log_dir))
    if backend == "tensorboard":
        return TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
    if backend == "wandb":
        # TorchRL's get_logger("wandb", ...) passes only log_dir and exp_name on: the project
        # would be W&B's default. The constructor takes it directly.
        return WandbLogger(exp_name=exp_name, save_dir=str(log_dir), project=project, id=_wandb_run_id(log_dir))
    # mlflow: the experiment is the project; each logger starts a run in it, named here
    import mlflow

    tracking_uri = f"sqlite:///{(log_dir / 'mlflow.db').resolve()}"
    logger = MLFlowLogger(
        exp_name=project, tracking_uri=tracking_uri, artifact_location=(log_dir / "mlartifacts").resolve().as_uri()
    )
    mlflow.MlflowClient(tracking_uri).set_tag(logger.experiment.info.run_id, "mlflow.runName", exp_name)
    return logger


def hparams(config: Mapping) -> dict:
    """A nested config flattened to ``{"section.key": value}`` with scalar values (what
    TensorBoard's hyperparameters accept): ``None`` and lists become their YAML-like text.

    Args:
        config (mapping): the resolved config (nested dicts of plain values).

    Examples:
        >>> from lazy_torchrl.trainers import hparams
        >>> hparams({"delay": {"kind": "uniform", "o_max": 5, "probs": None}, "network": {"hidden": [256, 256]}, "seed": 0})
        {'delay.kind': 'uniform', 'delay.o_max': 5, 'delay.probs': 'null', 'network.hidden': '[256, 256]', 'seed': 0}
    """
    flat: dict = {}

    def visit(prefix: str, node) -> None:
        for key, value in node.items():
            name = f"{prefix}{key}"
            if isinstance(value, Mapping):
                visit(f"{name}.", value)
            elif value is None:
                flat[name] = "null"
            elif isinstance(value, (bool, int, float, str)):
                flat[name] = value
            else:
                flat[name] = str(list(value) if isinstance(value, tuple) else value)

    visit("", config)
    return flat


def log_hparams(logger: Logger | None, config: Mapping) -> None:
    """Log the resolved config as the run's hyperparameters (``logger.log_hparams``).

    W&B gets the nested config (its run config); the other backends get :func:`hparams`'s flat
    ``section.key`` form: one line per key in the CSV logger's ``texts/hparams0.txt``, TensorBoard's
    HParams tab, MLflow's run parameters. ``logger=None`` (``logger.backend=none``) does nothing.

    Args:
        logger (Logger or None): from :func:`make_logger`.
        config (mapping): the resolved config (``setup``'s run config).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers import log_hparams, make_logger
        >>> run_dir = tempfile.mkdtemp()
        >>> log_hparams(make_logger("csv", run_dir, "demo"), {"delay": {"kind": "uniform", "o_max": 5}, "seed": 0})
        >>> print((Path(run_dir) / "logs" / "demo" / "texts" / "hparams0.txt").read_text())
        delay.kind: uniform
        delay.o_max: 5
        seed: 0
    """
    if logger is None:
        return
    if isinstance(logger, WandbLogger):
        logger.log_hparams(dict(config))
    else:
        logger.log_hparams(hparams(config))


def close_logger(logger: Logger | None) -> None:
    """Flush and close a logger (TorchRL's ``Logger.close``; MLflow: also end its run). ``None``: nothing.

    Args:
        logger (Logger or None): from :func:`make_logger`.

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.trainers import close_logger, make_logger
        >>> close_logger(make_logger("csv", tempfile.mkdtemp(), "demo"))
        >>> close_logger(None)
    """
    if logger is None:
        return
    logger.close()
    if isinstance(logger, MLFlowLogger):
        import mlflow

        mlflow.end_run()


def _csv_step(line: str) -> int | None:
    """The step of a whole ``step,value`` row of a CSV log; ``None`` for a line a kill cut short."""
    step, sep, value = line.rstrip("\n").partition(",")
    if not line.endswith("\n") or not sep:
        return None
    try:
        float(value)
        return int(step)
    except ValueError:
        return None


def _rewind_csv(logger: CSVLogger, step: int) -> None:
    experiment = logger.experiment
    scalars = Path(experiment.log_dir) / "scalars"
    for path in sorted(scalars.rglob("*.csv")):
        for key in [k for k in experiment.files if Path(k) == path]:  # reopened (appending) at the next row
            experiment.files.pop(key).close()
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if (s := _csv_step(line)) is not None and s <= step]
        if kept != lines:
            write_atomic(path, "".join(kept))
    for name, rows in experiment.scalars.items():
        experiment.scalars[name] = [row for row in rows if row[0] is None or row[0] <= step]


def _rewind_tensorboard(logger: TensorboardLogger, step: int) -> None:
    from torch.utils.tensorboard import SummaryWriter

    old = logger.experiment
    old.close()
    logger.experiment = SummaryWriter(
        log_dir=old.log_dir,
        max_queue=old.max_queue,
        flush_secs=old.flush_secs,
        filename_suffix=old.filename_suffix,
        purge_step=step + 1,
    )


def rewind_logger(logger: Logger | None, step: int) -> None:
    """Cut what a logger holds back to ``step``: a run resuming from its checkpoint at ``step`` frames.

    A run killed after a checkpoint has logged the steps up to the kill; resumed, it logs the steps
    after the checkpoint again. Where the backend allows, this removes what was logged after
    ``step`` first, so that every step is logged once:

    * ``csv``: every ``scalars/**/*.csv`` loses its rows with a step above ``step`` (and a row a kill
      cut short), rewritten with :func:`~lazy_torchrl.trainers.checkpoint.write_atomic`;
    * ``tensorboard``: the writer is reopened with ``purge_step=step + 1``; TensorBoard then hides
      every event of a later step that was written before (the event files themselves stay);
    * ``mlflow``: nothing is cut (MLflow's metric history only grows): each start of a run, a resume
      included, logs into a new MLflow run of the same name, the killed segment's run keeps its steps;
    * ``wandb``: nothing is cut: the resume continues the same W&B run (``resume="allow"``), which keeps
      its history; W&B drops, with a warning, the values logged at a step below the last one it has,
      so for the steps between the checkpoint and the kill the killed segment's values stay;
    * ``None`` and other loggers: nothing.

    Args:
        logger (Logger or None): from :func:`make_logger`, before the resumed run logs anything.
        step (int): the checkpoint's step (its frames).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from lazy_torchrl.trainers import make_logger, rewind_logger
        >>> run_dir = tempfile.mkdtemp()
        >>> logger = make_logger("csv", run_dir, "demo")
        >>> for step in (100, 200, 300):
        ...     logger.log_scalar("x", step / 100, step=step)
        >>> rewind_logger(logger, 200)
        >>> logger.log_scalar("x", 3.5, step=300)
        >>> print((Path(run_dir) / "logs" / "demo" / "scalars" / "x.csv").read_text())
        100,1.0
        200,2.0
        300,3.5
        <BLANKLINE>
    """
    if isinstance(logger, CSVLogger):
        _rewind_csv(logger, int(step))
    elif isinstance(logger, TensorboardLogger):
        _rewind_tensorboard(logger, int(step))
