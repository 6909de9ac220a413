"""``OffPolicyTrainer``: the one training loop every recipe shares, over parts the recipe built.

A recipe builds the TorchRL collector (:func:`~lazy_torchrl.collectors.make_collector`), the replay
buffer (:func:`~lazy_torchrl.data.make_replay_buffer`, a
:class:`~lazy_torchrl.data.DelayReplayBuffer` that stores only the valid frames' loss keys)
and the updater (the agent: ``step(batch)``, ``state_dict``/``load_state_dict``), and hands them
to this loop, which builds none of them. The loop runs the update schedule (``utd_ratio`` gradient
steps per *stored* frame once ``update_after`` frames are stored), deterministic evaluation,
logging, the progress bar, checkpoints and resume (written and verified by
:mod:`lazy_torchrl.trainers.checkpoint`), and writes the run folder's ``summary.json``,
``eval.csv``, ``learning_curve.png`` and ``policy.pt`` (with ``keep_policies``, also the acting
policy of every checkpoint in ``policies/``, so that any point of a long run's curve can be
re-played later, e.g. by ``recipes/evaluate.py``).

Three modes (``TrainerConfig.mode``; ``asynchronous=True`` is ``mode="async"``). The library's default
is the synchronous mode, which goes with :func:`~lazy_torchrl.collectors.make_collector`'s default (a
TorchRL ``Collector`` over an env built in this process); the recipes default to the overlap mode
(``collector.mode: null``, ``recipes/config/common.yaml``), which needs a picklable env factory
(:func:`~lazy_torchrl.envs.make_run_envs` with ``env_factory=True``) and ``mode="overlap"`` given to
both ``make_collector`` and :class:`TrainerConfig`:

* **synchronous** (the library's default): collect a batch, store it, update, repeat. Reproducible resume: a
  checkpoint is written between collection batches, after which every worker env is re-seeded
  (``seed + 1000 * k`` for the ``k``-th checkpoint) and reset, so a run killed after a checkpoint
  and resumed from it continues exactly as the uninterrupted run would have: same frames, same
  replay buffer, same parameters (CPU, one thread). The price: episodes are cut (truncated, which
  does not stop bootstrapping) at checkpoints.
* **asynchronous**: the collector has a process of its own (``make_collector(...,
  asynchronous=True)``) that collects the next batch while the learner stores the last one and
  makes the updates it owes; the collector's policy copy gets the learner's weights every
  ``sync_every`` updates. Updates stay ``utd_ratio`` per stored frame. Not bit-exact (process
  timing decides which weights act on which frame), but resume keeps the counts exact: a
  checkpoint falls between batches, so a run killed and resumed collects exactly
  ``total_frames`` frames, stores each of them at most once, and makes ``utd_ratio`` updates per
  stored frame; the batch in flight at a checkpoint and everything after it are lost and
  collected again.
* **overlap** (the recipes' default): the collector has a process of its own
  (:class:`~lazy_torchrl.collectors.OverlapCollector`, ``make_collector(..., mode="overlap")``),
  and the schedule is fixed: when batch ``k`` arrives the trainer asks for batch ``k + 1``, acting
  with the policy weights it has then (after batch ``k - 1``'s updates), and makes batch ``k``'s
  updates while it is collected. Every batch but the first acts with the policy of one batch
  earlier than in the synchronous mode (:attr:`OffPolicyTrainer.batch_policy_versions` records the
  version of each batch: ``max(k - 1, 0)`` for batch ``k``, where the synchronous mode's is
  ``k``), whatever the timing, so the run is a function of its seed and resume is bit-exact as in
  the synchronous mode: when a checkpoint follows batch ``k``, the collector's envs are re-seeded
  and reset before batch ``k + 1`` is asked for, and the checkpoint keeps the weights batch
  ``k + 1`` acts with; a resumed run asks for that batch again, from the same seeded resets with
  the same weights. Episodes are cut at checkpoints as in the synchronous mode.

The end of a run is always saved: a final checkpoint after the last batch and the final
evaluation (networks, targets, temperature, optimisers, counters, replay buffer), then
``policy.pt`` (:func:`~lazy_torchrl.trainers.checkpoint.save_policy`), then ``summary.json``. A
resume of a finished run changes nothing; with a larger ``total_frames`` it continues the run.
"""

from __future__ import annotations

import csv
import io
import json
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.checkpoint import GlobalRNGState
from torchrl.envs import EnvBase

