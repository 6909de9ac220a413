"""``OffPolicyTrainer``: the one training loop every recipe shares.

Recipes differ only in what the agent sees and which update trains it; this loop does the rest:
collection (a TorchRL ``Collector`` over the delayed env, ``ParallelEnv`` workers by default),
the warm-up policy, the replay buffer (only frames whose re-timed state is valid, only the keys
the loss needs), the update schedule (``utd_ratio`` gradient steps per stored frame once
``update_after`` frames are stored), deterministic evaluation, logging, the progress bar,
checkpoints and resume (written and verified by :mod:`lazy_torchrl.training.checkpoint`), and the
run folder's ``summary.json``, ``eval.csv``, ``learning_curve.png`` and ``policy.pt``.

Reproducible resume: a checkpoint is written between collection batches, after which every
worker env is re-seeded (``seed + 1000 * k`` for the ``k``-th checkpoint) and reset. A run
killed after a checkpoint and resumed from it therefore continues exactly as the uninterrupted
run would have: same frames, same replay buffer, same parameters (CPU, one thread). The price
is that episodes are cut (truncated, which does not stop bootstrapping) at checkpoints.

The end of a run is always saved: a final checkpoint after the last batch and the final
evaluation (networks, targets, temperature, optimisers, counters, replay buffer), then
``policy.pt`` (:func:`~lazy_torchrl.training.checkpoint.save_policy`), then ``summary.json``. A
resume of a finished run changes nothing; with a larger ``total_frames`` it continues the run.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.checkpoint import GlobalRNGState
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from .checkpoint import POLICY, CheckpointError, find_checkpoint, save_checkpoint, save_policy
from ..objectives._modules import NONFINITE_SKIPPED, NonFiniteError, check_on_nonfinite
from .policy import WarmupPolicy

__all__ = ["EPISODE_KEY", "TrainerConfig", "OffPolicyTrainer", "evaluate", "write_learning_curve"]

#: a per-frame episode id the trainer writes when an agent lists it in its buffer keys: unique
#: over workers, episodes and checkpoint segments, and the same in a resumed run, so that a
#: ``SliceSampler(traj_key=EPISODE_KEY)`` samples sub-trajectories that never cross episodes
EPISODE_KEY = ("collector", "episode")


@dataclass
class TrainerConfig:
    """Settings of :class:`OffPolicyTrainer` (the recipe config's ``collector``/``optim``/... keys).

    Args:
        total_frames (int): env frames to collect.
        frames_per_batch (int): frames per collection batch (all workers together).
        init_random_frames (int): frames acted with uniform random actions first.
        batch_size (int): replay samples per gradient step.
        utd_ratio (float): gradient steps per frame stored in the buffer.
        update_after (int): stored frames before the first gradient step.
        buffer_size (int): replay capacity.
        eval_every (int): frames between evaluations (also run at the end).
        eval_episodes (int): episodes per evaluation.
        eval_max_steps (int): step limit of an evaluation episode.
        checkpoint_every (int): frames between checkpoints (0: none but the final one, which is
            always written).
        seed (int): seed of torch, of the train env (workers get ``seed + i``) and eval env.
        on_nonfinite (str): what the trainer does with a frame to store whose floating-point
            entries (observations, rewards, any stored key) hold a NaN or inf, checked before the
            batch is stored: ``"error"`` (default) raises
            :class:`~lazy_torchrl.objectives.NonFiniteError` naming the frame (its global index,
            the worker row of a batched env) and the key, before anything of the batch is stored
            or any checkpoint written; ``"skip"`` drops those frames and counts them
            (``train/nonfinite_frames`` in the logs, ``nonfinite_frames`` in ``summary.json``);
            ``"ignore"`` does not check. The updater has its own setting for losses and
            gradients (``BPQLUpdater(on_nonfinite=...)``); the recipes set both from
            ``optim.on_nonfinite``. Skipping leaves a gap in the dropped frame's episode, which a
            window sampler (DC/AC's) may sample across.

    Examples:
        >>> from lazy_torchrl.training import TrainerConfig
        >>> TrainerConfig(on_nonfinite="skip").on_nonfinite
        'skip'
        >>> TrainerConfig(on_nonfinite="drop")
        Traceback (most recent call last):
        ...
        ValueError: on_nonfinite must be one of ('error', 'skip', 'ignore'), got on_nonfinite='drop'.
    """

    total_frames: int = 30_000
    frames_per_batch: int = 1000
    init_random_frames: int = 10_000
    batch_size: int = 256
    utd_ratio: float = 1.0
    update_after: int = 1000
    buffer_size: int = 1_000_000
    eval_every: int = 5000
    eval_episodes: int = 5
    eval_max_steps: int = 1000
    checkpoint_every: int = 10_000
    seed: int = 0
    on_nonfinite: str = "error"

    def __post_init__(self):
        check_on_nonfinite(self.on_nonfinite)
        positive = ("total_frames", "frames_per_batch", "batch_size", "buffer_size", "eval_every", "eval_episodes", "eval_max_steps")
        for name in positive + ("init_random_frames", "update_after", "checkpoint_every"):
            value, minimum = getattr(self, name), 1 if name in positive else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                kind = "a positive" if minimum else "a non-negative"
                raise ValueError(f"{name} must be {kind} int, got {name}={value!r}.")
        if not (isinstance(self.utd_ratio, (int, float)) and self.utd_ratio > 0):
            raise ValueError(f"utd_ratio must be > 0, got utd_ratio={self.utd_ratio!r}.")
        for name in ("total_frames", "eval_every", "init_random_frames"):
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
    frames: int = 0
    stored: int = 0
    updates: int = 0
    update_credit: float = 0.0
    checkpoints: int = 0
    nonfinite_frames: int = 0  # frames dropped for a NaN/inf (on_nonfinite="skip")
    nonfinite_updates: int = 0  # updates the updater skipped for a NaN/inf loss or gradient
    episodes: list = field(default_factory=list)  # per worker: episodes begun (EPISODE_KEY)
    wall_time_s: float = 0.0
    evals: list = field(default_factory=list)  # [frames, mean, std]

    def state(self) -> dict:
        return dict(self.__dict__)


def evaluate(env: EnvBase, policy, episodes: int, max_steps: int) -> tuple[float, float]:
    """Mean and std of the undiscounted return of ``episodes`` deterministic episodes."""
    returns = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(td["next", "reward"].sum()))
    t = torch.tensor(returns, dtype=torch.float64)
    return float(t.mean()), float(t.std(unbiased=False))


def write_learning_curve(evals: Sequence[Sequence[float]], path: Path, title: str) -> None:
    """The evaluation returns (mean ± std) against frames, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    if evals:
        f, m, s = (torch.tensor([e[i] for e in evals], dtype=torch.float64) for i in range(3))
        ax.plot(f.numpy(), m.numpy(), marker="o")
        ax.fill_between(f.numpy(), (m - s).numpy(), (m + s).numpy(), alpha=0.25)
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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


class OffPolicyTrainer:
    """Collect, store, update, evaluate, checkpoint: the loop shared by all recipes.

    Args:
        config (TrainerConfig): the loop's settings.
        train_env (EnvBase): the (usually ``ParallelEnv``) delayed env to collect from.
        eval_env (EnvBase): a separate env with the same delay model.
        policy (TensorDictModuleBase): the stochastic acting policy.
        updater: an object with ``step(batch) -> mapping of scalars`` (one gradient step),
            ``state_dict()`` and ``load_state_dict()`` (networks, targets, optimizers), and
            optionally ``prepare(batch) -> batch``, applied to every collected batch before it
            is stored (an :class:`~lazy_torchrl.training.Agent`).
        buffer_keys (sequence of nested keys): what to store from each frame; with
            :data:`EPISODE_KEY` among them the trainer also writes each frame's episode id.
        run_dir (path): where logs, checkpoints and results go.

    Keyword Args:
        valid_key (nested key or None): the re-timer's ``valid`` flag; frames where it is False
            act with no-ops and are not stored. ``None`` for an undelayed env.
        logger: a TorchRL logger (``log_scalar``) or ``None``.
        sampler (Sampler, optional): the replay buffer's sampler, e.g. a ``SliceSampler`` over
            :data:`EPISODE_KEY` for an agent that learns from sub-trajectories. Defaults to
            uniform sampling of frames.
        slice_len (int, optional): frames per sampled sub-trajectory (with a ``SliceSampler``):
            each sample holds ``batch_size`` slices, ``batch_size * slice_len`` frames. Defaults to 1.
        run_config (dict): the resolved config, copied into ``summary.json``.
        title (str): the learning curve's title.
        progress (bool): show a tqdm progress bar.

    Examples:
        See ``recipes/lazy_bpql.py``; the loop's behaviour is tested in ``tests/training``.
    """

    def __init__(
        self,
        config: TrainerConfig,
        train_env: EnvBase,
        eval_env: EnvBase,
        policy,
        updater,
        buffer_keys: Sequence,
        run_dir,
        *,
        valid_key=("lazy", "valid"),
        logger=None,
        sampler: Sampler | None = None,
        slice_len: int = 1,
        run_config: dict | None = None,
        title: str = "",
        progress: bool = True,
    ):
        self.cfg = config
        self.train_env = train_env
        self.eval_env = eval_env
        self.updater = updater
        self.buffer_keys = list(buffer_keys)
        self.valid_key = valid_key
        self.run_dir = Path(run_dir)
        self.logger = logger
        self.run_config = run_config or {}
        self.title = title
        self.show_progress = progress
        # the unbatched eval env's action spec: random actions are drawn for the data's batch
        self.policy = WarmupPolicy(policy, eval_env.action_spec, valid_key=valid_key)
        self.eval_policy = WarmupPolicy(policy, eval_env.action_spec, valid_key=valid_key)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size), sampler=sampler, batch_size=config.batch_size * slice_len
        )
        self._episode_ids = EPISODE_KEY in [unravel_key(k) for k in self.buffer_keys]
        self.progress = _Progress()
        #: (frames, updates, seconds) of every collection batch of this process: steady-state speed
        self.batch_times: list[tuple[int, int, float]] = []

    # -- checkpoints (written and verified by lazy_torchrl.training.checkpoint) ----------------
    def save_checkpoint(self) -> None:
        """Write ``run_dir/checkpoint`` (see :func:`~lazy_torchrl.training.checkpoint.save_checkpoint`):
        the updater's state, the counters, the global RNGs and the replay buffer's stored rows."""
        p = self.progress
        state = {"updater": self.updater.state_dict(), "progress": p.state(), "rng": GlobalRNGState().state_dict()}
        save_checkpoint(self.run_dir, state, self.buffer,
                        progress={"frames": p.frames, "updates": p.updates, "checkpoints": p.checkpoints})
        self._checkpoint_frames = p.frames

    def load_checkpoint(self) -> bool:
        """Restore the newest complete checkpoint of ``run_dir``; False if there is none.

        Raises :class:`~lazy_torchrl.training.checkpoint.CheckpointError` if a checkpoint folder is
        damaged (see :func:`~lazy_torchrl.training.checkpoint.find_checkpoint`).
        """
        checkpoint = find_checkpoint(self.run_dir)
        if checkpoint is None:
            return False
        print(f"resuming run folder {self.run_dir} from {checkpoint.path.name} at {checkpoint.progress['frames']} frames")
        state = checkpoint.load(self.buffer)
        self.updater.load_state_dict(state["updater"])
        self.progress = _Progress(**state["progress"])
        self._pending_rng = state["rng"]  # applied once the collector exists (see train)
        self._checkpoint_frames = self.progress.frames
        return True

    def save_policy(self) -> None:
        """Write ``run_dir/policy.pt``: the acting policy's weights, keys and the resolved config."""
        p = self.progress
        save_policy(self.run_dir / POLICY, self.policy.policy, config=self.run_config, frames=p.frames, updates=p.updates)

    # -- the loop -----------------------------------------------------------------------------
    def _reseed(self) -> None:
        """Seed both envs for the segment after the ``k``-th checkpoint (``k = 0``: the start)."""
        k = self.progress.checkpoints
        self.train_env.set_seed(self.cfg.seed + 1000 * k)
        self.eval_env.set_seed(self.cfg.seed + 10_000 + 1000 * k)

    def _log(self, values: dict) -> None:
        if self.logger is not None:
            for k, v in values.items():
                self.logger.log_scalar(k, float(v), step=self.progress.frames)

    def _evaluate(self) -> tuple[float, float]:
        mean, std = evaluate(self.eval_env, self.eval_policy, self.cfg.eval_episodes, self.cfg.eval_max_steps)
        self.progress.evals.append([self.progress.frames, mean, std])
        self._log({"eval/return_mean": mean, "eval/return_std": std})
        self._write_eval_csv()
        return mean, std

    def _write_eval_csv(self) -> None:
        with open(self.run_dir / "eval.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frames", "eval_return_mean", "eval_return_std"])
            w.writerows(self.progress.evals)

    def _label_episodes(self, batch: TensorDictBase) -> None:
        """Write :data:`EPISODE_KEY`: ``episode * workers + worker``, counted per worker."""
        done = batch.get(("next", "done")).reshape(*batch.shape, -1).any(-1)
        if done.ndim == 1:  # a single env: one worker
            done = done.unsqueeze(0)
        workers = done.shape[0]
        p = self.progress
        if not p.episodes:
            p.episodes = [0] * workers
        begun = torch.tensor(p.episodes, dtype=torch.int64).unsqueeze(-1)
        # an episode ends at a done frame: the next frame belongs to the next episode
        count = begun + torch.cumsum(done.long(), -1) - done.long()
        ids = count * workers + torch.arange(workers).unsqueeze(-1)
        batch.set(EPISODE_KEY, ids.reshape(batch.shape))
        p.episodes = (begun.squeeze(-1) + done.long().sum(-1)).tolist()

    def _store(self, batch: TensorDictBase) -> int:
        prepare = getattr(self.updater, "prepare", None)
        if prepare is not None:
            batch = prepare(batch)
        if self._episode_ids:
            self._label_episodes(batch)
        shape = batch.shape  # [workers, steps] from a batched env, [steps] from one env
        batch = batch.reshape(-1)
        index = torch.arange(batch.numel())  # each frame's place in the collected batch, to name it
        if self.valid_key is not None:
            valid = batch.get(self.valid_key).reshape(-1)
            batch, index = batch[valid], index[valid]
        if batch.numel():
            batch = batch.select(*self.buffer_keys)
            if self.cfg.on_nonfinite != "ignore":
                batch = self._drop_nonfinite(batch, index, shape)
            if batch.numel():
                self.buffer.extend(batch)
        return batch.numel()

    def _drop_nonfinite(self, batch: TensorDictBase, index: torch.Tensor, shape: torch.Size) -> TensorDictBase:
        """The frames of ``batch`` whose floating entries are all finite; with ``on_nonfinite="error"``
        a :class:`NonFiniteError` naming the first other frame instead. ``index``: each frame's
        place in the collected batch of ``shape``."""
        bad, first = None, {}  # first: key -> its first non-finite frame
        for key, value in batch.items(True, True):
            if value.is_floating_point():
                rows = ~value.reshape(batch.shape[0], -1).isfinite().all(-1)
                if rows.any():
                    first[key] = int(rows.nonzero()[0])
                    bad = rows if bad is None else bad | rows
        if bad is None:
            return batch
        if self.cfg.on_nonfinite == "skip":
            self.progress.nonfinite_frames += int(bad.sum())
            return batch[~bad]
        row = min(first.values())
        key = next(k for k, r in first.items() if r == row)
        entry = batch.get(key)[row].reshape(-1)
        place, start = int(index[row]), self.progress.frames
        where = f"worker {place // shape[-1]}, step {place % shape[-1]}" if len(shape) > 1 else f"step {place}"
        raise NonFiniteError(
            f"non-finite {key!r} = {float(entry[~entry.isfinite()][0])} in frame {start + place} ({where} of the "
            f"collection batch that starts at frame {start}); {int(bad.sum())} of the batch's {batch.shape[0]} frames "
            f"to store hold NaN or inf, in {sorted(map(str, first))}. Nothing of this batch was stored and no "
            "checkpoint was written: the last one is kept. The env produced it; optim.on_nonfinite=skip "
            "(TrainerConfig(on_nonfinite='skip')) drops such frames."
        )

    def _updates(self, new_frames: int) -> dict:
        p, cfg = self.progress, self.cfg
        logs = None
        if p.stored >= cfg.update_after:
            p.update_credit += cfg.utd_ratio * new_frames
            n = int(p.update_credit)
            p.update_credit -= n
            for i in range(n):
                try:
                    out = self.updater.step(self.buffer.sample())
                except NonFiniteError as err:
                    raise NonFiniteError(
                        f"update {p.updates + i} of the run (counted from 0, after {p.frames} frames): {err} "
                        "No checkpoint was written since: the last one is kept."
                    ) from err
                if NONFINITE_SKIPPED in out.keys():  # the updater dropped it (its on_nonfinite="skip")
                    p.nonfinite_updates += 1
                else:
                    logs = out
            p.updates += n
        counts = {"nonfinite_frames": p.nonfinite_frames, "nonfinite_updates": p.nonfinite_updates}
        if logs is None:
            return counts if any(counts.values()) else {}
        return {**{k: float(v) for k, v in logs.items() if v.numel() == 1}, **counts}

    def train(self, resume: bool = False) -> dict:
        """Run (or, with ``resume``, continue from the last checkpoint) training; returns the summary."""
        cfg = self.cfg
        threads = torch.get_num_threads()  # the learner's; see _keep_threads
        torch.manual_seed(cfg.seed)
        self._pending_rng = None
        self._checkpoint_frames = None
        if resume:
            if not self.load_checkpoint():
                raise CheckpointError(
                    f"resume=true, but run folder {self.run_dir} holds no checkpoint (no checkpoint, checkpoint.old "
                    "or complete checkpoint.tmp): check the folder (hydra.run.dir), or start a new run without resume",
                    path=self.run_dir / "checkpoint", run_dir=self.run_dir,
                )
            finished = self._finished()
            if finished is not None:
                return finished
        self.run_dir.mkdir(parents=True, exist_ok=True)
        p = self.progress
        self._reseed()
        self._start = time.perf_counter() - p.wall_time_s
        self._bar = None
        if self.show_progress:
            from tqdm import tqdm

            self._bar = tqdm(total=cfg.total_frames, initial=p.frames, unit="frame", dynamic_ncols=True, disable=None)
        self._last_eval = p.evals[-1][1] if p.evals else float("nan")
        if p.frames < cfg.total_frames:
            collector = Collector(
                self.train_env,
                self.policy,
                frames_per_batch=cfg.frames_per_batch,
                total_frames=cfg.total_frames - p.frames,
                auto_register_policy_transforms=False,  # the policy needs no extra env transforms
            )
            if self._pending_rng is not None:  # building the collector may draw from the RNG
                GlobalRNGState().load_state_dict(self._pending_rng)
                # and it has reset the envs: an env in this process (collector.num_workers=1)
                # drew its delays' seed from the RNG before it was restored. Seed and reset them
                # again from the restored RNG, as the uninterrupted run did after this checkpoint.
                self._reseed()
                collector.reset()
            self.policy.random = p.frames < cfg.init_random_frames
            try:
                t_batch = time.perf_counter()
                for batch in collector:
                    _keep_threads(threads)
                    self._on_batch(batch, collector, t_batch)
                    t_batch = time.perf_counter()
            finally:
                collector.shutdown()
                _keep_threads(threads)
        if self._bar is not None:
            self._bar.close()
        if not p.evals or p.evals[-1][0] != p.frames:
            self._evaluate()
        p.wall_time_s = time.perf_counter() - self._start
        if self._checkpoint_frames != p.frames:  # the final state, as a checkpoint after the last batch
            p.checkpoints += 1
            p.episodes = [e + 1 for e in p.episodes]  # a continued run starts from seeded resets
            self.save_checkpoint()
        self.save_policy()
        return self._finish()

    def _finished(self) -> dict | None:
        """After a resume: the summary of a run that is already finished (nothing is changed), else None."""
        p, summary = self.progress, self.run_dir / "summary.json"
        if p.frames > self.cfg.total_frames:
            raise ValueError(
                f"collector.total_frames={self.cfg.total_frames} is below the {p.frames} frames of the checkpoint in "
                f"run folder {self.run_dir}: raise it to continue the run"
            )
        if p.frames < self.cfg.total_frames or not summary.exists():
            return None  # to continue, or a run killed between its final checkpoint and summary.json
        print(
            f"run folder {self.run_dir} holds a finished run ({p.frames} of collector.total_frames={self.cfg.total_frames} "
            "frames): nothing to do, nothing changed; raise collector.total_frames to continue it"
        )
        return json.loads(summary.read_text())

    def _on_batch(self, batch: TensorDictBase, collector: Collector, t_batch: float) -> None:
        """Store, update, log, evaluate and checkpoint after one collection batch."""
        cfg, p = self.cfg, self.progress
        new = batch.numel()
        stored = self._store(batch)
        p.frames += new
        p.stored += stored
        self.policy.random = p.frames < cfg.init_random_frames  # for the next batch
        before, t_upd = p.updates, time.perf_counter()
        logs = self._updates(stored)
        now = time.perf_counter()
        ups = (p.updates - before) / max(now - t_upd, 1e-9)
        self.batch_times.append((new, p.updates - before, now - t_batch))  # collect + store + update
        if logs:
            logs.update(updates_per_s=ups, frames_per_s=new / (now - t_batch))
            self._log({f"train/{k}": v for k, v in logs.items()})
        if p.frames % cfg.eval_every == 0 or p.frames >= cfg.total_frames:
            self._last_eval, _ = self._evaluate()
        p.wall_time_s = time.perf_counter() - self._start
        if cfg.checkpoint_every and p.frames % cfg.checkpoint_every == 0 and p.frames < cfg.total_frames:
            p.checkpoints += 1
            p.episodes = [e + 1 for e in p.episodes]  # the envs are reset below: new episodes
            self.save_checkpoint()
            self._reseed()  # the next segment starts from seeded resets, as a resumed run does
            collector.reset()
        if self._bar is not None:
            self._bar.update(new)
            self._bar.set_postfix(eval_return=f"{self._last_eval:.1f}", updates_per_s=f"{ups:.0f}", refresh=False)

    def buffer_checksum(self) -> float:
        """Sum of every stored float entry: equal for equal replay buffers (resume checks)."""
        if not len(self.buffer):
            return 0.0
        data = self.buffer.storage[: len(self.buffer)]
        return float(sum(v.double().sum() for v in data.values(True, True) if v.is_floating_point()))

    def _finish(self) -> dict:
        p = self.progress
        summary = {
            "final_eval_return": p.evals[-1][1],
            "final_eval_return_std": p.evals[-1][2],
            "frames": p.frames,
            "stored_frames": p.stored,
            "updates": p.updates,
            "nonfinite_frames": p.nonfinite_frames,  # dropped (on_nonfinite="skip"), not stored
            "nonfinite_updates": p.nonfinite_updates,  # skipped by the updater, counted in "updates"
            "buffer_frames": len(self.buffer),
            "buffer_checksum": self.buffer_checksum(),
            "wall_time_s": round(p.wall_time_s, 2),
            "config": self.run_config,
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        self._write_eval_csv()
        write_learning_curve(p.evals, self.run_dir / "learning_curve.png", self.title)
        return summary
