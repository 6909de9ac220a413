"""``make_logger``: a TorchRL logger writing into the run folder."""
from __future__ import annotations

from pathlib import Path

from torchrl.record.loggers import get_logger

__all__ = ["LOGGER_BACKENDS", "make_logger"]

LOGGER_BACKENDS = ("csv", "tensorboard", "wandb")


def make_logger(backend: str, run_dir, project: str):
    """A TorchRL logger (``csv``, ``tensorboard`` or ``wandb``) whose files go under ``run_dir/logs``.

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.training import make_logger
        >>> logger = make_logger("csv", tempfile.mkdtemp(), "demo")
        >>> logger.log_scalar("x", 1.0, step=0)
    """
    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"logger.backend must be one of {LOGGER_BACKENDS}, got backend={backend!r}.")
    log_dir = Path(run_dir) / "logs"
    if backend == "wandb":
        return get_logger("wandb", logger_name=str(log_dir), experiment_name=project, project=project)
    return get_logger(backend, logger_name=str(log_dir), experiment_name=project)