from ..collectors.collector import collector_mode
from ..collectors.overlap import OverlapCollector, policy_weights
from ..data.replay import StoreCounts
from ..modules.warmup import WarmupPolicy
from ..objectives.nonfinite import NONFINITE_SKIPPED, NonFiniteError
from .checkpoint import (
    POLICIES,
    POLICY,
    find_checkpoint,
    remove_trash,
    save_checkpoint,
    save_policy,
    write_atomic,
)
from .evaluation import evaluate, write_learning_curve
from .loggers import rewind_logger
from .provenance import provenance, provenance_changes
from .resume import SAME_RUN_IGNORES, config_differences, finished_note, no_checkpoint_error, read_summary

__all__ = ["OffPolicyTrainer", "TrainerConfig"]


@dataclass
class TrainerConfig:
    """Settings of :class:`OffPolicyTrainer` (the recipe config's ``collector``/``optim``/... keys).

    Args:
        total_frames (int): env frames to collect.
        frames_per_batch (int): frames per collection batch (all workers together): the
            collector's; evaluations and checkpoints fall between batches.
        utd_ratio (float): gradient steps per frame stored in the buffer.
        update_after (int): stored frames before the first gradient step.
        eval_every (int): frames between evaluations (also run at the end).
        eval_episodes (int): episodes per evaluation.
        eval_max_steps (int): step limit of an evaluation episode.
        checkpoint_every (int): frames between checkpoints (0: none but the final one, which is
            always written).
        keep_policies (bool): also keep the acting policy of every checkpoint, the final one
            included, as ``run_dir/policies/<frames>.pt`` (frames in 9 digits; the format of
            ``policy.pt``, read by :func:`~lazy_torchrl.trainers.load_policy`). Each is written
            before its checkpoint, so a resume rewrites any it had not yet covered; the run is
            the same with or without them. Defaults to False.
        seed (int): seed of torch, of the train env (workers get ``seed + i``) and eval env.
        asynchronous (bool): ``mode="async"`` (the older flag). Defaults to False.
        sync_every (int): in the asynchronous mode, updates between two copies of the learner's
            policy weights to the collector. Defaults to 50.
        device (str): where sampled batches go for the updates (the agent's device). Defaults to
            ``"cpu"``.
        precision (str): the learner's precision, ``"fp32"`` (default) or ``"bf16"``, as the updater
            runs it (:meth:`~lazy_torchrl.objectives.BPQLUpdater.set_precision`; ``precision=auto``
            resolved by :func:`~lazy_torchrl.objectives.choose_precision`): recorded in the run's
            provenance, so a resume in another precision warns.
        mode (str, optional): ``"sync"``, ``"overlap"`` or ``"async"`` (see the module docstring);
            ``None`` (default): ``"async"`` with ``asynchronous=True``, else ``"sync"`` (the
            default of :func:`~lazy_torchrl.collectors.make_collector`, whose collector it must
            match; the recipes resolve ``collector.mode: null`` to ``"overlap"`` and pass it to
            both). After construction it is one of the three, and ``asynchronous`` is
            ``mode == "async"``.
        threads (int, optional): the learner's torch threads (``threads=auto`` resolved by
            :func:`~lazy_torchrl.trainers.choose_threads`): set when training starts and kept
            through the run, and recorded in the run's provenance when not 1, so a resume on another
            thread count warns. ``None`` (default): the process's count when training starts, not
            recorded.

    Examples:
        >>> from lazy_torchrl.trainers import TrainerConfig
        >>> TrainerConfig(asynchronous=True).sync_every
        50
        >>> TrainerConfig(asynchronous=True).mode, TrainerConfig(mode="overlap").asynchronous
        ('async', False)
        >>> TrainerConfig().mode, TrainerConfig(threads=2).threads
        ('sync', 2)
        >>> TrainerConfig(total_frames=1500, frames_per_batch=1000)
        Traceback (most recent call last):
        ...
        ValueError: total_frames=1500 must be a multiple of frames_per_batch=1000 (budgets are exact, in whole collection batches).
    """

    total_frames: int = 30_000
    frames_per_batch: int = 1000
    utd_ratio: float = 1.0
    update_after: int = 1000
    eval_every: int = 5000
    eval_episodes: int = 5
    eval_max_steps: int = 1000
    checkpoint_every: int = 10_000
    keep_policies: bool = False
    seed: int = 0
    asynchronous: bool = False
    sync_every: int = 50
    device: str = "cpu"
    mode: str | None = None
    precision: str = "fp32"
    threads: int | None = None

    def __post_init__(self):
        positive = ("total_frames", "frames_per_batch", "eval_every", "eval_episodes", "eval_max_steps", "sync_every")
        for name in positive + ("update_after", "checkpoint_every"):
            value, minimum = getattr(self, name), 1 if name in positive else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                kind = "a positive" if minimum else "a non-negative"
                raise ValueError(f"{name} must be {kind} int, got {name}={value!r}.")
        for name in ("asynchronous", "keep_policies"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {name}={getattr(self, name)!r}.")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be 'fp32' or 'bf16', got precision={self.precision!r}.")
        if self.threads is not None and (
            isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1
        ):
            raise ValueError(f"threads must be None or a positive int, got threads={self.threads!r}.")
        self.mode = collector_mode(self.mode, self.asynchronous)
        self.asynchronous = self.mode == "async"
        if isinstance(self.utd_ratio, bool) or not (isinstance(self.utd_ratio, (int, float)) and self.utd_ratio > 0):
            raise ValueError(f"utd_ratio must be > 0, got utd_ratio={self.utd_ratio!r}.")
        for name in ("total_frames", "eval_every"):
            if getattr(self, name) % self.frames_per_batch:
                raise ValueError(
                    f"{name}={getattr(self, name)} must be a multiple of frames_per_batch={self.frames_per_batch} "
                    "(budgets are exact, in whole collection batches)."
                )
        if self.checkpoint_every and self.checkpoint_every % self.frames_per_batch:
            raise ValueError(
                f"checkpoint_every={self.checkpoint_every} must be a multiple of frames_per_batch={self.frames_per_batch}."
            )


