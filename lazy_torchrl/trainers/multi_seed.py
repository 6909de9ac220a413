"""``K`` seeds of one BPQL config trained in one process: :class:`MultiSeedTrainer`.

Each seed is a whole single-seed pipeline, an :class:`~lazy_torchrl.trainers.OffPolicyTrainer` with
its own envs and collector, replay buffer, evaluation env, logger and run folder (``summary.json``,
``eval.csv``, logs, checkpoints, ``policy.pt``, as a single run writes them); only the updates are
shared: one :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater` (``optimizers="per_seed"``) makes
every seed's ``j``-th update of a batch in one batched pass, each layer of every seed one matrix
product. :func:`seed_agent` is the view of one seed of it that its trainer checkpoints.

The loop runs the seeds in lock-step, on one thread: each collection round every seed collects and
stores its batch; then the updates each seed is owed (``utd_ratio`` per stored frame: its own count)
are made together, the ``j``-th of every seed owed more than ``j`` in one stacked step; then every
seed evaluates and checkpoints where its schedule says. Torch's, NumPy's and Python's global random
generators are swapped per seed around each of its stages (its collection, its evaluation and
checkpoint), and torch's around its sampling of each update's batch and the drawing of that update's
noise, so that every seed draws the numbers its single-seed run draws, in the same order.

What that gives (``tests/trainers/test_multi_seed.py``): seed ``k`` of a ``K``-seed run equals its
single-seed run (``OffPolicyTrainer``, same seed) to float tolerance on a short run on the CPU, with
one thread: the same frames stored and updates made, the same replay-buffer rows, parameters and
evaluation returns up to rounding. Bit equality is not promised: the stacked update computes the
actor's products as batched ones where the single-seed update uses plain ones, which differ in the
last bit of some entries (:mod:`~lazy_torchrl.objectives.multi_seed`), and training carries such
differences on. A longer run, whose rounding differences grow until an action or a sampled batch
differs, is then equal to its single-seed run in distribution (the same computation, from the same
seeds, on its own numbers).

Only the synchronous collection mode is offered (``ValueError`` for the others). A checkpoint of a
seed is a single run's (its networks cloned out of the stacks), so each folder resumes alone, and a
killed ``K``-seed run resumes from its seeds' checkpoints, each at its own frames.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence

import torch
from torchrl.checkpoint import GlobalRNGState

from ..objectives import MultiSeedBPQLUpdater
from ..objectives.nonfinite import NonFiniteError
from .loggers import close_logger
from .trainer import OffPolicyTrainer, _keep_threads

__all__ = ["MultiSeedTrainer", "SeedAgent", "seed_agent", "train_seeds"]


class SeedAgent:
    """Seed ``k`` of a :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater`, as an
    :class:`~lazy_torchrl.agents.Agent` is to :class:`~lazy_torchrl.trainers.OffPolicyTrainer`:
    ``step(batch)`` (that seed's update alone), ``state_dict``/``load_state_dict`` in an agent's format
    (``{"loss": ..., "updater": ...}``, the networks cloned out of the stacks).

    Args:
        updater (MultiSeedBPQLUpdater): the stacked updater, built with ``optimizers="per_seed"``.
        k (int): the seed's index in it.
        agent (Agent): the seed's agent (its ``policy``, ``loss``, ``prepare``, ``buffer_keys``), whose
            loss is ``updater.losses[k]``.

    Examples:
        See :func:`seed_agent`.
    """

    def __init__(self, updater: MultiSeedBPQLUpdater, k: int, agent):
        if not isinstance(updater, MultiSeedBPQLUpdater) or updater.seed_optimizers is None:
            raise ValueError("updater must be a MultiSeedBPQLUpdater built with optimizers='per_seed'")
        updater._seed_index(k)
        if updater.losses[k] is not agent.loss:
            raise ValueError(f"agent's loss is not updater.losses[{k}]")
        self.multi, self.k, self.agent = updater, k, agent
        self.policy, self.loss = agent.policy, agent.loss

    @property
    def buffer_keys(self) -> list:
        """The seed's agent's replay keys."""
        return self.agent.buffer_keys

    def step(self, batch):
        """Seed ``k``'s update alone on ``batch`` (its noise from torch's global generator); its losses."""
        out = self.multi.step([batch], active=[self.k], noise=self.multi.draw_noise(batch.numel()).unsqueeze(0))
        return out[0]

    def state_dict(self) -> dict:
        """``{"loss": the loss's state (cloned), "updater": BPQLUpdater's format}``: a single run's agent's."""
        loss = {name: value.clone() for name, value in self.loss.state_dict().items()}
        return {"loss": loss, "updater": self.multi.seed_state_dict(self.k)}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (or a single run's agent's): the networks into the stacks' entries."""
        self.loss.load_state_dict(state["loss"])
        self.multi.load_seed_state_dict(self.k, state["updater"])


def seed_agent(updater: MultiSeedBPQLUpdater, k: int, agent) -> SeedAgent:
    """Seed ``k`` of ``updater`` as its trainer's updater (:class:`SeedAgent`).

    Args:
        updater (MultiSeedBPQLUpdater): built with ``optimizers="per_seed"`` over the seeds' losses.
        k (int): the seed's index.
        agent (Agent): the seed's agent, whose loss is ``updater.losses[k]``.

    Examples:
        >>> import torch
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.objectives import MultiSeedBPQLUpdater
        >>> from lazy_torchrl.trainers import seed_agent
        >>> env = make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2})
        >>> agents = [make_sac_agent(env, hidden=(8,)) for _ in range(2)]
        >>> updater = MultiSeedBPQLUpdater([a.loss for a in agents], optimizers="per_seed")
        >>> one = seed_agent(updater, 1, agents[1])
        >>> sorted(one.state_dict()), sorted(one.state_dict()["updater"])
        (['loss', 'updater'], ['optimizer', 'target_updater'])
    """
    return SeedAgent(updater, k, agent)


class _Seeds:
    """The seeds' global random-number states: ``run(k)`` swaps seed ``k``'s in around a stage."""

    def __init__(self, count: int, device: torch.device):
        self.states: list[dict | None] = [None] * count
        self.cuda = device if device.type == "cuda" else None

    @contextlib.contextmanager
    def run(self, k: int):
        """Seed ``k``'s whole global state (Python, NumPy, torch): its collection, evaluation, checkpoint."""
        if self.states[k] is not None:
            GlobalRNGState().load_state_dict(self.states[k])
        try:
            yield
        finally:
            self.states[k] = GlobalRNGState().state_dict()

    @contextlib.contextmanager
    def torch_only(self, k: int):
        """Seed ``k``'s torch generators (CPU, and the learner's CUDA device): a sample and its noise."""
        state = self.states[k]
        torch.set_rng_state(state["torch_cpu"])
        if self.cuda is not None:
            torch.cuda.set_rng_state(state["torch_cuda"][self.cuda.index or 0], self.cuda)
        try:
            yield
        finally:
            state["torch_cpu"] = torch.get_rng_state()
            if self.cuda is not None:
                state["torch_cuda"] = list(state["torch_cuda"])
                state["torch_cuda"][self.cuda.index or 0] = torch.cuda.get_rng_state(self.cuda)


class MultiSeedTrainer:
    """Train ``K`` seeds' :class:`~lazy_torchrl.trainers.OffPolicyTrainer` in lock-step, their updates stacked.

    Each trainer is a single seed's (its collector, replay buffer, eval env, logger, run folder and
    config), whose updater is :func:`seed_agent` ``(updater, k, agent)``: ``trainers[k]`` is seed ``k``
    of ``updater``. See the module docstring for the loop and what equals a single-seed run.

    Args:
        trainers (sequence of OffPolicyTrainer): one per seed, in ``updater``'s order, each in the
            synchronous mode (``ValueError`` naming ``mode`` otherwise) with the same batch size.
        updater (MultiSeedBPQLUpdater): the seeds' stacked updater (``optimizers="per_seed"``).

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import make_collector
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.objectives import MultiSeedBPQLUpdater
        >>> from lazy_torchrl.trainers import MultiSeedTrainer, OffPolicyTrainer, TrainerConfig, seed_agent
        >>> parts = []
        >>> for seed in (0, 1):
        ...     _ = torch.manual_seed(seed)
        ...     env, eval_env = (make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}) for _ in range(2))
        ...     agent = make_sac_agent(eval_env, hidden=(8,))
        ...     rb = make_replay_buffer(agent.buffer_keys, 1000, 16, env=eval_env)
        ...     parts.append((env, eval_env, agent, rb, seed))
        >>> updater = MultiSeedBPQLUpdater([p[2].loss for p in parts], optimizers="per_seed")
        >>> trainers = [
        ...     OffPolicyTrainer(TrainerConfig(total_frames=200, frames_per_batch=100, update_after=50, eval_every=100,
        ...                      eval_episodes=1, eval_max_steps=20, checkpoint_every=0, seed=seed),
        ...         collector=make_collector(env, agent.policy, rb, frames_per_batch=100, total_frames=200),
        ...         replay_buffer=rb, updater=seed_agent(updater, k, agent), policy=agent.policy, eval_env=eval_env,
        ...         run_dir=tempfile.mkdtemp(), progress=False)
        ...     for k, (env, eval_env, agent, rb, seed) in enumerate(parts)
        ... ]
        >>> summaries = MultiSeedTrainer(trainers, updater).train()
        >>> [s["frames"] for s in summaries], [s["updates"] == s["stored_frames"] for s in summaries]
        ([200, 200], [True, True])
    """

    def __init__(self, trainers: Sequence[OffPolicyTrainer], updater: MultiSeedBPQLUpdater):
        if not isinstance(updater, MultiSeedBPQLUpdater) or updater.seed_optimizers is None:
            raise ValueError("updater must be a MultiSeedBPQLUpdater built with optimizers='per_seed'")
        trainers = list(trainers)
        if len(trainers) != updater.seeds:
            raise ValueError(f"trainers must be {updater.seeds} OffPolicyTrainer (one per seed), got {len(trainers)}")
        for k, trainer in enumerate(trainers):
            if not isinstance(trainer, OffPolicyTrainer):
                raise TypeError(f"trainers[{k}] must be an OffPolicyTrainer, got {type(trainer).__name__}")
            if trainer.cfg.mode != "sync":
                raise ValueError(
                    f"trainers[{k}] has mode={trainer.cfg.mode!r}: several seeds in one process run the synchronous "
                    "collection mode only (collector.mode=sync)"
                )
            agent = trainer.updater
            if not (isinstance(agent, SeedAgent) and agent.multi is updater and agent.k == k):
                raise ValueError(f"trainers[{k}]'s updater must be seed_agent(updater, {k}, agent)")
        if len({trainer.buffer.batch_size for trainer in trainers}) != 1:
            raise ValueError(
                f"the seeds' replay buffers sample batches of different sizes: {[t.buffer.batch_size for t in trainers]}"
            )
        if len({str(trainer.run_dir.resolve()) for trainer in trainers}) != len(trainers):
            raise ValueError("each seed needs a run folder of its own")
        self.trainers, self.updater = trainers, updater

    def train(self, resume: bool | Sequence[bool] = False) -> list[dict]:
        """Run (or, with ``resume``, continue from each seed's last checkpoint) every seed; their summaries.

        Args:
            resume (bool or sequence of bool): for every seed, or one per seed. Defaults to False.

        Every collector is shut down at the end, whatever happens.
        """
        resume = [resume] * len(self.trainers) if isinstance(resume, bool) else list(resume)
        if len(resume) != len(self.trainers) or not all(isinstance(r, bool) for r in resume):
            raise ValueError(f"resume must be a bool or {len(self.trainers)} bools (one per seed), got {resume!r}")
        threads = torch.get_num_threads()
        try:
            return self._train(resume, threads)
        finally:
            for trainer in self.trainers:
                trainer.collector.shutdown()
            _keep_threads(threads)

    def _train(self, resume: list[bool], threads: int) -> list[dict]:
        trainers, rng = self.trainers, _Seeds(len(self.trainers), self.updater.device)
        summaries: list[dict | None] = [None] * len(trainers)
        iterators = {}
        for k, trainer in enumerate(trainers):
            with rng.run(k):
                summaries[k] = trainer._begin(resume[k])
                if summaries[k] is None and trainer.counts.frames < trainer.cfg.total_frames:
                    trainer._begin_collection()
                    iterators[k] = iter(trainer.collector)
            if summaries[k] is not None:
                trainer.collector.shutdown()
        while iterators:
            self._round(iterators, rng, threads)
        for k, trainer in enumerate(trainers):
            if summaries[k] is None:
                with rng.run(k):
                    trainer.collector.shutdown()
                    _keep_threads(threads)
                    summaries[k] = trainer._end()
        return summaries

    def _round(self, iterators: dict, rng: _Seeds, threads: int) -> None:
        """One collection batch of every seed still collecting, their owed updates, their evaluations and checkpoints."""
        batches = {}  # k -> (new frames, owed updates, t_batch)
        for k in list(iterators):
            trainer = self.trainers[k]
            t_batch = time.perf_counter()
            before, stored_before = trainer.counts.frames, trainer.counts.stored
            with rng.run(k):
                batch = next(iterators[k], StopIteration)
                _keep_threads(threads)
                if batch is StopIteration:
                    del iterators[k]
                    continue
                if batch is not None:  # a collector that hands the batch over (a synchronous one stored it)
                    trainer.buffer.extend(batch)
                owed = trainer._owed_updates(trainer.counts.stored - stored_before)
            batches[k] = (trainer.counts.frames - before, owed, t_batch)
        t_upd = time.perf_counter()
        outs = self._updates({k: owed for k, (_, owed, _) in batches.items()}, rng)
        for k, (new, owed, t_batch) in batches.items():
            trainer = self.trainers[k]
            trainer._log_batch(new, owed, outs.get(k), t_batch, t_upd)
            with rng.run(k):
                trainer._after_batch(new, reset=True)

    def _updates(self, owed: dict, rng: _Seeds) -> dict:
        """The owed updates (seed -> count), the ``j``-th of every seed owed more than ``j`` in one stacked
        step; the last update's scalars of every seed that made one."""
        outs = {}
        for j in range(max(owed.values(), default=0)):
            active = [k for k in sorted(owed) if owed[k] > j]
            batches, noise = [], []
            for k in active:
                trainer = self.trainers[k]
                with rng.torch_only(k):  # as OffPolicyTrainer._update: the sample, then the update's noise
                    batch = trainer.buffer.sample()
                    batch = batch if trainer._on_cpu else batch.to(trainer.cfg.device, non_blocking=True)
                    noise.append(self.updater.draw_noise(batch.numel()))
                batches.append(batch)
            try:
                out = self.updater.step(batches, active=active, noise=torch.stack(noise))
            except NonFiniteError as err:
                where = ", ".join(
                    f"seed {k} ({self.trainers[k].run_dir}): update {self.trainers[k].progress.updates}" for k in active
                )
                raise NonFiniteError(
                    f"{where} (counted from 0): {err} No checkpoint was written since: the last ones are kept."
                ) from err
            for i, k in enumerate(active):
                self.trainers[k].progress.updates += 1
                outs[k] = out[i]
        return outs


def train_seeds(
    trainers: Sequence[OffPolicyTrainer],
    agents: Sequence,
    *,
    eps: float = 0.995,
    lr: float = 3e-4,
    on_nonfinite: str = "error",
    resume: bool | Sequence[bool] = False,
) -> list[dict]:
    """Train the seeds' single-seed trainers in one process: their agents' losses stacked into one
    :class:`~lazy_torchrl.objectives.MultiSeedBPQLUpdater` (``optimizers="per_seed"``), each trainer's
    updater made :func:`seed_agent` of it, then :meth:`MultiSeedTrainer.train`; every eval env and
    logger is closed at the end, whatever happens. Returns the seeds' summaries, in order.

    Args:
        trainers (sequence of OffPolicyTrainer): one per seed, each built as that seed's single run.
        agents (sequence): their agents (``agent.loss`` a BPQL loss), in the same order.

    Keyword Args:
        eps (float, optional): the target decay. Defaults to ``0.995``.
        lr (float, optional): the learning rate. Defaults to ``3e-4``.
        on_nonfinite (str, optional): ``"error"`` or ``"ignore"``. Defaults to ``"error"``.
        resume (bool or sequence of bool, optional): for every seed, or one per seed. Defaults to False.

    Examples:
        >>> import tempfile
        >>> from lazy_torchrl.agents import make_sac_agent
        >>> from lazy_torchrl.collectors import make_collector
        >>> from lazy_torchrl.data import make_replay_buffer
        >>> from lazy_torchrl.envs import make_env
        >>> from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig, train_seeds
        >>> trainers, agents = [], []
        >>> for seed in (0, 1):
        ...     _ = torch.manual_seed(seed)
        ...     env, eval_env = (make_env("InvertedPendulum-v5", delay={"kind": "uniform", "o_max": 2}) for _ in range(2))
        ...     agent = make_sac_agent(eval_env, hidden=(8,))
        ...     rb = make_replay_buffer(agent.buffer_keys, 1000, 16, env=eval_env)
        ...     trainers.append(OffPolicyTrainer(
        ...         TrainerConfig(total_frames=200, frames_per_batch=100, update_after=50, eval_every=200,
        ...                       eval_episodes=1, eval_max_steps=20, checkpoint_every=0, seed=seed),
        ...         collector=make_collector(env, agent.policy, rb, frames_per_batch=100, total_frames=200),
        ...         replay_buffer=rb, updater=agent, policy=agent.policy, eval_env=eval_env,
        ...         run_dir=tempfile.mkdtemp(), progress=False))
        ...     agents.append(agent)
        >>> [s["frames"] for s in train_seeds(trainers, agents)]
        [200, 200]
    """
    trainers, agents = list(trainers), list(agents)
    if len(trainers) != len(agents):
        raise ValueError(f"trainers and agents must pair up, got {len(trainers)} trainers and {len(agents)} agents")
    updater = MultiSeedBPQLUpdater(
        [agent.loss for agent in agents], eps=eps, lr=lr, on_nonfinite=on_nonfinite, optimizers="per_seed"
    )
    for k, (trainer, agent) in enumerate(zip(trainers, agents)):
        trainer.updater = seed_agent(updater, k, agent)
    try:
        return MultiSeedTrainer(trainers, updater).train(resume=resume)
    finally:
        for trainer in trainers:
            trainer.eval_env.close()
            close_logger(trainer.logger)
