"""One builder of a trainer from its parts for the tests: replay buffer, collector, trainer.

The recipes build the same three parts in view (``recipes/*.py``); the tests need them in many
small configurations, so this builds them from one flat set of keywords (the old
``TrainerConfig`` fields plus the buffer's and collector's).
"""

from __future__ import annotations

from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from lazy_torchrl.trainers import OffPolicyTrainer, TrainerConfig

__all__ = ["build_trainer"]


def build_trainer(
    train_env,
    eval_env,
    agent,
    run_dir,
    *,
    valid_key=("lazy", "valid"),
    init_random_frames=0,
    batch_size=16,
    buffer_size=1_000_000,
    on_nonfinite="error",
    buffer_keys=None,
    logger=None,
    run_config=None,
    progress=False,
    storage="history",
    **config,
):
    """``OffPolicyTrainer`` over a ``make_replay_buffer`` buffer (the agent's keys, sampler and
    slice length) and a ``make_collector`` collector; ``config``: the ``TrainerConfig`` fields."""
    cfg = TrainerConfig(**config)
    replay_buffer = make_replay_buffer(
        list(buffer_keys or agent.buffer_keys),
        buffer_size,
        batch_size,
        valid_key=valid_key,
        sampler=getattr(agent, "sampler", None),
        slice_len=getattr(agent, "slice_len", 1),
        prepare=getattr(agent, "prepare", None),
        on_nonfinite=on_nonfinite,
        env=eval_env,
        storage=storage,
    )
    collector = make_collector(
        train_env,
        agent.policy,
        replay_buffer,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=cfg.total_frames,
        init_random_frames=init_random_frames,
        valid_key=valid_key,
        mode=cfg.mode,
    )
    return OffPolicyTrainer(
        cfg,
        collector=collector,
        replay_buffer=replay_buffer,
        updater=agent,
        policy=agent.policy,
        eval_env=eval_env,
        run_dir=run_dir,
        logger=logger,
        run_config=run_config,
        progress=progress,
    )