@dataclass
class _Progress:
    updates: int = 0
    update_credit: float = 0.0
    checkpoints: int = 0
    nonfinite_updates: int = 0  # updates the updater skipped for a NaN/inf loss or gradient
    eval_nonfinite_states: int = 0  # evaluation frames acted with the no-op for a NaN/inf state
    wall_time_s: float = 0.0
    evals: list = field(default_factory=list)  # [frames, mean, std]

    def state(self) -> dict:
        return dict(self.__dict__)


#: what a resume may change: the budget (a larger one continues the run), and what SAME_RUN_IGNORES allows
_RESUME_IGNORES = (*SAME_RUN_IGNORES, "collector.total_frames")


def _keep_threads(threads: int) -> None:
    """Restore the learner's torch thread count.

    TorchRL 0.14's ``ParallelEnv.close()`` (which the collector calls when its frame budget is
    reached, before the last batch is handed out) raises this process's thread count to
    ``min(initial, threads + num_workers)``: 2 here. On a shared 2-core machine a 2-thread
    learner's matmuls collapse (measured: the last batch of a delayed-SAC run took 517 s instead
    of ~15 s and its final evaluation 16 minutes), so the trainer sets it back after every batch.
    """
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


#: ``OffPolicyTrainer(valid_key=...)``'s default: the replay buffer's ``valid_key``
_BUFFER_VALID_KEY = "replay_buffer.valid_key"


