"""SAC baselines of the paper: delay-free SAC, normal SAC, lazy-augmented SAC (``variant=``).

All three are plain SAC (actor and twin critics on the same input); they differ in what the
agent sees (``lazy_torchrl.agents.SAC_VARIANTS``; ``sac_<variant>`` in ``lazy_torchrl.agents.ALGORITHMS``):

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

from lazy_torchrl.agents import spec_of
from lazy_torchrl.collectors import make_collector
from lazy_torchrl.data import make_replay_buffer
from recipe_utils import buffer_kwargs, collector_kwargs, finished, make_envs, make_trainer, run, sac_kwargs, setup


@hydra.main(config_path="config", config_name="sac", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_config = setup(cfg)
    if (summary := finished(cfg, run_config)) is not None:  # resume=true|auto on a finished run: nothing to build
        return summary
    spec = spec_of(run_config)  # sac_<variant>: what the agent sees, when it acts

    # 1. Envs: GymEnv -> RandomDelay -> the variant's re-timer (none for delay_free), for collection
    #    (overlap, the default: built in the collector's process; sync: ParallelEnv workers) and once
    #    for evaluation.
    train_env, eval_env = make_envs(cfg, spec)

    # 2. Agent: SAC with actor and critics on the variant's state.
    #    (network sizes, temperature, discount, learning rate, target decay: sac_kwargs(cfg))
    agent = spec.build(eval_env, **sac_kwargs(cfg))

    # 3. Replay buffer: frames where the variant's valid flag is set; agent.prepare derives the
    #    normal agent's reward (the rewards summed since its last fresh state) before storing.
    replay_buffer = make_replay_buffer(
        agent.buffer_keys, valid_key=spec.valid_key, prepare=agent.prepare, env=eval_env, **buffer_kwargs(cfg)
    )

    # 4. Collector: acts with the actor where valid (no-ops otherwise), random warm-up (overlap: in a
    #    process of its own during the updates, one batch behind).
    collector = make_collector(
        train_env, agent.policy, replay_buffer, valid_key=spec.valid_key, **collector_kwargs(cfg)
    )

    # 5. Trainer: utd_ratio updates per stored frame, evaluation, logs, checkpoints, policy.pt.
    trainer = make_trainer(
        cfg, run_config, spec, agent=agent, collector=collector, replay_buffer=replay_buffer, eval_env=eval_env
    )
    return run(trainer, cfg)


if __name__ == "__main__":
    main()
