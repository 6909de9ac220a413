"""SAC baselines of the paper: delay-free SAC, normal SAC, lazy-augmented SAC (``variant=``).

All three are plain SAC (actor and twin critics on the same input); they differ in what the
agent sees (``lazy_torchrl.agents.SAC_VARIANTS``):

* ``variant=delay_free``: no delays, everything on ``"observation"`` (normalises the scores);
* ``variant=normal``: the naive agent of section 6.1 on the ordered stream, acting only on fresh
  states (no-ops otherwise) as if the delayed stream were Markov;
* ``variant=lazy_augmented``: actor and critics on the lazy augmented state (App. C.1).

    python recipes/sac.py                                  # delay-free SAC on InvertedPendulum-v5
    python recipes/sac.py variant=normal delay.o_max=10
    python recipes/sac.py variant=lazy_augmented env=halfcheetah preset=paper

Every shared config key is described in ``recipes/config/common.yaml``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="sac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from lazy_torchrl.agents import make_sac_variant_agent, sac_variant
    from lazy_torchrl.collectors import make_collector
    from lazy_torchrl.data import make_replay_buffer
    from lazy_torchrl.trainers import OffPolicyTrainer
    from recipe_utils import (
        buffer_kwargs,
        collector_kwargs,
        finished,
        make_envs,
        make_run_logger,
        run,
        sac_kwargs,
        setup,
        trainer_config,
    )

    run_config = setup(cfg)
    if (summary := finished(cfg, run_config)) is not None:  # resume=true|auto on a finished run: nothing to build
        return summary
    variant = sac_variant(cfg.variant)  # what the agent sees, when it acts

    # 1. Envs: GymEnv -> RandomDelay -> the variant's re-timer (none for delay_free), in ParallelEnv
    #    workers for collection and once for evaluation.
    train_env, eval_env = make_envs(cfg, variant.retiming, with_reward=variant.with_reward)

    # 2. Agent: SAC with actor and critics on the variant's state.
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = make_sac_variant_agent(variant, eval_env, **sac_kwargs(cfg))

    # 3. Replay buffer: frames where the variant's valid flag is set; agent.prepare derives the
    #    normal agent's reward (the rewards summed since its last fresh state) before storing.
    replay_buffer = make_replay_buffer(
        agent.buffer_keys, valid_key=variant.valid_key, prepare=agent.prepare, env=eval_env, **buffer_kwargs(cfg)
    )

    # 4. Collector: acts with the actor where valid (no-ops otherwise), random warm-up.
    collector = make_collector(
        train_env, agent.policy, replay_buffer, valid_key=variant.valid_key, **collector_kwargs(cfg)
    )

    # 5. Trainer: utd_ratio updates per stored frame, evaluation, logs, checkpoints, policy.pt.
    delays = "no delays" if variant.retiming is None else f"{cfg.delay.kind} delays, o_max={cfg.delay.o_max}"
    trainer = OffPolicyTrainer(
        trainer_config(cfg),
        collector=collector,
        replay_buffer=replay_buffer,
        updater=agent,
        policy=agent.policy,
        eval_env=eval_env,
        run_dir=cfg.logger.dir,
        logger=make_run_logger(cfg, run_config, delayed=variant.retiming is not None),
        run_config=run_config,
        title=f"SAC ({cfg.variant}), {cfg.env.name}, {delays}",
        progress=cfg.progress,
    )
    return run(trainer, cfg)


if __name__ == "__main__":
    main()
