"""What a recipe does around its trainer: the process made ready, the learner's precision set, the run trained.

* :func:`choose_threads`: the learner's torch threads, ``threads`` (an int, or ``"auto"``: at most
  :data:`AUTO_THREADS`, no more than the CPUs this process may use) resolved, with the reason;
* :func:`prepare_process`: the learner's torch threads and seed, and a multiprocessing start method
  that the run's worker processes know, before anything is built;
* :func:`set_learner_precision`: ``precision`` (``"fp32"``, ``"bf16"`` or ``"auto"``) resolved on the
  run's device (:func:`~lazy_torchrl.objectives.choose_precision`) and set on the updater;
* :func:`train_and_close`: the trainer trained (resumed as ``resume`` says), its evaluation env and
  logger closed, the summary printed.
"""

from __future__ import annotations

import multiprocessing
import os
from functools import partial
from typing import NamedTuple

import torch

from ..objectives import BPQLUpdater, PrecisionChoice, bf16_update_probe, choose_precision
from .loggers import close_logger
from .resume import resumes

__all__ = [
    "AUTO_THREADS",
    "ThreadsChoice",
    "choose_threads",
    "prepare_process",
    "set_learner_precision",
    "train_and_close",
]

#: the most learner threads ``threads="auto"`` gives: on 2 cores, the overlap mode with 2 learner
#: threads trains fastest (1.65x the frames/s of sync with 1 thread; 1 learner thread: 1.49x;
#: ``benchmarks/results/arrangements/``), the collector's process and the learner sharing both cores
AUTO_THREADS = 2


def _int(name: str, value, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        kind = "an int" if minimum is None else f"an int >= {minimum}"
        raise ValueError(f"{name} must be {kind}, got {name}={value!r}")
    return value


class ThreadsChoice(NamedTuple):
    """What :func:`choose_threads` chose: the learner's torch thread count, and why."""

    threads: int
    reason: str


def _usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else every CPU)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def choose_threads(threads: int | str) -> ThreadsChoice:
    """The learner's torch threads that ``threads`` asks for: an int as it is, ``"auto"`` at most
    :data:`AUTO_THREADS`, no more than the CPUs this process may use (``os.sched_getaffinity``).

    Args:
        threads (int or str): an int >= 1, or ``"auto"``.

    Returns:
        ThreadsChoice: the thread count and why (what a run prints: ``learner threads: 2 (auto: ...)``).

    Examples:
        >>> from lazy_torchrl.trainers import choose_threads
        >>> choose_threads(3)
        ThreadsChoice(threads=3, reason='asked')
        >>> choice = choose_threads("auto")
        >>> 1 <= choice.threads <= 2, choice.reason.startswith("auto: min(2, ")
        (True, True)
        >>> choose_threads(0)
        Traceback (most recent call last):
        ...
        ValueError: threads must be auto or an int >= 1, got threads=0
    """
    if threads == "auto":
        cpus = _usable_cpus()
        return ThreadsChoice(
            min(AUTO_THREADS, cpus),
            f"auto: min({AUTO_THREADS}, {cpus} CPU{'s' if cpus != 1 else ''} this process may use)",
        )
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be auto or an int >= 1, got threads={threads!r}")
    return ThreadsChoice(threads, "asked")


def prepare_process(*, threads: int, seed: int) -> None:
    """Make this process ready for a run: its torch threads, its torch seed, a known start method.

    The seed is the network initialisation's and the in-process evaluation env's delays'. In a
    process whose default start method is none of Python's (a joblib launcher's worker:
    ``"loky"``), the start method becomes ``"spawn"``: the workers a run spawns (``ParallelEnv``,
    the asynchronous collector) read it when they start, and would not know ``"loky"``.

    Keyword Args:
        threads (int): the learner's torch threads (:func:`torch.set_num_threads`), at least 1.
        seed (int): :func:`torch.manual_seed`'s seed.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.trainers import prepare_process
        >>> threads = torch.get_num_threads()
        >>> prepare_process(threads=1, seed=0)
        >>> torch.get_num_threads(), torch.initial_seed()
        (1, 0)
        >>> prepare_process(threads=threads, seed=0)
    """
    _int("threads", threads, 1)
    _int("seed", seed)
    if multiprocessing.get_start_method(allow_none=True) not in (None, *multiprocessing.get_all_start_methods()):
        multiprocessing.set_start_method("spawn", force=True)
    torch.set_num_threads(threads)
    torch.manual_seed(seed)


