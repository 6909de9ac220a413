"""The training loop and what a run leaves behind: trainer, evaluation, checkpoints, logs, playback.

* :class:`OffPolicyTrainer` with :class:`TrainerConfig` (``trainer``): collect, store, update,
  evaluate, checkpoint, over the parts a recipe built;
* :class:`MultiSeedTrainer` (``multi_seed``): several seeds' trainers in one process, their BPQL
  updates stacked (:func:`seed_agent`, :class:`SeedAgent`; :func:`train_seeds` trains them);
* ``evaluation``: :func:`evaluate`, :func:`play_episodes`, :func:`write_learning_curve`;
* ``checkpoint``: a run folder's checkpoints and ``policy.pt`` (:func:`~lazy_torchrl.trainers.checkpoint.save_policy`);
* resume modes (``resume=false|true|auto``): :func:`finished_run`, :func:`finished_summary`, :func:`resumes`;
* around the trainer (``launch``): :func:`choose_threads`, :func:`prepare_process`, :func:`set_learner_precision`,
  :func:`train_and_close`;
* provenance (:mod:`lazy_torchrl.trainers.provenance`): what a run records of its CPU, device and package versions, per segment;
* loggers (``loggers``): :func:`make_logger`, :func:`run_name`, :func:`log_hparams`, :func:`rewind_logger`;
* playback (``recipes/evaluate.py``): :func:`load_policy`, :func:`make_eval_env`, :func:`run_episodes`.
"""

from .evaluation import evaluate, play_episodes, write_learning_curve
from .launch import AUTO_THREADS, ThreadsChoice, choose_threads, prepare_process, set_learner_precision, train_and_close
from .loggers import LOGGER_BACKENDS, close_logger, hparams, log_hparams, make_logger, rewind_logger, run_name
from .multi_seed import MultiSeedTrainer, SeedAgent, seed_agent, train_seeds
from .playback import Episodes, TrainedPolicy, load_policy, make_eval_env, run_episodes
from .resume import finished_run, finished_summary, resumes
from .trainer import OffPolicyTrainer, TrainerConfig

__all__ = [
    "AUTO_THREADS",
    "LOGGER_BACKENDS",
    "Episodes",
    "MultiSeedTrainer",
    "OffPolicyTrainer",
    "SeedAgent",
    "ThreadsChoice",
    "TrainedPolicy",
    "TrainerConfig",
    "choose_threads",
    "close_logger",
    "evaluate",
    "finished_run",
    "finished_summary",
    "hparams",
    "load_policy",
    "log_hparams",
    "make_eval_env",
    "make_logger",
    "play_episodes",
    "prepare_process",
    "resumes",
    "rewind_logger",
    "run_episodes",
    "run_name",
    "seed_agent",
    "set_learner_precision",
    "train_and_close",
    "train_seeds",
    "write_learning_curve",
]
