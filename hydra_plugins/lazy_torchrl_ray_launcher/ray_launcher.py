"""``RayTasksLauncher``: every job of a Hydra multirun is one Ray task, on one machine or a cluster.

Hydra expands the sweep (``-m algo=a,b seed=0,1``) into jobs; this launcher submits each job as a
Ray task holding ``num_cpus`` CPUs and ``num_gpus`` GPUs, so that Ray places the runs over the
machines of the cluster, and waits for all of them. A task runs the job as Hydra's own launchers
do (Hydra's ``run_job``: the job's config, its output folder, its logging) in a worker process of
its own, which exits after it (``max_calls=1``: no state left from one run to the next), in the
working folder the sweep was launched from (every machine needs the checkout at the same path).

Ray is connected to (``address``, else ``$RAY_ADDRESS``) or, with neither, started on this machine
for the sweep (``init`` holds more ``ray.init`` keywords, e.g. ``num_cpus``) and shut down after
it. A run whose worker dies (a lost node) is retried ``max_retries`` times; with ``resume=auto`` a
retry continues from the run's last checkpoint. Jobs that fail with an exception are reported by
Hydra once every job has ended, as its basic launcher does.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

__all__ = ["RayTasksLauncher"]

log = logging.getLogger(__name__)


def _run_job(
    idx: int,
    overrides: Sequence[str],
    hydra_context: HydraContext,
    config: DictConfig,
    task_function: TaskFunction,
    singleton_state: dict,
    cwd: str,
) -> JobReturn:
    """One job, in a Ray worker: its config from the sweep's and its overrides, then Hydra's ``run_job``,
    in the launching process's working folder (relative paths, ``hydra.sweep.dir`` first, mean the
    same on every machine of the cluster)."""
    os.chdir(cwd)
    setup_globals()
    Singleton.set_state(singleton_state)
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    return run_job(
        hydra_context=hydra_context,
        config=sweep_config,
        task_function=task_function,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )


class RayTasksLauncher(Launcher):
    """Launch the jobs of a Hydra multirun as Ray tasks.

    Args:
        address (str, optional): the Ray cluster to connect to (``ray start --head`` prints it);
            ``None``: ``$RAY_ADDRESS`` if set, else a Ray instance started on this machine.
        num_cpus (float): CPUs each run holds. Defaults to 2 (a run's learner and its collection
            workers share them).
        num_gpus (float): GPUs each run holds. Defaults to 0.
        max_retries (int): Ray's retries of a run whose worker process died. Defaults to 3.
        init (mapping, optional): more keyword arguments of ``ray.init`` (``num_cpus``,
            ``include_dashboard``, ``runtime_env``, ...); those that size a local instance are
            refused by Ray when it connects to a cluster.

    Examples:
        >>> from hydra_plugins.lazy_torchrl_ray_launcher.ray_launcher import RayTasksLauncher
        >>> RayTasksLauncher(num_cpus=1, init={"num_cpus": 2}).task_options
        {'num_cpus': 1.0, 'num_gpus': 0.0, 'max_retries': 3, 'max_calls': 1}
        >>> RayTasksLauncher(num_cpus=0)
        Traceback (most recent call last):
        ...
        ValueError: num_cpus must be a number > 0, got num_cpus=0
    """

    def __init__(
        self,
        address: str | None = None,
        num_cpus: float = 2,
        num_gpus: float = 0,
        max_retries: int = 3,
        init: Mapping[str, Any] | None = None,
    ) -> None:
        if isinstance(num_cpus, bool) or not isinstance(num_cpus, (int, float)) or num_cpus <= 0:
            raise ValueError(f"num_cpus must be a number > 0, got num_cpus={num_cpus!r}")
        if isinstance(num_gpus, bool) or not isinstance(num_gpus, (int, float)) or num_gpus < 0:
            raise ValueError(f"num_gpus must be a number >= 0, got num_gpus={num_gpus!r}")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be an int >= 0, got max_retries={max_retries!r}")
        self.address = address
        self.init = dict(OmegaConf.to_container(init) if isinstance(init, DictConfig) else (init or {}))
        # max_calls=1: each run in a fresh worker process, which exits after it
        self.task_options = {
            "num_cpus": float(num_cpus),
            "num_gpus": float(num_gpus),
            "max_retries": max_retries,
            "max_calls": 1,
        }
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config = config
        self.task_function = task_function
        self.hydra_context = hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import ray

        setup_globals()
        assert self.config is not None and self.task_function is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        started = not ray.is_initialized()
        if started:
            ray.init(address=self.address, **self.init)
        try:
            log.info(
                f"Ray ({ray.cluster_resources().get('CPU', 0):g} CPUs) is launching {len(job_overrides)} jobs, "
                f"{self.task_options['num_cpus']:g} CPUs each; sweep output dir: {sweep_dir}"
            )
            task = ray.remote(**self.task_options)(_run_job)
            state = Singleton.get_state()
            refs = []
            for i, overrides in enumerate(job_overrides):
                log.info(f"\t#{initial_job_idx + i} : {' '.join(filter_overrides(overrides))}")
                refs.append(
                    task.remote(
                        initial_job_idx + i,
                        list(overrides),
                        self.hydra_context,
                        self.config,
                        self.task_function,
                        state,
                        os.getcwd(),
                    )
                )
            ray.wait(refs, num_returns=len(refs))  # every run ends (or fails) before a lost one is raised
            return ray.get(refs)
        finally:
            if started:
                ray.shutdown()