def set_learner_precision(updater, precision: str, device="cpu", *, rows: int | None = None) -> PrecisionChoice:
    """Resolve ``precision`` on ``device``, set it on ``updater`` and print the choice with its reason.

    :func:`~lazy_torchrl.objectives.choose_precision` decides; with ``"auto"`` it times a bf16
    matrix product, then, where bf16 is native and ``updater`` is a
    :class:`~lazy_torchrl.objectives.BPQLUpdater`, a bf16 update against an fp32 one on throw-away
    copies (:func:`~lazy_torchrl.objectives.bf16_update_probe`, at ``rows`` rows). bf16 needs an
    updater with a bf16 path (a ``set_precision`` method, as
    :meth:`BPQLUpdater.set_precision <lazy_torchrl.objectives.BPQLUpdater.set_precision>`):
    ``"bf16"`` with another is a ``ValueError``, ``"auto"`` falls back to fp32 and says so.

    Args:
        updater: the run's updater (``agent.updater``).
        precision (str): ``"fp32"``, ``"bf16"`` or ``"auto"`` (:data:`~lazy_torchrl.objectives.PRECISIONS`).
        device (str or torch.device): the learner's device. Defaults to ``"cpu"``.

    Keyword Args:
        rows (int, optional): the batch size of the probed updates (the run's). Defaults to None:
            :func:`~lazy_torchrl.objectives.bf16_update_probe`'s.

    Returns:
        PrecisionChoice: the precision set, why, and the probes' timings.

    Examples:
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers import set_learner_precision
        >>> agent = make_sac_agent(make_env("InvertedPendulum-v5"), actor_key="observation", hidden=(8,))
        >>> set_learner_precision(agent.updater, "bf16").precision
        learner precision: bf16 (bf16: asked)
        'bf16'
        >>> agent.updater.precision, agent.updater.uses_fused
        ('bf16', False)
    """
    probed = updater if isinstance(updater, BPQLUpdater) else None
    update_probe = bf16_update_probe if rows is None else partial(bf16_update_probe, rows=rows)
    choice = choose_precision(precision, str(device), updater=probed, update_probe=update_probe)
    if choice.precision == "bf16":
        if callable(getattr(updater, "set_precision", None)):
            updater.set_precision("bf16")
        elif precision == "bf16":
            raise ValueError(
                f"precision=bf16: this algorithm's updater ({type(updater).__name__}) has no bf16 path "
                "(lazy_bpql and sac have); use precision=fp32"
            )
        else:
            name = type(updater).__name__
            choice = PrecisionChoice("fp32", f"{choice.reason}; but {name} has no bf16 path: fp32", choice.probe)
    print(f"learner precision: {choice.precision} ({choice.reason})")
    return choice


def train_and_close(trainer, *, resume) -> dict:
    """Train ``trainer``, then close its evaluation env and logger (also when training fails); print
    the summary and return it.

    Args:
        trainer (OffPolicyTrainer): the run's trainer.

    Keyword Args:
        resume: ``False``, ``True`` (continue from the run folder's checkpoint) or ``"auto"``
            (continue when the folder holds a complete checkpoint:
            :func:`~lazy_torchrl.trainers.resume.resumes`).

    Returns:
        dict: :meth:`OffPolicyTrainer.train <lazy_torchrl.trainers.OffPolicyTrainer.train>`'s summary.

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import make_collector
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig, train_and_close
        >>> env, eval_env = (make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}) for _ in range(2))
        >>> agent = make_sac_agent(eval_env, hidden=(8,))
        >>> rb = make_replay_buffer(agent.buffer_keys, 1000, 16, env=eval_env)
        >>> config = TrainerConfig(total_frames=100, frames_per_batch=100, update_after=50, eval_every=100,
        ...                        eval_episodes=1, eval_max_steps=20, checkpoint_every=0)
        >>> trainer = OffPolicyTrainer(config, collector=make_collector(env, agent.policy, rb, frames_per_batch=100,
        ...     total_frames=100), replay_buffer=rb, updater=agent, policy=agent.policy, eval_env=eval_env,
        ...     run_dir=tempfile.mkdtemp(), progress=False)
        >>> train_and_close(trainer, resume=False)["frames"]  # doctest: +ELLIPSIS
        final evaluation return ... after 100 frames, ... updates, ... s -> ...
        100
    """
    try:
        summary = trainer.train(resume=resumes(resume, trainer.run_dir))
    finally:
        trainer.eval_env.close()
        close_logger(trainer.logger)
    print(
        f"final evaluation return {summary['final_eval_return']:.1f} ± {summary['final_eval_return_std']:.1f} "
        f"after {summary['frames']} frames, {summary['updates']} updates, {summary['wall_time_s']:.0f} s "
        f"-> {trainer.run_dir}"
    )
    return summary