class OffPolicyTrainer:
    """Collect, store, update, evaluate, checkpoint: the loop shared by all recipes.

    Args:
        config (TrainerConfig): the loop's settings.

    Keyword Args:
        collector: a TorchRL collector (:func:`~lazy_torchrl.collectors.make_collector`) writing into
            ``replay_buffer`` or yielding batches, which the trainer stores there (an
            asynchronous one). Its budget is set to the frames still to collect.
        replay_buffer (DelayReplayBuffer): the buffer the collector extends and the updates
            sample (:func:`~lazy_torchrl.data.make_replay_buffer`).
        updater: one gradient step per ``step(batch) -> mapping of scalars``, with
            ``state_dict()`` and ``load_state_dict()`` (networks, targets, optimizers): the agent.
        policy (TensorDictModuleBase): the learner's stochastic acting policy (evaluated
            deterministically, saved to ``policy.pt``, copied to an asynchronous collector).
        eval_env (EnvBase): a separate env with the same delay model.
        run_dir (path): where logs, checkpoints and results go.
        logger: a TorchRL logger (``log_scalar``) or ``None``.
        run_config (dict): the resolved config, copied into ``summary.json``.
        title (str): the learning curve's title.
        progress (bool): show a tqdm progress bar.
        valid_key (nested key or None, optional): the flag under which the evaluated policy acts
            (no-ops elsewhere), as the collector's. Defaults to the replay buffer's ``valid_key``;
            under action delays the agent acts on ``("lazy", "valid")`` while the buffer stores
            the frames of ``("total", "valid")``. The evaluated policy also checks its input as the
            collector's does, with the replay buffer's ``on_nonfinite``: a NaN or inf state is an
            error before the action is sent, or (``"skip"``) a no-op counted in ``summary.json``'s
            ``eval_nonfinite_states`` (the collection's in ``nonfinite_states``).

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import make_collector
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig
        >>> env, eval_env = (make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}) for _ in range(2))
        >>> agent = make_sac_agent(eval_env, hidden=(8,))
        >>> rb = make_replay_buffer(agent.buffer_keys, 1000, 16, env=eval_env)
        >>> config = TrainerConfig(total_frames=200, frames_per_batch=100, update_after=50, eval_every=100,
        ...                        eval_episodes=1, eval_max_steps=20, checkpoint_every=0)
        >>> trainer = OffPolicyTrainer(config, collector=make_collector(env, agent.policy, rb, frames_per_batch=100,
        ...     total_frames=200), replay_buffer=rb, updater=agent, policy=agent.policy, eval_env=eval_env,
        ...     run_dir=tempfile.mkdtemp(), progress=False)
        >>> summary = trainer.train()
        >>> summary["frames"], summary["updates"] == summary["stored_frames"]
        (200, True)
    """

    def __init__(
        self,
        config: TrainerConfig,
        *,
        collector,
        replay_buffer,
        updater,
        policy,
        eval_env: EnvBase,
        run_dir,
        logger=None,
        run_config: dict | None = None,
        title: str = "",
        progress: bool = True,
        valid_key=_BUFFER_VALID_KEY,
    ):
        fpb = getattr(collector, "requested_frames_per_batch", config.frames_per_batch)
        if fpb != config.frames_per_batch:
            raise ValueError(
                f"the collector collects {fpb} frames per batch, config.frames_per_batch={config.frames_per_batch}: "
                "they must be equal (evaluations and checkpoints fall between batches)"
            )
        if (config.mode == "overlap") != isinstance(collector, OverlapCollector):
            raise ValueError(
                f"config.mode={config.mode!r} with a {type(collector).__name__}: the overlap mode and the "
                "OverlapCollector go together (make_collector(..., mode='overlap'))"
            )
        if getattr(collector, "replay_buffer", None) not in (None, replay_buffer):
            raise ValueError(
                "the collector writes into another replay buffer (make_collector(env, policy, replay_buffer, ...))"
            )
        self.cfg = config
        self.collector = collector
        self.buffer = replay_buffer
        self.updater = updater
        self.eval_env = eval_env
        self.run_dir = Path(run_dir)
        self.logger = logger
        self.run_config = run_config or {}
        self.title = title
        self.show_progress = progress
        if valid_key is _BUFFER_VALID_KEY:
            valid_key = getattr(replay_buffer, "valid_key", None)
        # the eval policy masks (and checks its input) as the collector's does; the same structure
        # carries the weights to it
        self.policy = WarmupPolicy(
            policy,
            eval_env.action_spec,
            valid_key=valid_key,
            on_nonfinite=getattr(replay_buffer, "on_nonfinite", "error"),
        )
        self.progress = _Progress()
        self._on_cpu = torch.device(config.device).type == "cpu"
        #: (frames, updates, seconds) of every collection batch of this process: steady-state speed
        self.batch_times: list[tuple[int, int, float]] = []
        #: overlap mode: the version of the policy each batch of this process acted with (batches whose
        #: updates its weights held when it was asked for), with the sum of those weights as the
        #: collector's process saw them: ``(batch, version, checksum)``
        self.batch_policy_versions: list[tuple[int, int, float]] = []
        self._acting: tuple[dict, int] | None = None  # overlap: the next batch's weights and version
        # what this process computes on (read once: resumes compare it); fp32 and one thread, the defaults,
        # are recorded as no "precision" and "threads" entries, as the records of the runs from before they were kept
        self._here = provenance(config.device, precision=config.precision, threads=config.threads)
        #: the run's segments with what each was computed on (CPU, device, package versions:
        #: ``provenance``): a new one when a resume finds another than its checkpoint's
        self.provenance: list[dict] = [{"from_frames": 0, **self._here}]

    @property
    def counts(self) -> StoreCounts:
        """The replay buffer's counters: collected frames, stored frames, dropped non-finite frames."""
        return self.buffer.counts

    # -- checkpoints (written and verified by lazy_torchrl.trainers.checkpoint) ----------------
    def save_checkpoint(self) -> None:
        """Write ``run_dir/checkpoint`` (see :func:`~lazy_torchrl.trainers.checkpoint.save_checkpoint`):
        the updater's state, the counters, the global RNGs, the run's config and provenance and the
        replay buffer's stored rows; with ``keep_policies``, first ``run_dir/policies/<frames>.pt``."""
        p = self.progress
        if self.cfg.keep_policies:  # before the checkpoint: one killed in between is redone by the resume
            self.save_policy(self.run_dir / POLICIES / f"{self.counts.frames:09d}.pt")
        state = {
            "updater": self.updater.state_dict(),
            "progress": p.state(),
            "counts": self.counts.state(),
            "rng": GlobalRNGState().state_dict(),
            "config": self.run_config,
            "provenance": self.provenance,
        }
        if self._acting is not None:  # overlap: the weights of the batch in flight (or the next one)
            state["collector"] = {"policy": self._acting[0], "policy_version": self._acting[1]}
        save_checkpoint(
            self.run_dir,
            state,
            self.buffer,
            progress={"frames": self.counts.frames, "updates": p.updates, "checkpoints": p.checkpoints},
        )
        self._checkpoint_frames = self.counts.frames

    def load_checkpoint(self) -> bool:
        """Restore the newest complete checkpoint of ``run_dir``; False if there is none.

        Raises :class:`~lazy_torchrl.trainers.checkpoint.CheckpointError` if a checkpoint folder is
        damaged (see :func:`~lazy_torchrl.trainers.checkpoint.find_checkpoint`), and ``ValueError``
        if the checkpoint's run had another config than ``run_config`` (beyond
        ``collector.total_frames`` and the keys of
        :data:`~lazy_torchrl.trainers.resume.SAME_RUN_IGNORES`). Another CPU, device or package
        versions than the checkpoint's are a warning that names them (the run goes on, no longer
        bit-identical to an uninterrupted one) and start a new segment of :attr:`provenance`. The
        logger's output is cut back to the checkpoint's frames
        (:func:`~lazy_torchrl.trainers.rewind_logger`), so that the steps logged again are logged once.
        """
        checkpoint = find_checkpoint(self.run_dir)
        if checkpoint is None:
            return False
        state = checkpoint.load(self.buffer)
        saved = state.get("config") or {}  # none: a checkpoint written before the config was kept in it
        diffs = config_differences(saved, self.run_config, ignore=_RESUME_IGNORES) if saved and self.run_config else []
        if diffs:
            raise ValueError(
                f"run folder {self.run_dir} holds a checkpoint of another config ({'; '.join(diffs)}): resume it with "
                "its own config, or give this run a folder of its own (hydra.sweep.subdir, hydra.run.dir)"
            )
        print(
            f"resuming run folder {self.run_dir} from {checkpoint.path.name} at {checkpoint.progress['frames']} frames"
        )
        self.updater.load_state_dict(state["updater"])
        self.progress = _Progress(**state["progress"])
        self.buffer.counts = StoreCounts(**state["counts"])
        self._pending_rng = state["rng"]  # applied once the envs are reset (see train)
        if "collector" in state:  # overlap: the batch in flight at the checkpoint is asked for again
            self._acting = (state["collector"]["policy"], state["collector"]["policy_version"])
        self._checkpoint_frames = self.counts.frames
        self._resume_provenance(state.get("provenance"), self.counts.frames)
        rewind_logger(self.logger, self.counts.frames)  # the steps after the checkpoint are logged again
        return True

    def _resume_provenance(self, saved: list | None, frames: int) -> None:
        if not saved:  # a checkpoint written before the provenance was kept: its segments are unknown
            self.provenance = [{"from_frames": frames, **self._here}]
            return
        self.provenance = [dict(segment) for segment in saved]
        changes = provenance_changes(saved[-1], self._here)
        if changes:
            warnings.warn(
                f"run folder {self.run_dir} resumes at {frames} frames on another machine or software than its checkpoint's "
                f"({'; '.join(changes)}): the run goes on, but not bit for bit as it would have uninterrupted "
                '(summary.json\'s "provenance" keeps both segments)',
                RuntimeWarning,
                stacklevel=3,
            )
            self.provenance.append({"from_frames": frames, **self._here})

    def save_policy(self, path: Path | None = None) -> None:
        """Write ``path`` (default ``run_dir/policy.pt``): the acting policy's weights, keys and the resolved config."""
        save_policy(
            path or self.run_dir / POLICY,
            self.policy.policy,
            config=self.run_config,
            frames=self.counts.frames,
            updates=self.progress.updates,
        )

    # -- the loop -----------------------------------------------------------------------------
    def _reseed(self, *, collector: bool = True) -> None:
        """Seed both envs (the eval env only, ``collector=False``) for the segment after the ``k``-th
        checkpoint (``k = 0``: the start)."""
        k = self.progress.checkpoints
        if collector:
            self.collector.set_seed(self.cfg.seed + 1000 * k)
        self.eval_env.set_seed(self.cfg.seed + 10_000 + 1000 * k)

    def _checkpoint_due(self, frames: int, new: int) -> bool:
        """Whether a checkpoint follows the batch of ``new`` frames that brings the run to ``frames``."""
        every = self.cfg.checkpoint_every
        return bool(every) and frames // every > (frames - new) // every and frames < self.cfg.total_frames

    def _log(self, values: dict) -> None:
        if self.logger is not None:
            for k, v in values.items():
                self.logger.log_scalar(k, float(v), step=self.counts.frames)

    def _evaluate(self) -> tuple[float, float]:
        p, before = self.progress, self.policy.nonfinite_states
        mean, std = evaluate(self.eval_env, self.policy, self.cfg.eval_episodes, self.cfg.eval_max_steps)
        p.eval_nonfinite_states += self.policy.nonfinite_states - before
        p.evals.append([self.counts.frames, mean, std])
        logs = {"eval/return_mean": mean, "eval/return_std": std}
        if p.eval_nonfinite_states:
            logs["eval/nonfinite_states"] = p.eval_nonfinite_states
        self._log(logs)
        self._write_eval_csv()
        return mean, std

    def _write_eval_csv(self) -> None:
        text = io.StringIO(newline="")
        w = csv.writer(text)
        w.writerow(["frames", "eval_return_mean", "eval_return_std"])
        w.writerows(self.progress.evals)
        write_atomic(self.run_dir / "eval.csv", text.getvalue())

    def _owed_updates(self, new_stored: int) -> int:
        """The updates a batch of ``new_stored`` stored frames earns (``utd_ratio`` per stored frame,
        once ``update_after`` frames are stored); the fraction left over stays in ``update_credit``."""
        p, cfg = self.progress, self.cfg
        if self.counts.stored >= cfg.update_after:
            p.update_credit += cfg.utd_ratio * new_stored
        n = int(p.update_credit)
        p.update_credit -= n
        return n

    def _update(self) -> dict | None:
        """One gradient step on a sampled batch; its scalars, or None if the updater skipped it."""
        p = self.progress
        try:
            batch = self.buffer.sample()
            out = self.updater.step(batch if self._on_cpu else batch.to(self.cfg.device, non_blocking=True))
        except NonFiniteError as err:
            raise NonFiniteError(
                f"update {p.updates} of the run (counted from 0, after {self.counts.frames} frames): {err} "
                "No checkpoint was written since: the last one is kept."
            ) from err
        p.updates += 1
        if NONFINITE_SKIPPED in out.keys():  # the updater dropped it (its on_nonfinite="skip")
            p.nonfinite_updates += 1
            return None
        return out

    def _train_logs(self, out) -> dict:
        counts = {
            "nonfinite_frames": self.counts.nonfinite_frames,
            "nonfinite_updates": self.progress.nonfinite_updates,
            "nonfinite_states": self.counts.nonfinite_states,
            "held_steps": self.counts.held_steps,
        }
        if out is None:
            return counts if any(counts.values()) else {}
        return {**{k: float(v) for k, v in out.items() if v.numel() == 1}, **counts}

    def train(self, resume: bool = False) -> dict:
        """Run (or, with ``resume``, continue from the last checkpoint) training; returns the summary.

        The collector is shut down at the end (its env workers closed), whatever happens.
        """
        threads = self.cfg.threads or torch.get_num_threads()  # the learner's; see _keep_threads
        _keep_threads(threads)
        try:
            return self._train(resume, threads)
        finally:
            self.collector.shutdown()
            _keep_threads(threads)

    def _train(self, resume: bool, threads: int) -> dict:
        finished = self._begin(resume)
        if finished is not None:
            return finished
        if self.counts.frames < self.cfg.total_frames:
            self._begin_collection()
            self._run(threads)
            self.collector.shutdown()
            _keep_threads(threads)
        return self._end()

    # -- the stages of a run (a multi-seed driver interleaves them, one seed after another) -----
    def _begin(self, resume: bool) -> dict | None:
        """The run's start: torch seeded, the checkpoint loaded with ``resume``, the folder made; the
        summary of a run that is already finished (nothing more to do), else None."""
        cfg = self.cfg
        torch.manual_seed(cfg.seed)
        self._pending_rng = None
        self._checkpoint_frames = None
        self._acting = None  # overlap: set from the checkpoint on resume, else from the initial weights
        remove_trash(self.run_dir)  # old checkpoints a kill during a swap's cleanup left behind
        if resume:
            if not self.load_checkpoint():
                raise no_checkpoint_error(self.run_dir)
            finished = self._finished()
            if finished is not None:
                return finished
        self.run_dir.mkdir(parents=True, exist_ok=True)
        p = self.progress
        self._start = time.perf_counter() - p.wall_time_s
        self._bar = None
        if self.show_progress:
            from tqdm import tqdm

            self._bar = tqdm(
                total=cfg.total_frames, initial=self.counts.frames, unit="frame", dynamic_ncols=True, disable=None
            )
        self._last_eval = p.evals[-1][1] if p.evals else float("nan")
        return None

    def _begin_collection(self) -> None:
        """Before the first batch (of the run or of its resumed part): the checkpoint's RNG states, the
        envs re-seeded and reset, the collector's budget set to the frames still to collect."""
        cfg = self.cfg
        if self._pending_rng is not None:
            GlobalRNGState().load_state_dict(self._pending_rng)
        # the envs start from seeded resets: as the uninterrupted run did at its start or after
        # this checkpoint (the collector reset them when it was built, before these seeds)
        self._reseed()
        self.collector.reset()
        self.collector.total_frames = cfg.total_frames - self.counts.frames  # the frames still to collect
        if getattr(self.collector, "replay_buffer", None) is None:
            # a collector without the buffer counts its warm-up in its own frames, from 0 on
            self.collector.init_random_frames = max(0, self.collector.init_random_frames - self.counts.frames)

    def _end(self) -> dict:
        """After the last batch: the final evaluation, the final checkpoint, ``policy.pt``, ``summary.json``."""
        p = self.progress
        if self._bar is not None:
            self._bar.close()
        if not p.evals or p.evals[-1][0] != self.counts.frames:
            self._evaluate()
        p.wall_time_s = time.perf_counter() - self._start
        if self._checkpoint_frames != self.counts.frames:  # the final state, as a checkpoint after the last batch
            p.checkpoints += 1
            self.buffer.new_episodes()  # a continued run starts from seeded resets
            self.save_checkpoint()
        self.save_policy()
        return self._finish()

    def _finished(self) -> dict | None:
        """After a resume: the summary of a run that is already finished (nothing is changed), else None."""
        frames = self.counts.frames
        if frames > self.cfg.total_frames:
            raise ValueError(
                f"collector.total_frames={self.cfg.total_frames} is below the {frames} frames of the checkpoint in "
                f"run folder {self.run_dir}: raise it to continue the run"
            )
        if frames < self.cfg.total_frames:
            return None  # to continue
        summary = read_summary(self.run_dir)  # None: killed between its final checkpoint and summary.json
        if summary is not None:
            print(finished_note(self.run_dir, frames, self.cfg.total_frames))
        return summary

    # -- the loop: collect (or receive) a batch, store it, update ------------------------------
    def _run(self, threads: int) -> None:
        if self.cfg.mode == "overlap":
            self._run_overlap(threads)
            return
        cfg, p = self.cfg, self.progress
        asynchronous = cfg.asynchronous
        sync = None  # after each update: the asynchronous collector gets the weights every sync_every updates
        if asynchronous:  # the learner's weights, in the collector policy's structure (WarmupPolicy)
            weights = TensorDict.from_module(self.policy)
            self.collector.update_policy_weights_(weights)

            def sync():
                if p.updates % cfg.sync_every == 0:
                    self.collector.update_policy_weights_(weights)

        t_batch = time.perf_counter()
        before, stored_before = self.counts.frames, self.counts.stored
        for batch in self.collector:
            _keep_threads(threads)
            if batch is not None:  # an asynchronous collector hands the batch over; a synchronous one stored it
                self.buffer.extend(batch)
            new = self._updates_of_batch(before, stored_before, t_batch, after_update=sync)
            self._after_batch(new, reset=not asynchronous)
            before, stored_before, t_batch = self.counts.frames, self.counts.stored, time.perf_counter()

    def _run_overlap(self, threads: int) -> None:
        """The overlap mode's loop: receive batch ``k``, ask for batch ``k + 1`` with the weights of now,
        store batch ``k`` and make its updates while ``k + 1`` is collected (see the module docstring)."""
        cfg, collector = self.cfg, self.collector
        fpb = cfg.frames_per_batch
        collector.restart_budget()  # the budget and the warm-up, counted from the frames already collected
        if self._acting is None:  # a new run: the first batch acts with the initial weights
            self._acting = (policy_weights(self.policy.policy), self.counts.frames // fpb)
        collector.request(self._acting[0], version=self._acting[1])
        t_batch = time.perf_counter()
        before, stored_before = self.counts.frames, self.counts.stored
        while True:
            batch = collector.receive()
            _keep_threads(threads)
            index = before // fpb
            self.batch_policy_versions.append((index, collector.last_policy_version, collector.last_policy_checksum))
            # the next batch acts with the weights of now: after the updates of every batch before this one
            self._acting = (policy_weights(self.policy.policy), index)
            frames = before + fpb
            if frames < cfg.total_frames:
                if self._checkpoint_due(frames, fpb):  # the next segment starts from seeded resets
                    collector.set_seed(cfg.seed + 1000 * (self.progress.checkpoints + 1))
                    collector.reset()
                collector.request(self._acting[0], version=self._acting[1])
            self.buffer.extend(batch)
            new = self._updates_of_batch(before, stored_before, t_batch)
            self._after_batch(new, reset=False, overlap=True)
            if self.counts.frames >= cfg.total_frames:
                return
            before, stored_before, t_batch = self.counts.frames, self.counts.stored, time.perf_counter()

    def _updates_of_batch(self, before: int, stored_before: int, t_batch: float, after_update=None) -> int:
        """The updates owed for a stored batch (``after_update`` called after each), its timing and its logs;
        returns the batch's frames (the frame and stored counts were ``before`` and ``stored_before``)."""
        new = self.counts.frames - before
        n = self._owed_updates(self.counts.stored - stored_before)
        t_upd = time.perf_counter()
        out = None
        for _ in range(n):
            step = self._update()
            out = out if step is None else step
            if after_update is not None:
                after_update()
        self._log_batch(new, n, out, t_batch, t_upd)
        return new

    def _log_batch(self, new: int, n: int, out, t_batch: float, t_upd: float) -> None:
        """A batch's timing (:attr:`batch_times`) and logs: ``new`` frames and ``n`` updates, the last
        update's scalars ``out`` (None: none made), the batch begun at ``t_batch``, its updates at ``t_upd``."""
        now = time.perf_counter()
        self.batch_times.append((new, n, now - t_batch))  # collect (or wait) + store + update
        logs = self._train_logs(out)
        if logs:
            logs.update(updates_per_s=n / max(now - t_upd, 1e-9), frames_per_s=new / (now - t_batch))
            self._log({f"train/{k}": v for k, v in logs.items()})

    def _after_batch(self, new: int, *, reset: bool, overlap: bool = False) -> None:
        """Evaluate and checkpoint where the frame count has reached their schedule.

        ``reset``: the synchronous mode, where the envs are re-seeded and reset after each
        checkpoint (the asynchronous collector's process runs on). ``overlap``: the overlap mode,
        where the collector's envs were re-seeded and reset before the next batch was asked for,
        and the eval env is re-seeded here.
        """
        cfg, p, frames = self.cfg, self.progress, self.counts.frames
        if frames // cfg.eval_every > (frames - new) // cfg.eval_every or frames >= cfg.total_frames:
            self._last_eval, _ = self._evaluate()
        p.wall_time_s = time.perf_counter() - self._start
        if self._checkpoint_due(frames, new):
            p.checkpoints += 1
            if reset or overlap:
                self.buffer.new_episodes()  # the envs are (overlap: were) reset for the next batch: new episodes
            self.save_checkpoint()
            if reset:
                self._reseed()  # the next segment starts from seeded resets, as a resumed run does
                self.collector.reset()
            elif overlap:
                self._reseed(collector=False)
        if self._bar is not None:
            self._bar.update(new)
            self._bar.set_postfix(eval_return=f"{self._last_eval:.1f}", updates=p.updates, refresh=False)

    def buffer_checksum(self) -> float:
        """Sum of every stored float entry: equal for equal replay buffers (resume checks)."""
        return self.buffer.checksum()

    def _finish(self) -> dict:
        p, c = self.progress, self.counts
        summary = {
            "final_eval_return": p.evals[-1][1],
            "final_eval_return_std": p.evals[-1][2],
            "frames": c.frames,
            "stored_frames": c.stored,
            "updates": p.updates,
            "nonfinite_frames": c.nonfinite_frames,  # dropped (on_nonfinite="skip"), not stored
            "nonfinite_updates": p.nonfinite_updates,  # skipped by the updater, counted in "updates"
            "nonfinite_states": c.nonfinite_states,  # collected frames acted with the no-op for a NaN/inf state
            "eval_nonfinite_states": p.eval_nonfinite_states,  # the same in the evaluations
            "held_steps": c.held_steps,  # collected frames whose re-timer held or predicted a missing state
            "buffer_frames": len(self.buffer),
            "buffer_checksum": self.buffer_checksum(),
            "wall_time_s": round(p.wall_time_s, 2),
            "provenance": self.provenance,  # what each segment of the run was computed on (CPU, versions)
            "config": self.run_config,
        }
        write_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2))
        self._write_eval_csv()
        write_learning_curve(p.evals, self.run_dir / "learning_curve.png", self.title)
        return summary
